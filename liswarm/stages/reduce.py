"""Per-cluster reductions on the device: one `ClusterTable` row per DBSCAN cluster.

`ClusterReducer.run` takes host counts (the plain path); `enqueue` takes the point and cluster
counts as device arrays and spans the capacities (capturable in a CUDA graph). Both pack the rows
into one float64 table, so the host gets the whole `ClusterTable` in one copy (`table`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from liswarm.capacity import grown_capacity
from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError
from liswarm.kernels import reduce as kernels

__all__ = ["ClusterReducer", "ClusterRows", "ClusterTable", "table_from_rows"]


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


@dataclass(frozen=True)
class ClusterRows:
    """What `ClusterReducer.enqueue` leaves on the device: ``rows`` (``wp.array2d(float64)``
    [capacity, ROW_WIDTH], packed as kernels/reduce.py ROW_* says) and ``cluster_count``
    (``wp.array(int32)`` [1], the rows of this frame; rows past the capacity were skipped)."""

    rows: object
    cluster_count: object


class ClusterReducer:
    """Counts, centroids, bounds, reflectivity, covariance and times per cluster, with atomics.

    Args:
        capacity: clusters the buffers hold before they grow (`liswarm.capacity.grown_capacity`).
        device: Warp device; None = Warp's default.
    """

    def __init__(self, *, capacity: int = 4096, device=None):
        self.wp = init_warp()
        self.kernels = kernels
        self.device = resolve_device(device)
        self.capacity = 0
        wp, dev = self.wp, self.device
        # `run`'s host counts, on the device
        self.point_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self.cluster_count = wp.zeros(1, dtype=wp.int32, device=dev)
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
        self.rows = z((capacity, self.kernels.ROW_WIDTH), wp.float64)

    def reserve(self, cluster_count: int) -> bool:
        """Grows the buffers to hold ``cluster_count`` clusters (`grown_capacity`); True if reallocated."""
        if cluster_count <= self.capacity:
            return False
        self._allocate(grown_capacity(cluster_count, self.capacity))
        return True

    def run(self, points, reflectivity, offset_s, labels, count: int, cluster_count: int) -> ClusterTable:
        """Reduces the first ``count`` points by label.

        Args:
            points: ``wp.array(dtype=wp.vec3)`` positions [m].
            reflectivity: ``wp.array(dtype=float32)`` (NaN = none).
            offset_s: ``wp.array(dtype=float32)`` point times [s].
            labels: ``wp.array(dtype=int32)`` DBSCAN labels in [-1, cluster_count).
            count: points to reduce; cluster_count: number of clusters.

        Returns:
            The `ClusterTable` (host copy made here: one device-to-host copy of the packed rows).
        """
        if cluster_count < 0 or count < 0:
            raise InputError(f"reduce: negative count {count} / cluster_count {cluster_count}")
        if cluster_count == 0:
            return ClusterTable.empty()
        self.reserve(cluster_count)
        self.point_count.fill_(count)
        self.cluster_count.fill_(cluster_count)
        self.enqueue(points, reflectivity, offset_s, labels, self.point_count, self.cluster_count, dim=count)
        return self.table(cluster_count)

    def enqueue(self, points, reflectivity, offset_s, labels, count, cluster_count, *, dim: int) -> ClusterRows:
        """Enqueues the reductions with both counts on the device: no host read, no allocation.

        Clusters past the capacity are skipped (the caller compares ``cluster_count`` with
        ``capacity`` after the work, grows and enqueues again: never truncated silently).

        Args:
            points, reflectivity, offset_s, labels: ``wp.array`` vec3 / float32 / float32 / int32.
            count: ``wp.array(int32)`` [1] points on the device; cluster_count: the same for clusters.
            dim: threads per point launch, count <= dim (cluster launches span the capacity).
        """
        wp, k, dev = self.wp, self.kernels, self.device
        a, o, c = self.acc, self.out, self.capacity
        acc = [a[name] for name in ("count", "sum", "bbox_min", "bbox_max", "refl_count", "refl_sum",
                                    "refl_max", "time_first", "time_last", "time_sum")]
        wp.launch(k.init_cluster_accumulators, dim=c, inputs=[cluster_count], outputs=[*acc, a["cov"]], device=dev)
        if dim > 0:
            wp.launch(k.accumulate_cluster_sums, dim=dim, inputs=[points, reflectivity, offset_s, labels, count],
                      outputs=acc, device=dev)
            wp.launch(k.accumulate_cluster_covariance, dim=dim, inputs=[points, labels, count, a["count"], a["sum"]],
                      outputs=[a["cov"]], device=dev)
        wp.launch(
            k.finish_cluster_table,
            dim=c,
            inputs=[cluster_count, a["count"], a["bbox_min"], a["bbox_max"], a["time_first"], a["time_last"],
                    a["sum"], a["refl_count"], a["refl_sum"], a["time_sum"], a["cov"]],
            outputs=[o["centroid"], o["range"], o["refl_mean"], a["refl_max"], o["time_mean"], o["covariance"],
                     self.rows],
            device=dev,
        )
        return ClusterRows(self.rows, cluster_count)

    def table(self, cluster_count: int) -> ClusterTable:
        """The `ClusterTable` of the last launch's first ``cluster_count`` rows (<= capacity):
        one device-to-host copy."""
        c = int(cluster_count)
        if c == 0:
            return ClusterTable.empty()
        if c > self.capacity:
            raise InputError(f"reduce: cluster_count {c} above the capacity {self.capacity} (reserve first)")
        a, o = self.acc, self.out
        device_arrays = {
            "count": a["count"][:c], "centroid": o["centroid"][:c], "bbox_min": a["bbox_min"][:c],
            "bbox_max": a["bbox_max"][:c], "reflectivity_mean": o["refl_mean"][:c],
            "reflectivity_max": a["refl_max"][:c], "covariance": o["covariance"][:c], "range_m": o["range"][:c],
            "offset_first_s": a["time_first"][:c], "offset_last_s": a["time_last"][:c],
            "offset_mean_s": o["time_mean"][:c],
        }
        return table_from_rows(self.rows[:c].numpy(), device_arrays)


def table_from_rows(rows: np.ndarray, device_arrays: dict | None = None) -> ClusterTable:
    """A `ClusterTable` from packed float64 rows [C, ROW_WIDTH] (layout: kernels/reduce.py ROW_*)."""
    col = lambda first, width=1: rows[:, first : first + width].astype(np.float32)  # noqa: E731 - exact: float32 values
    one = lambda column: rows[:, column].astype(np.float32)  # noqa: E731
    return ClusterTable(
        count=rows[:, kernels.ROW_COUNT].astype(np.int32), centroid=col(kernels.ROW_CENTROID, 3),
        bbox_min=col(kernels.ROW_BBOX_MIN, 3), bbox_max=col(kernels.ROW_BBOX_MAX, 3),
        reflectivity_mean=one(kernels.ROW_REFLECTIVITY_MEAN), reflectivity_max=one(kernels.ROW_REFLECTIVITY_MAX),
        covariance=col(kernels.ROW_COVARIANCE, 9).reshape(-1, 3, 3), range_m=one(kernels.ROW_RANGE),
        offset_first_s=one(kernels.ROW_OFFSET_FIRST), offset_last_s=one(kernels.ROW_OFFSET_LAST),
        offset_mean_s=one(kernels.ROW_OFFSET_MEAN), cluster_count=len(rows), device_arrays=device_arrays or {},
    )
