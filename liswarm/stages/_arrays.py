"""Small Warp array helpers shared by the detection stages."""

from __future__ import annotations

__all__ = ["head"]


def head(array, n: int):
    """The first ``n`` rows of a Warp array as a view; an empty array of its dtype when n == 0
    (Warp refuses the empty slice ``[:0]``)."""
    if n > 0:
        return array[:n]
    import warp as wp

    return wp.empty((0, *array.shape[1:]), dtype=array.dtype, device=array.device)
