"""Warp kernels of preprocessing (wrapper: liswarm/stages/preprocess.py).

Points are flagged, never moved, until one final compaction: reflectivity band and range gate,
radius outliers on a hash grid, RANSAC ground plane (hypotheses from random triples on the device,
scored in parallel) and the height gate above the plane.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

# removed-count slots
REMOVED_REFLECTIVITY = wp.constant(0)
REMOVED_RANGE = wp.constant(1)
REMOVED_OUTLIER = wp.constant(2)
REMOVED_GROUND = wp.constant(3)
REMOVED_LOW = wp.constant(4)


@wp.kernel
def mark_valid_points(
    points: wp.array(dtype=wp.vec3),  # [n] [m]
    reflectivity: wp.array(dtype=float),  # [n], NaN = none (always kept)
    reflectivity_min: float,
    reflectivity_max: float,
    max_range: float,  # [m]
    # outputs
    keep_out: wp.array(dtype=wp.int32),  # [n] 1 = kept
    removed_out: wp.array(dtype=wp.int32),  # [5] removed counts per reason
):
    i = wp.tid()
    r = reflectivity[i]
    keep = 1
    if wp.isfinite(r) and (r < reflectivity_min or r > reflectivity_max):
        keep = 0
        wp.atomic_add(removed_out, REMOVED_REFLECTIVITY, 1)
    else:
        p = points[i]
        if wp.dot(p, p) > max_range * max_range:
            keep = 0
            wp.atomic_add(removed_out, REMOVED_RANGE, 1)
    keep_out[i] = keep


@wp.kernel
def mark_radius_outliers(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    keep: wp.array(dtype=wp.int32),  # [n] input flags
    radius: float,  # [m]
    min_neighbors: int,  # kept neighbours (the point excluded) needed within the radius
    # outputs
    keep_out: wp.array(dtype=wp.int32),  # [n] flags with outliers cleared
    removed_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    k = keep[i]
    if k != 0:
        p = points[i]
        count = int(0)
        query = wp.hash_grid_query(grid, p, radius)
        j = int(0)
        while wp.hash_grid_query_next(query, j):
            if j != i and keep[j] != 0:
                if wp.length_sq(points[j] - p) <= radius * radius:
                    count += 1
                    if count >= min_neighbors:
                        break
        if count < min_neighbors:
            k = 0
            wp.atomic_add(removed_out, REMOVED_OUTLIER, 1)
    keep_out[i] = k


@wp.kernel
def sample_plane_hypotheses(
    points: wp.array(dtype=wp.vec3),
    keep: wp.array(dtype=wp.int32),
    n: int,
    seed: int,
    min_normal_z: float,  # cos of the largest tilt from horizontal accepted
    max_depth: float,  # the plane must pass below the sensor origin, at most this far [m]
    # outputs
    planes_out: wp.array(dtype=wp.vec4),  # [H] (unit normal with z >= 0, d): n.p + d = 0; zero = invalid
):
    h = wp.tid()
    state = wp.rand_init(seed, h)
    plane = wp.vec4(0.0, 0.0, 0.0, 0.0)
    for attempt in range(16):
        a = int(wp.randi(state)) % n
        b = int(wp.randi(state)) % n
        c = int(wp.randi(state)) % n
        if a < 0:
            a += n
        if b < 0:
            b += n
        if c < 0:
            c += n
        if keep[a] != 0 and keep[b] != 0 and keep[c] != 0:
            pa = points[a]
            nrm = wp.cross(points[b] - pa, points[c] - pa)
            length = wp.length(nrm)
            if length > 1.0e-6:
                nrm = nrm / length
                if nrm[2] < 0.0:
                    nrm = -nrm
                d = -wp.dot(nrm, pa)  # height of the sensor origin above the plane
                if nrm[2] >= min_normal_z and d > 0.0 and d <= max_depth:
                    plane = wp.vec4(nrm[0], nrm[1], nrm[2], d)
                    break
    planes_out[h] = plane


@wp.kernel
def count_plane_inliers(
    points: wp.array(dtype=wp.vec3),
    keep: wp.array(dtype=wp.int32),
    planes: wp.array(dtype=wp.vec4),  # [H]
    distance: float,  # inlier band [m]
    n: int,
    stride: int,  # score every stride-th point (a fixed subsample bounds the work)
    chunk: int,  # sampled points per thread
    # outputs
    score_out: wp.array(dtype=wp.int32),  # [H + 1] inliers among the sampled kept points; [H] their count
):
    h, c = wp.tid()
    plane = planes[h]
    nrm = wp.vec3(plane[0], plane[1], plane[2])
    valid = plane[2] != 0.0
    d = plane[3]
    count = int(0)
    kept = int(0)
    first = c * chunk
    for s in range(first, first + chunk):
        i = s * stride
        if i < n:
            if keep[i] != 0:
                kept += 1
                if valid and wp.abs(wp.dot(nrm, points[i]) + d) <= distance:
                    count += 1
    if count > 0:
        wp.atomic_add(score_out, h, count)
    if h == 0 and kept > 0:
        wp.atomic_add(score_out, planes.shape[0], kept)  # the last slot: kept points sampled


@wp.kernel
def accumulate_plane_inliers(
    points: wp.array(dtype=wp.vec3),
    keep: wp.array(dtype=wp.int32),
    plane: wp.vec4,  # current plane
    distance: float,  # inlier band [m]
    origin: wp.vec3,  # reference point on the plane: centred sums keep float64 precision
    # outputs
    moments_out: wp.array(dtype=wp.float64),  # [10] count, sum xyz, sum of outer products xx xy xz yy yz zz
):
    i = wp.tid()
    if keep[i] == 0:
        return
    p = points[i]
    nrm = wp.vec3(plane[0], plane[1], plane[2])
    if wp.abs(wp.dot(nrm, p) + plane[3]) > distance:
        return
    x = wp.float64(p[0] - origin[0])
    y = wp.float64(p[1] - origin[1])
    z = wp.float64(p[2] - origin[2])
    wp.atomic_add(moments_out, 0, wp.float64(1.0))
    wp.atomic_add(moments_out, 1, x)
    wp.atomic_add(moments_out, 2, y)
    wp.atomic_add(moments_out, 3, z)
    wp.atomic_add(moments_out, 4, x * x)
    wp.atomic_add(moments_out, 5, x * y)
    wp.atomic_add(moments_out, 6, x * z)
    wp.atomic_add(moments_out, 7, y * y)
    wp.atomic_add(moments_out, 8, y * z)
    wp.atomic_add(moments_out, 9, z * z)


@wp.kernel
def mark_ground_and_low_points(
    points: wp.array(dtype=wp.vec3),
    keep: wp.array(dtype=wp.int32),
    plane: wp.vec4,  # fitted ground, unit normal up
    distance: float,  # ground band [m]
    height_min: float,  # points below this height above the plane are removed [m]
    # outputs
    keep_out: wp.array(dtype=wp.int32),
    removed_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    k = keep[i]
    if k != 0:
        p = points[i]
        height = wp.dot(wp.vec3(plane[0], plane[1], plane[2]), p) + plane[3]
        if wp.abs(height) <= distance:
            k = 0
            wp.atomic_add(removed_out, REMOVED_GROUND, 1)
        elif height < height_min:
            k = 0
            wp.atomic_add(removed_out, REMOVED_LOW, 1)
    keep_out[i] = k


@wp.kernel
def compact_points(
    keep: wp.array(dtype=wp.int32),
    slot: wp.array(dtype=wp.int32),  # exclusive scan of keep
    points: wp.array(dtype=wp.vec3),
    reflectivity: wp.array(dtype=float),
    offset_s: wp.array(dtype=float),
    n: int,
    # outputs
    points_out: wp.array(dtype=wp.vec3),
    reflectivity_out: wp.array(dtype=float),
    offset_out: wp.array(dtype=float),
    count_out: wp.array(dtype=wp.int32),  # [1] points kept
):
    # order-preserving: kept points keep their relative order
    i = wp.tid()
    if i == n - 1:
        count_out[0] = slot[i] + keep[i]
    if keep[i] == 0:
        return
    s = slot[i]
    points_out[s] = points[i]
    reflectivity_out[s] = reflectivity[i]
    offset_out[s] = offset_s[i]
