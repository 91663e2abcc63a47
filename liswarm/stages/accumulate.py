"""Range-adaptive temporal accumulation ("dark adaptation", paper §3.2.1), motion-compensated.

Far objects return few points, so each current cluster is recognised on the points of its
predecessors in the last 1, 3, 5 or 10 frames, the count chosen by the cluster's range
(`AccumulateConfig.range_edges_m` / `frames`). A cluster continues the previous frame's cluster
nearest to its velocity-predicted position within ``gate_m``; the chain of predecessors gives a
least-squares velocity, and with ``motion_compensation`` older points are shifted by
velocity × age so a fast drone does not smear into a streak. The points of the last frames stay
in a device ring; one kernel (kernels/gather.py) gathers every cluster's segments into the
padded [C, n, 4] tensor the classifier reads without a copy.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from liswarm.config import AccumulateConfig
from liswarm.errors import InputError
from liswarm.recognition.samples import ClusterSamples

__all__ = ["Accumulator"]

VELOCITY_FRAMES = 10  # history kept for the velocity estimate [frames]


@dataclass
class _FrameClusters:
    """One past frame: its cluster points (sorted by cluster) and per-cluster rows."""

    time_s: float
    points: np.ndarray  # float32 [M, 4], sorted by cluster
    offsets: np.ndarray  # float32 [M], point time after time_s [s]
    offset_sums: np.ndarray  # float64 [K], sum of the cluster's point offsets [s]
    start: np.ndarray  # int32 [K], first point of each cluster in `points`
    count: np.ndarray  # int32 [K]
    sums: np.ndarray  # float64 [K, 3], sum of the cluster's xyz
    centroid: np.ndarray  # float64 [K, 3]
    parent: np.ndarray  # int64 [K], predecessor's index in the frame `parent_age` back (-1 none)
    parent_age: np.ndarray  # int64 [K], frames back to the predecessor (0 none)
    velocity: np.ndarray = None  # float64 [K, 3]
    has_child: np.ndarray = None  # bool [K], a later cluster continues this one
    slot: int = 0  # ring slot holding `points`

    def __post_init__(self):
        k = len(self.count)
        self.velocity = np.zeros((k, 3)) if self.velocity is None else self.velocity
        self.has_child = np.zeros(k, bool) if self.has_child is None else self.has_child


def _walk(history: list, max_age: np.ndarray):
    """Chains of the newest frame's clusters back through ``history`` (oldest .. newest).

    Returns ages, indices and validity, each [K, L]: step j of cluster c is cluster
    ``idx[c, j]`` of the frame ``ages[c, j]`` back; a chain stops at age ``max_age[c]``.
    """
    newest = history[-1]
    k, depth = len(newest.count), len(history)
    ages = np.zeros((k, depth), np.int64)
    idx = np.zeros((k, depth), np.int64)
    valid = np.zeros((k, depth), bool)
    cur_age, cur_idx, ok = np.zeros(k, np.int64), np.arange(k), max_age > 0
    for step in range(depth):
        ages[:, step], idx[:, step], valid[:, step] = cur_age, cur_idx, ok
        nxt_age, nxt_idx = np.zeros(k, np.int64), np.full(k, -1, np.int64)
        for a in np.unique(cur_age[ok]):
            sel = ok & (cur_age == a)
            frame = history[-1 - a]
            nxt_age[sel] = a + frame.parent_age[cur_idx[sel]]
            nxt_idx[sel] = frame.parent[cur_idx[sel]]
        ok = ok & (nxt_idx >= 0) & (nxt_age < np.minimum(max_age, depth))
        cur_age, cur_idx = nxt_age, np.where(ok, nxt_idx, 0)
    return ages, idx, valid


def _split_input(result):
    """(points [M,3], reflectivity [M], offset_s [M], labels [M]) of a DetectionResult or a tuple."""
    offsets = None
    if isinstance(result, tuple):
        if len(result) == 5:  # (clusters, points, reflectivity, offset_s, labels)
            _, points, refl, offsets, labels = result
        elif len(result) == 3:
            points, refl, labels = result
        else:
            raise InputError(f"Accumulator.update: expected a DetectionResult or a 3/5-tuple, got a {len(result)}-tuple")
    else:
        points, refl, labels = result.points, result.reflectivity, result.labels
        offsets = getattr(result, "offset_s", None)
    points = np.asarray(points, np.float32).reshape(-1, 3)
    labels = np.asarray(labels).astype(np.int64, copy=False).reshape(-1)
    refl = np.full(len(points), np.nan, np.float32) if refl is None else np.asarray(refl, np.float32).reshape(-1)
    offsets = np.zeros(len(points), np.float32) if offsets is None else np.asarray(offsets, np.float32).reshape(-1)
    if len(labels) != len(points) or len(refl) != len(points) or len(offsets) != len(points):
        raise InputError(
            f"Accumulator.update: points has {len(points)} rows, reflectivity {len(refl)}, offset_s {len(offsets)}, labels {len(labels)}"
        )
    return points, refl, offsets, labels


class Accumulator:
    """Keeps the last frames' cluster points and builds per-cluster samples.

    Args:
        config: band edges, frames per band, motion compensation, association gate, n.
        device: Warp device of the ring and the output ("cpu", "cuda:0", None = default).
    """

    def __init__(self, config: AccumulateConfig | None = None, *, device=None):
        from liswarm.device import init_warp, resolve_device

        self.config = config or AccumulateConfig()
        cfg = self.config
        if len(cfg.frames) != len(cfg.range_edges_m) + 1 or any(f < 1 for f in cfg.frames):
            raise InputError(
                f"accumulate.frames: need {len(cfg.range_edges_m) + 1} counts >= 1 for edges {cfg.range_edges_m}, got {cfg.frames}"
            )
        if cfg.sample_points < 1:
            raise InputError(f"accumulate.sample_points: must be >= 1, got {cfg.sample_points}")
        self._wp = init_warp()
        self.device = resolve_device(device)
        # the velocity needs a chain of centroids even where only 1 frame is gathered
        self.depth = max(max(cfg.frames), VELOCITY_FRAMES)
        self._history: deque[_FrameClusters] = deque(maxlen=self.depth)
        self._capacity = 0  # points per ring slot
        self._ring = None

    def reset(self):
        """Forgets the history (e.g. at a gap in the recording)."""
        self._history.clear()

    def frames_for_range(self, range_m) -> np.ndarray:
        """Frames to accumulate for clusters at ``range_m`` [m]: int32, same shape."""
        band = np.searchsorted(np.asarray(self.config.range_edges_m, np.float64), np.asarray(range_m), side="right")
        return np.asarray(self.config.frames, np.int32)[band]

    def update(self, result, time_s: float, *, frames: int | None = None) -> ClusterSamples:
        """Adds one frame and returns the samples of its clusters.

        Args:
            result: a DetectionResult (``points``, ``reflectivity``, ``offset_s``, ``labels``,
                -1 = noise) or a tuple (points [M,3], reflectivity [M], labels [M]) or (clusters,
                points, reflectivity, offset_s, labels). Labels are 0..K-1. ``offset_s`` (point
                time after ``time_s``) lets motion compensation undo the smear within a frame.
            time_s: frame time [s].
            frames: accumulate this many frames for every cluster instead of by range.

        Returns:
            `ClusterSamples` of the K current clusters, in label order, points a torch tensor
            on this accumulator's device.
        """
        points, refl, offsets, labels = _split_input(result)
        if frames is not None and not 1 <= frames <= self.depth:
            raise InputError(f"Accumulator.update: frames must be in 1..{self.depth}, got {frames}")
        if self._history and time_s <= self._history[-1].time_s:
            self.reset()  # time went backwards: a new sequence
        cur = self._add_frame(points, refl, offsets, labels, float(time_s))
        want = self.frames_for_range(np.linalg.norm(cur.centroid, axis=1)) if frames is None else None
        if frames is not None:
            want = np.full(len(cur.count), frames, np.int32)
        return self._gather(cur, want)

    def _add_frame(self, points, refl, offsets, labels, time_s) -> _FrameClusters:
        k = int(labels.max()) + 1 if len(labels) else 0
        member = labels >= 0
        order = np.argsort(labels[member], kind="stable")
        lab = labels[member][order]
        pts4 = np.empty((len(lab), 4), np.float32)
        pts4[:, :3] = points[member][order]
        pts4[:, 3] = refl[member][order]
        count = np.bincount(lab, minlength=k).astype(np.int32)
        start = (np.cumsum(count) - count).astype(np.int32)
        sums = np.zeros((k, 3))
        np.add.at(sums, lab, pts4[:, :3].astype(np.float64))
        offs = np.ascontiguousarray(offsets[member][order])
        offset_sums = np.bincount(lab, weights=offs.astype(np.float64), minlength=k)
        centroid = sums / np.maximum(count, 1)[:, None]
        parent, parent_age = self._associate(centroid, time_s)
        cur = _FrameClusters(time_s, pts4, offs, offset_sums, start, count, sums, centroid, parent, parent_age)
        self._store(cur)
        cur.velocity = self._velocity()
        return cur

    def _associate(self, centroid, time_s):
        """Predecessor of each cluster: the nearest velocity-predicted cluster of the previous
        frame within the gate, else of an older frame among clusters nobody continued yet (a
        far object may return no point for a frame or two)."""
        k = len(centroid)
        parent = np.full(k, -1, np.int64)
        parent_age = np.zeros(k, np.int64)
        if k == 0:
            return parent, parent_age
        from scipy.spatial import cKDTree

        for age, past in enumerate(reversed(self._history), start=1):
            open_ = np.flatnonzero(~past.has_child) if age > 1 else np.arange(len(past.count))
            todo = np.flatnonzero(parent < 0)
            if len(todo) == 0:
                break
            if len(open_) == 0:
                continue
            predicted = past.centroid[open_] + past.velocity[open_] * (time_s - past.time_s)
            dist, j = cKDTree(predicted).query(centroid[todo], distance_upper_bound=self.config.gate_m)
            hit = np.isfinite(dist)
            parent[todo[hit]] = open_[j[hit]]
            parent_age[todo[hit]] = age
            past.has_child[open_[j[hit]]] = True
        return parent, parent_age

    def _velocity(self) -> np.ndarray:
        """Least-squares velocity [K, 3] of the newest clusters over their centroid chains."""
        history = list(self._history)
        newest = history[-1]
        k = len(newest.count)
        velocity = np.zeros((k, 3))
        if k == 0 or len(history) < 2:
            return velocity
        ages, idx, valid = _walk(history, np.full(k, len(history)))
        t = np.zeros(ages.shape)
        p = np.zeros(ages.shape + (3,))
        for a in np.unique(ages[valid]):
            sel = valid & (ages == a)
            frame = history[-1 - a]
            t[sel] = frame.time_s - newest.time_s
            p[sel] = frame.centroid[idx[sel]]
        w = valid.astype(np.float64)
        # weighted least-squares slope of position over time, per cluster
        sw = w.sum(axis=1)
        tm = (w * t).sum(axis=1) / sw
        pm = (w[..., None] * p).sum(axis=1) / sw[:, None]
        dt = (t - tm[:, None]) * w
        den = (dt * (t - tm[:, None])).sum(axis=1)
        num = (dt[..., None] * (p - pm[:, None, :])).sum(axis=1)
        moving = den > 1e-12
        velocity[moving] = num[moving] / den[moving, None]
        return velocity

    def _store(self, cur: _FrameClusters):
        wp = self._wp
        m = len(cur.points)
        if m > self._capacity or self._ring is None:
            # grow geometrically and refill the ring from the host copies of the history
            self._capacity = max(m, 2 * self._capacity, 1024)
            self._ring = wp.zeros(self.depth * self._capacity, dtype=wp.vec4, device=self.device)
            self._ring_offsets = wp.zeros(self.depth * self._capacity, dtype=wp.float32, device=self.device)
            for past in self._history:
                self._copy_in(past)
        if len(self._history) == self.depth:
            cur.slot = self._history[0].slot  # the oldest frame leaves the ring
        else:
            cur.slot = len(self._history)
        self._history.append(cur)
        self._copy_in(cur)

    def _copy_in(self, frame: _FrameClusters):
        wp = self._wp
        if len(frame.points):
            src = wp.array(frame.points, dtype=wp.vec4, device=self.device)
            wp.copy(self._ring, src, dest_offset=frame.slot * self._capacity, count=len(frame.points))
            src = wp.array(frame.offsets, dtype=wp.float32, device=self.device)
            wp.copy(self._ring_offsets, src, dest_offset=frame.slot * self._capacity, count=len(frame.points))

    def _gather(self, cur: _FrameClusters, want: np.ndarray) -> ClusterSamples:
        """Segments of every cluster over its chain, then one gather launch."""
        wp = self._wp
        k = len(cur.count)
        n = self.config.sample_points
        history = list(self._history)  # oldest .. current
        ages, idx, valid = _walk(history, want.astype(np.int64))
        seg_start, seg_count, seg_shift, seg_owner = [], [], [], []
        sums = np.zeros((k, 3))
        total = np.zeros(k, np.int64)
        used = valid.sum(axis=1).astype(np.int32)
        for a in np.unique(ages[valid]):
            sel = valid & (ages == a)
            owner = np.nonzero(sel)[0]
            j = idx[sel]
            frame = history[-1 - a]
            shift = np.zeros((len(j), 3))
            if self.config.motion_compensation:
                # every point moves to where the object was at the current frame's start:
                # v * (t_now - t_frame) per segment here, - v * offset_s per point in the kernel
                shift = cur.velocity[owner] * (cur.time_s - frame.time_s)
            seg_start.append(frame.slot * self._capacity + frame.start[j])
            seg_count.append(frame.count[j])
            seg_shift.append(shift)
            seg_owner.append(owner)
            moved = shift * frame.count[j, None]
            if self.config.motion_compensation:
                moved -= cur.velocity[owner] * frame.offset_sums[j, None]
            np.add.at(sums, owner, frame.sums[j] + moved)
            np.add.at(total, owner, frame.count[j])
        if total.max(initial=0) > np.iinfo(np.int32).max // max(n, 1):
            raise InputError(f"Accumulator: a cluster accumulated {int(total.max())} points, too many to sample")
        owner = np.concatenate(seg_owner) if seg_owner else np.zeros(0, np.int64)
        order = np.argsort(owner, kind="stable")  # segments grouped by sample
        seg_first = np.zeros(k + 1, np.int32)
        seg_first[1:] = np.cumsum(np.bincount(owner, minlength=k))
        centre = sums / np.maximum(total, 1)[:, None]
        out = wp.zeros((k, n, 4), dtype=wp.float32, device=self.device)
        if k and len(owner):
            cat = lambda parts, dt: np.ascontiguousarray(np.concatenate(parts)[order].astype(dt))  # noqa: E731
            arr = lambda a, dt: wp.array(a, dtype=dt, device=self.device)  # noqa: E731
            from liswarm.kernels.gather import gather_cluster_points

            wp.launch(
                gather_cluster_points,
                dim=(k, n),
                inputs=[
                    self._ring,
                    self._ring_offsets,
                    arr(cat(seg_start, np.int32), wp.int32),
                    arr(cat(seg_count, np.int32), wp.int32),
                    arr(cat(seg_shift, np.float32), wp.vec3),
                    arr(seg_first, wp.int32),
                    arr(total.astype(np.int32), wp.int32),
                    arr(centre.astype(np.float32), wp.vec3),
                    arr((cur.velocity if self.config.motion_compensation else np.zeros((k, 3))).astype(np.float32), wp.vec3),
                ],
                outputs=[out],
                device=self.device,
            )
        return ClusterSamples(
            points=wp.to_torch(out),
            counts=np.minimum(total, n).astype(np.int32),
            point_total=total.astype(np.int32),
            frames=used,
            centroid=centre.astype(np.float32),
            range_m=np.linalg.norm(centre, axis=1).astype(np.float32),
            velocity=cur.velocity.astype(np.float32),
        )
