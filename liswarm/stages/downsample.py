"""Distance-aware voxel downsampling (paper §4.1): voxel size is a step function of range.

Keys are sorted (`wp.utils.radix_sort_pairs`, 64-bit), runs of equal keys found with a flag kernel
and an inclusive `array_scan`; one thread per run reduces it. Voxels come out in key order
(band, then x, y, z). The voxel count stays in a device array (`VoxelResult.voxel_count_device`);
`run` reads it back once at the end unless ``read_count=False``. `enqueue` takes the point count as
a device array and by default spans the capacity (rows past the count get a key that sorts last),
so it can be captured once in a CUDA graph and replayed for any frame size up to the capacity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from liswarm.capacity import grown_capacity
from liswarm.config import DownsampleConfig
from liswarm.device import init_warp, resolve_device
from liswarm.errors import InputError
from liswarm.stages._arrays import DevicePoints, head

__all__ = ["VoxelDownsampler", "VoxelOutputs", "VoxelResult", "validate_downsample_voxels"]


@dataclass
class VoxelResult:
    """Voxels of one frame (device arrays, views into the downsampler's buffers).

    Attributes:
        points: ``wp.array(vec3)`` [V] voxel centroids [m].
        reflectivity: ``wp.array(float32)`` [V] mean finite reflectivity (NaN if none).
        offset_s: ``wp.array(float32)`` [V] earliest point time of the voxel [s].
        point_count: ``wp.array(int32)`` [V] points merged into each voxel.
        voxel_count: V (host int; -1 when the run did not read it back).
        voxel_count_device: ``wp.array(int32)`` [1] V on the device.
        passed_device: ``wp.array(int32)`` [1] points too far out for a voxel key (kept unmerged).
    """

    points: object
    reflectivity: object
    offset_s: object
    point_count: object
    voxel_count: int
    voxel_count_device: object
    passed_device: object


@dataclass(frozen=True)
class VoxelOutputs(DevicePoints):
    """What `VoxelDownsampler.enqueue` leaves on the device: voxel centroids, their mean finite
    reflectivity, earliest point time and count (``count``); ``point_count`` (``wp.array(int32)``)
    points merged into each voxel, ``passed`` (``wp.array(int32)`` [1]) points too far out for a key."""

    point_count: object = None
    passed: object = None


def validate_downsample_voxels(range_steps_m, voxel_sizes_m) -> tuple[list[float], list[float]]:
    """Checks the band edges [m] and voxel sizes [m]; returns them as lists."""
    edges = [float(e) for e in range_steps_m]
    sizes = [float(s) for s in voxel_sizes_m]
    if len(sizes) != len(edges) + 1:
        raise InputError(
            f"downsample.voxel_sizes_m: needs {len(edges) + 1} sizes for {len(edges)} range_steps_m, got {len(sizes)}"
        )
    if len(sizes) > 7:
        raise InputError(f"downsample.voxel_sizes_m: at most 7 bands, got {len(sizes)}")
    if any(not np.isfinite(s) or s <= 0 for s in sizes):
        raise InputError(f"downsample.voxel_sizes_m: sizes must be finite and > 0, got {sizes}")
    if any(not np.isfinite(e) or e < 0 for e in edges) or any(b <= a for a, b in zip(edges, edges[1:])):
        raise InputError(f"downsample.range_steps_m: edges must be finite, >= 0 and ascending, got {edges}")
    return edges, sizes


class VoxelDownsampler:
    """Merges the points of each range-dependent voxel.

    Args:
        range_steps_m: band edges [m], ascending (E of them).
        voxel_sizes_m: voxel side per band [m], near to far (E + 1 of them).
        capacity: points the buffers hold before they grow (`liswarm.capacity.grown_capacity`).
        device: Warp device; None = Warp's default.
    """

    def __init__(self, *, range_steps_m=DownsampleConfig.range_steps_m, voxel_sizes_m=DownsampleConfig.voxel_sizes_m,
                 capacity: int = 1 << 16, device=None):
        edges, sizes = validate_downsample_voxels(range_steps_m, voxel_sizes_m)
        self.range_steps_m, self.voxel_sizes_m = tuple(edges), tuple(sizes)
        self.wp = init_warp()
        from liswarm.kernels import downsample as kernels

        self.kernels = kernels
        self.device = resolve_device(device)
        wp, dev = self.wp, self.device
        self.edge_count = len(edges)
        self.edges = wp.array(edges or [0.0], dtype=wp.float32, device=dev)
        self.sizes = wp.array(sizes, dtype=wp.float32, device=dev)
        self.voxel_count = wp.zeros(1, dtype=wp.int32, device=dev)
        self.passed = wp.zeros(1, dtype=wp.int32, device=dev)
        self.point_count_in = wp.zeros(1, dtype=wp.int32, device=dev)  # `run`'s host count, on the device
        self.capacity = 0
        self._allocate(max(int(capacity), 1))

    @classmethod
    def from_config(cls, config: DownsampleConfig, *, capacity: int = 1 << 16, device=None) -> VoxelDownsampler:
        """The stage of a `DownsampleConfig` section (its ``enabled`` is the caller's to check)."""
        return cls(range_steps_m=config.range_steps_m, voxel_sizes_m=config.voxel_sizes_m, capacity=capacity,
                   device=device)

    def _allocate(self, capacity: int):
        wp, dev = self.wp, self.device
        self.capacity = capacity
        self.keys = wp.zeros(2 * capacity, dtype=wp.int64, device=dev)  # radix sort needs 2x
        self.index = wp.zeros(2 * capacity, dtype=wp.int32, device=dev)
        self.start = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.voxel_id = wp.zeros(capacity, dtype=wp.int32, device=dev)
        self.centroid = wp.zeros(capacity, dtype=wp.vec3, device=dev)
        self.reflectivity = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.offset_s = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.point_count = wp.zeros(capacity, dtype=wp.int32, device=dev)

    def reserve(self, count: int) -> bool:
        """Grows the buffers to hold ``count`` points (`grown_capacity`); True if they were reallocated."""
        if count <= self.capacity:
            return False
        self._allocate(grown_capacity(count, self.capacity))
        return True

    def run(self, points, reflectivity, offset_s, count: int, *, read_count: bool = True) -> VoxelResult:
        """Downsamples the first ``count`` points.

        Args:
            points: ``wp.array(vec3)`` [m]; reflectivity, offset_s: ``wp.array(float32)``.
            count: valid rows.
            read_count: read the voxel count back to the host (one small copy).

        Returns:
            `VoxelResult`; arrays are sliced to the voxel count when it was read, else capacity-long.
        """
        n = int(count)
        self.reserve(n)
        if n == 0:
            self.passed.zero_()
            self.voxel_count.zero_()
            return self._result(0, read_count)
        self.point_count_in.fill_(n)
        self.enqueue(points, reflectivity, offset_s, self.point_count_in, dim=n)
        return self._result(int(self.voxel_count.numpy()[0]) if read_count else -1, read_count)

    def enqueue(self, points, reflectivity, offset_s, count, *, dim: int | None = None) -> VoxelOutputs:
        """Enqueues the downsampling with no host read and no allocation (call `reserve` first).

        Args:
            points, reflectivity, offset_s: ``wp.array`` vec3 / float32 / float32, at least ``count`` rows.
            count: ``wp.array(int32)`` [1], the point count on the device.
            dim: threads per launch, count <= dim <= capacity (rows past the count sort last);
                None = the capacity (one CUDA graph serves every frame size up to it).

        Returns:
            `VoxelOutputs`: views of this stage's buffers, capacity-long, valid until its next run.
        """
        wp, k, dev = self.wp, self.kernels, self.device
        dim = self.capacity if dim is None else int(dim)
        self.passed.zero_()
        wp.launch(k.compute_voxel_keys, dim=dim, inputs=[points, self.edges, self.sizes, self.edge_count, count],
                  outputs=[self.keys, self.index, self.passed], device=dev)
        wp.utils.radix_sort_pairs(self.keys, self.index, dim)
        wp.launch(k.mark_voxel_starts, dim=dim, inputs=[self.keys, count], outputs=[self.start], device=dev)
        wp.utils.array_scan(self.start[:dim], self.voxel_id[:dim], inclusive=True)
        wp.launch(
            k.reduce_voxels,
            dim=dim,
            inputs=[self.keys, self.index, self.start, self.voxel_id, points, reflectivity, offset_s, count],
            outputs=[self.centroid, self.reflectivity, self.offset_s, self.point_count, self.voxel_count],
            device=dev,
        )
        return VoxelOutputs(self.centroid, self.reflectivity, self.offset_s, self.voxel_count, self.point_count,
                            self.passed)

    def _result(self, v: int, sliced: bool) -> VoxelResult:
        end = v if sliced else self.capacity
        return VoxelResult(
            points=head(self.centroid, end), reflectivity=head(self.reflectivity, end),
            offset_s=head(self.offset_s, end), point_count=head(self.point_count, end), voxel_count=v,
            voxel_count_device=self.voxel_count, passed_device=self.passed,
        )
