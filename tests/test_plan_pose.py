"""The sensor pose in a run: the transform_points kernel, levelled ground, CLI options, --fit-pose."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from liswarm.cli import main
from liswarm.config import Config, SensorConfig
from liswarm.errors import InputError
from liswarm.plans import SensorPose
from liswarm.plans.clock import ClockedPlan, on_recording_clock

POSE = SensorPose(3.0, -2.0, 1.5, 20.0, 12.0, 2.0)


def _ground_scene(rng, n=6000):
    """A level ground (z = 0 with 2 cm noise) 5..60 m ahead and a few objects 8..20 m above it, world frame."""
    ground = np.column_stack([rng.uniform(5, 60, n), rng.uniform(-15, 15, n), rng.normal(0, 0.02, n)])
    blobs = np.concatenate([c + rng.normal(0, 0.15, (60, 3)) for c in ([30, 0, 12], [40, 5, 18], [25, -6, 9])])
    return np.concatenate([ground, blobs])


def test_transform_points_kernel_matches_numpy(device, rng):
    from liswarm.device import init_warp
    from liswarm.kernels import transform

    wp = init_warp()
    pts = rng.uniform(-100, 100, (1000, 3)).astype(np.float32)
    m = POSE.matrix()
    want = POSE.to_plan(pts[:700])  # NumPy reference, float64
    src = wp.array(pts, dtype=wp.vec3, device=device)
    out = wp.zeros(1000, dtype=wp.vec3, device=device)
    count = wp.array([700], dtype=wp.int32, device=device)
    wp.launch(transform.transform_points, dim=1000, inputs=[src, count, wp.mat33(*m[:3, :3].ravel()),
                                                             wp.vec3(*m[:3, 3])], outputs=[out], device=device)
    got = out.numpy()
    np.testing.assert_allclose(got[:700], want, atol=2e-4)
    assert not got[700:].any()  # threads past the count write nothing


def test_levelled_points_see_a_level_ground_through_a_pitched_sensor(device, rng):
    from liswarm.device import init_warp
    from liswarm.stages.preprocess import Preprocessor

    wp = init_warp()
    world = _ground_scene(rng)
    sensor = (world - (POSE.x, POSE.y, POSE.z)) @ POSE.rotation()  # the sensor's own frame (pitched 12°)

    def run(points, pose):
        pre = Preprocessor(capacity=len(points), device=device, pose=pose)
        arr = lambda a, t: wp.array(a, dtype=t, device=device)  # noqa: E731
        n = len(points)
        return pre.run(arr(points.astype(np.float32), wp.vec3), arr(np.full(n, 50, np.float32), wp.float32),
                       arr(np.zeros(n, np.float32), wp.float32), n)

    tilted = run(sensor, None)  # the sensor's own frame: a ground about 12° steep, if found at all
    if tilted.ground_plane is not None:
        assert math.degrees(math.acos(min(1.0, tilted.ground_plane[0][2]))) > 10.0
    levelled, reference = run(sensor, POSE.matrix()), run(world, None)
    normal, _ = levelled.ground_plane
    assert math.degrees(math.acos(min(1.0, normal[2]))) < 0.5
    assert abs(levelled.removed["ground"] - reference.removed["ground"]) <= 0.01 * reference.removed["ground"]
    got = np.sort(levelled.points.numpy()[:, 2])
    want = np.sort(reference.points.numpy()[:, 2])
    assert len(got) == len(want) and np.abs(got - want).max() < 1e-3  # the same points kept, in the world frame


def test_preprocessor_refuses_a_bad_pose():
    from liswarm.stages.preprocess import Preprocessor

    with pytest.raises(InputError, match="preprocess.pose"):
        Preprocessor(capacity=8, device="cpu", pose=np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match="not a rotation"):
        Preprocessor(capacity=8, device="cpu", pose=bad)


def test_no_pose_by_default_and_the_plan_object_kept_at_zero_offset():
    from liswarm.plans import Plan

    assert SensorPose.from_config(SensorConfig()) is None
    section = SensorConfig(position=(1.0, 2.0, 3.0), yaw_deg=4.0, pitch_deg=5.0, roll_deg=6.0)
    assert SensorPose.from_config(section) == SensorPose(1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    plan = Plan.from_samples(["a"], [0.0, 10.0], np.array([[[0.0, 0, 0]], [[10.0, 0, 0]]]))
    assert on_recording_clock(plan, 0.0) is plan
    shifted = on_recording_clock(plan, 2.5)
    assert isinstance(shifted, ClockedPlan) and shifted.drone_names == ("a",)
    np.testing.assert_allclose(shifted.positions(1.0), plan.positions(3.5))
    np.testing.assert_allclose(shifted.velocities(np.array([1.0, 2.0])), plan.velocities(np.array([3.5, 4.5])))


@pytest.mark.parametrize("args, message", [
    (["--sensor-pose", "1,2,3"], "6 numbers"),
    (["--sensor-pose", "1,2,3,a,0,0"], "not a number"),
    (["--sensor-pose", "1,2,nan,0,0,0"], "finite"),
    (["--plan", "x.skyc", "--no-plan"], "--no-plan"),
    (["--fit-pose", "--no-plan"], "--no-plan"),
])
def test_cli_refuses_bad_pose_and_plan_options(tmp_path, capsys, args, message):
    assert main(["run", "sim:drones=6,seconds=0.2", "--out", str(tmp_path / "o"), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_cli_refuses_a_pose_for_frames_in_the_plan_frame(tmp_path, capsys):
    assert main(["run", "sim:drones=6,seconds=0.2", "--out", str(tmp_path / "o"), "--quiet",
                 "--sensor-pose", "0,0,0,0,5,0"]) == 2
    assert "in the plan frame already" in capsys.readouterr().err


def test_sensor_options_fill_the_sensor_section():
    from liswarm.pipeline_command import sensor_options

    cfg = sensor_options(Config(), "1,2,3,10,12,-1", 0.25)
    assert cfg.sensor == dataclasses.replace(SensorConfig(), position=(1.0, 2.0, 3.0), yaw_deg=10.0, pitch_deg=12.0,
                                             roll_deg=-1.0, clock_offset_s=0.25)
    assert sensor_options(Config(), None, None) == Config()


@pytest.fixture(scope="module")
def sensor_recording(tmp_path_factory):
    """A small show recorded in the sensor's own frame (frames moved by the inverse pose), its plan
    as .skyc, and the same frames in the world frame."""
    from liswarm.io import write_frames
    from liswarm.plans import plan_from_show, write_skyc
    from liswarm.sim import ScenarioConfig, SensorConfig as SimSensor, simulate

    root = tmp_path_factory.mktemp("posed")
    s = SimSensor()
    truth = SensorPose(*s.position, s.yaw_deg, s.pitch_deg, s.roll_deg)
    sim = simulate(ScenarioConfig(drones=60, birds=0, seconds=3.0, seed=11, faults={}, clutter=False), device="cpu")
    world = list(sim.frames())
    local = [dataclasses.replace(f, points=((f.points - truth.to_plan(np.zeros((1, 3)))) @ truth.rotation()
                                            ).astype(np.float32)) for f in world]
    write_frames(local, root / "sensor")
    write_frames(world, root / "world")
    write_skyc(plan_from_show(sim.plan, end_s=4.0), root / "plan.skyc")
    return root, truth


def _detections(folder):
    from liswarm.tables import read_table

    return read_table(folder / "detections.csv")


def test_a_sensor_frame_recording_with_its_pose_detects_what_the_world_frame_one_does(sensor_recording, tmp_path):
    root, truth = sensor_recording
    pose = ",".join(str(v) for v in (truth.x, truth.y, truth.z, truth.yaw, truth.pitch, truth.roll))
    assert main(["run", str(root / "sensor"), "--out", str(tmp_path / "s"), "--quiet", "--no-report",
                 "--plan", str(root / "plan.skyc"), "--sensor-pose", pose]) == 0
    assert main(["run", str(root / "world"), "--out", str(tmp_path / "w"), "--quiet", "--no-report",
                 "--plan", str(root / "plan.skyc")]) == 0
    got, want = _detections(tmp_path / "s"), _detections(tmp_path / "w")
    assert abs(len(got["x"]) - len(want["x"])) <= 0.02 * len(want["x"])
    from scipy.spatial import cKDTree

    a = np.column_stack([got["x"], got["y"], got["z"]]).astype(float)
    b = np.column_stack([want["x"], want["y"], want["z"]]).astype(float)
    dist, _ = cKDTree(b).query(a)
    assert np.median(dist) < 1e-3 and np.mean(dist < 0.05) > 0.97


def test_fit_pose_recovers_the_pose_from_a_rough_one_and_refuses_a_wrong_one(sensor_recording, tmp_path, capsys):
    from liswarm.config import read_toml

    root, truth = sensor_recording
    rough = f"{truth.x + 0.7},{truth.y - 0.7},{truth.z + 0.3},{truth.yaw + 0.6},{truth.pitch - 0.6},{truth.roll + 0.5}"
    assert main(["run", str(root / "sensor"), "--out", str(tmp_path / "f"), "--quiet", "--no-report",
                 "--plan", str(root / "plan.skyc"), "--sensor-pose", rough, "--fit-pose"]) == 0
    from liswarm.plans import read_plan

    sensor = read_toml(tmp_path / "f" / "config.toml", what="config")["sensor"]
    fitted = SensorPose(*sensor["position"], sensor["yaw_deg"], sensor["pitch_deg"], sensor["roll_deg"])
    # far away through an 18° view, a sensor shift and a small turn nearly cancel: what counts is
    # where the fitted pose puts the show: planned positions seen by the true pose, mapped back
    planned = read_plan(root / "plan.skyc").positions(np.array([0.5, 1.5, 2.5])).reshape(-1, 3)
    seen = (planned - (truth.x, truth.y, truth.z)) @ truth.rotation()
    err = np.linalg.norm(fitted.to_plan(seen) - planned, axis=1)
    assert np.median(err) < 0.1 and err.max() < 0.25, (fitted, np.median(err), err.max())
    # the first 3 s hold one formation (only the sway moves it): the clock is weakly observable there
    assert abs(sensor["clock_offset_s"]) < 0.05
    capsys.readouterr()
    # a plan of another show (the drones scattered through the same volume): no pose fits it
    rng = np.random.default_rng(5)
    centre = planned.mean(axis=0)
    other = tmp_path / "other.csv"
    rows = [f"d{i},{t},{x},{y},{z}" for i, (x, y, z) in enumerate(centre + rng.uniform(-15, 15, (60, 3)))
            for t in (0.0, 5.0)]
    other.write_text("drone,time_s,x,y,z\n" + "\n".join(rows) + "\n")
    assert main(["run", str(root / "sensor"), "--out", str(tmp_path / "g"), "--quiet", "--no-report",
                 "--plan", str(other), "--sensor-pose", rough, "--fit-pose"]) == 2
    err = capsys.readouterr().err
    assert "sensor pose fit: residual" in err and len(err.strip().splitlines()) == 1
