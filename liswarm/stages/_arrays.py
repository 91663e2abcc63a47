"""Small Warp array helpers and the record the detection stages hand each other."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["DevicePoints", "head"]


@dataclass(frozen=True)
class DevicePoints:
    """Points one stage hands the next, left on the device.

    Attributes:
        points: ``wp.array(vec3)`` positions [m]; reflectivity, offset_s: ``wp.array(float32)``
            (NaN = no reflectivity; point time in the frame [s]). Views into the producing stage's
            buffers, at least ``count`` rows (capacity-long after a capacity-wide launch).
        count: ``wp.array(int32)`` [1], the valid rows, on the device.
    """

    points: object
    reflectivity: object
    offset_s: object
    count: object


def head(array, n: int):
    """The first ``n`` rows of a Warp array as a view; an empty array of its dtype when n == 0
    (Warp refuses the empty slice ``[:0]``)."""
    if n > 0:
        return array[:n]
    import warp as wp

    return wp.empty((0, *array.shape[1:]), dtype=array.dtype, device=array.device)
