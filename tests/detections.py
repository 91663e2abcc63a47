"""Test helper: the per-point arrays tests feed the accumulator, as the `DetectionResult` it takes."""

from __future__ import annotations

from liswarm.stages.detect import DetectionResult

__all__ = ["detection"]


def detection(*parts, device=None) -> DetectionResult:
    """A `DetectionResult` of (points, reflectivity, labels) or (clusters, points, reflectivity,
    offset_s, labels) host arrays (``clusters`` is ignored: the table is reduced from the arrays);
    reflectivity or offset_s may be None."""
    if len(parts) == 3:
        points, reflectivity, labels = parts
        offset_s = None
    elif len(parts) == 5:
        _, points, reflectivity, offset_s, labels = parts
    else:
        raise TypeError(f"detection: expected 3 or 5 arrays, got {len(parts)}")
    return DetectionResult.from_arrays(points, labels, reflectivity=reflectivity, offset_s=offset_s, device=device)
