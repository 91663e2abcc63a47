"""Warp kernels of preprocessing (wrapper: liswarm/stages/preprocess.py).

Points are flagged, never moved, until one final compaction: reflectivity band and range gate,
radius outliers on a hash grid, RANSAC ground plane (hypotheses from random triples on the device,
scored in parallel, the best picked and refit on the device) and the height gate above the plane.
Counts live in device arrays ([1] int32) so a launch may span the capacity: every kernel reads the
frame's point count there, and the plane lives in a float64 ground-state array, never on the host.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

# removed-count slots
REMOVED_REFLECTIVITY = wp.constant(0)
REMOVED_RANGE = wp.constant(1)
REMOVED_OUTLIER = wp.constant(2)
REMOVED_GROUND = wp.constant(3)
REMOVED_LOW = wp.constant(4)
REMOVED_WIDTH = 5  # slots (the host names them: liswarm/stages/preprocess.py REMOVED_REASONS)


@wp.kernel
def mark_valid_points(
    points: wp.array(dtype=wp.vec3),  # [n] [m]
    reflectivity: wp.array(dtype=float),  # [n], NaN = none (always kept)
    reflectivity_min: float,
    reflectivity_max: float,
    max_range: float,  # [m]
    count: wp.array(dtype=wp.int32),  # [1] points in the frame (threads beyond it clear their flag)
    # outputs
    keep_out: wp.array(dtype=wp.int32),  # [n] 1 = kept
    removed_out: wp.array(dtype=wp.int32),  # [5] removed counts per reason
):
    i = wp.tid()
    if i >= count[0]:
        # rows past the count (a capacity-wide launch) are never kept: every later flag pass copies this
        keep_out[i] = 0
        return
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
    count: wp.array(dtype=wp.int32),  # [1] points in the frame
    seed_base: int,  # (config seed * 1000003) mod (2^31 - 1)
    frame: wp.array(dtype=wp.int32),  # [1] frames preprocessed so far: a new seed per frame
    min_normal_z: float,  # cos of the largest tilt from horizontal accepted
    max_depth: float,  # the plane must pass below the sensor origin, at most this far [m]
    # outputs
    planes_out: wp.array(dtype=wp.vec4),  # [H] (unit normal with z >= 0, d): n.p + d = 0; zero = invalid
):
    h = wp.tid()
    n = count[0]
    plane = wp.vec4(0.0, 0.0, 0.0, 0.0)
    if n == 0:
        planes_out[h] = plane
        return
    seed = int((wp.int64(seed_base) + wp.int64(frame[0])) % wp.int64(2147483647))
    state = wp.rand_init(seed, h)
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
    count: wp.array(dtype=wp.int32),  # [1] points in the frame
    sample_points: int,  # score every stride-th point, stride = ceil(n / sample_points): bounded work
    chunk: int,  # sampled points per thread
    # outputs
    score_out: wp.array(dtype=wp.int32),  # [H + 1] inliers among the sampled kept points; [H] their count
):
    # launched over (H, chunks of at least min(sample_points, n) samples); extra chunks find nothing
    h, c = wp.tid()
    n = count[0]
    stride = wp.max(1, (n + sample_points - 1) // sample_points)
    plane = planes[h]
    nrm = wp.vec3(plane[0], plane[1], plane[2])
    valid = plane[2] != 0.0
    d = plane[3]
    inliers = int(0)
    kept = int(0)
    first = c * chunk
    for s in range(first, first + chunk):
        i = s * stride
        if i < n:
            if keep[i] != 0:
                kept += 1
                if valid and wp.abs(wp.dot(nrm, points[i]) + d) <= distance:
                    inliers += 1
    if inliers > 0:
        wp.atomic_add(score_out, h, inliers)
    if h == 0 and kept > 0:
        wp.atomic_add(score_out, planes.shape[0], kept)  # the last slot: kept points sampled


# ground state (float64 [8]): the plane as the refit left it, so every later step reads it on the device
GROUND_NX = wp.constant(0)  # 0..2 unit normal, z >= 0
GROUND_D = wp.constant(3)  # n.p + d = height above the ground [m]
GROUND_VALID = wp.constant(4)  # 1 = a plane was found
GROUND_INLIERS = wp.constant(5)  # inliers of the final refit
GROUND_WIDTH = 8  # float64 slots (6, 7 unused)


@wp.func
def _ground_plane32(ground: wp.array(dtype=wp.float64)):
    # the float32 plane the point tests use (rounded from the float64 fit)
    return wp.vec4(float(ground[0]), float(ground[1]), float(ground[2]), float(ground[3]))


@wp.func
def _ground_origin32(ground: wp.array(dtype=wp.float64)):
    # the plane's point closest to the sensor, in float32: the moments are centred on it
    d = ground[3]
    return wp.vec3(float(-d * ground[0]), float(-d * ground[1]), float(-d * ground[2]))


@wp.kernel
def pick_plane_hypothesis(
    planes: wp.array(dtype=wp.vec4),  # [H]
    scores: wp.array(dtype=wp.int32),  # [H + 1]
    count: wp.array(dtype=wp.int32),  # [1] points in the frame
    min_inlier_fraction: float,  # of the sampled kept points
    # outputs
    ground_out: wp.array(dtype=wp.float64),  # [8] ground state
):
    # one thread: the first best-scoring hypothesis (numpy's argmax), if it has enough inliers
    hcount = planes.shape[0]
    best = int(0)
    for h in range(1, hcount):
        if scores[h] > scores[best]:
            best = h
    need = wp.max(wp.float64(min_inlier_fraction) * wp.float64(scores[hcount]), wp.float64(3.0))
    for k in range(8):
        ground_out[k] = wp.float64(0.0)
    if count[0] > 0 and wp.float64(scores[best]) >= need:
        p = planes[best]
        for k in range(4):
            ground_out[k] = wp.float64(p[k])
        ground_out[GROUND_VALID] = wp.float64(1.0)


@wp.kernel
def accumulate_plane_inliers(
    points: wp.array(dtype=wp.vec3),
    keep: wp.array(dtype=wp.int32),
    ground: wp.array(dtype=wp.float64),  # [8] ground state: the current plane
    distance: float,  # inlier band [m]
    count: wp.array(dtype=wp.int32),  # [1] points in the frame
    threads: int,  # threads launched; thread t sums points t, t + threads, ... < count (coalesced)
    # outputs
    moments_out: wp.array(dtype=wp.float64),  # [10] count, sum xyz, sum of outer products xx xy xz yy yz zz
):
    # the ground is most of a frame: sums in registers first, then 10 atomics per thread, not per
    # point (all on the same 10 addresses); a fixed thread count makes the summation order depend
    # on the count alone, so every launch of a frame sums the same way (bit-identical on the CPU)
    t = wp.tid()
    if ground[GROUND_VALID] == wp.float64(0.0):
        return
    n = count[0]
    plane = _ground_plane32(ground)
    nrm = wp.vec3(plane[0], plane[1], plane[2])
    # centred on a point of the plane: the sums keep float64 precision far from the sensor
    origin = _ground_origin32(ground)
    zero = wp.float64(0.0)
    c = zero
    sx = zero
    sy = zero
    sz = zero
    sxx = zero
    sxy = zero
    sxz = zero
    syy = zero
    syz = zero
    szz = zero
    i = t
    while i < n:
        if keep[i] != 0:
            p = points[i]
            if wp.abs(wp.dot(nrm, p) + plane[3]) <= distance:
                x = wp.float64(p[0] - origin[0])
                y = wp.float64(p[1] - origin[1])
                z = wp.float64(p[2] - origin[2])
                c += wp.float64(1.0)
                sx += x
                sy += y
                sz += z
                sxx += x * x
                sxy += x * y
                sxz += x * z
                syy += y * y
                syz += y * z
                szz += z * z
        i += threads
    if c > zero:
        wp.atomic_add(moments_out, 0, c)
        wp.atomic_add(moments_out, 1, sx)
        wp.atomic_add(moments_out, 2, sy)
        wp.atomic_add(moments_out, 3, sz)
        wp.atomic_add(moments_out, 4, sxx)
        wp.atomic_add(moments_out, 5, sxy)
        wp.atomic_add(moments_out, 6, sxz)
        wp.atomic_add(moments_out, 7, syy)
        wp.atomic_add(moments_out, 8, syz)
        wp.atomic_add(moments_out, 9, szz)


@wp.func
def _jacobi_rotation(p: int, q: int, c: wp.float64, s: wp.float64):
    one = wp.float64(1.0)
    zero = wp.float64(0.0)
    if p == 0 and q == 1:
        return wp.mat33d(c, s, zero, -s, c, zero, zero, zero, one)
    if p == 0:
        return wp.mat33d(c, zero, s, zero, one, zero, -s, zero, c)
    return wp.mat33d(one, zero, zero, zero, c, s, zero, -s, c)


@wp.func
def _smallest_eigenvector(a: wp.mat33d):
    """Unit eigenvector of the smallest eigenvalue of a symmetric 3x3 matrix (cyclic Jacobi)."""
    v = wp.identity(n=3, dtype=wp.float64)
    zero = wp.float64(0.0)
    one = wp.float64(1.0)
    for sweep in range(16):
        off = wp.abs(a[0, 1]) + wp.abs(a[0, 2]) + wp.abs(a[1, 2])
        if off == zero:
            break
        for k in range(3):
            p = 0
            q = 1
            if k == 1:
                q = 2
            if k == 2:
                p = 1
                q = 2
            apq = a[p, q]
            if apq != zero:
                theta = (a[q, q] - a[p, p]) / (wp.float64(2.0) * apq)
                t = zero
                if wp.abs(theta) > wp.float64(1.0e100):
                    t = wp.float64(0.5) / theta
                else:
                    t = one / (wp.abs(theta) + wp.sqrt(theta * theta + one))
                    if theta < zero:
                        t = -t
                c = one / wp.sqrt(t * t + one)
                j = _jacobi_rotation(p, q, c, t * c)
                a = wp.transpose(j) * a * j
                v = v * j
    k = int(0)
    if a[1, 1] < a[k, k]:
        k = 1
    if a[2, 2] < a[k, k]:
        k = 2
    e = wp.vec3d(v[0, k], v[1, k], v[2, k])
    return e / wp.length(e)


@wp.kernel
def fit_ground_plane(
    moments: wp.array(dtype=wp.float64),  # [10] of the current plane's inliers
    max_depth: float,  # a refit passing farther below the sensor is rejected [m]
    # outputs
    ground_out: wp.array(dtype=wp.float64),  # [8] ground state: refined in place, or made invalid
):
    # one thread: least-squares plane of the inliers (smallest eigenvector of their covariance)
    if ground_out[GROUND_VALID] == wp.float64(0.0):
        return
    count = moments[0]
    if count < wp.float64(3.0):
        for k in range(8):
            ground_out[k] = wp.float64(0.0)
        return
    o32 = _ground_origin32(ground_out)
    origin = wp.vec3d(wp.float64(o32[0]), wp.float64(o32[1]), wp.float64(o32[2]))
    inv = wp.float64(1.0) / count
    mean = wp.vec3d(moments[1] * inv, moments[2] * inv, moments[3] * inv)
    xx = moments[4] * inv - mean[0] * mean[0]
    xy = moments[5] * inv - mean[0] * mean[1]
    xz = moments[6] * inv - mean[0] * mean[2]
    yy = moments[7] * inv - mean[1] * mean[1]
    yz = moments[8] * inv - mean[1] * mean[2]
    zz = moments[9] * inv - mean[2] * mean[2]
    normal = _smallest_eigenvector(wp.mat33d(xx, xy, xz, xy, yy, yz, xz, yz, zz))
    if normal[2] < wp.float64(0.0):
        normal = -normal
    d = -wp.dot(normal, mean + origin)
    if not (d > wp.float64(0.0) and d <= wp.float64(max_depth)):
        for k in range(8):
            ground_out[k] = wp.float64(0.0)
        return
    ground_out[0] = normal[0]
    ground_out[1] = normal[1]
    ground_out[2] = normal[2]
    ground_out[GROUND_D] = d
    ground_out[GROUND_INLIERS] = count


@wp.kernel
def mark_ground_and_low_points(
    points: wp.array(dtype=wp.vec3),
    keep: wp.array(dtype=wp.int32),
    ground: wp.array(dtype=wp.float64),  # [8] ground state: fitted ground, unit normal up (or none)
    distance: float,  # ground band [m]
    height_min: float,  # points below this height above the plane are removed [m]
    # outputs
    keep_out: wp.array(dtype=wp.int32),
    removed_out: wp.array(dtype=wp.int32),
):
    i = wp.tid()
    k = keep[i]
    if k != 0 and ground[GROUND_VALID] != wp.float64(0.0):
        p = points[i]
        plane = _ground_plane32(ground)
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
    count: wp.array(dtype=wp.int32),  # [1] points in the frame
    # outputs
    points_out: wp.array(dtype=wp.vec3),
    reflectivity_out: wp.array(dtype=float),
    offset_out: wp.array(dtype=float),
    count_out: wp.array(dtype=wp.int32),  # [1] points kept
):
    # order-preserving: kept points keep their relative order
    i = wp.tid()
    n = count[0]
    if i == n - 1:
        count_out[0] = slot[i] + keep[i]
    elif n == 0 and i == 0:
        count_out[0] = 0
    if keep[i] == 0:
        return
    s = slot[i]
    points_out[s] = points[i]
    reflectivity_out[s] = reflectivity[i]
    offset_out[s] = offset_s[i]


@wp.kernel
def advance_frame_counter(
    count: wp.array(dtype=wp.int32),  # [1] points in the frame
    # outputs
    frame_out: wp.array(dtype=wp.int32),  # [1] non-empty frames preprocessed (the RANSAC seed's offset)
):
    if count[0] > 0:
        frame_out[0] = frame_out[0] + 1
