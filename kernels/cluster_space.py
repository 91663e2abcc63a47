"""Coordinates DBSCAN runs in: metric, or range-scaled angular (eps that grows with range)."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def compute_angular_coordinates(
    points: wp.array(dtype=wp.vec3),  # [m], sensor at the origin
    reference_range: float,  # [m]: cross-range distances count as at this range
    # outputs
    coords_out: wp.array(dtype=wp.vec3),
):
    """(azimuth·cos(elevation)·R, elevation·R, range): angle differences become arc lengths at R.

    Two points at range r separated by a small angle dθ are r·dθ apart in metres but R·dθ apart
    here, so a fixed eps means eps·r/R across the beam and eps along it.
    """
    i = wp.tid()
    p = points[i]
    horizontal = wp.sqrt(p[0] * p[0] + p[1] * p[1])
    elevation = wp.atan2(p[2], horizontal)
    azimuth = wp.atan2(p[1], p[0])
    coords_out[i] = wp.vec3(azimuth * wp.cos(elevation) * reference_range, elevation * reference_range, wp.length(p))
