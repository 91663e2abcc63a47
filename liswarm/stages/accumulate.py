"""Range-adaptive temporal accumulation ("dark adaptation", paper §3.2.1), motion-compensated.

Far objects return few points, so each current cluster is recognised on the points of its
predecessors in the last 1, 3, 5 or 10 frames, the count chosen by the cluster's range
(`AccumulateConfig.range_edges_m` / `frames`). A cluster continues the previous frame's cluster
nearest to its velocity-predicted position within ``gate_m``; the chain of predecessors gives a
least-squares velocity, and with ``motion_compensation`` older points are shifted by
velocity × age so a fast drone does not smear into a streak. The points of the last frames stay
in a device ring; one kernel (kernels/gather.py) gathers every cluster's segments into the
padded [C, n, 4] tensor the classifier reads without a copy.

Cost per frame is linear in clusters, with no per-cluster Python: the association is a hash-grid
kernel (exact float64 nearest within the gate), each frame stores its clusters' predecessor
chains (built from the parents' chains), and velocities, segments and sums are whole-table NumPy
over [clusters, steps]. Sums keep the order of the frame-by-frame version, so results are the same
to the bit.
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
    chain_age: np.ndarray = None  # int64 [K, depth], frames back to step j of the chain (_NO_STEP past its end)
    chain_idx: np.ndarray = None  # int64 [K, depth], cluster index of step j in that frame

    def __post_init__(self):
        k = len(self.count)
        self.velocity = np.zeros((k, 3)) if self.velocity is None else self.velocity
        self.has_child = np.zeros(k, bool) if self.has_child is None else self.has_child


_NO_STEP = np.int64(1) << 40  # chain age past a chain's end: never < any max_age


def _chain(history: list, parent: np.ndarray, parent_age: np.ndarray, depth: int):
    """Predecessor chain of the newest frame's clusters: ages and indices [K, depth].

    Step 0 is the cluster itself; step j + 1 is step j of the parent's (stored) chain, its age
    raised by ``parent_age``. Computed once per frame from the parents' chains, so no frame is
    walked again; ages along a chain rise strictly, so ``age < limit`` selects a prefix.
    """
    k = len(parent)
    ages = np.full((k, depth), _NO_STEP, np.int64)
    idx = np.zeros((k, depth), np.int64)
    ages[:, 0] = 0
    idx[:, 0] = np.arange(k)
    if depth > 1:
        # a parent found in the frame that just left the history ends the chain there
        linked = (parent >= 0) & (parent_age < len(history))
        for a in np.unique(parent_age[linked]):
            sel = np.flatnonzero(linked & (parent_age == a))
            frame = history[-1 - a]
            ages[sel, 1:] = frame.chain_age[parent[sel], : depth - 1] + a
            idx[sel, 1:] = frame.chain_idx[parent[sel], : depth - 1]
    return ages, idx


def _walk(history: list, max_age: np.ndarray):
    """Chains of the newest frame's clusters back through ``history`` (oldest .. newest).

    Returns ages, indices and validity, each [K, L] (L = len(history)): step j of cluster c is
    cluster ``idx[c, j]`` of the frame ``ages[c, j]`` back; a chain stops at age ``max_age[c]``.
    """
    newest = history[-1]
    depth = len(history)
    ages = np.ascontiguousarray(newest.chain_age[:, :depth])
    idx = np.ascontiguousarray(newest.chain_idx[:, :depth])
    valid = ages < np.minimum(max_age, depth)[:, None]
    return ages, idx, valid


def _stacked(history: list, names: tuple):
    """Per-cluster rows of every history frame, stacked newest first, and each age's first row."""
    frames = history[::-1]  # age 0, 1, ...
    base = np.zeros(len(frames) + 1, np.int64)
    base[1:] = np.cumsum([len(f.count) for f in frames])
    return base, [np.concatenate([getattr(f, n) for f in frames]) for n in names]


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
        self._grid, self._grid_dim = None, 0  # HashGrid of the association, built per query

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
        lab = labels[member]
        if len(lab) and not np.all(lab[1:] >= lab[:-1]):
            # stable, so points keep their order within a cluster; 16-bit keys sort by radix
            order = np.argsort(lab.astype(np.uint16) if k <= 1 << 16 else lab, kind="stable")
            sel = np.flatnonzero(member)[order]
            lab = lab[order]
        else:  # already grouped (e.g. reduced clusters): no sort
            sel = np.flatnonzero(member) if len(lab) != len(labels) else slice(None)
        pts4 = np.empty((len(lab), 4), np.float32)
        pts4[:, :3] = points[sel]
        pts4[:, 3] = refl[sel]
        count = np.bincount(lab, minlength=k).astype(np.int32)
        start = (np.cumsum(count) - count).astype(np.int32)
        # bincount adds in input order in float64, as np.add.at did, at a fraction of the cost
        sums = np.stack([np.bincount(lab, weights=pts4[:, d].astype(np.float64), minlength=k) for d in range(3)], axis=1)
        sums = sums.reshape(k, 3)
        offs = np.array(offsets[sel], np.float32)  # a copy: the caller may reuse its arrays
        offset_sums = np.bincount(lab, weights=offs.astype(np.float64), minlength=k)
        centroid = sums / np.maximum(count, 1)[:, None]
        parent, parent_age = self._associate(centroid, time_s)
        cur = _FrameClusters(time_s, pts4, offs, offset_sums, start, count, sums, centroid, parent, parent_age)
        self._store(cur)
        cur.chain_age, cur.chain_idx = _chain(list(self._history), parent, parent_age, self.depth)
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
        for age, past in enumerate(reversed(self._history), start=1):
            open_ = np.flatnonzero(~past.has_child) if age > 1 else np.arange(len(past.count))
            todo = np.flatnonzero(parent < 0)
            if len(todo) == 0:
                break
            if len(open_) == 0:
                continue
            predicted = past.centroid[open_] + past.velocity[open_] * (time_s - past.time_s)
            j = self._nearest(predicted, centroid[todo])
            hit = j >= 0
            parent[todo[hit]] = open_[j[hit]]
            parent_age[todo[hit]] = age
            past.has_child[open_[j[hit]]] = True
        return parent, parent_age

    def _nearest(self, candidates: np.ndarray, queries: np.ndarray) -> np.ndarray:
        """Index of the nearest of ``candidates`` [P, 3] within the gate for each of ``queries``
        [Q, 3] (float64, m), -1 where none: a hash grid proposes, float64 decides."""
        wp = self._wp
        from liswarm.kernels.gather import match_nearest_predicted

        gate = float(self.config.gate_m)
        if len(candidates) * len(queries) <= 1 << 16:
            # a few stragglers (older frames): all pairs on the host, the kernel's exact test
            d = candidates[None, :, :] - queries[:, None, :]
            d2 = (d * d).sum(axis=2)
            j = np.argmin(d2, axis=1)  # the first of equal distances: the lower index
            return np.where(d2[np.arange(len(queries)), j] < gate * gate, j, -1).astype(np.int64)
        # float32 cells: widen the lookup by far more than the rounding of a coordinate
        radius = gate * (1.0 + 1e-4) + 1e-3
        # about eight cells per candidate: fewer alias far cells into each lookup, more cost a
        # clear of every cell per build
        dim = int(min(128, max(8, 2 ** np.ceil(np.log2(np.cbrt(8 * len(candidates)))))))
        if self._grid is None or self._grid_dim != dim:
            self._grid, self._grid_dim = wp.HashGrid(dim, dim, dim, device=self.device), dim
        cand32 = wp.array(candidates.astype(np.float32), dtype=wp.vec3, device=self.device)
        self._grid.build(cand32, radius)
        out = wp.empty(len(queries), dtype=wp.int32, device=self.device)
        wp.launch(
            match_nearest_predicted,
            dim=len(queries),
            inputs=[
                self._grid.id,
                wp.array(np.ascontiguousarray(candidates, np.float64), dtype=wp.vec3d, device=self.device),
                wp.array(np.ascontiguousarray(queries, np.float64), dtype=wp.vec3d, device=self.device),
                wp.array(queries.astype(np.float32), dtype=wp.vec3, device=self.device),
                radius,
                wp.float64(gate * gate),
            ],
            outputs=[out],
            device=self.device,
        )
        return out.numpy().astype(np.int64)

    def _velocity(self) -> np.ndarray:
        """Least-squares velocity [K, 3] of the newest clusters over their centroid chains."""
        history = list(self._history)
        newest = history[-1]
        k = len(newest.count)
        velocity = np.zeros((k, 3))
        if k == 0 or len(history) < 2:
            return velocity
        ages, idx, valid = _walk(history, np.full(k, len(history)))
        depth = ages.shape[1]
        base, (centroid,) = _stacked(history, ("centroid",))
        times = np.array([f.time_s - newest.time_s for f in history[::-1]])  # by age
        # past a chain's end: age clipped and row 0, then masked to +0.0 as before
        a = np.where(valid, ages, 0)
        t = np.where(valid, times[a], 0.0)  # [K, L]
        rows = np.where(valid, base[a] + idx, 0).T  # [L, K]
        w = valid.astype(np.float64)
        # weighted least-squares slope of position over time, per cluster. The [K, L] sums are
        # numpy's own (pairwise) row sums; the [K, L, 3] ones, which numpy adds step by step,
        # run as a loop over steps on contiguous [K, 3] slices: the same additions, faster
        sw = w.sum(axis=1)
        tm = (w * t).sum(axis=1) / sw
        wt = w.T
        p = [np.where(valid[:, s, None], centroid[rows[s]], 0.0) for s in range(depth)]  # L x [K, 3]
        pm = wt[0][:, None] * p[0]
        for s in range(1, depth):
            pm += wt[s][:, None] * p[s]
        pm /= sw[:, None]
        dt = (t - tm[:, None]) * w
        den = (dt * (t - tm[:, None])).sum(axis=1)
        dtt = dt.T
        num = dtt[0][:, None] * (p[0] - pm)
        for s in range(1, depth):
            num += dtt[s][:, None] * (p[s] - pm)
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
        used = valid.sum(axis=1).astype(np.int32)
        # segments in row-major (cluster, step) order: grouped by sample, oldest step last,
        # the order the kernel walks them in
        owner = np.nonzero(valid)[0]
        a, j = ages[valid], idx[valid]  # a boolean mask reads row-major too
        base, (start, count, fsums, offset_sums) = _stacked(history, ("start", "count", "sums", "offset_sums"))
        slots = np.array([f.slot for f in history[::-1]], np.int64)  # by age
        g = base[a] + j
        seg_count = count[g]
        seg_start = slots[a] * self._capacity + start[g]
        seg_shift = np.zeros((len(g), 3))
        if self.config.motion_compensation:
            # every point moves to where the object was at the current frame's start:
            # v * (t_now - t_frame) per segment here, - v * offset_s per point in the kernel
            times = np.array([cur.time_s - f.time_s for f in history[::-1]])  # by age
            seg_shift = cur.velocity[owner] * times[a][:, None]
        moved = seg_shift * seg_count[:, None]
        if self.config.motion_compensation:
            moved -= cur.velocity[owner] * offset_sums[g, None]
        term = fsums[g] + moved  # [S, 3]
        seg_first = np.zeros(k + 1, np.int32)
        seg_first[1:] = np.cumsum(used)
        # per sample, step by step in age order: the same float sums as adding frame by frame
        sums = np.zeros((k, 3))
        for s in range(int(used.max(initial=0))):
            rows = np.flatnonzero(used > s)
            sums[rows] += term[seg_first[rows] + s]
        total = np.bincount(owner, weights=seg_count, minlength=k).astype(np.int64) if len(owner) else np.zeros(k, np.int64)
        if total.max(initial=0) > np.iinfo(np.int32).max // max(n, 1):
            raise InputError(f"Accumulator: a cluster accumulated {int(total.max())} points, too many to sample")
        centre = sums / np.maximum(total, 1)[:, None]
        if k and len(owner):
            # a fresh buffer per frame: the caller may still hold the previous samples; every
            # element is written by the kernel, so no zero fill
            out = wp.empty((k, n, 4), dtype=wp.float32, device=self.device)
            cat = lambda a, dt: np.ascontiguousarray(a, dtype=dt)  # noqa: E731
            arr = lambda a, dt: wp.array(a, dtype=dt, device=self.device)  # noqa: E731
            from liswarm.kernels.gather import gather_cluster_points, gather_cluster_rows

            # a thread per slot on a GPU; on the CPU backend (one thread) a thread per sample
            cpu = wp.get_device(self.device).is_cpu
            wp.launch(
                gather_cluster_rows if cpu else gather_cluster_points,
                dim=k if cpu else (k, n),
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
        else:
            out = wp.zeros((k, n, 4), dtype=wp.float32, device=self.device)
        return ClusterSamples(
            points=wp.to_torch(out),
            counts=np.minimum(total, n).astype(np.int32),
            point_total=total.astype(np.int32),
            frames=used,
            centroid=centre.astype(np.float32),
            range_m=np.linalg.norm(centre, axis=1).astype(np.float32),
            velocity=cur.velocity.astype(np.float32),
        )
