"""One frame through detection: preprocess -> downsample -> cluster -> reduce, on one device.

Data stays on the device between the stages; the host receives the cluster table and, on request,
the clustered points. The stages are ordered once (`Detector._enqueue_stages`): each stage's
``enqueue`` takes its input's device count and returns a small record of device arrays (points
and count, voxel centroids, labels and cluster count, cluster rows) that the next stage reads.
That one order runs two ways, with identical results:

- `Detector.detect(frame)` (plain): enqueue plus a sync at each stage's end, where the stage's
  output count is read back (the per-stage timings), the next stage grown to it and its
  launches sized to it.
- The capturable path (the runtime's protocol, liswarm/runtime/work.py): `reserve(n)` grows the
  input buffers, `enqueue(points, reflectivity, offset_s, count)` launches every stage with the
  counts in device arrays and launches spanning the capacities (no host read, no allocation: one
  CUDA graph serves every frame up to the capacities), `collect(frame)` reads one summary (counts,
  ground plane) and the packed cluster rows. `detect_enqueued(frame)` runs that path directly.

Both end in `collect`'s one report builder (`DetectionReport.from_summary`).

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

from liswarm.capacity import grown_capacity
from liswarm.config import Config
from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.kernels import detect as kernels
from liswarm.stages._arrays import DevicePoints, head
from liswarm.stages.cluster import DBSCAN, ClusterLabels
from liswarm.stages.cluster_space import ClusterSpace
from liswarm.stages.downsample import VoxelDownsampler
from liswarm.stages.preprocess import REMOVED_REASONS, PreprocessOutputs, Preprocessor, ground_from_state
from liswarm.stages.reduce import ClusterReducer, ClusterRows, ClusterTable

__all__ = ["DetectionReport", "DetectionResult", "Detector"]


@dataclass(frozen=True)
class DetectionReport:
    """What detection did to one frame: counts per stage, removals and the ground plane.

    Attributes:
        input_points: points in the frame.
        preprocessed_points: points kept by preprocessing.
        downsampled_points: points clustered (voxels; the kept points without downsampling).
        cluster_count: DBSCAN clusters.
        removed: points removed per preprocessing reason (`REMOVED_REASONS`: reflectivity, range,
            outlier, ground, below_height).
        ground_plane: (unit normal [3] with z >= 0, d [m]) with n.p + d = height, or None.
        ground_inliers: points within the final plane's band (0 without a plane).
    """

    input_points: int
    preprocessed_points: int
    downsampled_points: int
    cluster_count: int
    removed: dict[str, int]
    ground_plane: tuple[tuple[float, float, float], float] | None
    ground_inliers: int

    @classmethod
    def from_summary(cls, summary: np.ndarray) -> DetectionReport:
        """The report of a frame summary read back (float64 [SUMMARY_WIDTH], kernels/detect.py SUMMARY_*)."""
        k = kernels
        removed = summary[k.SUMMARY_REMOVED : k.SUMMARY_REMOVED + len(REMOVED_REASONS)]
        plane, inliers = ground_from_state(summary[k.SUMMARY_GROUND : k.SUMMARY_GROUND + k.GROUND_WIDTH])
        return cls(
            input_points=int(summary[k.SUMMARY_INPUT]), preprocessed_points=int(summary[k.SUMMARY_KEPT]),
            downsampled_points=int(summary[k.SUMMARY_CLUSTERED]), cluster_count=int(summary[k.SUMMARY_CLUSTERS]),
            removed={reason: int(v) for reason, v in zip(REMOVED_REASONS, removed)},
            ground_plane=None if plane is None else (tuple(float(v) for v in plane[0]), float(plane[1])),
            ground_inliers=inliers,
        )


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
        report: the `DetectionReport` (counts per stage, removals, ground plane).
    """

    clusters: ClusterTable
    device_points: object
    device_reflectivity: object
    device_offset_s: object
    device_labels: object
    timings_ms: dict = field(default_factory=dict)
    report: DetectionReport | None = None

    @classmethod
    def from_arrays(cls, points, labels, *, reflectivity=None, offset_s=None, device=None) -> DetectionResult:
        """The detection of host arrays already clustered (e.g. a simulator's segmentation): the
        arrays are uploaded and reduced to a `ClusterTable` on ``device``.

        Args:
            points: positions [m], shape [M, 3].
            labels: int cluster label per point [M], 0..K-1, -1 = noise.
            reflectivity: [M] (None: NaN, no reflectivity); offset_s: point times [M] [s] (None: 0).
            device: Warp device; None = Warp's default.
        """
        wp = init_warp()
        points = np.asarray(points, np.float32).reshape(-1, 3)
        m = len(points)
        labels = np.asarray(labels).astype(np.int32, copy=False).reshape(-1)
        refl = np.full(m, np.nan, np.float32) if reflectivity is None else np.asarray(reflectivity, np.float32).ravel()
        offs = np.zeros(m, np.float32) if offset_s is None else np.asarray(offset_s, np.float32).ravel()
        if not len(labels) == len(refl) == len(offs) == m:
            raise InputError(f"detection: points has {m} rows, reflectivity {len(refl)}, offset_s {len(offs)}, "
                             f"labels {len(labels)}")
        k = int(labels.max(initial=-1)) + 1
        if labels.min(initial=0) < -1:
            raise InputError(f"detection: labels must be -1 (noise) or 0..K-1, got {int(labels.min())}")
        dev = resolve_device(device)
        up = lambda a, dtype: wp.array(a, dtype=dtype, device=dev)  # noqa: E731
        arrays = up(points, wp.vec3), up(refl, wp.float32), up(offs, wp.float32), up(labels, wp.int32)
        table = ClusterReducer(capacity=max(k, 1), device=dev).run(*arrays, m, k)
        return cls(table, *arrays)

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


@dataclass(frozen=True)
class _FrameStages:
    """The device records of the last enqueued frame, stage by stage."""

    input_count: object  # wp.array(int32) [1], what preprocessing worked on
    preprocessed: PreprocessOutputs
    clustered: DevicePoints  # the voxels, or the preprocessed points without downsampling
    labels: ClusterLabels
    rows: ClusterRows


class _CapacityLaunches:
    """Launch sizing of the capturable path: every stage spans its capacity and works on its input
    count clamped to it on the device (no host read; `Detector.collect` catches an overflow)."""

    def __init__(self, wp, device):
        self.wp, self.device = wp, device

    def fit(self, stage, count, clamped_out):
        """(count the stage works on, threads or None = its capacity)."""
        if clamped_out is not None:
            self.wp.launch(kernels.clamp_count, dim=1, inputs=[count, stage.capacity], outputs=[clamped_out],
                           device=self.device)
            count = clamped_out
        return count, None

    def lap(self, name: str):
        pass


class _CountedLaunches:
    """Launch sizing of the plain path: at each stage's end the device is synchronised, its output
    count read back, the next stage grown to it and its launches sized to it. The syncs are where
    the per-stage wall times are taken."""

    def __init__(self, wp, device):
        self.wp, self.device = wp, device
        self.timings: dict[str, float] = {}
        self._t = time.perf_counter()

    def fit(self, stage, count, clamped_out):
        n = int(count.numpy()[0])
        stage.reserve(n)  # never past the capacity: nothing to clamp
        return count, max(n, 1)  # threads past the count return (a count of 0 still launches)

    def lap(self, name: str):
        self.wp.synchronize_device(self.device)
        now = time.perf_counter()
        self.timings[name] = (now - self._t) * 1e3
        self._t = now


class Detector:
    """Runs the detection stages on frames, reusing every buffer.

    Also a capturable detector in the runtime's sense (`capturable`, `reserve`, `graph_key`,
    `enqueue`, `collect`; module docstring). Build one from a config with `from_config`.

    Args:
        preprocessor: the `Preprocessor` (its capacity sizes the input buffers).
        clusterer: the `DBSCAN` stage.
        downsampler: the `VoxelDownsampler`, or None to cluster the preprocessed points.
        space: the `ClusterSpace` DBSCAN runs in (default: metric).
        reducer: the `ClusterReducer` (default: capacity 1/16 of the preprocessor's).

    Every stage must live on the preprocessor's device.
    """

    def __init__(self, *, preprocessor: Preprocessor, clusterer: DBSCAN, downsampler: VoxelDownsampler | None = None,
                 space: ClusterSpace | None = None, reducer: ClusterReducer | None = None):
        self.wp = wp = init_warp()
        self.device = dev = preprocessor.device
        cap = preprocessor.capacity
        self.preprocess, self.downsample, self.cluster = preprocessor, downsampler, clusterer
        self.space = space or ClusterSpace("metric", capacity=cap, device=dev)
        self.reduce = reducer or ClusterReducer(capacity=max(cap // 16, 16), device=dev)
        stages = [s for s in (self.downsample, self.cluster, self.space, self.reduce) if s is not None]
        if any(str(wp.get_device(s.device)) != str(wp.get_device(dev)) for s in stages):
            raise InputError(f"detect: every stage must be on the preprocessor's device {dev}")
        self.kernels = kernels
        self.summary = wp.zeros(kernels.SUMMARY_WIDTH, dtype=wp.float64, device=dev)
        self.count_in = wp.zeros(1, dtype=wp.int32, device=dev)  # `upload`'s count
        # each stage's input count clamped to its capacity (the capturable path)
        self.input_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self.downsample_in = wp.zeros(1, dtype=wp.int32, device=dev)
        self.cluster_in = wp.zeros(1, dtype=wp.int32, device=dev)
        self._last: _FrameStages | None = None  # the last enqueued frame's records
        self._grown = False  # buffers reallocated outside `reserve` (clusters past capacity in `collect`)
        self.capacity = 0
        self._grow(cap)

    @classmethod
    def from_config(cls, config: Config, *, device=None, capacity: int = 1 << 16, pose=None) -> Detector:
        """The detector of a top `Config` (its preprocess, downsample and cluster sections).

        Args:
            config: the configuration.
            device: Warp device; None = Warp's default.
            capacity: points per frame the buffers hold before they grow.
            pose: sensor-to-world transform [4, 4] applied to the points before preprocessing
                (`Preprocessor`), or None: points already in the world frame.
        """
        cap = max(int(capacity), 1)
        cc = config.cluster
        clusterer = DBSCAN.from_config(cc, capacity=cap, device=device)
        preprocessor = Preprocessor.from_config(config.preprocess, capacity=cap, device=device, pose=pose)
        downsampler = None
        if config.downsample.enabled:
            downsampler = VoxelDownsampler.from_config(config.downsample, capacity=cap, device=device)
        # the coordinates DBSCAN runs in (metric, or angular: eps that grows with range)
        space = ClusterSpace.from_config(cc, capacity=cap, device=preprocessor.device)
        return cls(preprocessor=preprocessor, clusterer=clusterer, downsampler=downsampler, space=space)

    def _grow(self, capacity: int):
        wp, dev = self.wp, self.device
        self.capacity = capacity
        self.points_in = wp.zeros(capacity, dtype=wp.vec3, device=dev)
        self.refl_in = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.offset_in = wp.zeros(capacity, dtype=wp.float32, device=dev)

    def detect(self, frame: Frame) -> DetectionResult:
        """Finds the clusters of one frame: the stages enqueued, with a sync after each."""
        if not isinstance(frame, Frame):
            raise InputError(f"detect: expected a liswarm.Frame, got {type(frame).__name__}")
        launches = _CountedLaunches(self.wp, self.device)
        self.upload(frame)
        launches.lap("upload")
        self._last = self._enqueue_stages(self.points_in, self.refl_in, self.offset_in, self.count_in, launches)
        result = self._collect(frame)
        result.timings_ms = launches.timings
        return result

    def _bound(self) -> float:
        # preprocessing keeps nothing beyond max_range_m of the sensor: no need to measure |coordinate|
        return self.space.bound(self.preprocess.config.max_range_m + self.preprocess.offset_m)

    # ---- the capturable path (liswarm/runtime/work.py protocol) ------------------------------

    @property
    def capturable(self) -> bool:
        """Whether `enqueue` works for this config: DBSCAN's device-count path needs its
        sorted-cell search, i.e. max_range_m within 2^20 cells of eps (true for any sane config)."""
        return self.cluster.supports_device_count(self._bound())

    def reserve(self, point_count: int) -> bool:
        """Grows the input stage's buffers to hold a frame of ``point_count`` points (`grown_capacity`).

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
        downsample = None if self.downsample is None else self.downsample.capacity
        return ("detector", self.preprocess.capacity, downsample, self.cluster.capacity, self.reduce.capacity)

    def enqueue(self, points, reflectivity, offset_s, count):
        """Enqueues the whole detection of one frame: no host read, no allocation.

        Args:
            points: ``wp.array(vec3)`` [m]; reflectivity, offset_s: ``wp.array(float32)``; on this
                device, at least ``count`` rows (rows past it are ignored).
            count: ``wp.array(int32)`` [1], the frame's point count on the device; at most the
                capacity `reserve` was last called with (a larger count is clamped, and `collect`
                refuses the frame).
        """
        if not self.capturable:
            raise InputError(f"detect: enqueue needs cluster.eps_m ({self.cluster.eps} m) within 2^20 cells of "
                             f"preprocess.max_range_m ({self._bound()} m); use detect()")
        launches = _CapacityLaunches(self.wp, self.device)
        self._last = self._enqueue_stages(points, reflectivity, offset_s, count, launches)

    def collect(self, frame: Frame) -> DetectionResult:
        """The `DetectionResult` of the last enqueued frame: one summary read, one copy of the rows.

        Args:
            frame: the frame that was enqueued (its point count is checked against the device's).
        """
        t = time.perf_counter()
        result = self._collect(frame)
        result.timings_ms = {"collect": (time.perf_counter() - t) * 1e3}
        return result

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
            self._grow(grown_capacity(n, self.capacity))
        if n:
            self.points_in[:n].assign(frame.points)
            self.refl_in[:n].assign(frame.reflectivity)
            self.offset_in[:n].assign(frame.offset_s)
        self.count_in.fill_(n)
        return self.reserve(n) or grew

    # ---- the one stage order ------------------------------------------------------------------

    def _enqueue_stages(self, points, reflectivity, offset_s, count, launches) -> _FrameStages:
        """Enqueues every stage of one frame, sized by ``launches`` (`_CapacityLaunches` or
        `_CountedLaunches`), and the frame summary."""
        # denoise, ground, height gate
        input_count, dim = launches.fit(self.preprocess, count, self.input_count)
        preprocessed = self.preprocess.enqueue(points, reflectivity, offset_s, input_count, dim=dim)
        launches.lap("preprocess")
        return self._enqueue_after_preprocess(input_count, preprocessed, launches)

    def _enqueue_after_preprocess(self, input_count, preprocessed: PreprocessOutputs, launches) -> _FrameStages:
        """Downsample, cluster, reduce on the preprocessed points, then the frame summary."""
        wp, dev = self.wp, self.device
        clustered: DevicePoints = preprocessed
        if self.downsample is not None:
            # distance-aware voxel grid
            count, dim = launches.fit(self.downsample, preprocessed.count, self.downsample_in)
            clustered = self.downsample.enqueue(preprocessed.points, preprocessed.reflectivity, preprocessed.offset_s,
                                                count, dim=dim)
        launches.lap("downsample")
        # exact DBSCAN in its space; the mapping spans the launch: rows past the count are never read
        count, dim = launches.fit(self.cluster, clustered.count, self.cluster_in)
        self.space.reserve(self.cluster.capacity)  # grown with the cluster stage: a no-op in a capture
        threads = self.cluster.capacity if dim is None else dim
        coords = self.space.run(clustered.points, min(threads, clustered.points.shape[0]))
        labels = self.cluster.enqueue(coords, count, coordinate_bound=self._bound(), dim=dim)
        launches.lap("cluster")
        # per-cluster rows (clusters past the reducer's capacity are skipped: `collect` grows it)
        launches.fit(self.reduce, labels.cluster_count, None)
        rows = self.reduce.enqueue(clustered.points, clustered.reflectivity, clustered.offset_s, labels.labels, count,
                                   labels.cluster_count, dim=threads)
        launches.lap("reduce")
        # the counts (true, unclamped), removals and ground plane in one small array for one read
        wp.launch(kernels.write_detection_summary, dim=1,
                  inputs=[input_count, preprocessed.count, clustered.count, labels.cluster_count, preprocessed.removed,
                          preprocessed.ground],
                  outputs=[self.summary], device=dev)
        return _FrameStages(input_count, preprocessed, clustered, labels, rows)

    def _collect(self, frame: Frame) -> DetectionResult:
        """The one report builder: reads the summary, grows an overflowed stage and runs the frame's
        later stages again (nothing is truncated), then copies the cluster rows."""
        report = DetectionReport.from_summary(self.summary.numpy())
        if report.input_points != frame.point_count:
            raise RuntimeError(f"detect: collect got frame {frame.index} of {frame.point_count} points, "
                               f"the device worked on {report.input_points}")
        for _ in range(4):  # each stage grows at most once (to its need): three growths at most
            if not self._grow_overflowed_stage(report):
                break
            # grown: run this frame's later stages again (directly); the next `reserve` reports the
            # growth, so the graph is captured again for the next frame
            self._grown = True
            last = self._last
            self._last = self._enqueue_after_preprocess(last.input_count, last.preprocessed,
                                                        _CapacityLaunches(self.wp, self.device))
            report = DetectionReport.from_summary(self.summary.numpy())
        table = self.reduce.table(report.cluster_count)
        m, clustered = report.downsampled_points, self._last.clustered
        return DetectionResult(table, head(clustered.points, m), head(clustered.reflectivity, m),
                               head(clustered.offset_s, m), head(self._last.labels.labels, m), report=report)

    def _grow_overflowed_stage(self, report: DetectionReport) -> bool:
        """Grows the first stage whose true input count exceeded its capacity; False if none did."""
        kept, clustered, clusters = report.preprocessed_points, report.downsampled_points, report.cluster_count
        if self.downsample is not None and kept > self.downsample.capacity:
            return self.downsample.reserve(kept)
        if clustered > self.cluster.capacity:
            return self.cluster.reserve(clustered)
        if clusters > self.reduce.capacity:
            return self.reduce.reserve(clusters)
        return False
