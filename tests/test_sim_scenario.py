"""Scenarios: truth agrees with geometry, determinism, the show plan, faults, bad parameters."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from liswarm import InputError
from liswarm.sim import ScenarioConfig, SensorConfig, TargetSpec, simulate, simulate_targets
from liswarm.sim.show import ShowPlan, formation_points


def _small(**kw):
    base = dict(drones=60, birds=12, seconds=0.3, seed=5, sensor=SensorConfig(range_noise_m=0.0))
    base.update(kw)
    return ScenarioConfig(**base)


def test_truth_points_lie_on_their_objects(device):
    sim = simulate(_small(), device=device)
    from liswarm.sim.simulation import _library

    lib = _library()
    kinds = sim.objects["kind"]
    tables = sim._objects
    checked = 0
    for frame in sim.frames():
        assert frame.offset_s.min() >= 0 and frame.offset_s.max() < sim.frame_period_s
        ids = frame.truth
        for p, oid, off in zip(frame.points[ids >= 0], ids[ids >= 0], frame.offset_s[ids >= 0]):
            t = frame.time_s + off
            pos, quat, active = sim.pose_at([oid], t)
            span = tables.span_m[oid]
            assert active[0]
            # every labelled point is within the object's bounding sphere at the point's own time
            assert np.linalg.norm(p - pos[0]) < 0.65 * span + 0.02
            if kinds[oid] == "drone":  # rigid: on the mesh surface
                local = Rotation.from_quat(quat[0]).inv().apply(p - pos[0]) / span
                mesh = lib.meshes[tables.mesh[oid]]
                _, dist, _ = trimesh.proximity.closest_point(mesh, local[None])
                assert dist[0] * span < 0.02
                checked += 1
    assert checked > 10
    # clutter points carry -1 and lie far from every object
    frame = sim.frame(0)
    pos = sim.positions_at(np.arange(len(kinds)), frame.time_s)
    bg = frame.points[frame.truth < 0]
    assert len(bg) > 100
    dist, _ = cKDTree(pos).query(bg)
    assert np.median(dist) > 5.0


def test_truth_table_counts_and_rows():
    sim = simulate(_small(faults={"propeller": 1}))
    truth = sim.truth
    frames = list(sim.frames())
    for i, frame in enumerate(frames):
        rows = truth["frame"] == i
        counts = np.bincount(frame.truth[frame.truth >= 0], minlength=len(sim.objects["object_id"]))
        np.testing.assert_array_equal(truth["points"][rows], counts[truth["object_id"][rows]])
        np.testing.assert_allclose(truth["time_s"][rows], frame.time_s)
        xyz = np.column_stack([truth[k][rows] for k in "xyz"])
        np.testing.assert_allclose(xyz, sim.positions_at(truth["object_id"][rows], frame.time_s))
    assert set(np.unique(truth["kind"])) <= {"drone", "bird", "debris"}
    assert truth["in_fov"].any()


def test_same_seed_same_output_different_seed_differs():
    a = [f for f in simulate(_small()).frames()]
    b = [f for f in simulate(_small()).frames()]
    c = [f for f in simulate(_small(seed=6)).frames()]
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.points, fb.points)
        np.testing.assert_array_equal(fa.reflectivity, fb.reflectivity)
        np.testing.assert_array_equal(fa.offset_s, fb.offset_s)
        np.testing.assert_array_equal(fa.truth, fb.truth)
    assert any(len(fa.points) != len(fc.points) or not np.array_equal(fa.points, fc.points) for fa, fc in zip(a, c))


@pytest.mark.parametrize("name", ["grid", "sphere", "ring", "helix", "letters"])
@pytest.mark.parametrize("count", [150, 500])
def test_formations_keep_spacing(name, count):
    pts = formation_points(name, count, 1.85)
    assert pts.shape == (count, 3)
    d, _ = cKDTree(pts).query(pts, k=2)
    assert d[:, 1].min() >= 1.85 * 0.8
    assert np.ptp(pts, axis=0).max() < 80.0  # a 500-drone show fits the view at 150-220 m


def test_plan_transitions_use_optimal_assignment():
    from scipy.optimize import linear_sum_assignment

    plan = ShowPlan(formations=("grid", "sphere"), drones=80, seconds=20.0, centre=(0, 0, 50),
                    axes=np.eye(3), spacing_m=1.85)
    a, b = plan.keyframes[0], plan.keyframes[1]
    assert len({tuple(p) for p in np.round(b, 6)}) == 80  # a permutation of the slots
    cost = ((a[:, None] - b[None]) ** 2).sum(-1)
    rows, cols = linear_sum_assignment(cost)
    np.testing.assert_allclose(((a - b) ** 2).sum(), cost[rows, cols].sum())
    # positions move smoothly from one formation to the next
    ts = np.linspace(0, 20, 401)
    p = np.stack([plan.positions(t) for t in ts])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=2) / (ts[1] - ts[0])
    assert speed.max() < 15.0


def test_block_assignment_and_replication():
    big = ShowPlan(formations=("grid", "ring"), drones=2500, seconds=10.0, centre=(0, 0, 50), axes=np.eye(3),
                   spacing_m=1.85)
    ring = formation_points("ring", 2500, 1.85)
    got = np.round(big.keyframes[1], 6)
    assert {tuple(p) for p in got} == {tuple(p) for p in np.round(ring, 6)}
    rep = ShowPlan(formations=("grid",), drones=100, seconds=1.0, centre=(0, 0, 50), axes=np.eye(3),
                   spacing_m=1.85, replicate_to=1000)
    pos = rep.positions(0.0)
    assert pos.shape == (1000, 3)
    d, _ = cKDTree(pos).query(pos, k=2)
    assert d[:, 1].min() >= 1.85 * 0.99


def test_faults_move_drones_as_described():
    cfg = _small(drones=100, birds=0, seconds=6.0, faults={"fall": 1, "drift": 1, "freeze": 1, "propeller": 1})
    sim = simulate(cfg)
    kinds = {f.kind: f for f in sim.faults}
    assert set(kinds) == {"fall", "drift", "freeze", "propeller"}
    f = kinds["fall"]
    z = [sim.positions_at([f.object_id], f.time_s + dt)[0, 2] for dt in (0.0, 0.5, 1.0, 1.5)]
    assert z[0] - z[1] == pytest.approx(0.5 * 9.81 * 0.25, abs=0.8) and z[1] > z[2] > z[3]
    f = kinds["freeze"]
    p0 = sim.positions_at([f.object_id], f.time_s)
    p1 = sim.positions_at([f.object_id], f.time_s + 1.0)
    np.testing.assert_allclose(p0, p1)
    assert np.linalg.norm(sim.plan.positions(f.time_s + 1.0)[f.object_id] - p1[0]) > 0.05
    f = kinds["drift"]
    gaps = [np.linalg.norm(sim.positions_at([f.object_id], f.time_s + dt)[0]
                           - sim.plan.positions(f.time_s + dt)[f.object_id])
            for dt in (0.5, 1.0, 2.0)]
    assert gaps[0] < gaps[1] < gaps[2] and gaps[2] == pytest.approx(2 * gaps[1], rel=0.05)
    f = kinds["propeller"]
    debris = np.nonzero(sim.objects["kind"] == "debris")[0]
    assert len(debris) == 1 and str(debris[0]) in f.detail
    _, _, active = sim.pose_at(debris, f.time_s - 0.05)
    assert not active[0]
    zd = [sim.positions_at(debris, f.time_s + dt)[0, 2] for dt in (0.0, 1.0)]
    assert zd[0] - zd[1] > 2.0
    truth = sim.truth
    rows = truth["object_id"] == debris[0]
    assert truth["time_s"][rows].min() >= f.time_s - sim.frame_period_s


def test_simulate_targets_places_objects():
    sim = simulate_targets([TargetSpec(kind="bird", span_m=1.2, position=(80, 2, 17), velocity=(0, 10, 0)),
                            TargetSpec(kind="drone", span_m=0.3, position=(120, -3, 25))], seconds=0.5)
    np.testing.assert_allclose(sim.positions_at([0, 1], 0.3), [[80, 5, 17], [120, -3, 25]])
    assert list(sim.objects["kind"]) == ["bird", "drone"]
    pts = np.concatenate([f.points[f.truth == 0] for f in sim.frames()])
    assert len(pts) > 0


BAD = [
    (dict(drones=-1), "drones"),
    (dict(birds=-3), "birds"),
    (dict(seconds=0), "seconds"),
    (dict(seconds=float("nan")), "seconds"),
    (dict(drones=2.5), "drones"),
    (dict(seed=-1), "seed"),
    (dict(formations=("grid", "blob")), "formations"),
    (dict(formations=()), "formations"),
    (dict(faults={"boom": 1}), "faults"),
    (dict(faults={"fall": -1}), "faults.fall"),
    (dict(faults=["freeze"] * 30, drones=10), "faults"),
    (dict(replicate_to=100, drones=500), "replicate_to"),
    (dict(distance_m=(220, 150)), "distance_m"),
    (dict(distance_m=(150,)), "distance_m"),
    (dict(spacing_m=0), "spacing_m"),
    (dict(clutter="yes"), "clutter"),
    (dict(sensor="default"), "sensor"),
]


@pytest.mark.parametrize("kwargs,field", BAD)
def test_bad_scenario_parameters_raise_input_error(kwargs, field):
    with pytest.raises(InputError, match=field):
        ScenarioConfig(**kwargs)


@pytest.mark.parametrize("kwargs,field", [
    (dict(fov_deg=0), "fov_deg"), (dict(points_per_s=0), "points_per_s"), (dict(frame_rate_hz=-10), "frame_rate_hz"),
    (dict(max_range_m=-1), "max_range_m"), (dict(range_noise_m=-0.1), "range_noise_m"),
    (dict(beam_samples=0), "beam_samples"), (dict(prism_hz=(100.0, 100.0)), "prism_hz"),
    (dict(position=(0, 0)), "position"), (dict(false_return_rate=2.0), "false_return_rate"),
])
def test_bad_sensor_parameters_raise_input_error(kwargs, field):
    with pytest.raises(InputError, match=field):
        SensorConfig(**kwargs)


def test_bad_targets_and_calls_raise_input_error():
    with pytest.raises(InputError, match="kind"):
        TargetSpec(kind="plane")
    with pytest.raises(InputError, match="span_m"):
        TargetSpec(span_m=0)
    with pytest.raises(InputError, match="seconds"):
        simulate_targets([TargetSpec()], seconds=0)
    with pytest.raises(InputError, match="targets"):
        simulate_targets(["drone"], seconds=1)
    with pytest.raises(InputError, match="device"):
        simulate(_small(), device="tpu")
    sim = simulate(_small())
    with pytest.raises(InputError, match="frame index"):
        sim.frame(99)
    with pytest.raises(InputError, match="object_ids"):
        sim.positions_at([10_000], 0.0)
    assert dataclasses.asdict(sim.config)["drones"] == 60


def test_scenario_round_trips_through_toml(tmp_path):
    from liswarm.config import write_config

    cfg = ScenarioConfig(drones=33, birds=4, seconds=2.5, seed=9, faults=["drift", "drift"], replicate_to=99,
                         sensor=SensorConfig(pitch_deg=8.0, points_per_s=100_000))
    path = write_config({"scenario": dataclasses.asdict(cfg)}, tmp_path, "scenario.toml")
    assert ScenarioConfig.load(path) == cfg
    with pytest.raises(InputError, match="unknown key"):
        ScenarioConfig.from_dict({"drones": 3, "bogus": 1})
    with pytest.raises(InputError, match="sensor"):
        ScenarioConfig.from_dict({"sensor": {"fov": 3}})
    with pytest.raises(InputError, match="not found"):
        ScenarioConfig.load(tmp_path / "missing.toml")
