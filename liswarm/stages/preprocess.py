"""Preprocessing: reflectivity band, range gate, radius outliers, RANSAC ground, height gate.

Everything per point runs in Warp kernels (kernels/preprocess.py). Host reads, by design small:
the RANSAC scores ([iterations] ints) to pick the best hypothesis, the inlier moments (10 float64)
for the least-squares refit (eigenvector of a 3x3 covariance on the host), and the kept count and
removed counts at the end.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from liswarm.config import PreprocessConfig
from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError
from liswarm.stages._arrays import head

__all__ = ["PreprocessResult", "Preprocessor", "fit_plane_from_moments"]

_REASONS = ("reflectivity", "range", "outlier", "ground", "below_height")


@dataclass
class PreprocessResult:
    """Kept points (device arrays, views into the preprocessor's buffers) and a report.

    Attributes:
        points: ``wp.array(vec3)`` [count] [m]; reflectivity, offset_s: ``wp.array(float32)`` [count].
        count: points kept (input order preserved).
        ground_plane: (unit normal [3] with z >= 0, d [m]) with n.p + d = height, or None.
        ground_inliers: points within the ground band of the final plane (0 without a plane).
        removed: points removed per reason: reflectivity, range, outlier, ground, below_height.
    """

    points: object
    reflectivity: object
    offset_s: object
    count: int
    ground_plane: tuple | None = None
    ground_inliers: int = 0
    removed: dict = field(default_factory=dict)


def fit_plane_from_moments(moments: np.ndarray, origin: np.ndarray):
    """Least-squares plane of the inliers from their centred moments.

    Args:
        moments: float64 [10]: count, sums x y z, sums xx xy xz yy yz zz (about ``origin``).
        origin: float64 [3], the point the moments are centred on [m].

    Returns:
        (normal [3] with z >= 0, d) or None when there are fewer than 3 inliers.
    """
    count = moments[0]
    if count < 3:
        return None
    mean = moments[1:4] / count
    xx, xy, xz, yy, yz, zz = moments[4:10] / count
    cov = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) - np.outer(mean, mean)
    _, vecs = np.linalg.eigh(cov)
    normal = vecs[:, 0]
    if normal[2] < 0:
        normal = -normal
    centroid = mean + origin
    return normal, float(-normal @ centroid)


class Preprocessor:
    """Denoising, ground removal and height gate for one frame at a time.

    Args:
        config: thresholds (see `PreprocessConfig`).
        capacity: points the buffers hold before they grow (x1.5 or to the frame size).
        device: Warp device; None = Warp's default.
    """

    def __init__(self, config: PreprocessConfig | None = None, *, capacity: int = 1 << 16, device=None):
        self.config = config or PreprocessConfig()
        _validate(self.config)
        self.wp = init_warp()
        from liswarm.kernels import preprocess as kernels

        self.kernels = kernels
        self.device = resolve_device(device)
        wp, dev = self.wp, self.device
        h = self.config.ground_iterations
        self.planes = wp.zeros(h, dtype=wp.vec4, device=dev)
        self.scores = wp.zeros(h + 1, dtype=wp.int32, device=dev)
        self.moments = wp.zeros(10, dtype=wp.float64, device=dev)
        self.removed = wp.zeros(len(_REASONS), dtype=wp.int32, device=dev)
        self.kept = wp.zeros(1, dtype=wp.int32, device=dev)
        self.grid = None
        self.capacity = 0
        self._frame = 0
        self._allocate(max(int(capacity), 1))

    def _allocate(self, capacity: int):
        wp, dev = self.wp, self.device
        self.capacity = capacity
        self.keep = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.keep2 = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.slot = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.points_out = wp.zeros(capacity, dtype=wp.vec3, device=dev)
        self.refl_out = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.offset_out = wp.zeros(capacity, dtype=wp.float32, device=dev)
        if self.config.outlier_min_neighbors > 0:
            side = min(max(int(round((2.0 * capacity) ** (1 / 3))), 8), 128)
            self.grid = wp.HashGrid(side, side, side, device=dev)
            self.grid.reserve(capacity)

    def run(self, points, reflectivity, offset_s, count: int) -> PreprocessResult:
        """Filters the first ``count`` points (``wp.array`` vec3 / float32 / float32 on this device)."""
        wp, k, dev, cfg = self.wp, self.kernels, self.device, self.config
        n = int(count)
        if n > self.capacity:
            self._allocate(max(n, int(self.capacity * 1.5) + 1))
        self.removed.zero_()
        if n == 0:
            empty = [head(a, 0) for a in (self.points_out, self.refl_out, self.offset_out)]
            return PreprocessResult(*empty, 0, None, 0, dict.fromkeys(_REASONS, 0))
        pts, refl, offs = points[:n], reflectivity[:n], offset_s[:n]
        keep, spare = self.keep, self.keep2
        wp.launch(k.mark_valid_points, dim=n,
                  inputs=[pts, refl, cfg.reflectivity_min, cfg.reflectivity_max, cfg.max_range_m],
                  outputs=[keep, self.removed], device=dev)
        if cfg.outlier_min_neighbors > 0:
            self.grid.build(pts, cfg.outlier_radius_m)
            wp.launch(k.mark_radius_outliers, dim=n,
                      inputs=[self.grid.id, pts, keep, cfg.outlier_radius_m, cfg.outlier_min_neighbors],
                      outputs=[spare, self.removed], device=dev)
            keep, spare = spare, keep
        plane, inliers = None, 0
        if cfg.ground_enabled:
            plane, inliers = self._fit_ground(pts, keep, n)
            if plane is not None:
                normal, d = plane
                wp.launch(k.mark_ground_and_low_points, dim=n,
                          inputs=[pts, keep, wp.vec4(*normal.astype(np.float32), np.float32(d)),
                                  cfg.ground_distance_m, cfg.height_min_m],
                          outputs=[spare, self.removed], device=dev)
                keep, spare = spare, keep
        wp.utils.array_scan(keep[:n], self.slot[:n], inclusive=False)
        wp.launch(k.compact_points, dim=n, inputs=[keep, self.slot, pts, refl, offs, n],
                  outputs=[self.points_out, self.refl_out, self.offset_out, self.kept], device=dev)
        kept = int(self.kept.numpy()[0])
        removed = dict(zip(_REASONS, (int(v) for v in self.removed.numpy())))
        self._frame += 1
        out = [head(a, kept) for a in (self.points_out, self.refl_out, self.offset_out)]
        return PreprocessResult(*out, kept, plane, inliers, removed)

    def _fit_ground(self, pts, keep, n: int):
        """RANSAC on the device, refit on the host; returns ((normal, d), inliers) or (None, 0)."""
        wp, k, dev, cfg = self.wp, self.kernels, self.device, self.config
        h = cfg.ground_iterations
        min_nz = math.cos(math.radians(cfg.ground_max_tilt_deg))
        # a new seed per frame, reproducible from the config seed
        seed = (cfg.seed * 1000003 + self._frame) % 2147483647
        wp.launch(k.sample_plane_hypotheses, dim=h, inputs=[pts, keep, n, seed, min_nz, cfg.ground_max_depth_m],
                  outputs=[self.planes], device=dev)
        stride = max(1, -(-n // max(cfg.ground_sample_points, 1)))
        sampled = -(-n // stride)
        chunk = 256
        self.scores.zero_()
        wp.launch(k.count_plane_inliers, dim=(h, -(-sampled // chunk)),
                  inputs=[pts, keep, self.planes, cfg.ground_distance_m, n, stride, chunk],
                  outputs=[self.scores], device=dev)
        scores = self.scores.numpy()
        kept_sampled = int(scores[h])
        scores = scores[:h]
        best = int(np.argmax(scores))
        if scores[best] < max(cfg.ground_min_inlier_fraction * kept_sampled, 3):
            return None, 0
        plane = self.planes.numpy()[best].astype(np.float64)
        normal, d = plane[:3], plane[3]
        inliers = 0
        for _ in range(2):  # refit on the inliers, twice: the second band is the refined plane's
            origin = -d * normal  # the plane's point closest to the sensor
            self.moments.zero_()
            wp.launch(k.accumulate_plane_inliers, dim=n,
                      inputs=[pts, keep, wp.vec4(*normal.astype(np.float32), np.float32(d)), cfg.ground_distance_m,
                              wp.vec3(*origin.astype(np.float32))],
                      outputs=[self.moments], device=dev)
            moments = self.moments.numpy()
            fit = fit_plane_from_moments(moments, origin.astype(np.float32).astype(np.float64))
            if fit is None:
                return None, 0
            normal, d = fit
            if not 0.0 < d <= cfg.ground_max_depth_m:
                return None, 0
            inliers = int(moments[0])
        return (normal, d), inliers


def _validate(cfg: PreprocessConfig):
    if not cfg.reflectivity_min <= cfg.reflectivity_max:
        raise InputError(
            f"preprocess.reflectivity_min: {cfg.reflectivity_min} above reflectivity_max {cfg.reflectivity_max}"
        )
    if not cfg.max_range_m > 0:
        raise InputError(f"preprocess.max_range_m: must be > 0, got {cfg.max_range_m}")
    if cfg.outlier_min_neighbors < 0 or (cfg.outlier_min_neighbors > 0 and not cfg.outlier_radius_m > 0):
        raise InputError(f"preprocess.outlier_min_neighbors/outlier_radius_m: need >= 0 and a radius > 0, got "
                         f"{cfg.outlier_min_neighbors} / {cfg.outlier_radius_m}")
    if cfg.ground_iterations < 1:
        raise InputError(f"preprocess.ground_iterations: must be >= 1, got {cfg.ground_iterations}")
    if not cfg.ground_distance_m > 0:
        raise InputError(f"preprocess.ground_distance_m: must be > 0, got {cfg.ground_distance_m}")
    if not cfg.ground_max_depth_m > 0:
        raise InputError(f"preprocess.ground_max_depth_m: must be > 0, got {cfg.ground_max_depth_m}")
    if not 0 <= cfg.ground_max_tilt_deg <= 90:
        raise InputError(f"preprocess.ground_max_tilt_deg: must be in [0, 90], got {cfg.ground_max_tilt_deg}")
