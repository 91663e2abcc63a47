"""Per-cluster reductions on the device: one `ClusterTable` row per DBSCAN cluster."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError

__all__ = ["ClusterReducer", "ClusterTable"]


@dataclass
class ClusterTable:
    """Cluster rows (host numpy arrays; C = cluster_count, row c = DBSCAN label c).

    Attributes:
        count: int32 [C] points per cluster.
        centroid: float32 [C, 3] mean position [m].
        bbox_min, bbox_max: float32 [C, 3] axis-aligned bounds [m].
        reflectivity_mean, reflectivity_max: float32 [C] over the points with a finite
            reflectivity; NaN where a cluster has none (formats without intensity).
        covariance: float32 [C, 3, 3] population covariance of the positions [m^2].
        range_m: float32 [C] distance of the centroid to the sensor origin [m].
        offset_first_s, offset_last_s, offset_mean_s: float32 [C] point times in the frame [s].
        cluster_count: C.
        device_arrays: the same quantities as Warp arrays on the device (for later stages);
            views into the reducer's buffers, valid until its next run.
    """

    count: np.ndarray
    centroid: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    reflectivity_mean: np.ndarray
    reflectivity_max: np.ndarray
    covariance: np.ndarray
    range_m: np.ndarray
    offset_first_s: np.ndarray
    offset_last_s: np.ndarray
    offset_mean_s: np.ndarray
    cluster_count: int = 0
    device_arrays: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def size_m(self) -> np.ndarray:
        """float32 [C, 3] bounding-box extents [m]."""
        return self.bbox_max - self.bbox_min

    @classmethod
    def empty(cls) -> ClusterTable:
        f = lambda *s: np.zeros((0, *s), dtype=np.float32)  # noqa: E731
        return cls(np.zeros(0, np.int32), f(3), f(3), f(3), f(), f(), f(3, 3), f(), f(), f(), f(), 0)


class ClusterReducer:
    """Counts, centroids, bounds, reflectivity, covariance and times per cluster, with atomics.

    Args:
        capacity: clusters the buffers hold before they grow (x1.5 or to the need).
        device: Warp device; None = Warp's default.
    """

    def __init__(self, *, capacity: int = 4096, device=None):
        self.wp = init_warp()
        from liswarm.kernels import reduce as kernels

        self.kernels = kernels
        self.device = resolve_device(device)
        self.capacity = 0
        self._allocate(max(int(capacity), 1))

    def _allocate(self, capacity: int):
        wp, dev = self.wp, self.device
        self.capacity = capacity
        z = lambda shape, dtype: wp.zeros(shape, dtype=dtype, device=dev)  # noqa: E731
        self.acc = {
            "count": z(capacity, wp.int32),
            "sum": z((capacity, 3), wp.float64),
            "bbox_min": z((capacity, 3), wp.float32),
            "bbox_max": z((capacity, 3), wp.float32),
            "refl_count": z(capacity, wp.int32),
            "refl_sum": z(capacity, wp.float64),
            "refl_max": z(capacity, wp.float32),
            "time_first": z(capacity, wp.float32),
            "time_last": z(capacity, wp.float32),
            "time_sum": z(capacity, wp.float64),
            "cov": z((capacity, 6), wp.float64),
        }
        self.out = {
            "centroid": z(capacity, wp.vec3),
            "range": z(capacity, wp.float32),
            "refl_mean": z(capacity, wp.float32),
            "time_mean": z(capacity, wp.float32),
            "covariance": z(capacity, wp.mat33),
        }

    def run(self, points, reflectivity, offset_s, labels, count: int, cluster_count: int) -> ClusterTable:
        """Reduces the first ``count`` points by label.

        Args:
            points: ``wp.array(dtype=wp.vec3)`` positions [m].
            reflectivity: ``wp.array(dtype=float32)`` (NaN = none).
            offset_s: ``wp.array(dtype=float32)`` point times [s].
            labels: ``wp.array(dtype=int32)`` DBSCAN labels in [-1, cluster_count).
            count: points to reduce; cluster_count: number of clusters.

        Returns:
            The `ClusterTable` (host copies made here, one device-to-host copy per column).
        """
        wp, k, dev = self.wp, self.kernels, self.device
        if cluster_count < 0 or count < 0:
            raise InputError(f"reduce: negative count {count} / cluster_count {cluster_count}")
        if cluster_count == 0:
            return ClusterTable.empty()
        if cluster_count > self.capacity:
            self._allocate(max(cluster_count, int(self.capacity * 1.5) + 1))
        a, o, c, n = self.acc, self.out, cluster_count, count
        acc = [a[name] for name in ("count", "sum", "bbox_min", "bbox_max", "refl_count", "refl_sum",
                                    "refl_max", "time_first", "time_last", "time_sum")]
        wp.launch(k.init_cluster_accumulators, dim=c, outputs=[*acc, a["cov"]], device=dev)
        if n > 0:
            data = [points[:n], reflectivity[:n], offset_s[:n], labels[:n]]
            wp.launch(k.accumulate_cluster_sums, dim=n, inputs=data, outputs=acc, device=dev)
            wp.launch(k.accumulate_cluster_covariance, dim=n, inputs=[points[:n], labels[:n], a["count"], a["sum"]],
                      outputs=[a["cov"]], device=dev)
        wp.launch(
            k.finish_cluster_table,
            dim=c,
            inputs=[a["count"], a["sum"], a["refl_count"], a["refl_sum"], a["time_sum"], a["cov"]],
            outputs=[o["centroid"], o["range"], o["refl_mean"], a["refl_max"], o["time_mean"], o["covariance"]],
            device=dev,
        )
        device_arrays = {
            "count": a["count"][:c], "centroid": o["centroid"][:c], "bbox_min": a["bbox_min"][:c],
            "bbox_max": a["bbox_max"][:c], "reflectivity_mean": o["refl_mean"][:c],
            "reflectivity_max": a["refl_max"][:c], "covariance": o["covariance"][:c], "range_m": o["range"][:c],
            "offset_first_s": a["time_first"][:c], "offset_last_s": a["time_last"][:c],
            "offset_mean_s": o["time_mean"][:c],
        }
        host = {name: arr.numpy().copy() for name, arr in device_arrays.items()}
        return ClusterTable(**host, cluster_count=c, device_arrays=device_arrays)
