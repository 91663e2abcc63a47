"""Preprocessing: reflectivity band, range gate, radius outliers, RANSAC ground, height gate.

Everything runs in Warp kernels (kernels/preprocess.py), the RANSAC too: hypotheses, scores, the
best pick and the least-squares refit (smallest eigenvector of the inliers' 3x3 covariance, Jacobi
in float64, one thread) never leave the device. `Preprocessor.enqueue` takes the point count as a
device array and spans the capacity (capturable in a CUDA graph); `Preprocessor.run` is the plain
path, which reads back the kept count, removed counts and the plane at the end.

With a sensor pose (``pose``: the sensor-to-world transform of `liswarm.config.SensorConfig`) the
points are levelled into the world frame on the device (kernels/transform.py) right after the
range gate (range is the distance to the sensor, measured in its own frame): a sensor pitched up
12° then sees a level ground, within the ``ground_max_tilt_deg`` that the RANSAC accepts.
`fit_plane_from_moments` is the host (numpy) version of the refit, kept as a reference.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from liswarm.capacity import grown_capacity
from liswarm.config import PreprocessConfig
from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError
from liswarm.kernels import preprocess as kernels
from liswarm.kernels import transform as transform_kernels
from liswarm.stages._arrays import DevicePoints, head

__all__ = ["REMOVED_REASONS", "PreprocessOutputs", "PreprocessResult", "Preprocessor", "fit_plane_from_moments",
           "ground_from_state"]

# the removed-count slots' names, in slot order (kernels/preprocess.py REMOVED_*)
REMOVED_REASONS = ("reflectivity", "range", "outlier", "ground", "below_height")
assert len(REMOVED_REASONS) == kernels.REMOVED_WIDTH
# threads summing the inlier moments, whatever the frame size: ~50 points each at 1.5M points
# (64x fewer same-address float64 atomics), and a summation order fixed by the count alone
_MOMENT_THREADS = 32768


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


@dataclass(frozen=True)
class PreprocessOutputs(DevicePoints):
    """What `Preprocessor.enqueue` leaves on the device: the kept points (input order) and their
    count, plus ``removed`` (``wp.array(int32)`` [REMOVED_WIDTH], per `REMOVED_REASONS`) and
    ``ground`` (``wp.array(float64)`` [GROUND_WIDTH], the plane state: `ground_from_state`)."""

    removed: object = None
    ground: object = None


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
        capacity: points the buffers hold before they grow (`liswarm.capacity.grown_capacity`).
        device: Warp device; None = Warp's default.
        pose: sensor-to-world transform [4, 4] (rotation and the sensor's position [m]) that levels
            the points before the later passes, or None (points taken as in the world frame already).
        **settings: thresholds, the fields of `PreprocessConfig` by name (its defaults otherwise).
    """

    def __init__(self, *, capacity: int = 1 << 16, device=None, pose=None, **settings):
        try:
            self.config = PreprocessConfig(**settings)
        except TypeError as exc:
            raise InputError(f"preprocess: {exc}") from None
        _validate(self.config)
        self.pose = _checked_pose(pose)
        self.wp = init_warp()
        self.kernels = kernels
        self.device = resolve_device(device)
        wp, dev = self.wp, self.device
        h = self.config.ground_iterations
        self.planes = wp.zeros(h, dtype=wp.vec4, device=dev)
        self.scores = wp.zeros(h + 1, dtype=wp.int32, device=dev)
        self.moments = wp.zeros(10, dtype=wp.float64, device=dev)
        self.ground = wp.zeros(kernels.GROUND_WIDTH, dtype=wp.float64, device=dev)  # plane state, kernels GROUND_*
        self.removed = wp.zeros(kernels.REMOVED_WIDTH, dtype=wp.int32, device=dev)
        self.kept = wp.zeros(1, dtype=wp.int32, device=dev)
        self.point_count = wp.zeros(1, dtype=wp.int32, device=dev)  # `run`'s host count, on the device
        self.frame = wp.zeros(1, dtype=wp.int32, device=dev)  # non-empty frames so far (RANSAC seed)
        self.grid = None
        self.capacity = 0
        self._allocate(max(int(capacity), 1))

    @classmethod
    def from_config(cls, config: PreprocessConfig, *, capacity: int = 1 << 16, device=None,
                    pose=None) -> Preprocessor:
        """The stage of a `PreprocessConfig` section (``pose``: see the class)."""
        return cls(capacity=capacity, device=device, pose=pose, **asdict(config))

    @property
    def offset_m(self) -> float:
        """How far the levelled points' origin lies from the sensor [m] (0 without a pose): a
        coordinate bound of max_range_m around the sensor is this much wider about the origin."""
        return 0.0 if self.pose is None else float(np.linalg.norm(self.pose[:3, 3]))

    def _allocate(self, capacity: int):
        wp, dev = self.wp, self.device
        self.capacity = capacity
        self.keep = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.keep2 = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.slot = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.points_out = wp.zeros(capacity, dtype=wp.vec3, device=dev)
        self.refl_out = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.offset_out = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.levelled = wp.zeros(capacity, dtype=wp.vec3, device=dev) if self.pose is not None else None
        if self.config.outlier_min_neighbors > 0:
            side = min(max(int(round((2.0 * capacity) ** (1 / 3))), 8), 128)
            self.grid = wp.HashGrid(side, side, side, device=dev)
            self.grid.reserve(capacity)  # before any graph capture: build must not reallocate

    def reserve(self, count: int) -> bool:
        """Grows the buffers to hold ``count`` points (`grown_capacity`); True if they were reallocated."""
        if count <= self.capacity:
            return False
        self._allocate(grown_capacity(count, self.capacity))
        return True

    def run(self, points, reflectivity, offset_s, count: int) -> PreprocessResult:
        """Filters the first ``count`` points (``wp.array`` vec3 / float32 / float32 on this device)."""
        n = int(count)
        self.reserve(n)
        if n == 0:
            self.removed.zero_()
            empty = [head(a, 0) for a in (self.points_out, self.refl_out, self.offset_out)]
            return PreprocessResult(*empty, 0, None, 0, dict.fromkeys(REMOVED_REASONS, 0))
        self.point_count.fill_(n)
        self.enqueue(points, reflectivity, offset_s, self.point_count, dim=n)
        kept = int(self.kept.numpy()[0])
        removed = dict(zip(REMOVED_REASONS, (int(v) for v in self.removed.numpy())))
        plane, inliers = ground_from_state(self.ground.numpy())
        out = [head(a, kept) for a in (self.points_out, self.refl_out, self.offset_out)]
        return PreprocessResult(*out, kept, plane, inliers, removed)

    def enqueue(self, points, reflectivity, offset_s, count, *, dim: int | None = None) -> PreprocessOutputs:
        """Enqueues the whole stage with no host read and no allocation (call `reserve` first).

        Args:
            points, reflectivity, offset_s: ``wp.array`` vec3 / float32 / float32, at least ``count`` rows.
            count: ``wp.array(int32)`` [1], the frame's point count on the device.
            dim: threads per point launch, count <= dim <= capacity; None = the capacity (one CUDA
                graph serves every frame size up to it).

        Returns:
            `PreprocessOutputs`: views of this stage's buffers, capacity-long, valid until its next run.
        """
        wp, k, dev, cfg = self.wp, self.kernels, self.device, self.config
        dim = self.capacity if dim is None else int(dim)
        keep, spare = self.keep, self.keep2
        self.removed.zero_()
        wp.launch(k.mark_valid_points, dim=dim,
                  inputs=[points, reflectivity, cfg.reflectivity_min, cfg.reflectivity_max, cfg.max_range_m, count],
                  outputs=[keep, self.removed], device=dev)
        if self.pose is not None:
            # into the world frame: every later pass (outliers, ground, height, clusters) works there
            wp.launch(transform_kernels.transform_points, dim=dim,
                      inputs=[points, count, wp.mat33(*self.pose[:3, :3].ravel()), wp.vec3(*self.pose[:3, 3])],
                      outputs=[self.levelled], device=dev)
            points = self.levelled
        if cfg.outlier_min_neighbors > 0:
            # rows past the count are in the grid too but never kept, so never counted
            self.grid.build(points[: min(dim, points.shape[0])], cfg.outlier_radius_m)
            wp.launch(k.mark_radius_outliers, dim=dim,
                      inputs=[self.grid.id, points, keep, cfg.outlier_radius_m, cfg.outlier_min_neighbors],
                      outputs=[spare, self.removed], device=dev)
            keep, spare = spare, keep
        if cfg.ground_enabled:
            self._fit_ground(points, keep, count, dim)
            wp.launch(k.mark_ground_and_low_points, dim=dim,
                      inputs=[points, keep, self.ground, cfg.ground_distance_m, cfg.height_min_m],
                      outputs=[spare, self.removed], device=dev)
            keep, spare = spare, keep
        else:
            self.ground.zero_()
        wp.utils.array_scan(keep[:dim], self.slot[:dim], inclusive=False)
        wp.launch(k.compact_points, dim=dim, inputs=[keep, self.slot, points, reflectivity, offset_s, count],
                  outputs=[self.points_out, self.refl_out, self.offset_out, self.kept], device=dev)
        wp.launch(k.advance_frame_counter, dim=1, inputs=[count], outputs=[self.frame], device=dev)
        return PreprocessOutputs(self.points_out, self.refl_out, self.offset_out, self.kept, self.removed, self.ground)

    def _fit_ground(self, pts, keep, count, dim: int):
        """RANSAC on the device: hypotheses, scores, best pick, two refits; the plane stays in ``ground``."""
        wp, k, dev, cfg = self.wp, self.kernels, self.device, self.config
        h = cfg.ground_iterations
        min_nz = math.cos(math.radians(cfg.ground_max_tilt_deg))
        # a new seed per frame (the device frame counter), reproducible from the config seed
        seed_base = (cfg.seed * 1000003) % 2147483647
        wp.launch(k.sample_plane_hypotheses, dim=h,
                  inputs=[pts, keep, count, seed_base, self.frame, min_nz, cfg.ground_max_depth_m],
                  outputs=[self.planes], device=dev)
        # stride = ceil(n / S) samples at most S points: chunks for min(S, dim) cover every count <= dim
        sample = max(cfg.ground_sample_points, 1)
        chunk = 256
        self.scores.zero_()
        wp.launch(k.count_plane_inliers, dim=(h, -(-min(sample, dim) // chunk)),
                  inputs=[pts, keep, self.planes, cfg.ground_distance_m, count, sample, chunk],
                  outputs=[self.scores], device=dev)
        wp.launch(k.pick_plane_hypothesis, dim=1,
                  inputs=[self.planes, self.scores, count, cfg.ground_min_inlier_fraction],
                  outputs=[self.ground], device=dev)
        for _ in range(2):  # refit on the inliers, twice: the second band is the refined plane's
            self.moments.zero_()
            wp.launch(k.accumulate_plane_inliers, dim=_MOMENT_THREADS,
                      inputs=[pts, keep, self.ground, cfg.ground_distance_m, count, _MOMENT_THREADS],
                      outputs=[self.moments], device=dev)
            wp.launch(k.fit_ground_plane, dim=1, inputs=[self.moments, cfg.ground_max_depth_m],
                      outputs=[self.ground], device=dev)


def ground_from_state(state: np.ndarray):
    """((normal [3] float64, d) or None, inliers) from the float64 [GROUND_WIDTH] ground state read back."""
    if state[kernels.GROUND_VALID] == 0.0:
        return None, 0
    normal = np.array(state[kernels.GROUND_NX : kernels.GROUND_NX + 3], dtype=np.float64)
    return (normal, float(state[kernels.GROUND_D])), int(state[kernels.GROUND_INLIERS])


def _checked_pose(pose):
    """A sensor-to-world transform as float64 [4, 4], or None."""
    if pose is None:
        return None
    m = np.asarray(pose, np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise InputError(f"preprocess.pose: expected a finite 4x4 transform, got shape {list(m.shape)}")
    r = m[:3, :3]
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
        raise InputError("preprocess.pose: its 3x3 part is not a rotation")
    return m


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
