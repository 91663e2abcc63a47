"""A run with a plan: the plan each source gives, --plan / --no-plan, tracks.csv plan_drone, drones.csv."""

from __future__ import annotations

import json

import numpy as np
import pytest

from liswarm.cli import main
from liswarm.errors import InputError
from liswarm.plans import Plan
from liswarm.sources import open_source, with_plan
from liswarm.tables import read_table

SPEC = "sim:drones=30,seconds=3,birds=0,seed=21"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("planrun") / "out"
    assert main(["run", SPEC, "--out", str(out), "--quiet"]) == 0
    return out


def test_a_simulated_source_gives_a_plan_that_reproduces_the_simulator():
    from liswarm.sim import simulate
    from liswarm.sources import scenario_config, simulation_source

    sim = simulate(scenario_config(drones=30, seconds=3, birds=0, seed=21), device="cpu")
    plan = simulation_source(sim, "x").plan
    assert isinstance(plan, Plan) and plan.drone_names[:2] == ("drone_0", "drone_1")
    t = np.random.default_rng(0).uniform(0, 3, 50)
    assert max(np.abs(plan.positions(x) - sim.plan.positions(x)).max() for x in t) < 2e-4


def test_with_plan_reads_a_plan_file_or_drops_it(tmp_path):
    source = open_source("sim:drones=6,seconds=0.2", device="cpu")
    assert isinstance(source.plan, Plan)
    assert with_plan(source, no_plan=True).plan is None
    csv = tmp_path / "p.csv"
    csv.write_text("drone,time_s,x,y,z\na,0,1,2,3\na,1,2,2,3\nb,0,5,5,5\n")
    assert with_plan(source, csv).plan.drone_names == ("a", "b")
    with pytest.raises(InputError, match="no such plan file"):
        with_plan(source, tmp_path / "missing.skyc")
    bad = tmp_path / "bad.csv"
    bad.write_text("drone,time_s,x,y,z\na,1,0,0,0\na,0.5,1,1,1\n")
    with pytest.raises(InputError, match="bad.csv"):
        with_plan(source, bad)


def test_a_simulate_folder_runs_with_its_plan_skyc(tmp_path):
    from liswarm.sim import ScenarioConfig, simulate, write_recording

    folder = write_recording(simulate(ScenarioConfig(drones=10, birds=0, seconds=0.3, seed=4, faults={}),
                                      device="cpu"), tmp_path / "rec")
    (folder / "plan.npz").unlink()  # the plan must come from plan.skyc
    source = open_source(str(folder), device="cpu")
    assert isinstance(source.plan, Plan) and len(source.plan.drone_names) == 10 and source.world_frame


def test_drones_csv_against_independent_references(run_dir):
    from liswarm.sim import simulate
    from liswarm.sim.simulation import sensor_in_view
    from liswarm.sources import scenario_config

    sim = simulate(scenario_config(drones=30, seconds=3, birds=0, seed=21), device="cpu")
    drones = read_table(run_dir / "drones.csv")
    summary = json.loads((run_dir / "summary.json").read_text())
    assert list(drones["name"]) == [f"drone_{i}" for i in range(30)]
    times = np.arange(sim.frame_count) * sim.frame_period_s
    view = np.array([sensor_in_view(sim.sensor, sim.plan.positions(t)) for t in times])  # [F, D]
    np.testing.assert_array_equal(drones["frames_in_view"], view.sum(axis=0))
    seen, in_view = drones["frames_seen"].astype(float), drones["frames_in_view"].astype(float)
    np.testing.assert_allclose(drones["seen_share"], seen / in_view, atol=1e-4)
    # brute force: frames with a detection within the gate of the drone's planned position (its nearest slot)
    cfg = summary["config"]["faults"]
    gate = cfg["plan_gate_sigma"] * cfg["noise_m"]
    det = read_table(run_dir / "detections.csv")
    gated = np.zeros((sim.frame_count, 30), bool)
    for f in np.unique(det["frame"]):
        rows = det["frame"] == f
        q = np.column_stack([det["x"][rows], det["y"][rows], det["z"][rows]]).astype(float)
        planned = np.stack([sim.plan.positions(t) for t in det["time_s"][rows]])  # [n, D, 3]
        dist = np.linalg.norm(planned - q[:, None, :], axis=2)
        near = np.argmin(dist, axis=1)
        ok = dist[np.arange(len(q)), near] <= gate - 1e-3  # CSV rounding
        gated[int(f), near[ok]] = True
    assert (seen >= gated.sum(axis=0)).all()
    assert sum(summary["plan_drones"].values()) == 30
    for status, count in summary["plan_drones"].items():
        assert np.sum(drones["status"] == status) == count


def test_plan_drone_names_the_drone_the_track_follows(run_dir):
    tracks = read_table(run_dir / "tracks.csv")
    names = np.asarray(tracks["plan_drone"]).astype(str)
    named = (names != "") & (names != "nan")
    assert named.mean() > 0.2  # ties need plan_tie_hits detections over plan_tie_s: a 3 s show names a part
    from liswarm.sim import simulate
    from liswarm.sources import scenario_config

    sim = simulate(scenario_config(drones=30, seconds=3, birds=0, seed=21), device="cpu")
    truth = sim.truth
    right = 0
    for i in np.flatnonzero(named):
        rows = (truth["frame"] == tracks["frame"][i]) & (truth["kind"] == "drone")
        p = np.column_stack([truth["x"][rows], truth["y"][rows], truth["z"][rows]])
        nearest = truth["object_id"][rows][np.argmin(np.linalg.norm(p - [tracks["x"][i], tracks["y"][i],
                                                                          tracks["z"][i]], axis=1))]
        right += names[i] == f"drone_{int(nearest)}"
    assert right / named.sum() >= 0.97


def test_no_plan_writes_no_drones_csv_and_empty_plan_names(tmp_path):
    out = tmp_path / "np"
    assert main(["run", "sim:drones=12,seconds=1,birds=0", "--out", str(out), "--quiet", "--no-report",
                 "--no-plan"]) == 0
    assert not (out / "drones.csv").exists()
    tracks = read_table(out / "tracks.csv")
    assert "plan_drone" in tracks and all(str(v) in ("", "nan") for v in tracks["plan_drone"])
    assert "plan_drones" not in json.loads((out / "summary.json").read_text())
