"""End to end: `liswarm run` on PCD frames written here (not by liswarm), and its errors."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from liswarm.cli import main
from liswarm.config import load_config

FRAMES = 25
PERIOD = 0.1
# three objects flying straight lines 60 m away, 3 m apart (metres, metres per second)
STARTS = np.array([[60.0, -3.0, 30.0], [60.0, 0.0, 30.0], [60.0, 3.0, 30.0]])
VELOCITIES = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.5]])


def _write_ascii_pcd(path, points, intensity):
    lines = [
        "# .PCD v0.7 - Point Cloud Data file format",
        "VERSION 0.7",
        "FIELDS x y z intensity",
        "SIZE 4 4 4 4",
        "TYPE F F F F",
        "COUNT 1 1 1 1",
        f"WIDTH {len(points)}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(points)}",
        "DATA ascii",
    ]
    lines += [f"{x:.5f} {y:.5f} {z:.5f} {i:.1f}" for (x, y, z), i in zip(points, intensity)]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def pcd_folder(tmp_path_factory):
    rng = np.random.default_rng(5)
    folder = tmp_path_factory.mktemp("pcd_frames")
    for k in range(FRAMES):
        centres = STARTS + VELOCITIES * k * PERIOD
        # ~30 returns on a 0.4 m body per object, plus ground returns far below
        blobs = [c + rng.normal(scale=0.08, size=(30, 3)) for c in centres]
        ground = np.column_stack([rng.uniform(5, 80, 400), rng.uniform(-20, 20, 400), rng.normal(-1.5, 0.02, 400)])
        points = np.concatenate(blobs + [ground])
        _write_ascii_pcd(folder / f"scan_{k:04d}.pcd", points, rng.uniform(20, 120, len(points)))
    return folder


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_run_on_pcd_folder_tracks_each_object(pcd_folder, tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(pcd_folder), "--out", str(out), "--device", "cpu", "--quiet", "--no-report"]) == 0
    for name in ("detections.csv", "tracks.csv", "faults.csv", "summary.json", "config.toml", "trajectories.csv"):
        assert (out / name).is_file(), name
    rows = _read_csv(out / "tracks.csv")
    assert rows and list(rows[0]) == ["time_s", "frame", "track_id", "x", "y", "z", "vx", "vy", "vz", "label", "score",
                                      "points", "measured", "sigma_m", "plan_drone"]
    last = [r for r in rows if int(r["frame"]) == FRAMES - 1]
    assert len(last) == 3
    truth_last = STARTS + VELOCITIES * (FRAMES - 1) * PERIOD
    for r in last:
        pos = np.array([float(r["x"]), float(r["y"]), float(r["z"])])
        j = np.argmin(np.linalg.norm(truth_last - pos, axis=1))
        assert np.linalg.norm(truth_last[j] - pos) < 0.25
        vel = np.array([float(r["vx"]), float(r["vy"]), float(r["vz"])])
        assert np.linalg.norm(vel - VELOCITIES[j]) < 0.5
    # one identity per object over the whole run
    assert len({r["track_id"] for r in rows}) == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == FRAMES and summary["device"] == "cpu"
    assert summary["faults"] == 0
    # ground points never become detections
    dets = _read_csv(out / "detections.csv")
    assert all(float(d["z"]) > 20 for d in dets)


def test_run_missing_folder_is_one_line_error(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nope" in err and len(err.splitlines()) == 1


def test_run_empty_folder_is_an_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["run", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    assert "empty" in capsys.readouterr().err


def test_run_unreadable_frame_names_the_file(tmp_path, capsys):
    folder = tmp_path / "frames"
    folder.mkdir()
    _write_ascii_pcd(folder / "a_0000.pcd", np.ones((5, 3)), np.ones(5))
    (folder / "a_0001.pcd").write_bytes(b"VERSION 0.7\nFIELDS x y\nDATA binary\n\x00\x01")
    assert main(["run", str(folder), "--out", str(tmp_path / "o"), "--quiet", "--no-report", "--device", "cpu"]) == 2
    err = capsys.readouterr().err
    assert "a_0001.pcd" in err and "Traceback" not in err


def test_run_bad_config_key(tmp_path, pcd_folder, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[track]\ngate = 3\n")
    assert main(["run", str(pcd_folder), "--out", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    assert "track.gate" in capsys.readouterr().err


def test_run_unknown_scenario_parameter(tmp_path, capsys):
    assert main(["run", "sim:drones=5,wings=3", "--out", str(tmp_path / "o"), "--device", "cpu"]) == 2
    assert "wings" in capsys.readouterr().err


def test_demo_small_show_writes_outputs_with_truth_metrics(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--drones", "30", "--birds", "2", "--seconds", "1.5", "--out", str(out),
                 "--device", "cpu"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 15
    for key in ("mota", "motp", "idf1", "id_switches", "hota"):
        assert key in summary["metrics"]
    assert summary["fault_match"]["injected"] == 4
    assert (out / "report.png").stat().st_size > 10_000 and (out / "report.html").is_file()
    printed = capsys.readouterr().out
    assert "mota" in printed and "oracle ceiling" in printed and "coasted" in printed


def test_demo_rejects_bad_values(tmp_path, capsys):
    assert main(["demo", "--drones", "-1", "--out", str(tmp_path / "d")]) == 2
    assert "--drones" in capsys.readouterr().err
    assert main(["demo", "--seconds", "-1", "--out", str(tmp_path / "d")]) == 2
    assert "--seconds" in capsys.readouterr().err


def test_run_writes_a_rerun_recording(pcd_folder, tmp_path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "run.rrd"
    assert main(["run", str(pcd_folder), "--out", str(tmp_path / "o"), "--quiet", "--no-report", "--device", "cpu",
                 "--rerun", str(rrd)]) == 0
    assert rrd.stat().st_size > 1000


def test_simulate_then_run_scores_against_the_recorded_truth(tmp_path):
    rec, out = tmp_path / "rec", tmp_path / "out"
    assert main(["simulate", "--drones", "30", "--birds", "2", "--seconds", "1.5", "--out", str(rec),
                 "--device", "cpu", "--quiet"]) == 0
    assert main(["run", str(rec), "--out", str(out), "--device", "cpu", "--quiet", "--no-report"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 15 and summary["input"].startswith("simulated recording")
    assert summary["metrics"]["gt_count"] > 0 and summary["fault_match"]["injected"] == 4
    # the folder's sensor pose (the simulator's default mount) became the run's [sensor] section
    sensor = load_config(out / "config.toml").sensor
    assert sensor.position == (0.0, 0.0, 1.5) and sensor.pitch_deg == 12.0 and sensor.model == "rosette18"
