"""Ray-cast LiDAR simulator of drone shows, with exact ground truth.

A Livox-like rosette LiDAR fires ``points_per_s`` beams, each at its own time; a Warp kernel
casts every beam against the clutter (one world-space mesh) and against the moving drones,
birds and debris (instanced meshes under a per-frame BVH of swept boxes), each posed at the
beam's own time, so fast objects smear as in real data. Returns follow reflectivity·cosθ/r².

Typical use::

    from liswarm.sim import ScenarioConfig, simulate, write_recording

    sim = simulate(ScenarioConfig(drones=500, birds=10, seconds=5.0, seed=1))
    for frame in sim.frames():          # liswarm.Frame, truth = object id per point
        ...
    sim.truth                           # per object per frame: position, velocity, points
    write_recording(sim, "out/")        # frames/*.pcd + truth.csv + objects.csv + faults.csv + plan.npz

Object ids: drones 0..D-1 (show order, ``sim.plan.drone_ids``), then birds, then debris (a
propeller torn off in a "propeller" fault: its own id, kind "debris"). Background and
clutter points have truth -1.

Also here: `simulate_targets` (single objects on straight lines, for training data) and the
`liswarm simulate` command (liswarm/sim/command.py).
"""

from __future__ import annotations

from liswarm.sim.config import FAULT_KINDS, FORMATIONS, ScenarioConfig, SensorConfig, TargetSpec
from liswarm.sim.faults import InjectedFault
from liswarm.sim.show import ShowPlan
from liswarm.sim.simulation import Simulation, simulate, simulate_targets
from liswarm.sim.recording import write_recording

__all__ = [
    "FAULT_KINDS",
    "FORMATIONS",
    "InjectedFault",
    "ScenarioConfig",
    "SensorConfig",
    "ShowPlan",
    "Simulation",
    "TargetSpec",
    "simulate",
    "simulate_targets",
    "write_recording",
]
