"""`liswarm simulate` writes the recording, truth, plan, scenario and PNG; bad values exit 2."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from liswarm.cli import main
from liswarm.config import read_toml


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_simulate_cli_writes_expected_files(tmp_path):
    out = tmp_path / "rec"
    code = main(["simulate", "--out", str(out), "--drones", "40", "--birds", "4", "--seconds", "0.3",
                 "--seed", "2", "--device", "cpu", "--png", "--quiet"])
    assert code == 0
    frames = sorted((out / "frames").glob("frame_*.pcd"))
    assert [f.name for f in frames] == ["frame_000000.pcd", "frame_000001.pcd", "frame_000002.pcd"]
    header = frames[0].read_bytes().split(b"DATA")[0].decode()
    assert "FIELDS x y z intensity t" in header
    truth = _rows(out / "truth.csv")
    objects = _rows(out / "objects.csv")
    kinds = {r["kind"] for r in objects}
    assert {"drone", "bird", "debris"} >= kinds >= {"drone", "bird"}
    assert len(objects) >= 44
    assert {int(r["frame"]) for r in truth} == {0, 1, 2}
    assert set(truth[0]) == {"frame", "time_s", "object_id", "kind", "x", "y", "z", "vx", "vy", "vz", "in_fov",
                             "points"}
    faults = _rows(out / "faults.csv")
    assert {r["kind"] for r in faults} == {"fall", "drift", "freeze", "propeller"}
    plan = np.load(out / "plan.npz")
    assert plan["positions"].shape == (3, 40, 3)
    from liswarm.plans import read_plan

    np.testing.assert_allclose(read_plan(out).positions(plan["times_s"]), plan["positions"], atol=1e-3)
    labels = np.load(out / "point_labels.npz")
    assert sorted(labels.files) == ["frame_000000", "frame_000001", "frame_000002"]
    # the PCD's point count agrees with the labels and the truth table's per-object counts
    n0 = int(header.split("POINTS")[1].split()[0])
    assert n0 == len(labels["frame_000000"])
    per_obj = sum(int(r["points"]) for r in truth if r["frame"] == "0")
    assert per_obj == int((labels["frame_000000"] >= 0).sum())
    scenario = read_toml(out / "scenario.toml")
    assert scenario["scenario"]["drones"] == 40 and scenario["scenario"]["seed"] == 2
    assert (out / "frame.png").stat().st_size > 10_000


def test_simulate_cli_same_seed_same_files(tmp_path):
    args = ["simulate", "--drones", "20", "--birds", "2", "--seconds", "0.2", "--quiet", "--no-clutter"]
    assert main(args + ["--out", str(tmp_path / "a")]) == 0
    assert main(args + ["--out", str(tmp_path / "b")]) == 0
    for name in ("frames/frame_000001.pcd", "truth.csv", "objects.csv", "faults.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


@pytest.mark.parametrize("args", [
    ["--drones", "-5"], ["--seconds", "0"], ["--faults", "boom"], ["--faults", "fall=x"],
    ["--formations", "grid,blob"], ["--format", "xyz"], ["--png-frames", "0"], ["--device", "tpu"],
])
def test_simulate_cli_bad_values_exit_2(tmp_path, args, capsys):
    code = main(["simulate", "--out", str(tmp_path / "x"), "--seconds", "0.1", "--drones", "5", "--quiet"] + args)
    assert code == 2
    err = capsys.readouterr().err
    assert "error" in err and len(err.strip().splitlines()) == 1


def test_simulate_cli_repeats_a_recorded_scenario(tmp_path):
    first = tmp_path / "first"
    assert main(["simulate", "--out", str(first), "--drones", "15", "--birds", "2", "--seconds", "0.2", "--seed", "4",
                 "--faults", "freeze", "--quiet"]) == 0
    again = tmp_path / "again"
    assert main(["simulate", "--out", str(again), "--scenario", str(first / "scenario.toml"), "--quiet"]) == 0
    for name in ("frames/frame_000001.pcd", "truth.csv", "faults.csv", "scenario.toml"):
        assert (first / name).read_bytes() == (again / name).read_bytes()
