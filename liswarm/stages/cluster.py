"""Exact DBSCAN on the device: labels identical to scikit-learn's, numbering included.

Recipe (kernels/dbscan.py: the shared phases; kernels/dbscan_search.py: the searches): cells
of side eps (+ a rounding margin), so every neighbour of a point
lies in its 27 surrounding cells and every candidate is distance-tested; core = at least
``min_points`` neighbours within eps counting itself (the count stops at ``min_points``);
union-find over core pairs with `wp.atomic_cas` hooking the root of larger input index under the
smaller, so each root is the smallest core index of its component whatever the thread order;
flatten; each border point takes the smallest root among its core neighbours; an exclusive scan
over root flags numbers the clusters by their smallest core index, scikit-learn's DFS order.

Two neighbour searches give the same labels:
- ``"cells"`` (default): points sorted by an exact 64-bit cell key (`wp.utils.radix_sort_pairs`
  over only the bits the coordinate bound needs); each occupied cell stores its 9 runs of sorted
  points (rows of 3 cells), so neighbour loops are tight index ranges. Measured ~3x faster than the
  hash-grid iterator on Warp's CPU backend (its per-candidate cost dominated). The key's low 3 bits
  hold the point's octant sub-cell (side cell/2, diagonal < eps): a sub-cell of at least
  ``min_points`` points is dense, all its points core and one set (hooked to its first sorted
  point, the smallest input index as the sort is stable) with no counting. The core points of any
  sub-cell are mutually within eps, so the union runs a thread per sub-cell: its core points join
  its first core point, and it is joined to each earlier sub-cell of the 27 cells whose box lies
  within eps, unless already in one set, as soon as one core pair is within eps (non-core points
  carry parent -1). Sub-cells switch off when the key lacks 3 spare bits or float32 binning
  slack (far coordinates, tiny eps) could push an octant's diagonal past eps; the union then runs
  a thread per core point.
- ``"hashgrid"``: `wp.HashGrid` with cell = eps and 27-cell queries, on points gathered into cell
  order and the grid rebuilt (coherent reads). Used automatically when the coordinate bound needs
  more than 21 key bits per axis (e.g. eps 1 mm at 4 km).

Host reads: `DBSCAN.run` reads back the cluster count (one int) at the end, and, unless
``coordinate_bound`` is given, the largest |coordinate| (one float) that sizes the rounding margin
and the key bits. `DBSCAN.enqueue` does no host read and can be captured in a CUDA graph: it
takes the point count as a device array and by default spans the capacity, so one graph serves
every frame size (labels in ``labels[:count]``, the cluster count in ``cluster_count``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from liswarm.capacity import grown_capacity
from liswarm.config import ClusterConfig
from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError
from liswarm.stages._arrays import head

__all__ = ["DBSCAN", "ClusterLabels", "dbscan", "validate_dbscan_params"]

# relative band around eps^2 inside which a pair is re-tested in float64
_BAND = 1e-5


@dataclass(frozen=True)
class ClusterLabels:
    """What `DBSCAN.enqueue` leaves on the device: ``labels`` (``wp.array(int32)``, one per point,
    -1 = noise) and ``cluster_count`` (``wp.array(int32)`` [1])."""

    labels: object
    cluster_count: object


def validate_dbscan_params(eps, min_points) -> tuple[float, int]:
    """Checks eps (> 0, finite) and min_points (integer >= 1); returns them as float, int."""
    if isinstance(eps, bool) or not isinstance(eps, (int, float, np.integer, np.floating)):
        raise InputError(f"dbscan: eps must be a number, got {eps!r}")
    if not math.isfinite(float(eps)) or float(eps) <= 0.0:
        raise InputError(f"dbscan: eps must be finite and > 0, got {eps!r}")
    if isinstance(min_points, bool) or not isinstance(min_points, (int, np.integer)):
        raise InputError(f"dbscan: min_points must be an integer, got {min_points!r}")
    if int(min_points) < 1:
        raise InputError(f"dbscan: min_points must be >= 1, got {min_points!r}")
    return float(eps), int(min_points)


def _grid_dims(capacity: int) -> tuple[int, int, int]:
    # about 2 cells per point, at most 160^3 (~4M cells, 32 MB of cell ranges): enough to keep
    # aliasing (the grid is periodic) rare while the per-build memset stays cheap
    side = int(round((2.0 * max(capacity, 1)) ** (1.0 / 3.0)))
    side = min(max(side, 8), 160)
    return side, side, side


class DBSCAN:
    """Reusable DBSCAN stage: buffers allocated once, grown geometrically.

    Args:
        eps: neighbourhood radius [m] (> 0).
        min_points: neighbours within eps, the point itself included, that make a core point.
        capacity: points the buffers hold before they grow (`liswarm.capacity.grown_capacity`).
        device: Warp device ("cpu", "cuda:0"); None = Warp's default.
    """

    def __init__(self, eps: float, min_points: int, *, capacity: int = 1 << 16, device=None,
                 neighbor_search: str = "cells"):
        self.eps, self.min_points = validate_dbscan_params(eps, min_points)
        if neighbor_search not in ("cells", "hashgrid"):
            raise InputError(f"dbscan: neighbor_search must be 'cells' or 'hashgrid', got {neighbor_search!r}")
        self.neighbor_search = neighbor_search
        self.wp = init_warp()
        from liswarm.kernels import dbscan as kernels
        from liswarm.kernels import dbscan_search

        self.kernels, self.search_kernels = kernels, dbscan_search
        self.device = resolve_device(device)
        self.capacity = 0
        self.grid = None
        self._allocate(max(int(capacity), 1))

    @classmethod
    def from_config(cls, config: ClusterConfig, *, capacity: int = 1 << 16, device=None) -> DBSCAN:
        """The stage of a `ClusterConfig` section (its eps_m and min_points)."""
        try:
            return cls(config.eps_m, config.min_points, capacity=capacity, device=device)
        except InputError as exc:
            raise InputError(f"cluster: {exc} (cluster.eps_m / cluster.min_points)") from None

    def _allocate(self, capacity: int):
        wp, dev = self.wp, self.device
        self.capacity = capacity
        self.sorted_points = wp.zeros(capacity, dtype=wp.vec3, device=dev)
        if self.neighbor_search == "cells":
            self.keys = wp.zeros(2 * capacity, dtype=wp.int64, device=dev)  # radix sort needs 2x
            self.key_index = wp.zeros(2 * capacity, dtype=wp.int32, device=dev)
            self.cell_start = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.cell_id = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.runs = wp.zeros((capacity, 9), dtype=wp.vec2i, device=dev)
            self.cell_key = wp.zeros(capacity, dtype=wp.int64, device=dev)
            self.cell_begin = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.cell_end = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.sub_start = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.sub_id = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.sub_begin = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.sub_end = wp.zeros(capacity, dtype=wp.int32, device=dev)
            self.block_end = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.order = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.sorted_core = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.sorted_root = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.core = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.parent = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.flag = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.rank = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.labels = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.cluster_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self.point_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self.bound = wp.zeros(1, dtype=wp.float32, device=dev)
        if self.neighbor_search == "hashgrid" or self.grid is not None:
            self._hash_grid()

    def _hash_grid(self):
        # the "cells" search needs one only as the fallback for coordinates too far out for its keys
        if self.grid is None or _grid_dims(self.capacity) != self._dims:
            self._dims = _grid_dims(self.capacity)
            self.grid = self.wp.HashGrid(*self._dims, device=self.device)
        self.grid.reserve(self.capacity)  # before any graph capture: build must not reallocate
        return self.grid

    def reserve(self, count: int) -> bool:
        """Grows the buffers to hold ``count`` points (geometric growth, never shrinks); True if
        they were reallocated."""
        if count > self.capacity:
            self._allocate(grown_capacity(count, self.capacity))
            return True
        return False

    def supports_device_count(self, coordinate_bound: float) -> bool:
        """Whether `enqueue` (a device count) works for coordinates up to ``coordinate_bound`` [m]:
        it needs the sorted-cell search with cell keys of at most 21 bits per axis."""
        return self.neighbor_search == "cells" and _key_bits(self.eps, coordinate_bound) <= 21

    def run(self, points, count: int | None = None, *, coordinate_bound: float | None = None):
        """Clusters the first ``count`` points.

        Args:
            points: ``wp.array(dtype=wp.vec3)`` on this stage's device, positions [m], finite.
            count: rows of ``points`` to cluster (default: all).
            coordinate_bound: an upper bound on |coordinate| [m]; None measures it on the device
                (one host read). Giving it makes the launches before the final count capturable.

        Returns:
            (labels, cluster_count): a view ``wp.array(dtype=wp.int32)`` [count] of this stage's
            label buffer (valid until the next run; -1 = noise) and the number of clusters.
        """
        wp, k, dev = self.wp, self.kernels, self.device
        n = int(points.shape[0] if count is None else count)
        if n < 0 or n > points.shape[0]:
            raise InputError(f"dbscan: count {n} outside [0, {points.shape[0]}]")
        self.reserve(n)
        if n == 0:
            return head(self.labels, 0), 0
        if coordinate_bound is None:
            self.bound.zero_()
            wp.launch(k.max_abs_coordinate, dim=n, inputs=[points[:n]], outputs=[self.bound], device=dev)
            coordinate_bound = float(self.bound.numpy()[0])
        self.point_count.fill_(n)
        self.enqueue(points, self.point_count, coordinate_bound=coordinate_bound, dim=n)
        # the one unavoidable host read: later stages size their per-cluster tables by it
        return self.labels[:n], int(self.cluster_count.numpy()[0])

    def enqueue(self, points, count, *, coordinate_bound: float, dim: int | None = None) -> ClusterLabels:
        """Enqueues the whole clustering with no host read and no allocation (call `reserve` first).

        Args:
            points: ``wp.array(dtype=wp.vec3)`` [m], at least ``dim`` rows.
            count: ``wp.array(dtype=wp.int32)`` [1], the points to cluster, on the device.
            coordinate_bound: an upper bound on |coordinate| [m] (fixes the margin and key bits).
            dim: threads, count <= dim <= capacity; None = the capacity, so one captured graph
                serves every count up to it (this needs `supports_device_count`). The hash-grid
                search builds its grid on the first ``dim`` rows, so there ``dim`` must be the
                count itself (or 1 with a count of 0).

        Returns:
            `ClusterLabels`: ``labels`` (capacity-long, valid in ``[:count]``; -1 = noise) and
            ``cluster_count`` (``wp.array(int32)`` [1]), this stage's buffers.
        """
        wp, k, dev = self.wp, self.kernels, self.device
        n = self.capacity if dim is None else int(dim)
        if not 0 < n <= self.capacity:
            raise InputError(f"dbscan: launch over {n} points outside [1, {self.capacity}] (call reserve first)")
        bits = _key_bits(self.eps, coordinate_bound)
        cells = self.neighbor_search == "cells" and bits <= 21
        if not cells and dim is None:
            raise InputError(f"dbscan: a capacity-wide launch needs the 'cells' search and a coordinate bound within "
                             f"2^20 cells of eps (bound {coordinate_bound} m, eps {self.eps} m)")
        eps2 = self.eps * self.eps
        # eps^2 bounds of the float32 test and the float64 threshold (kernels/dbscan.py _within_eps)
        eps_bounds = [eps2 * (1.0 - _BAND), eps2 * (1.0 + _BAND), wp.float64(eps2)]
        radius = _cell_width(self.eps, coordinate_bound)
        if cells:
            search = self._enqueue_cells(points, count, n, radius, bits, eps_bounds, coordinate_bound)
            assign = self.search_kernels.assign_border_points_cells
        else:
            search = self._enqueue_hash_grid(points, count, n, radius, eps_bounds)
            assign = self.search_kernels.assign_border_points_grid
        order = self.order
        wp.launch(k.flatten_roots, dim=n, inputs=[self.sorted_core, order, count],
                  outputs=[self.parent, self.sorted_root], device=dev)
        self.flag.zero_()  # the border pass writes only the (few) cluster roots' flags
        wp.launch(assign, dim=n, inputs=[*search, self.sorted_core, order],
                  outputs=[self.sorted_root, self.core, self.flag], device=dev)
        wp.utils.array_scan(self.flag[:n], self.rank[:n], inclusive=False)
        wp.launch(k.write_cluster_labels, dim=n, inputs=[self.sorted_root, order, self.rank, self.flag, count],
                  outputs=[self.labels, self.cluster_count], device=dev)
        return ClusterLabels(self.labels, self.cluster_count)

    def _enqueue_cells(self, points, count, n: int, radius: float, bits: int, eps_bounds: list,
                       coordinate_bound: float) -> list:
        """Sorted-cell search: sort by exact cell key (then octant sub-cell), each cell's 9 neighbour
        runs found by binary search, then the core and union phases. Returns the search's kernel
        arguments (the sorted points, their cells' runs, the count, the eps bounds)."""
        wp, k, dev = self.wp, self.search_kernels, self.device
        spts, order = self.sorted_points, self.order
        shift = 3 if _subcells_exact(self.eps, radius, coordinate_bound, bits) else 0
        wp.launch(k.compute_cell_keys, dim=n, inputs=[points, count, radius, bits, shift],
                  outputs=[self.keys, self.key_index], device=dev)
        wp.utils.radix_sort_pairs(self.keys, self.key_index, n, 0, 3 * bits + shift)
        wp.launch(k.gather_points_by_key, dim=n, inputs=[self.keys, self.key_index, points, count, shift],
                  outputs=[spts, order, self.cell_start, self.sub_start], device=dev)
        wp.utils.array_scan(self.cell_start[:n], self.cell_id[:n], inclusive=True)
        wp.utils.array_scan(self.sub_start[:n], self.sub_id[:n], inclusive=True)
        wp.launch(k.list_cells, dim=n,
                  inputs=[self.keys, self.cell_start, self.cell_id, self.sub_start, self.sub_id, count, shift],
                  outputs=[self.cell_key, self.cell_begin, self.cell_end, self.sub_begin, self.sub_end], device=dev)
        wp.launch(k.find_neighbor_runs, dim=n,
                  inputs=[self.cell_key, self.cell_begin, self.cell_end, self.cell_start, self.cell_id, count, bits],
                  outputs=[self.runs], device=dev)
        search = [spts, self.cell_id, self.runs, count, *eps_bounds]
        wp.launch(k.mark_core_points_cells, dim=n,
                  inputs=[*search, self.min_points, self.sub_id, self.sub_begin, self.sub_end, 1 if shift else 0],
                  outputs=[self.sorted_core, self.parent, self.block_end], device=dev)
        if shift:
            # a thread per sub-cell; sub-cell pairs whose boxes lie more than eps apart skip
            # their distance tests (box gaps widened by the float32 binning slack)
            wp.launch(k.union_core_subcells, dim=n,
                      inputs=[*search, self.keys, self.sub_id, self.sub_begin, self.sub_end, self.block_end, order,
                              bits, 0.5 * radius * (1.0 - 1e-6), 2e-6 * float(coordinate_bound)],
                      outputs=[self.parent], device=dev)
        else:
            wp.launch(k.union_core_points_cells, dim=n, inputs=[*search, order], outputs=[self.parent], device=dev)
        return search

    def _enqueue_hash_grid(self, points, count, n: int, radius: float, eps_bounds: list) -> list:
        """Hash-grid search: build, gather into cell order, rebuild on the sorted points (neighbour
        loops then read contiguous memory; one grid object, so a captured graph sees one
        descriptor), then the core and union phases. Returns the search's kernel arguments."""
        wp, k, dev = self.wp, self.search_kernels, self.device
        grid, spts, order = self._hash_grid(), self.sorted_points, self.order
        grid.build(points[:n], radius)
        wp.launch(k.gather_points_by_cell, dim=n, inputs=[grid.id, points[:n]], outputs=[spts[:n], order], device=dev)
        grid.build(spts[:n], radius)
        search = [grid.id, spts, radius, count, *eps_bounds]
        wp.launch(k.mark_core_points_grid, dim=n, inputs=[*search, self.min_points],
                  outputs=[self.sorted_core, self.parent], device=dev)
        wp.launch(k.union_core_points_grid, dim=n, inputs=[*search, self.sorted_core, order], outputs=[self.parent],
                  device=dev)
        return search

    @property
    def core_flags(self):
        """``wp.array(dtype=wp.int32)`` of the last run's core flags (1 = core), capacity-long."""
        return self.core


def _cell_width(eps: float, coordinate_bound: float) -> float:
    # float32 cell binning and query bounds round at about 1.2e-7 of the coordinate's
    # magnitude on each side; the margin keeps every neighbour's cell inside the query
    return eps * (1.0 + 4.0 * _BAND) + 1e-6 * float(coordinate_bound)


def _subcells_exact(eps: float, cell_width: float, coordinate_bound: float, bits: int) -> bool:
    # octant sub-cells (side cell_width / 2) are used only when the key has 3 spare bits and their
    # diagonal, widened by float32 binning slack (~1.2e-7 of |coordinate| each side, taken as 1e-6),
    # is surely below eps: then any two points of one sub-cell are neighbours
    side = 0.5 * cell_width * (1.0 + 1e-6) + 1e-6 * float(coordinate_bound)
    return 3 * bits + 3 <= 63 and math.sqrt(3.0) * side <= eps * (1.0 - 1e-4)


def _key_bits(eps: float, coordinate_bound: float) -> int:
    # key bits per axis: enough for every cell within the bound, two cells to spare each side
    return max(4, int(math.ceil(math.log2(float(coordinate_bound) / _cell_width(eps, coordinate_bound) + 8.0))) + 1)


def _check_numpy_points(points) -> np.ndarray:
    arr = points
    if arr.dtype.kind != "f" or arr.dtype.itemsize not in (4, 8):
        raise InputError(f"dbscan: points must be float32 or float64, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"dbscan: points must have shape [N, 3], got {list(arr.shape)}")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise InputError(f"dbscan: points row {int(np.argmin(finite))} is not finite (NaN/inf)")
    return np.ascontiguousarray(arr, dtype=np.float32)


def dbscan(points, eps: float, min_points: int, *, device=None):
    """Exact DBSCAN: labels identical to ``sklearn.cluster.DBSCAN(eps, min_samples=min_points)``.

    Args:
        points: positions [m], shape [N, 3]: a float32/float64 numpy array (float64 is rounded to
            float32 first: labels then equal scikit-learn's on the float32 values), or a
            ``wp.array`` of ``wp.vec3`` / float32 [N, 3].
        eps: neighbourhood radius [m], > 0.
        min_points: neighbours within eps (the point itself included) that make a core point, >= 1.
        device: "cpu", "cuda:N" or None (the array's device, else Warp's default).

    Returns:
        int32 labels [N], -1 = noise: a numpy array for numpy input, a ``wp.array`` for wp.array input.

    Raises:
        InputError: NaN/inf rows, wrong dtype or shape, eps <= 0, min_points < 1.
    """
    eps, min_points = validate_dbscan_params(eps, min_points)
    wp = init_warp()
    if isinstance(points, wp.array):
        dev = resolve_device(device, like=points)
        pts = _as_vec3_array(wp, points)
        if str(pts.device) != dev:
            pts = pts.to(dev)
        n = pts.shape[0]
        if n == 0:
            return wp.empty(0, dtype=wp.int32, device=dev)
        from liswarm.kernels import dbscan as kernels

        bad = wp.full(1, n, dtype=wp.int32, device=dev)
        wp.launch(kernels.check_finite_points, dim=n, inputs=[pts], outputs=[bad], device=dev)
        first_bad = int(bad.numpy()[0])
        if first_bad < n:
            raise InputError(f"dbscan: points row {first_bad} is not finite (NaN/inf)")
        stage = DBSCAN(eps, min_points, capacity=n, device=dev)
        labels, _ = stage.run(pts, n)
        return wp.clone(labels)
    if not isinstance(points, np.ndarray):
        raise InputError(f"dbscan: points must be a numpy array or wp.array, got {type(points).__name__}")
    arr = _check_numpy_points(points)
    n = arr.shape[0]
    if n == 0:
        return np.empty(0, dtype=np.int32)
    dev = resolve_device(device)
    stage = DBSCAN(eps, min_points, capacity=n, device=dev)
    labels, _ = stage.run(wp.array(arr, dtype=wp.vec3, device=dev), n,
                          coordinate_bound=float(np.abs(arr).max()))
    return labels.numpy().copy()


def _as_vec3_array(wp, points):
    if points.dtype == wp.vec3:
        if points.ndim != 1:
            raise InputError(f"dbscan: a vec3 points array must be 1-D, got shape {list(points.shape)}")
        return points if points.is_contiguous else points.contiguous()
    if points.dtype == wp.float32 and points.ndim == 2 and points.shape[1] == 3:
        pts = points if points.is_contiguous else points.contiguous()
        return pts.view(wp.vec3)
    raise InputError(f"dbscan: points must be wp.vec3 [N] or float32 [N, 3], got {points.dtype} {list(points.shape)}")
