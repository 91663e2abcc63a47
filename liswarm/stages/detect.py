"""One frame through detection: preprocess -> downsample -> cluster -> reduce, on one device.

Data stays on the device between the stages; the host receives the cluster table and, on request,
the clustered points. Two paths share every kernel and give identical results:

- `Detector.detect(frame)` (plain): each stage ends with one small host read (its output count),
  which is where the per-stage timings are taken; launches are sized to the counts.
- The capturable path (the runtime's protocol, liswarm/runtime/work.py): `reserve(n)` grows the
  input buffers, `enqueue(points, reflectivity, offset_s, count)` launches every stage with the
  counts in device arrays and launches spanning the capacities (no host read, no allocation: one
  CUDA graph serves every frame up to the capacities), `collect(frame)` reads one summary (counts,
  ground plane) and the packed cluster rows. `detect_enqueued(frame)` runs that path directly.

Each later stage (downsample, cluster, reduce) has its own capacity, sized by the counts it has
seen, since ground removal and voxels shrink a frame several times over and a graph's launches
span the capacities. Each stage works on its input count clamped to its capacity; `collect`
compares the true counts with the capacities, and on overflow grows the stage and runs the
frame's later stages again before reading the rows (nothing is truncated), and the next
`reserve` returns True so the graph is captured again.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from liswarm.config import Config
from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError
from liswarm.stages._arrays import head
from liswarm.frame import Frame
from liswarm.stages.cluster import DBSCAN
from liswarm.stages.cluster_space import ClusterSpace
from liswarm.stages.downsample import VoxelDownsampler
from liswarm.stages.preprocess import Preprocessor
from liswarm.stages.preprocess import ground_from_state
from liswarm.stages.reduce import ClusterReducer, ClusterTable

__all__ = ["DetectionResult", "Detector"]


@dataclass
class DetectionResult:
    """Clusters of one frame, and the downsampled points they were found in.

    Attributes:
        clusters: the `ClusterTable` (row c = label c).
        device_points, device_reflectivity, device_offset_s, device_labels: Warp arrays [M] of the
            clustered (preprocessed, downsampled) points; views into the detector's buffers, valid
            until its next `detect`.
        timings_ms: wall time per stage [ms]: upload, preprocess, downsample, cluster, reduce
            (`Detector.detect`); only ``collect`` for the capturable path.
        report: points removed per preprocessing step, ground plane, counts per stage.
    """

    clusters: ClusterTable
    device_points: object
    device_reflectivity: object
    device_offset_s: object
    device_labels: object
    timings_ms: dict = field(default_factory=dict)
    report: dict = field(default_factory=dict)

    @cached_property
    def points(self) -> np.ndarray:
        """float32 [M, 3] clustered points [m] (host copy, made on first use)."""
        return self.device_points.numpy().reshape(-1, 3)

    @cached_property
    def reflectivity(self) -> np.ndarray:
        """float32 [M] (NaN where the format has none)."""
        return self.device_reflectivity.numpy()

    @cached_property
    def offset_s(self) -> np.ndarray:
        """float32 [M] point times in the frame [s] (earliest of each voxel)."""
        return self.device_offset_s.numpy()

    @cached_property
    def labels(self) -> np.ndarray:
        """int32 [M] cluster label per point, -1 = noise."""
        return self.device_labels.numpy()

    @cached_property
    def _grouping(self):
        labels = self.labels
        order = np.argsort(labels, kind="stable")
        counts = np.bincount(labels[labels >= 0], minlength=self.clusters.cluster_count)
        noise = int((labels < 0).sum())
        starts = noise + np.concatenate([[0], np.cumsum(counts)])
        return order, starts

    def cluster_indices(self, c: int) -> np.ndarray:
        """Row indices into `points` of cluster ``c`` (ascending)."""
        if not 0 <= c < self.clusters.cluster_count:
            raise InputError(f"cluster_indices: cluster {c} outside [0, {self.clusters.cluster_count})")
        order, starts = self._grouping
        return order[starts[c] : starts[c + 1]]


class Detector:
    """Runs the detection stages on frames, reusing every buffer.

    Also a capturable detector in the runtime's sense (`capturable`, `reserve`, `graph_key`,
    `enqueue`, `collect`; module docstring).

    Args:
        config: the top `Config` (its preprocess, downsample and cluster sections are used).
        capacity: points per frame the buffers hold before they grow.
        device: Warp device; None = Warp's default.
    """

    def __init__(self, config: Config | None = None, *, capacity: int = 1 << 16, device=None):
        self.config = config or Config()
        self.wp = init_warp()
        self.device = resolve_device(device)
        cap, dev = max(int(capacity), 1), self.device
        cc = self.config.cluster
        try:
            self.cluster = DBSCAN(cc.eps_m, cc.min_points, capacity=cap, device=dev)
        except InputError as exc:
            raise InputError(f"cluster: {exc} (cluster.eps_m / cluster.min_points)") from None
        self.preprocess = Preprocessor(self.config.preprocess, capacity=cap, device=dev)
        self.downsample = VoxelDownsampler(self.config.downsample, capacity=cap, device=dev)
        self.reduce = ClusterReducer(capacity=max(cap // 16, 16), device=dev)
        # the coordinates DBSCAN runs in (metric, or angular: eps that grows with range)
        self.space = ClusterSpace(cc.space, reference_range_m=cc.reference_range_m, capacity=cap, device=dev)
        from liswarm.kernels import detect as kernels

        self.kernels = kernels
        self.summary = self.wp.zeros(kernels.SUMMARY_WIDTH, dtype=self.wp.float64, device=dev)
        self.count_in = self.wp.zeros(1, dtype=self.wp.int32, device=dev)  # `detect_enqueued`'s count
        # the later stages' input counts, clamped to their capacities
        self.downsample_in = self.wp.zeros(1, dtype=self.wp.int32, device=dev)
        self.cluster_in = self.wp.zeros(1, dtype=self.wp.int32, device=dev)
        self.input_count = self.wp.zeros(1, dtype=self.wp.int32, device=dev)  # the frame's, clamped
        self._grown = False  # buffers reallocated outside `reserve` (clusters past capacity in `collect`)
        self.capacity = 0
        self._grow(cap)

    def _grow(self, capacity: int):
        wp, dev = self.wp, self.device
        self.capacity = capacity
        self.points_in = wp.zeros(capacity, dtype=wp.vec3, device=dev)
        self.refl_in = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.offset_in = wp.zeros(capacity, dtype=wp.float32, device=dev)

    def detect(self, frame: Frame) -> DetectionResult:
        """Finds the clusters of one frame."""
        if not isinstance(frame, Frame):
            raise InputError(f"detect: expected a liswarm.Frame, got {type(frame).__name__}")
        wp = self.wp
        n = frame.point_count
        if n > self.capacity:
            self._grow(max(n, int(self.capacity * 1.5) + 1))
        timings = {}
        t = time.perf_counter()

        def lap(name):
            nonlocal t
            now = time.perf_counter()
            timings[name] = (now - t) * 1e3
            t = now

        # upload into the preallocated device buffers
        if n:
            self.points_in[:n].assign(frame.points)
            self.refl_in[:n].assign(frame.reflectivity)
            self.offset_in[:n].assign(frame.offset_s)
            wp.synchronize_device(self.device)
        lap("upload")
        # denoise, ground, height gate
        pre = self.preprocess.run(self.points_in, self.refl_in, self.offset_in, n)
        lap("preprocess")
        # distance-aware voxel grid
        if self.config.downsample.enabled:
            vox = self.downsample.run(pre.points, pre.reflectivity, pre.offset_s, pre.count)
            pts, refl, offs, m = vox.points, vox.reflectivity, vox.offset_s, vox.voxel_count
        else:
            pts, refl, offs, m = pre.points, pre.reflectivity, pre.offset_s, pre.count
        lap("downsample")
        # exact DBSCAN
        labels, cluster_count = self.cluster.run(self.space.run(pts, m), m, coordinate_bound=self._bound())
        lap("cluster")
        # per-cluster rows
        table = self.reduce.run(pts, refl, offs, labels, m, cluster_count)
        lap("reduce")
        report = {
            "input_points": n,
            "preprocessed_points": pre.count,
            "downsampled_points": m,
            "clusters": cluster_count,
            "removed": pre.removed,
            "ground_plane": None if pre.ground_plane is None else
            ([float(v) for v in pre.ground_plane[0]], float(pre.ground_plane[1])),
            "ground_inliers": pre.ground_inliers,
        }
        return DetectionResult(table, head(pts, m), head(refl, m), head(offs, m), labels, timings, report)

    def _bound(self) -> float:
        # preprocessing keeps nothing beyond max_range_m: no need to measure |coordinate|
        return self.space.bound(self.config.preprocess.max_range_m)

    # ---- the capturable path (liswarm/runtime/work.py protocol) ------------------------------

    @property
    def capturable(self) -> bool:
        """Whether `enqueue` works for this config: DBSCAN's device-count path needs its
        sorted-cell search, i.e. max_range_m within 2^20 cells of eps (true for any sane config)."""
        return self.cluster.supports_device_count(self._bound())

    def reserve(self, point_count: int) -> bool:
        """Grows the input stage's buffers to hold a frame of ``point_count`` points (x1.5 at least).

        The later stages (downsample, cluster, reduce) keep capacities of their own, sized by the
        counts they have seen (ground removal and voxels shrink a frame a lot): a frame whose
        count outgrows one is caught in `collect`, which grows it and runs the frame's later
        stages again.

        Returns:
            True if any buffer was reallocated since the last call (then `graph_key` changed and a
            captured graph of `enqueue` must be captured again).
        """
        grew = self.preprocess.reserve(int(point_count))
        grown, self._grown = grew or self._grown, False
        return grown

    def graph_key(self) -> tuple:
        """What a captured `enqueue` depends on: the capacities (a reallocation always raises one)."""
        return ("detector", self.preprocess.capacity, self.downsample.capacity, self.cluster.capacity,
                self.reduce.capacity)

    def enqueue(self, points, reflectivity, offset_s, count):
        """Enqueues the whole detection of one frame: no host read, no allocation.

        Args:
            points: ``wp.array(vec3)`` [m]; reflectivity, offset_s: ``wp.array(float32)``; on this
                device, at least ``count`` rows (rows past it are ignored).
            count: ``wp.array(int32)`` [1], the frame's point count on the device; at most the
                capacity `reserve` was last called with.
        """
        if not self.capturable:
            raise InputError(f"detect: enqueue needs cluster.eps_m ({self.config.cluster.eps_m} m) within 2^20 "
                             f"cells of preprocess.max_range_m ({self._bound()} m); use detect()")
        pre = self.preprocess
        # a count past the capacity (no `reserve`) is clamped, and `collect` refuses the frame
        self.wp.launch(self.kernels.clamp_count, dim=1, inputs=[count, pre.capacity], outputs=[self.input_count],
                       device=self.device)
        pre.enqueue(points, reflectivity, offset_s, self.input_count)
        self._enqueue_after_preprocess()
        self._enqueue_summary()

    def collect(self, frame: Frame) -> DetectionResult:
        """The `DetectionResult` of the last enqueued frame: one summary read, one copy of the rows.

        Args:
            frame: the frame that was enqueued (its point count is checked against the device's).
        """
        t = time.perf_counter()
        k = self.kernels
        s = self.summary.numpy()
        n, kept, m, clusters = (int(s[k.SUMMARY_INPUT + i]) for i in range(4))
        if n != frame.point_count:
            raise RuntimeError(f"detect: collect got frame {frame.index} of {frame.point_count} points, "
                               f"the device worked on {n}")
        for _ in range(4):  # each stage grows at most once (to its need): three growths at most
            if not self._grow_overflowed_stage(kept, m, clusters):
                break
            # grown: run this frame's later stages again (directly); the next `reserve` reports the
            # growth, so the graph is captured again for the next frame
            self._grown = True
            self._enqueue_after_preprocess()
            self._enqueue_summary()
            s = self.summary.numpy()
            n, kept, m, clusters = (int(s[k.SUMMARY_INPUT + i]) for i in range(4))
        table = self.reduce.table(clusters)
        removed = dict(zip(("reflectivity", "range", "outlier", "ground", "below_height"),
                           (int(v) for v in s[k.SUMMARY_REMOVED:k.SUMMARY_REMOVED + 5])))
        plane, inliers = ground_from_state(s[k.SUMMARY_GROUND:k.SUMMARY_GROUND + 8])
        report = {
            "input_points": n,
            "preprocessed_points": kept,
            "downsampled_points": m,
            "clusters": clusters,
            "removed": removed,
            "ground_plane": None if plane is None else ([float(v) for v in plane[0]], float(plane[1])),
            "ground_inliers": inliers,
        }
        pts, refl, offs, _ = self._clustered()
        timings = {"collect": (time.perf_counter() - t) * 1e3}
        return DetectionResult(table, head(pts, m), head(refl, m), head(offs, m), head(self.cluster.labels, m),
                               timings, report)

    def detect_enqueued(self, frame: Frame) -> DetectionResult:
        """`detect` through the capturable path run directly (upload, reserve, enqueue, collect):
        what the runtime captures in a CUDA graph, here launched plainly. Same result as `detect`."""
        if not isinstance(frame, Frame):
            raise InputError(f"detect: expected a liswarm.Frame, got {type(frame).__name__}")
        self.upload(frame)
        self.enqueue(self.points_in, self.refl_in, self.offset_in, self.count_in)
        return self.collect(frame)

    def upload(self, frame: Frame) -> bool:
        """Copies ``frame`` into the detector's input buffers and count, and reserves for it.

        Returns:
            True if a buffer was reallocated (a captured `enqueue` of these inputs is stale).
        """
        n = frame.point_count
        grew = n > self.capacity
        if grew:
            self._grow(max(n, int(self.capacity * 1.5) + 1))
        if n:
            self.points_in[:n].assign(frame.points)
            self.refl_in[:n].assign(frame.reflectivity)
            self.offset_in[:n].assign(frame.offset_s)
        self.count_in.fill_(n)
        return self.reserve(n) or grew

    def _clustered(self):
        """The arrays DBSCAN clusters (capacity-long) and their (true) count on the device."""
        pre = self.preprocess
        if self.config.downsample.enabled:
            ds = self.downsample
            return ds.centroid, ds.reflectivity, ds.offset_s, ds.voxel_count
        return pre.points_out, pre.refl_out, pre.offset_out, pre.kept

    def _enqueue_after_preprocess(self):
        """Downsample, cluster, reduce on the preprocessor's output, each on its count clamped to its
        capacity (`collect` checks the true counts afterwards)."""
        wp, dev, k, pre = self.wp, self.device, self.kernels, self.preprocess
        if self.config.downsample.enabled:
            ds = self.downsample
            wp.launch(k.clamp_count, dim=1, inputs=[pre.kept, ds.capacity], outputs=[self.downsample_in], device=dev)
            ds.enqueue(pre.points_out, pre.refl_out, pre.offset_out, self.downsample_in)
        pts, refl, offs, m = self._clustered()
        wp.launch(k.clamp_count, dim=1, inputs=[m, self.cluster.capacity], outputs=[self.cluster_in], device=dev)
        # the mapping spans the cluster capacity: rows past the count are never read
        span = min(self.cluster.capacity, pts.shape[0])
        self.space.reserve(span)
        coords = self.space.run(pts, span)
        self.cluster.enqueue(coords, self.cluster_in, coordinate_bound=self._bound())
        self.reduce.enqueue(pts, refl, offs, self.cluster.labels, self.cluster_in, self.cluster.cluster_count,
                            dim=self.cluster.capacity)

    def _enqueue_summary(self):
        pre = self.preprocess
        self.wp.launch(self.kernels.write_detection_summary, dim=1,
                       inputs=[self.input_count, pre.kept, self._clustered()[3], self.cluster.cluster_count, pre.removed,
                               pre.ground],
                       outputs=[self.summary], device=self.device)

    def _grow_overflowed_stage(self, kept: int, clustered: int, clusters: int) -> bool:
        """Grows the first stage whose true input count exceeded its capacity; False if none did."""
        if self.config.downsample.enabled and kept > self.downsample.capacity:
            return self.downsample.reserve(kept)
        if clustered > self.cluster.capacity:
            return self.cluster.reserve(clustered)
        if clusters > self.reduce.capacity:
            return self.reduce.reserve(clusters)
        return False