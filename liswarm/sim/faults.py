"""Injected faults: a drone falls, drifts off its plan, freezes, or loses a propeller.

Each fault starts at its time on one drone and changes that drone's motion from then on:

- ``fall``: the drone drops from its planned position, accelerating (g), tumbling, until it
  lies on the ground.
- ``drift``: the drone leaves the plan at a constant speed (0.5-1.5 m/s) in a random,
  mostly horizontal direction, and keeps going.
- ``freeze``: the drone stays where it was while the plan moves on.
- ``propeller``: a rotor tears off; the drone goes on with three rotors, sinking slowly and
  wobbling, and the rotor (its own object, kind ``debris``) falls with air drag.

`InjectedFault` is the ground-truth row written to faults.csv.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from liswarm.constants import G

__all__ = ["FaultMotion", "InjectedFault", "plan_faults"]
DEBRIS_TERMINAL_MPS = 5.0  # a light rotor reaches this falling speed quickly


@dataclass(frozen=True)
class InjectedFault:
    """One injected fault (ground truth).

    Attributes:
        time_s: when it starts [s].
        object_id: the drone it happens to.
        kind: "fall", "drift", "freeze" or "propeller".
        x, y, z: the drone's position at ``time_s`` [m].
        detail: one line, e.g. the drift speed or the debris object id.
    """

    time_s: float
    object_id: int
    kind: str
    x: float
    y: float
    z: float
    detail: str = ""


@dataclass
class FaultMotion:
    """Motion parameters of one fault (internal to the simulator)."""

    kind: str
    drone: int
    time_s: float
    start_pos: np.ndarray  # planned position at time_s [m]
    start_vel: np.ndarray  # planned velocity at time_s [m/s]
    ground_z: float  # ground height under the drone [m]
    direction: np.ndarray = field(default_factory=lambda: np.zeros(3))  # drift direction / tumble axis
    rate: float = 0.0  # drift speed [m/s] or tumble rate [rad/s]
    debris_id: int = -1
    debris_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rotor offset from the drone [m]

    def event(self) -> InjectedFault:
        x, y, z = (float(v) for v in self.start_pos)
        detail = {
            "fall": f"drops from {z:.1f} m to the ground at {self.ground_z:.1f} m",
            "drift": f"leaves the plan at {self.rate:.2f} m/s",
            "freeze": "holds its position while the plan moves on",
            "propeller": f"a rotor (debris object {self.debris_id}) falls away",
        }[self.kind]
        return InjectedFault(float(self.time_s), int(self.drone), self.kind, x, y, z, detail)


def _drop(start, vel, dt, ground_z, *, drag_terminal=None):
    """Position after falling for dt [s] from start with initial velocity vel; rests on ground."""
    if drag_terminal is None:
        t_land = _landing_time(start[2] - ground_z, vel[2])
        t = min(dt, t_land)
        p = start + vel * t
        p[2] -= 0.5 * G * t * t
    else:
        tau = drag_terminal / G
        decay = lambda t: tau * (1.0 - math.exp(-t / tau))  # noqa: E731
        fall = lambda t: drag_terminal * (t - decay(t))  # noqa: E731
        t = dt
        if start[2] - fall(dt) + vel[2] * decay(dt) < ground_z:
            lo, hi = 0.0, dt  # bisection: the drag law has no closed-form landing time
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if start[2] - fall(mid) + vel[2] * decay(mid) < ground_z:
                    hi = mid
                else:
                    lo = mid
            t = lo
        p = start + vel * decay(t)
        p[2] -= fall(t)
    p[2] = max(p[2], ground_z)
    return p, t


def _landing_time(height, vz):
    if height <= 0:
        return 0.0
    return (vz + math.sqrt(vz * vz + 2 * G * height)) / G


def axis_angle_quat(axis, angle) -> np.ndarray:
    """Quaternion (x, y, z, w) of a rotation by ``angle`` [rad] about unit ``axis``."""
    s = math.sin(angle / 2)
    return np.array([axis[0] * s, axis[1] * s, axis[2] * s, math.cos(angle / 2)])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product of (x, y, z, w) quaternions; broadcasts over leading axes."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def apply_fault(f: FaultMotion, t: float, plan_pos, quat):
    """Moves drone ``f.drone`` in place in ``plan_pos`` [D, 3] and ``quat`` [D, 4] at time t."""
    dt = t - f.time_s
    if dt <= 0:
        return
    i = f.drone
    if f.kind == "fall":
        p, t_fall = _drop(f.start_pos.copy(), f.start_vel, dt, f.ground_z)
        plan_pos[i] = p
        quat[i] = quat_mul(axis_angle_quat(f.direction, f.rate * t_fall), quat[i])
    elif f.kind == "drift":
        plan_pos[i] = plan_pos[i] + f.direction * f.rate * dt
    elif f.kind == "freeze":
        plan_pos[i] = f.start_pos
    elif f.kind == "propeller":
        wobble = 0.15 * math.sin(2 * math.pi * 1.3 * dt) * np.array([1.0, 1.0, 0.3])
        plan_pos[i] = plan_pos[i] + wobble - np.array([0.0, 0.0, 0.3 * dt])
        plan_pos[i, 2] = max(plan_pos[i, 2], f.ground_z)


def debris_state(f: FaultMotion, t: float):
    """(position, active) of the fault's debris at time t."""
    dt = t - f.time_s
    if dt < 0:
        return f.start_pos + f.debris_offset, False
    p, _ = _drop(f.start_pos + f.debris_offset, f.start_vel + f.debris_offset * 2.0, dt, f.ground_z,
                 drag_terminal=DEBRIS_TERMINAL_MPS)
    return p, True


def plan_faults(counts: dict, plan, *, seconds: float, rng: np.random.Generator, in_view, ground_height,
                first_debris_id: int, spans, yaws) -> list[FaultMotion]:
    """Picks the drones and times of the faults, preferring drones in view at that time.

    Args:
        counts: faults per kind.
        plan: the ShowPlan.
        seconds: scenario length [s]; faults start in [0.2, 0.7] of it.
        rng: the scenario's generator.
        in_view: function (positions [n, 3]) -> bool [n], whether the sensor sees them.
        ground_height: function (x, y) -> ground z [m].
        first_debris_id: object id of the first debris object.
        spans: drone spans [m], [D].
        yaws: drone headings [rad], [D]; the torn-off rotor is the front-left one.
    """
    faults: list[FaultMotion] = []
    used: set[int] = set()
    debris_id = first_debris_id
    for kind in sorted(counts):
        for _ in range(counts[kind]):
            t = float(rng.uniform(0.2, 0.7) * seconds)
            pos = plan.positions(t)
            seen = np.nonzero(in_view(pos))[0]
            pool = [int(i) for i in (seen if len(seen) else np.arange(len(pos))) if int(i) not in used]
            if not pool:
                pool = [i for i in range(len(pos)) if i not in used]
            drone = int(rng.choice(pool))
            used.add(drone)
            start = pos[drone].copy()
            vel = plan.velocities(t)[drone]
            speed = float(np.linalg.norm(vel))
            if speed > 3.0:  # a failing drone brakes: it does not keep a transition's full speed
                vel = vel * (3.0 / speed)
            f = FaultMotion(kind, drone, t, start, vel, float(ground_height(start[0], start[1])))
            if kind == "fall":
                axis = rng.normal(size=3)
                axis[2] = 0.0
                f.direction, f.rate = axis / np.linalg.norm(axis), float(rng.uniform(3.0, 6.0))
            elif kind == "drift":
                d = rng.normal(size=3) * np.array([1.0, 1.0, 0.3])
                f.direction, f.rate = d / np.linalg.norm(d), float(rng.uniform(0.5, 1.5))
            elif kind == "propeller":
                f.debris_id = debris_id
                debris_id += 1
                ang = yaws[drone] + np.pi / 4
                f.debris_offset = 0.35 * spans[drone] * np.array([math.cos(ang), math.sin(ang), 0.1])
            faults.append(f)
    faults.sort(key=lambda f: f.time_s)
    return faults
