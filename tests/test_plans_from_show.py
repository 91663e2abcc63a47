"""The simulator's plan written as .skyc and read back equals the simulator to 1 mm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from liswarm.plans import plan_from_show, read_plan, write_skyc
from liswarm.sim.show import ShowPlan


def _show(drones, seconds, **kwargs):
    # the geometry simulate() builds: a show 185 m ahead of a sensor yawed 0.3 rad, u/v/w axes
    yaw = 0.3
    fwd, right = np.array([math.cos(yaw), math.sin(yaw), 0.0]), np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    return ShowPlan(formations=("grid", "sphere", "ring", "helix", "letters"), drones=drones, seconds=seconds,
                    centre=fwd * 185.0 + [0, 0, 40.0], axes=np.stack([right, [0.0, 0.0, 1.0], fwd]),
                    spacing_m=1.85, **kwargs)


@pytest.mark.parametrize("drones,seconds,kwargs", [(120, 40.0, {}), (30, 20.0, {"replicate_to": 200}),
                                                   (50, 13.0, {"sway_deg": 0.0})])
def test_simulator_plan_round_trips_through_skyc(tmp_path, rng, drones, seconds, kwargs):
    show = _show(drones, seconds, **kwargs)
    plan = read_plan(write_skyc(plan_from_show(show, end_s=seconds), tmp_path / "plan.skyc"))
    assert plan.drone_names[:2] == ("drone_0", "drone_1") and plan.drone_count == show.drone_count
    np.testing.assert_array_equal(plan.drone_ids, show.drone_ids)
    times = rng.uniform(0.0, seconds, 1000)
    err = np.abs(plan.positions(times) - np.stack([show.positions(t) for t in times])).max()
    assert err < 1e-3
    # and the velocities the fault tests difference from it
    v = plan.velocities(times[:50])
    want = np.stack([show.velocities(t) for t in times[:50]])
    assert np.abs(v - want).max() < 0.01


def test_without_sway_holds_are_single_linear_segments():
    show = _show(40, 12.0, sway_deg=0.0)  # segment 6 s: hold 2.7 s, smoothstep transition 3.3 s, hold
    plan = plan_from_show(show, end_s=12.0)
    knots, _ = plan.segments(0)
    np.testing.assert_allclose(knots, [0.0, 2.7, 6.0, 8.7, 12.0])  # a smoothstep is one exact cubic
