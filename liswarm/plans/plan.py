"""A show plan: every drone's planned position over time, as piecewise cubic Bézier curves.

Each drone has keypoints at strictly increasing times; between two keypoints it follows one
Bézier segment (linear and quadratic segments are degree-elevated to cubic, which is exact).
All drones' segments are packed into flat arrays so one evaluation for every drone is a single
``searchsorted`` plus one vectorised Bernstein evaluation. Before its first keypoint a drone sits
at it; after its last it sits at that one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError

__all__ = ["Plan", "ShowLocation", "elevate_to_cubic"]


@dataclass(frozen=True)
class ShowLocation:
    """Where a show's frame sits on Earth (Skybrush ``environment.location``).

    Attributes:
        latitude_deg, longitude_deg: geodetic origin of the show frame [deg].
        amsl_m: altitude of the origin above mean sea level [m], or None when the file has none.
        orientation_deg: direction of the show's +X axis, degrees from North towards East.
    """

    latitude_deg: float
    longitude_deg: float
    amsl_m: float | None
    orientation_deg: float


def elevate_to_cubic(start: np.ndarray, controls: np.ndarray, counts: np.ndarray, end: np.ndarray) -> np.ndarray:
    """Cubic control points of linear, quadratic or cubic Bézier segments (degree elevation, exact).

    Args:
        start: first point of each segment [m], [S, 3].
        controls: inner control points [m], [S, 2, 3]; only the first ``counts`` rows are read.
        counts: inner control points per segment (0 linear, 1 quadratic, 2 cubic), int [S].
        end: last point of each segment [m], [S, 3].

    Returns:
        Control points c0..c3 of each segment [m], [S, 4, 3].
    """
    start, end = np.asarray(start, np.float64), np.asarray(end, np.float64)
    controls, counts = np.asarray(controls, np.float64), np.asarray(counts)
    out = np.empty((len(start), 4, 3))
    out[:, 0], out[:, 3] = start, end
    lin, quad, cub = counts == 0, counts == 1, counts == 2
    out[lin, 1] = start[lin] + (end[lin] - start[lin]) / 3.0
    out[lin, 2] = start[lin] + 2.0 * (end[lin] - start[lin]) / 3.0
    q = controls[quad, 0]
    out[quad, 1] = start[quad] / 3.0 + 2.0 * q / 3.0
    out[quad, 2] = 2.0 * q / 3.0 + end[quad] / 3.0
    out[cub, 1:3] = controls[cub]
    return out


class Plan:
    """Planned positions of every drone of a show.

    Args:
        drone_names: one name per drone, D strings.
        times_s: keypoint times of each drone [s]: a list of D arrays [K_d] (strictly increasing,
            K_d >= 1), or one array [D, K] when the drones share the count.
        controls: cubic Bézier control points of each drone's segments [m]: a list of D arrays
            [K_d - 1, 4, 3], or one array [D, K - 1, 4, 3]. For a drone with one keypoint pass
            its point as an array [1, 4, 3] with K_d = 1 (it never moves).
        drone_ids: object ids, int [D]; default 0..D-1 (the simulator's show order).
        location: where the show frame sits on Earth, if known.
        homes: home (takeoff) positions [m], [D, 3]; default each drone's first keypoint.
        takeoff_s, landing_s: per-drone takeoff / landing times [s], [D]; default the first / last
            keypoint time.

    Raises:
        InputError: for mismatched shapes, times that do not increase, or non-finite values.
    """

    def __init__(self, drone_names, times_s, controls, *, drone_ids=None, location: ShowLocation | None = None,
                 homes=None, takeoff_s=None, landing_s=None):
        names = tuple(str(n) for n in drone_names)
        times = [np.asarray(t, np.float64).reshape(-1) for t in times_s]
        ctrl = [np.asarray(c, np.float64).reshape(-1, 4, 3) for c in controls]
        if not (len(names) == len(times) == len(ctrl)):
            raise InputError(f"plan: {len(names)} names, {len(times)} time arrays, {len(ctrl)} control arrays")
        checked = [self._one_drone(n, t, c) for n, t, c in zip(names, times, ctrl)]
        times, ctrl = [t for t, _ in checked], [c for _, c in checked]
        self.drone_names = names
        self.drone_ids = (np.arange(len(names), dtype=np.int64) if drone_ids is None
                          else np.asarray(drone_ids, np.int64).reshape(-1))
        if self.drone_ids.size != len(names):
            raise InputError(f"plan: {self.drone_ids.size} drone ids for {len(names)} drones")
        self.location = location
        self._pack(times, ctrl)
        self.homes = self.first_points.copy() if homes is None else np.asarray(homes, np.float64).reshape(-1, 3)
        self.takeoff_s = self.first_times.copy() if takeoff_s is None else np.asarray(takeoff_s, np.float64)
        self.landing_s = self.last_times.copy() if landing_s is None else np.asarray(landing_s, np.float64)

    @staticmethod
    def _one_drone(name: str, t: np.ndarray, c: np.ndarray):
        if t.size == 0:
            raise InputError(f"plan: drone {name!r}: no keypoints")
        if not (np.isfinite(t).all() and np.isfinite(c).all()):
            raise InputError(f"plan: drone {name!r}: non-finite time or position")
        bad = np.nonzero(np.diff(t) <= 0)[0]
        if bad.size:
            k = int(bad[0]) + 1
            raise InputError(f"plan: drone {name!r}: keypoint {k} time {t[k]} s does not increase "
                             f"(previous {t[k - 1]} s)")
        if t.size == 1:
            # a drone that never moves: one constant segment of 1 s keeps the evaluation uniform
            p = c.reshape(-1, 3)[0]
            return np.array([t[0], t[0] + 1.0]), np.broadcast_to(p, (1, 4, 3)).copy()
        if len(c) != t.size - 1:
            raise InputError(f"plan: drone {name!r}: {t.size} keypoints need {t.size - 1} segments, got {len(c)}")
        return t, c

    def _pack(self, times: list, ctrl: list) -> None:
        d = len(times)
        counts = np.array([t.size for t in times], np.int64)
        self._first = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if d else np.zeros(0, np.int64)
        self._nseg = counts - 1
        self._knots = np.concatenate(times) if d else np.zeros(0)
        self._ctrl = np.concatenate(ctrl) if d else np.zeros((0, 4, 3))
        self.first_times = self._knots[self._first] if d else np.zeros(0)
        self.last_times = self._knots[self._first + self._nseg] if d else np.zeros(0)
        self.first_points = self._ctrl[self._first - np.arange(d), 0] if d else np.zeros((0, 3))
        self.last_points = self._ctrl[self._first - np.arange(d) + self._nseg - 1, 3] if d else np.zeros((0, 3))
        self.start_s = float(self.first_times.min()) if d else 0.0
        self.end_s = float(self.last_times.max()) if d else 0.0
        seg_knot = np.delete(np.arange(self._knots.size), self._first + self._nseg) if d else np.zeros(0, np.int64)
        self._seg_t0 = self._knots[seg_knot]
        self._seg_inv = 1.0 / np.diff(self._knots)[seg_knot]
        self._seg_first = self._first - np.arange(d)  # each drone's first segment, [D]
        # end time of each segment, +inf for a drone's last one: "move on while the next starts by t"
        self._seg_next = self._knots[seg_knot + 1].copy()
        self._seg_next[self._seg_first + self._nseg - 1] = np.inf
        # shared keypoint times (the simulator's plans, many exports): one scalar search per time
        same = d > 0 and bool((counts == counts[0]).all())
        self._shared = same and bool((self._knots.reshape(d, -1) == self._knots[: counts[0]]).all())
        if not self._shared and d:
            self._build_bins(counts)
        # power basis a0 + a1 u + a2 u² + a3 u³ (Horner: fewer operations than Bernstein), [S, 12]:
        # a segment's coefficients share cache lines for the gather
        c = self._ctrl
        coef = np.stack([c[:, 0], 3 * (c[:, 1] - c[:, 0]), 3 * (c[:, 0] - 2 * c[:, 1] + c[:, 2]),
                         c[:, 3] - 3 * c[:, 2] + 3 * c[:, 1] - c[:, 0]], axis=1)
        self._coef = np.ascontiguousarray(coef.reshape(-1, 12))

    def _build_bins(self, counts: np.ndarray) -> None:
        """A uniform time grid with, per bin edge and drone, the segment holding the edge.

        A binary search over every drone's keypoints costs a cache miss per step (~6 ms for 15,000
        drones of 100 keypoints); starting from the grid leaves a step or two per drone.
        """
        d = len(counts)
        per = max(1.0, self._knots.size / d)
        self._bin_count = int(min(max(16, 2 * per), max(16, 8_000_000 // d)))
        self._bin_w = max((self.end_s - self.start_s) / self._bin_count, 1e-9)
        edges = self.start_s + np.arange(self._bin_count) * self._bin_w
        drone = np.repeat(np.arange(d), counts)
        # bin whose edge a knot first counts at (the edge is at or after the knot)
        b = np.clip(np.searchsorted(edges, self._knots, side="left"), 0, self._bin_count)
        hist = np.zeros((self._bin_count + 1, d), np.int32)
        np.add.at(hist, (b, drone), 1)
        local = np.clip(np.cumsum(hist[:-1], axis=0) - 1, 0, self._nseg - 1)  # last knot at or before the edge
        self._bins = (local + self._seg_first).astype(np.int64)  # [bins, D] segment index, a lower bound
        # keys for the rare drone with many keypoints in one bin: one search over all, shifted apart
        self._stride = (self.end_s - self.start_s) + 1.0
        self._keys = self._knots - self.start_s + np.repeat(np.arange(d) * self._stride, counts)

    @property
    def drone_count(self) -> int:
        return len(self.drone_names)

    @property
    def segment_count(self) -> int:
        return int(self._ctrl.shape[0])

    def segments(self, drone: int):
        """One drone's keypoint times [s] [K] and cubic control points [m] [K - 1, 4, 3] (copies)."""
        a, n = int(self._first[drone]), int(self._nseg[drone])
        s = a - drone
        return self._knots[a:a + n + 1].copy(), self._ctrl[s:s + n].copy()

    def _locate(self, t: np.ndarray):
        """Segment index [..., D] and local parameter u in [0, 1] for times t [...] (broadcast)."""
        t = np.asarray(t, np.float64)
        tc = np.clip(t[..., None], self.first_times, self.last_times)
        if self._shared:
            k = self._nseg[0]
            j = np.clip(np.searchsorted(self._knots[: k + 1], t, side="right") - 1, 0, k - 1)
            seg = j[..., None] + self._seg_first
        else:
            b = np.clip(np.floor((t - self.start_s) / self._bin_w).astype(np.int64), 0, self._bin_count - 1)
            b = b - ((self.start_s + b * self._bin_w > t) & (b > 0))  # rounding must not start past t
            seg = self._bins[b]
            for _ in range(4):
                step = self._seg_next[seg] <= tc
                if not step.any():
                    break
                seg = seg + step
            else:
                step = self._seg_next[seg] <= tc
                if step.any():  # dense keypoints in one bin: search those drones' knots
                    seg = self._search(seg, step, tc)
        u = np.clip((tc - self._seg_t0[seg]) * self._seg_inv[seg], 0.0, 1.0)
        return seg, u

    def _search(self, seg: np.ndarray, which: np.ndarray, tc: np.ndarray) -> np.ndarray:
        """Binary search of the segments of the drones marked ``which`` [..., D] at times ``tc``."""
        d = np.broadcast_to(np.arange(self.drone_count), seg.shape)[which]
        knot = np.searchsorted(self._keys, tc[which] - self.start_s + d * self._stride, side="right") - 1
        seg = seg.copy()
        seg[which] = np.clip(knot - d, self._seg_first[d], self._seg_first[d] + self._nseg[d] - 1)
        return seg

    def positions(self, t_s) -> np.ndarray:
        """Planned positions at time ``t_s`` [s].

        Args:
            t_s: a time [s], or an array of times [T].

        Returns:
            Positions [m], float64 [D, 3] for a scalar time, [T, D, 3] for an array.
        """
        seg, u = self._locate(t_s)
        a = np.take(self._coef, seg, axis=0)  # [..., D, 12]
        u = u[..., None]
        r = a[..., 9:12] * u
        r += a[..., 6:9]
        r *= u
        r += a[..., 3:6]
        r *= u
        r += a[..., 0:3]
        return r

    def velocities(self, t_s) -> np.ndarray:
        """Planned velocities at time ``t_s`` [m/s], [D, 3] (or [T, D, 3]); zero before takeoff and after
        landing (where the drone sits still)."""
        seg, u = self._locate(t_s)
        t = np.asarray(t_s, np.float64)[..., None]
        moving = (t >= self.first_times) & (t <= self.last_times)
        c = self._ctrl[seg]
        u, v = u[..., None], 1.0 - u[..., None]
        d = (v * v) * (c[..., 1, :] - c[..., 0, :]) + (2.0 * v * u) * (c[..., 2, :] - c[..., 1, :]) + \
            (u * u) * (c[..., 3, :] - c[..., 2, :])
        return 3.0 * d * (self._seg_inv[seg] * moving)[..., None]

    @classmethod
    def from_samples(cls, drone_names, times_s, positions, **kwargs) -> Plan:
        """A plan moving linearly between sampled positions.

        Args:
            drone_names: D names.
            times_s: sample times [s], strictly increasing, [T].
            positions: positions [m], [T, D, 3].
            **kwargs: passed to `Plan` (drone_ids, location, ...).
        """
        t = np.asarray(times_s, np.float64).reshape(-1)
        p = np.asarray(positions, np.float64)
        if p.ndim != 3 or p.shape[0] != t.size or p.shape[2] != 3:
            raise InputError(f"plan: positions must be [{t.size}, drones, 3], got {list(p.shape)}")
        names = list(drone_names)
        if len(names) != p.shape[1]:
            raise InputError(f"plan: {len(names)} names for {p.shape[1]} drones")
        if t.size == 1:
            return cls(names, [t] * len(names), [p[0, i][None, None].repeat(4, 1) for i in range(len(names))],
                       **kwargs)
        a, b = p[:-1].transpose(1, 0, 2), p[1:].transpose(1, 0, 2)  # [D, T-1, 3]
        s = a.reshape(-1, 3)
        ctrl = elevate_to_cubic(s, np.zeros((len(s), 2, 3)), np.zeros(len(s), np.int64), b.reshape(-1, 3))
        ctrl = ctrl.reshape(len(names), t.size - 1, 4, 3)
        return cls(names, [t] * len(names), list(ctrl), **kwargs)
