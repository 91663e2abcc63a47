"""`PlanSlots`: what the show plan says of each planned drone's slot, and what was seen of it.

Per slot it keeps when it was last seen (by any track), how often, the last track that followed
it and whether a fault was reported for it (one per drone); and the planned positions and
velocities of the last frames, so that a fit can read a slot at any recent time without asking
the plan (15,000 drones) again.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ["Evidence", "PlanSlots"]

_VELOCITY_STEP_S = 0.05  # central difference of the plan's positions


@dataclass(frozen=True)
class Evidence:
    """A slot's last sighting on it joined to detections off it (a fit must agree with both).

    Attributes:
        t: times [s], [n].
        q: detected positions [m], [n, 3].
        planned: the slot's planned positions at ``t`` [m], [n, 3].
        pre: how many leading rows are that sighting (0 or 1).
    """

    t: np.ndarray
    q: np.ndarray
    planned: np.ndarray
    pre: int


class PlanSlots:
    """The planned slots of a show and their sightings.

    Args:
        plan: ``plan.positions(t_s) -> [drones, 3]`` [m].
        horizon_s: how long planned states are kept [s] (older times are extrapolated from the
            oldest kept frame at its velocity).

    Attributes:
        count: planned drones.
        last_on: last detection on each slot [s], [count] (-inf: never).
        last_pos: … and where [m], [count, 3].
        first_on: first detection on each slot [s] (NaN: never).
        on_frames: frames with a detection on each slot.
        silent: frames since each slot's last detection.
        track: the last track tied to each slot (-1: none).
        done: whether a fault was reported for each slot's drone.
    """

    def __init__(self, plan, *, horizon_s: float):
        self.plan = plan
        self.horizon_s = float(horizon_s)
        self.count = 0
        self._kept: deque = deque()  # (t, positions [count, 3], velocities [count, 3]) of past frames

    def _size(self, count: int) -> None:
        self.count = count
        self.last_on = np.full(count, -np.inf)
        self.last_pos = np.full((count, 3), np.nan)
        self.first_on = np.full(count, np.nan)
        self.on_frames = np.zeros(count, np.int64)
        self.silent = np.zeros(count, np.int64)
        self.track = np.full(count, -1, np.int64)
        self.done = np.zeros(count, bool)

    def advance(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Starts frame ``t``: planned positions [count, 3] and velocities [count, 3] now (kept for
        later reads); every slot is one frame more silent until `note` says otherwise."""
        h = _VELOCITY_STEP_S
        pos = np.asarray(self.plan.positions(t), np.float64)
        vel = (np.asarray(self.plan.positions(t + h)) - np.asarray(self.plan.positions(t - h))) / (2 * h)
        if len(pos) != self.count:
            self._size(len(pos))
        self._kept.append((t, pos.astype(np.float32), vel.astype(np.float32)))  # float32: 15,000 drones
        while self._kept[0][0] < t - self.horizon_s:
            self._kept.popleft()
        self.silent += 1
        return pos, vel

    def note(self, t: float, seen_slot: np.ndarray, times: np.ndarray, positions: np.ndarray) -> None:
        """Detections at ``times`` [s] and ``positions`` [m] on slots ``seen_slot`` (-1: none) this frame."""
        seen = seen_slot >= 0
        if not seen.any():
            return
        s = seen_slot[seen]
        self.first_on[s[np.isnan(self.first_on[s])]] = t
        self.last_on[s] = np.maximum(self.last_on[s], times[seen])
        self.last_pos[s] = positions[seen]
        us = np.unique(s)
        self.on_frames[us] += 1
        self.silent[us] = 0

    def planned(self, slot: int, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Planned position [n, 3] and velocity [n, 3] of ``slot`` at ``times`` [s] (from the kept
        frames, moved on at their velocity; older or newer times from the nearest kept frame)."""
        kept = self._kept
        ht = np.fromiter((h[0] for h in kept), np.float64, len(kept))
        k = np.clip(np.searchsorted(ht, times, side="right") - 1, 0, len(ht) - 1)
        p0 = np.stack([kept[j][1][slot] for j in k]).astype(np.float64)
        v0 = np.stack([kept[j][2][slot] for j in k]).astype(np.float64)
        return p0 + v0 * (np.asarray(times) - ht[k])[:, None], v0

    def at(self, slot: int, t: float) -> np.ndarray:
        """Planned position of ``slot`` at any time [s] (kept frames when they cover it), [3]."""
        if self._kept and self._kept[0][0] <= t <= self._kept[-1][0] + 0.5:
            return self.planned(slot, np.array([t]))[0][0]
        return np.asarray(self.plan.positions(t), np.float64)[slot]

    def onsets(self, slot: int, first: float, *, window_s: float, step_s: float) -> np.ndarray:
        """Fault onsets to try [s]: from a second before the slot's last sighting (a fault shows
        only once the drone is a gate off its slot) to ``first``, the first off-plan detection."""
        lo = max(self.last_on[slot] - 1.0, first - window_s)
        return np.arange(first, lo - 1e-9, -step_s)[::-1]

    def evidence(self, slot: int, T: np.ndarray, Q: np.ndarray) -> Evidence:
        """Detections off ``slot`` (times T [n], positions Q [n, 3]) with its last sighting on it
        put first when that came before them."""
        tl = self.last_on[slot]
        if np.isfinite(tl) and tl < T[0] and np.isfinite(self.last_pos[slot]).all():
            T, Q, pre = np.r_[tl, T], np.vstack([self.last_pos[slot], Q]), 1
        else:
            pre = 0
        return Evidence(T, Q, self.planned(slot, T)[0], pre)
