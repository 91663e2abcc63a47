"""One frame through detection: preprocess -> downsample -> cluster -> reduce, on one device.

Data stays on the device between the stages; the host receives the cluster table and, on request,
the clustered points. Each stage ends with one small host read (its output count), which is where
the per-stage timings are taken.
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
from liswarm.stages.downsample import VoxelDownsampler
from liswarm.stages.preprocess import Preprocessor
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
        timings_ms: wall time per stage [ms]: upload, preprocess, downsample, cluster, reduce.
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
        labels, cluster_count = self.cluster.run(pts, m, coordinate_bound=self._bound())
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
        return float(self.config.preprocess.max_range_m)
