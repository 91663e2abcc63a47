"""Range-adaptive temporal accumulation ("dark adaptation", paper §3.2.1), motion-compensated.

Far objects return few points, so each current cluster is recognised on the points of its
predecessors in the last 1, 3, 5 or 10 frames, the count chosen by the cluster's range
(`AccumulateConfig.range_edges_m` / `frames`). A cluster continues the previous frame's cluster
nearest to its velocity-predicted position within a gate (``gate_m``, growing with the time since
that cluster was seen, faster for one without a velocity yet), else an older one; the chain of predecessors gives a
least-squares velocity, and with ``motion_compensation`` older points are shifted by
velocity × age so a fast drone does not smear into a streak.

Everything per point and per cluster runs in Warp kernels (kernels/accumulate.py) on the
detector's device, reading its clustered points where they already are: the points of the last
frames stay in a device ring, grouped by cluster; per-cluster rows (sums, centroids, velocities,
predecessor chains) stay in device tables with one slot per frame. The host keeps only each
frame's time, cluster count and slot, makes under twenty launches per frame whatever the
swarm's size, and reads back two things: the number of open predecessors (to size the hash grid)
and the per-cluster sample rows. One kernel (kernels/gather.py) gathers every cluster's
segments into the padded [C, n, 4] tensor the classifier reads without a copy. Sums keep the
order of the frame-by-frame host version this replaced, so results are the same to the bit on
the CPU backend (to float rounding on a GPU, which may fuse multiply-adds).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from liswarm.capacity import grown_capacity
from liswarm.config import AccumulateConfig
from liswarm.errors import InputError
from liswarm.recognition.samples import ClusterSamples

__all__ = ["Accumulator"]

VELOCITY_FRAMES = 10  # history kept for the velocity estimate [frames]


@dataclass
class _Frame:
    """What the host keeps of one past frame (its rows and points live on the device)."""

    time_s: float
    cluster_count: int
    point_count: int
    slot: int  # ring slot of its points and table slot of its rows


class Accumulator:
    """Keeps the last frames' cluster points and rows on the device and builds per-cluster samples.

    Args:
        device: Warp device of the ring, the tables and the output ("cpu", "cuda:0", None = default).
        capacity: points per ring slot before it grows (`liswarm.capacity.grown_capacity`).
        cluster_capacity: clusters per table slot before it grows (`liswarm.capacity.grown_capacity`).
        **settings: band edges, frames per band, motion compensation, association gate, sample
            points: the fields of `AccumulateConfig` by name (its defaults otherwise).
    """

    def __init__(self, *, device=None, capacity: int = 1 << 14, cluster_capacity: int = 1 << 10, **settings):
        from liswarm.device import init_warp, resolve_device
        from liswarm.kernels import accumulate as kernels

        try:
            self.config = cfg = AccumulateConfig(**settings)
        except TypeError as exc:
            raise InputError(f"accumulate: {exc}") from None
        if len(cfg.frames) != len(cfg.range_edges_m) + 1 or any(f < 1 for f in cfg.frames):
            raise InputError(
                f"accumulate.frames: need {len(cfg.range_edges_m) + 1} counts >= 1 for edges {cfg.range_edges_m}, "
                f"got {cfg.frames}"
            )
        if cfg.sample_points < 1:
            raise InputError(f"accumulate.sample_points: must be >= 1, got {cfg.sample_points}")
        self._wp = wp = init_warp()
        self._k = kernels
        self.device = dev = resolve_device(device)
        # the velocity needs a chain of centroids even where only 1 frame is gathered
        self.depth = max(max(cfg.frames), VELOCITY_FRAMES)
        self._slots = self.depth + 1  # the history's frames and the one coming in
        self._history: list[_Frame] = []  # oldest .. newest
        self._edges = wp.array(np.asarray(cfg.range_edges_m, np.float64), dtype=wp.float64, device=dev)
        self._band_frames = wp.array(np.asarray(cfg.frames, np.int32), dtype=wp.int32, device=dev)
        # per-frame age tables, uploaded once per frame: slots and first candidates (int), times
        self._ages_i = wp.zeros(2 * (self.depth + 1), dtype=wp.int32, device=dev)
        self._ages_f = wp.zeros(3 * (self.depth + 1), dtype=wp.float64, device=dev)
        self._open_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self._grid, self._grid_dim = None, 0
        self._capacity = self._cluster_capacity = self._sort_capacity = 0
        self._grow_ring(max(int(capacity), 1))
        self._grow_tables(max(int(cluster_capacity), 1))
        self._grow_sort(max(int(capacity), 1))

    @classmethod
    def from_config(cls, config: AccumulateConfig, *, device=None, capacity: int = 1 << 14,
                    cluster_capacity: int = 1 << 10) -> Accumulator:
        """The accumulator of an `AccumulateConfig` section."""
        return cls(device=device, capacity=capacity, cluster_capacity=cluster_capacity, **asdict(config))

    # ------------------------------------------------------------------ public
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
            result: the frame's `DetectionResult` (its device arrays are read in place when they
                live on this accumulator's device, else copied; labels 0..K-1, -1 = noise;
                `DetectionResult.from_arrays` makes one of host arrays). Its ``offset_s`` (point
                time after ``time_s``) lets motion compensation undo the smear within a frame.
            time_s: frame time [s].
            frames: accumulate this many frames for every cluster instead of by range.

        Returns:
            `ClusterSamples` of the K current clusters, in label order, points a torch tensor
            on this accumulator's device.
        """
        if frames is not None and not 1 <= frames <= self.depth:
            raise InputError(f"Accumulator.update: frames must be in 1..{self.depth}, got {frames}")
        points, refl, offsets, labels, k = self._device_inputs(result)
        time_s = float(time_s)
        if self._history and time_s <= self._history[-1].time_s:
            self.reset()  # time went backwards: a new sequence
        m = points.shape[0]
        self._reserve(m, k)
        used = {f.slot for f in self._history}
        cur = _Frame(time_s, k, m, min(s for s in range(self._slots) if s not in used))
        ages = self._upload_ages(cur)
        # 1. the frame's points into its ring slot, grouped by cluster; per-cluster sums
        self._ingest(cur, points, refl, offsets, labels)
        # 2. each cluster's predecessor among the last frames' predicted clusters
        self._associate(cur, ages)
        self._history.append(cur)
        if len(self._history) > self.depth:
            self._history.pop(0)  # the oldest frame leaves the history (its slot is free)
        # 3. predecessor chains and velocities, 4. segments and sums, then the gather
        self._link(cur, ages)
        return self._sample(cur, ages, frames)

    # ----------------------------------------------------------------- private
    def _device_inputs(self, result):
        """(points vec3, reflectivity, offset_s, labels, cluster count) as Warp arrays on this device."""
        from liswarm.stages.detect import DetectionResult

        if not isinstance(result, DetectionResult):
            raise InputError(f"Accumulator.update: expected a DetectionResult, got {type(result).__name__}")
        wp, dev = self._wp, self.device
        arrays = [result.device_points, result.device_reflectivity, result.device_offset_s, result.device_labels]
        here = str(wp.get_device(dev))
        if not all(isinstance(a, wp.array) and str(a.device) == here for a in arrays):
            # another device's (or host) arrays: through the host copies
            host = (result.points, result.reflectivity, result.offset_s, result.labels)
            dtypes = (wp.vec3, wp.float32, wp.float32, wp.int32)
            arrays = [wp.array(a, dtype=t, device=dev) for a, t in zip(host, dtypes)]
        m = arrays[0].shape[0]
        if any(a.shape[0] != m for a in arrays[1:]):
            raise InputError(f"Accumulator.update: per-point arrays of {[a.shape[0] for a in arrays]} rows")
        return (*arrays, int(result.clusters.cluster_count))

    def _reserve(self, point_count: int, cluster_count: int):
        if point_count > self._capacity:
            self._grow_ring(grown_capacity(point_count, self._capacity))
        if cluster_count > self._cluster_capacity:
            self._grow_tables(grown_capacity(cluster_count, self._cluster_capacity))
        if point_count > self._sort_capacity:
            self._grow_sort(grown_capacity(point_count, self._sort_capacity))

    def _grow_ring(self, capacity: int):
        """Ring of ``capacity`` points per slot; the history's points move to the new strides."""
        wp, dev, old = self._wp, self.device, self._capacity
        ring = wp.zeros(self._slots * capacity, dtype=wp.vec4, device=dev)
        offsets = wp.zeros(self._slots * capacity, dtype=wp.float32, device=dev)
        for f in self._history:
            if f.point_count:
                wp.copy(ring, self._ring, f.slot * capacity, f.slot * old, f.point_count)
                wp.copy(offsets, self._ring_offsets, f.slot * capacity, f.slot * old, f.point_count)
        self._ring, self._ring_offsets, self._capacity = ring, offsets, capacity

    def _grow_tables(self, capacity: int):
        """Row tables of ``capacity`` clusters per slot (the history's rows are kept) and the
        per-cluster scratch buffers."""
        wp, dev, old, depth = self._wp, self.device, self._cluster_capacity, self.depth
        slots = self._slots
        specs = {"count": (wp.int32, 1), "start": (wp.int32, 1), "sums": (wp.vec3d, 1), "offset_sums": (wp.float64, 1),
                 "centroid": (wp.vec3d, 1), "velocity": (wp.vec3d, 1), "has_child": (wp.int32, 1),
                 "chain_age": (wp.int32, depth), "chain_idx": (wp.int32, depth)}
        tables = {}
        for name, (dtype, width) in specs.items():
            new = wp.zeros(slots * capacity * width, dtype=dtype, device=dev)
            for f in self._history:
                if f.cluster_count:
                    wp.copy(new, self._tables[name], f.slot * capacity * width, f.slot * old * width,
                            f.cluster_count * width)
            tables[name] = new
        self._tables, self._cluster_capacity = tables, capacity
        z = lambda n, dtype: wp.zeros(n, dtype=dtype, device=dev)  # noqa: E731
        self._span_end = z(capacity, wp.int32)
        self._parent, self._parent_age = z(capacity, wp.int32), z(capacity, wp.int32)
        cand = depth * capacity
        self._open, self._open_pos = z(cand, wp.int32), z(cand, wp.int32)
        self._cand, self._cand_f32 = z(cand, wp.vec3d), z(cand, wp.vec3)
        self._cand_age, self._cand_idx = z(cand, wp.int32), z(cand, wp.int32)
        self._cand_gate2 = z(cand, wp.float64)
        self._seg_start, self._seg_count = z(capacity * depth, wp.int32), z(capacity * depth, wp.int32)
        self._seg_shift = z(capacity * depth, wp.vec3)
        self._sample_seg, self._sample_total = z(capacity, wp.int32), z(capacity, wp.int32)
        self._sample_centre, self._sample_velocity = z(capacity, wp.vec3), z(capacity, wp.vec3)
        self._rows = wp.zeros((capacity, self._k.SAMPLE_ROW_WIDTH), dtype=wp.float64, device=dev)

    def _grow_sort(self, capacity: int):
        wp, dev = self._wp, self.device
        # the radix sort needs room for twice the pairs
        self._keys = wp.zeros(2 * capacity, dtype=wp.int32, device=dev)
        self._order = wp.zeros(2 * capacity, dtype=wp.int32, device=dev)
        self._sort_capacity = capacity

    def _upload_ages(self, cur: _Frame) -> dict:
        """Per-age tables of this frame (age 0 = the current frame, a = the frame a back), uploaded
        in two copies; returns views on the device and the host ages."""
        n = self.depth + 1
        past = self._history[::-1]  # age 1, 2, ...
        frames = [cur, *past]
        ints = np.zeros(2 * n, np.int32)
        ints[: len(frames)] = [f.slot for f in frames]
        ints[n + 1 : n + 1 + len(past)] = np.cumsum([f.cluster_count for f in past])  # first candidate of age a + 1
        floats = np.zeros(3 * n)
        floats[: len(frames)] = [f.time_s for f in frames]
        floats[n : n + len(frames)] = [f.time_s - cur.time_s for f in frames]  # (<= 0) for the velocity
        floats[2 * n : 2 * n + len(frames)] = [cur.time_s - f.time_s for f in frames]  # motion compensation
        self._ages_i.assign(ints)
        self._ages_f.assign(floats)
        i, f = self._ages_i, self._ages_f
        return {"slot": i[:n], "first": i[n:], "time": f[:n], "back": f[n : 2 * n], "ahead": f[2 * n :],
                "candidates": int(ints[n + len(past)]) if past else 0, "past": len(past)}

    def _ingest(self, cur: _Frame, points, refl, offsets, labels):
        wp, k, dev, t = self._wp, self._k, self.device, self._tables
        m, c = cur.point_count, cur.cluster_count
        row_base, ring_base = cur.slot * self._cluster_capacity, cur.slot * self._capacity
        if c == 0:
            return
        wp.launch(k.clear_cluster_spans, dim=c, inputs=[row_base], outputs=[t["start"], self._span_end], device=dev)
        if m:
            wp.launch(k.compute_sort_keys, dim=m, inputs=[labels, c], outputs=[self._keys, self._order], device=dev)
            # stable: points keep their input order within a cluster; keys 0..K (noise = K, last)
            wp.utils.radix_sort_pairs(self._keys, self._order, m, end_bit=max(int(c).bit_length(), 1))
            wp.launch(k.mark_cluster_spans, dim=m, inputs=[self._keys, m, c, row_base],
                      outputs=[t["start"], self._span_end], device=dev)
            wp.launch(k.fill_cluster_ring, dim=m, inputs=[points, refl, offsets, self._keys, self._order, c, ring_base],
                      outputs=[self._ring, self._ring_offsets], device=dev)
        wp.launch(k.sum_cluster_rows, dim=c,
                  inputs=[self._ring, self._ring_offsets, ring_base, row_base, t["start"], self._span_end],
                  outputs=[t["count"], t["sums"], t["offset_sums"], t["centroid"], t["has_child"]], device=dev)

    def _associate(self, cur: _Frame, ages: dict):
        """Predecessor of each cluster: the nearest velocity-predicted cluster of the previous
        frame within the gate, else of an older frame among clusters nobody continued yet (a
        far object may return no point for a frame or two)."""
        wp, k, dev, t = self._wp, self._k, self.device, self._tables
        c, kc = cur.cluster_count, self._cluster_capacity
        if c == 0:
            return
        total = ages["candidates"]
        count = 0
        if total:
            # candidates of all past frames at once: the youngest frame with one in the gate wins
            # in the match, as a frame-by-frame search over the unmatched clusters would choose
            wp.launch(k.flag_open_candidates, dim=total,
                      inputs=[ages["first"], ages["slot"], t["has_child"], ages["past"], kc], outputs=[self._open],
                      device=dev)
            wp.utils.array_scan(self._open[:total], self._open_pos[:total], inclusive=False)
            wp.launch(k.count_open_candidates, dim=1, inputs=[self._open, self._open_pos, total],
                      outputs=[self._open_count], device=dev)
            count = int(self._open_count.numpy()[0])  # sizes the grid: the frame's one early read
        if count == 0:
            self._parent.fill_(-1)
            self._parent_age.fill_(0)
            return
        cfg = self.config
        f64 = wp.float64
        wp.launch(k.fill_candidates, dim=total,
                  inputs=[ages["first"], ages["slot"], ages["time"], self._open, self._open_pos, t["centroid"],
                          t["velocity"], t["chain_age"], ages["past"], kc, self.depth, f64(cur.time_s),
                          f64(cfg.gate_m), f64(cfg.gate_growth_mps), f64(cfg.gate_unknown_speed_mps),
                          f64(cfg.gate_max_m)],
                  outputs=[self._cand, self._cand_f32, self._cand_age, self._cand_idx, self._cand_gate2], device=dev)
        oldest_s = cur.time_s - self._history[-ages["past"]].time_s
        gate = min(cfg.gate_m + max(cfg.gate_growth_mps, cfg.gate_unknown_speed_mps) * oldest_s, cfg.gate_max_m)
        # float32 cells: widen the lookup by far more than the rounding of a coordinate
        radius = gate * (1.0 + 1e-4) + 1e-3
        # about eight cells per candidate: fewer alias far cells into each lookup, more cost a
        # clear of every cell per build
        dim = int(min(128, max(8, 2 ** np.ceil(np.log2(np.cbrt(8 * count))))))
        if self._grid is None or self._grid_dim != dim:
            self._grid, self._grid_dim = wp.HashGrid(dim, dim, dim, device=dev), dim
        self._grid.build(self._cand_f32[:count], radius)
        wp.launch(k.match_predecessors, dim=c,
                  inputs=[self._grid.id, self._cand, self._cand_age, self._cand_idx, t["centroid"], cur.slot * kc,
                          self._cand_gate2, radius],
                  outputs=[self._parent, self._parent_age], device=dev)
        wp.launch(k.mark_continued, dim=c, inputs=[self._parent, self._parent_age, ages["slot"], kc],
                  outputs=[t["has_child"]], device=dev)

    def _link(self, cur: _Frame, ages: dict):
        wp, k, dev, t = self._wp, self._k, self.device, self._tables
        c, history = cur.cluster_count, len(self._history)
        if c == 0:
            return
        wp.launch(k.link_cluster_chains, dim=c,
                  inputs=[self._parent, self._parent_age, ages["slot"], history, self.depth, self._cluster_capacity],
                  outputs=[t["chain_age"], t["chain_idx"]], device=dev)
        wp.launch(k.estimate_velocity, dim=c,
                  inputs=[t["chain_age"], t["chain_idx"], t["centroid"], ages["slot"], ages["back"], history,
                          self.depth, self._cluster_capacity],
                  outputs=[t["velocity"]], device=dev)

    def _sample(self, cur: _Frame, ages: dict, frames: int | None) -> ClusterSamples:
        """Segments of every cluster over its chain and their sums, then one gather launch."""
        wp, k, dev, t = self._wp, self._k, self.device, self._tables
        c, cfg = cur.cluster_count, self.config
        n = int(cfg.sample_points)
        if c == 0:
            e = np.zeros(0, np.int32)
            return ClusterSamples(points=wp.to_torch(wp.zeros((0, n, 4), dtype=wp.float32, device=dev)), counts=e,
                                  point_total=e, frames=e, centroid=np.zeros((0, 3), np.float32),
                                  range_m=np.zeros(0, np.float32), velocity=np.zeros((0, 3), np.float32))
        seg = [self._seg_start, self._seg_count, self._seg_shift]
        sample = [self._sample_seg, self._sample_total, self._sample_centre, self._sample_velocity]
        wp.launch(k.sum_cluster_samples, dim=c,
                  inputs=[t["chain_age"], t["chain_idx"], t["count"], t["start"], t["sums"], t["offset_sums"],
                          t["centroid"], t["velocity"], ages["slot"], ages["ahead"], self._edges, self._band_frames,
                          int(frames or 0), int(bool(cfg.motion_compensation)), len(self._history), self.depth,
                          self._cluster_capacity, self._capacity],
                  outputs=[*seg, *sample, self._rows], device=dev)
        rows = self._rows[:c].numpy()  # the per-cluster rows: the frame's one read at the end
        total = rows[:, k.SAMPLE_TOTAL].astype(np.int64)
        if total.max(initial=0) > np.iinfo(np.int32).max // max(n, 1):
            raise InputError(f"Accumulator: a cluster accumulated {int(total.max())} points, too many to sample")
        # a fresh buffer per frame: the caller may still hold the previous samples; every
        # element is written by the kernel, so no zero fill
        out = wp.empty((c, n, 4), dtype=wp.float32, device=dev)
        from liswarm.kernels.gather import gather_cluster_points, gather_cluster_rows

        # a thread per slot on a GPU; on the CPU backend (one thread) a thread per sample
        cpu = wp.get_device(dev).is_cpu
        wp.launch(gather_cluster_rows if cpu else gather_cluster_points, dim=c if cpu else (c, n),
                  inputs=[self._ring, self._ring_offsets, *seg, *sample], outputs=[out], device=dev)
        return ClusterSamples(
            points=wp.to_torch(out),
            counts=np.minimum(total, n).astype(np.int32),
            point_total=total.astype(np.int32),
            frames=rows[:, k.SAMPLE_FRAMES].astype(np.int32),
            centroid=rows[:, k.SAMPLE_CENTRE : k.SAMPLE_CENTRE + 3].astype(np.float32),
            range_m=rows[:, k.SAMPLE_RANGE].astype(np.float32),
            velocity=rows[:, k.SAMPLE_VELOCITY : k.SAMPLE_VELOCITY + 3].astype(np.float32),
        )

    def predecessors(self) -> tuple[np.ndarray, np.ndarray]:
        """(parent index, frames back) of the newest frame's clusters (-1, 0: none), on the host."""
        c = self._history[-1].cluster_count if self._history else 0
        if c == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return self._parent[:c].numpy().astype(np.int64), self._parent_age[:c].numpy().astype(np.int64)
