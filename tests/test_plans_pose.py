"""Sensor pose: the transform convention (the simulator's) and the fit's recovery of a known pose
and clock offset from sparse, noisy detections of a grid and a ring formation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from liswarm.errors import InputError
from liswarm.plans import SensorPose, fit_sensor_pose, plan_from_show
from liswarm.sim.config import SensorConfig
from liswarm.sim.show import ShowPlan

TRUE = SensorPose(x=2.0, y=-1.0, z=1.5, yaw=17.0, pitch=12.0, roll=0.4)
CLOCK_S = 0.23  # plan time - recording time


def _angle_deg(a: SensorPose, b: SensorPose) -> float:
    r = a.rotation().T @ b.rotation()
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2))))


def test_pose_matches_the_simulator_and_round_trips(rng):
    s = SensorConfig(yaw_deg=TRUE.yaw, pitch_deg=TRUE.pitch, roll_deg=TRUE.roll)
    np.testing.assert_allclose(TRUE.rotation(), s.rotation, atol=1e-12)
    back = SensorPose.from_matrix(TRUE.matrix())
    np.testing.assert_allclose([back.x, back.y, back.z, back.yaw, back.pitch, back.roll],
                               [2.0, -1.0, 1.5, 17.0, 12.0, 0.4], atol=1e-9)
    pts = rng.normal(size=(5, 3))
    np.testing.assert_allclose(TRUE.to_plan(pts), (TRUE.matrix() @ np.c_[pts, np.ones(5)].T).T[:, :3], atol=1e-12)


def _scene(formation: str, rng, drones=300, seen=0.2, noise=0.07):
    yaw = math.radians(TRUE.yaw)
    fwd, right = np.array([math.cos(yaw), math.sin(yaw), 0.0]), np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    centre = np.array([TRUE.x, TRUE.y, TRUE.z]) + 185.0 * fwd + [0.0, 0.0, 185.0 * math.tan(math.radians(12))]
    show = ShowPlan(formations=(formation, "sphere"), drones=drones, seconds=12.0, centre=centre,
                    axes=np.stack([right, [0.0, 0.0, 1.0], fwd]), spacing_m=1.85)
    plan = plan_from_show(show, end_s=12.0)
    rot = TRUE.rotation()
    xyz, times = [], []
    for k in range(30):  # 3 s at 10 Hz; plan time 1.23..4.13 s: the hold ends at 2.7 s, the transition starts
        t = 1.0 + 0.1 * k
        p = plan.positions(t + CLOCK_S)[rng.random(drones) < seen]
        xyz.append((p - [TRUE.x, TRUE.y, TRUE.z]) @ rot + rng.normal(0, noise, p.shape))
        times.append(np.full(len(p), t))
    return plan, np.concatenate(xyz), np.concatenate(times)


@pytest.mark.parametrize("formation", ["grid", "ring"])
def test_fit_recovers_pose_and_clock(rng, formation):
    plan, xyz, times = _scene(formation, rng)
    start = SensorPose(x=TRUE.x + 0.6, y=TRUE.y - 0.6, z=TRUE.z + 0.53, yaw=TRUE.yaw + 0.8, pitch=TRUE.pitch - 0.6,
                       roll=TRUE.roll)
    assert _angle_deg(start, TRUE) == pytest.approx(1.0, abs=0.01)
    fit = fit_sensor_pose(xyz, times, plan, start, clock_offset_s=0.0)
    p = fit.pose
    assert math.dist((p.x, p.y, p.z), (TRUE.x, TRUE.y, TRUE.z)) < 0.1
    assert _angle_deg(p, TRUE) < 0.05
    assert abs(fit.clock_offset_s - CLOCK_S) < 0.02
    assert fit.residual_median_m < 0.15 and fit.inliers.mean() > 0.95


def test_fit_without_clock_keeps_the_given_offset(rng):
    plan, xyz, times = _scene("grid", rng, drones=150)
    start = SensorPose(x=TRUE.x + 0.5, y=TRUE.y, z=TRUE.z, yaw=TRUE.yaw + 0.5, pitch=TRUE.pitch, roll=TRUE.roll)
    fit = fit_sensor_pose(xyz, times, plan, start, clock_offset_s=CLOCK_S, fit_clock=False)
    assert fit.clock_offset_s == CLOCK_S
    assert math.dist((fit.pose.x, fit.pose.y, fit.pose.z), (TRUE.x, TRUE.y, TRUE.z)) < 0.1


def test_fit_refuses_detections_that_match_no_plan(rng):
    plan, xyz, times = _scene("grid", rng, drones=150)
    scrambled = xyz + rng.uniform(-1.0, 1.0, xyz.shape)  # no longer on a slot grid
    with pytest.raises(InputError, match="sensor pose fit: residual median"):
        fit_sensor_pose(scrambled, times, plan, TRUE, clock_offset_s=CLOCK_S, max_residual_m=0.15)
    with pytest.raises(InputError, match="not finite"):
        fit_sensor_pose(np.full((20, 3), np.nan), np.zeros(20), plan, TRUE)
