"""The simulator's show plan (`liswarm.sim.show.ShowPlan`) as a `Plan` of cubic Bézier segments.

The simulator holds each formation, flies a smoothstep transition to the next (a cubic in time,
which one cubic Bézier represents exactly) and sways the whole show about its vertical axis
(a rotation by ``A sin(2πt/T)``, not a polynomial). So keypoints go at every hold/transition
boundary (where the motion's second derivative jumps) and in between as densely as the sway
needs: each piece is the cubic Hermite curve through the end positions and velocities, and pieces
are halved until the curve stays within ``tol_m`` of the simulator at every check point.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from liswarm.errors import InputError
from liswarm.plans.plan import Plan

__all__ = ["plan_from_show"]

_FIRST_PIECE_S = 30.0  # initial keypoint spacing inside a hold or transition [s] (halved as needed)
_MAX_HALVINGS = 10
_CHECKS = (0.25, 0.5, 0.75)  # where a piece is compared with the simulator (a Hermite error peaks mid-piece)


def _breakpoints(show, start_s: float, end_s: float) -> np.ndarray:
    seg, hold, count = show.segment_s, show.hold_fraction, len(show.formations)
    times = [start_s, end_s]
    for k in range(count):
        times += [k * seg, (k + 1) * seg] + ([k * seg + hold * seg] if k + 1 < count else [])
    t = np.unique(np.asarray(times, np.float64))
    return t[(t >= start_s) & (t <= end_s)]


def _velocity(show, t: float, a: float, b: float) -> np.ndarray:
    """d position / dt at t [m/s], [D, 3], differenced inside [a, b] only (the motion is smooth there)."""
    h = min(1e-3, 0.25 * (b - a))
    if t - h < a:  # one-sided, second order, forwards
        return (-3 * show.positions(t) + 4 * show.positions(t + h) - show.positions(t + 2 * h)) / (2 * h)
    if t + h > b:
        return (3 * show.positions(t) - 4 * show.positions(t - h) + show.positions(t - 2 * h)) / (2 * h)
    return (show.positions(t + h) - show.positions(t - h)) / (2 * h)


def _pieces(show, a: float, b: float, n: int):
    """Keypoint times [n + 1] and Hermite-cubic Bézier controls [n, D, 4, 3] over [a, b]."""
    t = np.linspace(a, b, n + 1)
    p = [show.positions(x) for x in t]
    v = [_velocity(show, x, a, b) for x in t]
    ctrl = []
    for k in range(n):
        dt = t[k + 1] - t[k]
        ctrl.append(np.stack([p[k], p[k] + v[k] * dt / 3, p[k + 1] - v[k + 1] * dt / 3, p[k + 1]], axis=1))
    return t, np.stack(ctrl)


def _error(show, t: np.ndarray, ctrl: np.ndarray) -> float:
    worst = 0.0
    for k in range(len(t) - 1):
        for u in _CHECKS:
            w = np.array([(1 - u) ** 3, 3 * (1 - u) ** 2 * u, 3 * (1 - u) * u ** 2, u ** 3])
            got = np.einsum("j,djc->dc", w, ctrl[k])
            worst = max(worst, float(np.abs(got - show.positions(t[k] + u * (t[k + 1] - t[k]))).max()))
    return worst


def plan_from_show(show, *, end_s: float, start_s: float = 0.0, tol_m: float = 2e-4) -> Plan:
    """Converts the simulator's plan into a `Plan` that reproduces it to ``tol_m`` over [start_s, end_s].

    Args:
        show: a `liswarm.sim.show.ShowPlan` (positions(t) [D, 3], drone_ids, formations, segment_s,
            hold_fraction).
        end_s: end of the span to represent [s] (e.g. the recording's length).
        start_s: its start [s].
        tol_m: largest deviation from the simulator at the check points [m].

    Returns:
        A `Plan` with drones named ``drone_<id>``, keypoints shared by all drones.
    """
    if not end_s > start_s:
        raise InputError(f"plan_from_show: end_s {end_s} must be after start_s {start_s}")
    knots, pieces = [np.array([start_s])], []
    bounds = _breakpoints(show, float(start_s), float(end_s))
    for a, b in itertools.pairwise(bounds):
        n = max(1, math.ceil((b - a) / _FIRST_PIECE_S))
        for _ in range(_MAX_HALVINGS):
            t, ctrl = _pieces(show, a, b, n)
            if _error(show, t, ctrl) <= tol_m:
                break
            n *= 2
        else:
            raise InputError(f"plan_from_show: no cubic fit within {tol_m} m on [{a}, {b}] s")
        knots.append(t[1:])
        pieces.append(ctrl)
    times = np.concatenate(knots)
    ctrl = np.concatenate(pieces).transpose(1, 0, 2, 3)  # [D, segments, 4, 3]
    ids = np.asarray(show.drone_ids, np.int64)
    return Plan([f"drone_{i}" for i in ids], [times] * len(ids), list(ctrl), drone_ids=ids)
