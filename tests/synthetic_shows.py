"""Synthetic drone-show trajectories with known truth, for the tracker and fault tests.

Centroid-level only (no point clouds): each frame gives every visible drone's position plus
Gaussian noise, with random missed detections and optional injected faults. The full ray-cast
simulator lives in liswarm.sim; this is the small, fast stand-in the tracking tests need.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from liswarm.constants import G
from liswarm.tracking.detections import Detections

__all__ = ["SyntheticFault", "SyntheticPlan", "SyntheticShow", "make_show"]


@dataclass(frozen=True)
class SyntheticFault:
    """A fault put into the synthetic show: ``kind`` on drone ``drone`` from ``time_s`` on."""

    time_s: float
    drone: int
    kind: str  # fall | drift | freeze | propeller | vanish
    rate: float = 1.0  # drift speed [m/s]
    direction: tuple = (1.0, 0.0, 0.0)


class SyntheticPlan:
    """Formations joined by smoothstep transitions (gentle starts and stops), slowly swaying.

    Attributes:
        drone_ids: 0..drones-1.
        keyframes: slots of each formation, [formations, drones, 3] [m].
    """

    def __init__(self, keyframes: np.ndarray, *, hold_s: float, move_s: float, sway_m: float = 2.0):
        self.keyframes = keyframes
        self.hold_s, self.move_s, self.sway_m = hold_s, move_s, sway_m
        self.drone_ids = np.arange(keyframes.shape[1])

    def positions(self, t_s: float) -> np.ndarray:
        """Planned positions [m], [drones, 3]."""
        seg = self.hold_s + self.move_s
        k = int(max(t_s, 0.0) // seg)
        frac = max(t_s, 0.0) - k * seg
        last = len(self.keyframes) - 1
        cur = self.keyframes[min(k, last)]
        if k >= last or frac <= self.hold_s:
            pos = cur.copy()
        else:
            a = (frac - self.hold_s) / self.move_s
            a = a * a * (3 - 2 * a)
            pos = (1 - a) * cur + a * self.keyframes[k + 1]
        pos[:, 0] += self.sway_m * math.sin(2 * math.pi * t_s / 40.0)
        return pos


def _formation(name: str, count: int, spacing: float, centre: np.ndarray) -> np.ndarray:
    if name == "wall":  # vertical grid facing the sensor (x right, z up)
        cols = int(math.ceil(math.sqrt(count)))
        i = np.arange(count)
        pts = np.stack([(i % cols) * spacing, np.zeros(count), (i // cols) * spacing], 1)
    elif name == "ring":
        circ = count * spacing
        r = circ / (2 * math.pi)
        ang = np.arange(count) * 2 * math.pi / count
        pts = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros(count)], 1)
    else:  # "cube": a 3-D grid
        side = int(math.ceil(count ** (1 / 3)))
        i = np.arange(count)
        pts = np.stack([i % side, (i // side) % side, i // (side * side)], 1) * spacing
    return pts - pts.mean(0) + centre


@dataclass
class SyntheticShow:
    """A generated show: plan, per-frame truth and detections.

    Attributes:
        plan: the fault-free plan.
        times: frame start times [s], [frames].
        truth: per frame, dict with ``id`` [n] and ``position`` [n, 3] of every object in view
            (drones, and debris with ids from ``drones`` up).
        detections: per frame, the noisy `Detections`.
        faults: the injected faults.
    """

    plan: SyntheticPlan
    times: np.ndarray
    truth: list
    detections: list
    faults: list = field(default_factory=list)

    def truth_table(self) -> dict[str, np.ndarray]:
        """Truth as columns frame, id, x, y, z (the input of `liswarm.eval.mot.score_tracks`)."""
        frame = np.concatenate([np.full(len(t["id"]), f) for f, t in enumerate(self.truth)])
        pos = np.concatenate([t["position"] for t in self.truth]).reshape(-1, 3)
        ids = np.concatenate([t["id"] for t in self.truth])
        return {"frame": frame, "id": ids, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2]}


def make_show(
    drones: int = 100,
    *,
    seconds: float = 30.0,
    rate_hz: float = 10.0,
    spacing_m: float = 1.8,
    noise_m: float = 0.15,
    miss_rate: float = 0.05,
    formations=("wall", "ring", "cube"),
    hold_s: float = 4.0,
    max_speed_mps: float = 3.0,
    centre=(0.0, 180.0, 50.0),
    faults=(),
    seed: int = 0,
) -> SyntheticShow:
    """A show of ``drones`` flying through ``formations``, observed at ``rate_hz``.

    Transition times are chosen so that no drone exceeds ``max_speed_mps`` (smoothstep peak
    speed = 1.5 · distance / time). Drone ↔ slot assignment between formations is optimal, as a
    show designer would plan it.
    """
    rng = np.random.default_rng(seed)
    centre = np.asarray(centre, float)
    keys = [_formation(formations[0], drones, spacing_m, centre)]
    for name in formations[1:]:
        nxt = _formation(name, drones, spacing_m, centre)
        cost = ((keys[-1][:, None] - nxt[None]) ** 2).sum(-1)
        _, cols = linear_sum_assignment(cost)
        keys.append(nxt[cols])
    keys = np.stack(keys)
    longest = max(float(np.linalg.norm(keys[i + 1] - keys[i], axis=1).max()) for i in range(len(keys) - 1)) \
        if len(keys) > 1 else 1.0
    plan = SyntheticPlan(keys, hold_s=hold_s, move_s=max(1.0, 1.5 * longest / max_speed_mps))
    times = np.arange(int(round(seconds * rate_hz))) / rate_hz
    truth, dets = [], []
    for t in times:
        mid = t + 0.5 / rate_hz  # points of a frame arrive over the frame: mean offset = half a frame
        ids, pos = _truth_at(plan, faults, mid, drones)
        truth_ids, truth_pos = _truth_at(plan, faults, t, drones)  # truth at the frame start
        truth.append({"id": truth_ids, "position": truth_pos})
        seen = rng.random(len(ids)) >= miss_rate
        for fault in faults:
            if fault.kind == "vanish" and t >= fault.time_s:
                seen &= ids != fault.drone
        z = pos[seen] + rng.normal(0.0, noise_m, (int(seen.sum()), 3))
        dets.append(Detections.from_arrays(z, time_s=mid, points=rng.integers(1, 11, len(z))))
    return SyntheticShow(plan, times, truth, dets, list(faults))


def _truth_at(plan: SyntheticPlan, faults, t: float, drones: int):
    """Ids [n] and true positions [n, 3] at t (faults applied; debris appended)."""
    pos = plan.positions(t)
    ids = list(range(drones))
    extra = []
    debris = {id(f): drones + k for k, f in enumerate(f for f in faults if f.kind == "propeller")}
    for f in faults:
        if t < f.time_s:
            continue
        dt = t - f.time_s
        start = plan.positions(f.time_s)[f.drone]
        vel = (plan.positions(f.time_s + 0.05)[f.drone] - plan.positions(f.time_s - 0.05)[f.drone]) / 0.1
        if f.kind == "fall":
            pos[f.drone] = start + vel * dt - [0.0, 0.0, 0.5 * G * dt * dt]
        elif f.kind == "drift":
            pos[f.drone] = pos[f.drone] + np.asarray(f.direction, float) * f.rate * dt
        elif f.kind == "freeze":
            pos[f.drone] = start
        elif f.kind == "propeller":  # a rotor falls with drag (terminal 5 m/s) from the drone's side
            tau = 5.0 / G
            fall = 5.0 * (dt - tau * (1 - math.exp(-dt / tau)))
            extra.append((debris[id(f)], start + [0.2, 0.0, 0.0] + vel * dt - [0.0, 0.0, fall]))
    if extra:
        ids += [e[0] for e in extra]
        pos = np.concatenate([pos, np.array([e[1] for e in extra])])
    return np.asarray(ids), pos
