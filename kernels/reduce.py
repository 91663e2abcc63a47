"""Warp kernels of the per-cluster reductions (wrapper: liswarm/stages/reduce.py).

Two passes over the points with atomics: sums, extrema and counts first, then the covariance
summed about the float64 centroid (centred, so far-away clusters keep their precision). The point
and cluster counts are read from device arrays, so launches may span the capacities (one CUDA
graph for every frame), and the finished rows are packed into one float64 table for one host copy.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

_BIG = 3.0e38

# columns of a packed cluster row, float64 [C, ROW_WIDTH] (host decoder: liswarm/stages/reduce.py)
ROW_COUNT = 0  # points in the cluster
ROW_CENTROID = 1  # 1..3 mean position [m]
ROW_BBOX_MIN = 4  # 4..6 [m]
ROW_BBOX_MAX = 7  # 7..9 [m]
ROW_REFLECTIVITY_MEAN = 10
ROW_REFLECTIVITY_MAX = 11
ROW_COVARIANCE = 12  # 12..20 row-major [m^2]
ROW_RANGE = 21  # centroid distance to the sensor [m]
ROW_OFFSET_FIRST = 22  # point times [s]
ROW_OFFSET_LAST = 23
ROW_OFFSET_MEAN = 24
ROW_WIDTH = 25


@wp.kernel
def init_cluster_accumulators(
    cluster_count: wp.array(dtype=wp.int32),  # [1] clusters (threads beyond it return)
    # outputs
    count_out: wp.array(dtype=wp.int32),  # [C]
    sum_out: wp.array2d(dtype=wp.float64),  # [C, 3] position sums [m]
    bbox_min_out: wp.array2d(dtype=float),  # [C, 3]
    bbox_max_out: wp.array2d(dtype=float),  # [C, 3]
    refl_count_out: wp.array(dtype=wp.int32),  # [C] points with a finite reflectivity
    refl_sum_out: wp.array(dtype=wp.float64),  # [C]
    refl_max_out: wp.array(dtype=float),  # [C]
    time_first_out: wp.array(dtype=float),  # [C] [s]
    time_last_out: wp.array(dtype=float),  # [C] [s]
    time_sum_out: wp.array(dtype=wp.float64),  # [C] [s]
    cov_out: wp.array2d(dtype=wp.float64),  # [C, 6] centred outer-product sums xx xy xz yy yz zz
):
    c = wp.tid()
    if c >= cluster_count[0]:
        return
    count_out[c] = 0
    refl_count_out[c] = 0
    refl_sum_out[c] = wp.float64(0.0)
    refl_max_out[c] = -_BIG
    time_first_out[c] = _BIG
    time_last_out[c] = -_BIG
    time_sum_out[c] = wp.float64(0.0)
    for k in range(3):
        sum_out[c, k] = wp.float64(0.0)
        bbox_min_out[c, k] = _BIG
        bbox_max_out[c, k] = -_BIG
    for k in range(6):
        cov_out[c, k] = wp.float64(0.0)


@wp.kernel
def accumulate_cluster_sums(
    points: wp.array(dtype=wp.vec3),  # [n] [m]
    reflectivity: wp.array(dtype=float),  # [n], NaN = none
    offset_s: wp.array(dtype=float),  # [n] [s]
    labels: wp.array(dtype=wp.int32),  # [n], -1 = noise
    point_count: wp.array(dtype=wp.int32),  # [1] points (threads beyond it return)
    # outputs
    count_out: wp.array(dtype=wp.int32),
    sum_out: wp.array2d(dtype=wp.float64),
    bbox_min_out: wp.array2d(dtype=float),
    bbox_max_out: wp.array2d(dtype=float),
    refl_count_out: wp.array(dtype=wp.int32),
    refl_sum_out: wp.array(dtype=wp.float64),
    refl_max_out: wp.array(dtype=float),
    time_first_out: wp.array(dtype=float),
    time_last_out: wp.array(dtype=float),
    time_sum_out: wp.array(dtype=wp.float64),
):
    i = wp.tid()
    if i >= point_count[0]:
        return
    c = labels[i]
    if c < 0 or c >= count_out.shape[0]:
        return  # noise, or a cluster past the capacity (the wrapper sees the count and grows)
    p = points[i]
    wp.atomic_add(count_out, c, 1)
    for k in range(3):
        wp.atomic_add(sum_out, c, k, wp.float64(p[k]))
        wp.atomic_min(bbox_min_out, c, k, p[k])
        wp.atomic_max(bbox_max_out, c, k, p[k])
    r = reflectivity[i]
    if wp.isfinite(r):
        wp.atomic_add(refl_count_out, c, 1)
        wp.atomic_add(refl_sum_out, c, wp.float64(r))
        wp.atomic_max(refl_max_out, c, r)
    t = offset_s[i]
    wp.atomic_min(time_first_out, c, t)
    wp.atomic_max(time_last_out, c, t)
    wp.atomic_add(time_sum_out, c, wp.float64(t))


@wp.kernel
def accumulate_cluster_covariance(
    points: wp.array(dtype=wp.vec3),
    labels: wp.array(dtype=wp.int32),
    point_count: wp.array(dtype=wp.int32),  # [1] points (threads beyond it return)
    count: wp.array(dtype=wp.int32),  # [C]
    sums: wp.array2d(dtype=wp.float64),  # [C, 3]
    # outputs
    cov_out: wp.array2d(dtype=wp.float64),  # [C, 6]
):
    i = wp.tid()
    if i >= point_count[0]:
        return
    c = labels[i]
    if c < 0 or c >= count.shape[0]:
        return
    p = points[i]
    inv = wp.float64(1.0) / wp.float64(count[c])
    dx = wp.float64(p[0]) - sums[c, 0] * inv
    dy = wp.float64(p[1]) - sums[c, 1] * inv
    dz = wp.float64(p[2]) - sums[c, 2] * inv
    wp.atomic_add(cov_out, c, 0, dx * dx)
    wp.atomic_add(cov_out, c, 1, dx * dy)
    wp.atomic_add(cov_out, c, 2, dx * dz)
    wp.atomic_add(cov_out, c, 3, dy * dy)
    wp.atomic_add(cov_out, c, 4, dy * dz)
    wp.atomic_add(cov_out, c, 5, dz * dz)


@wp.kernel
def finish_cluster_table(
    cluster_count: wp.array(dtype=wp.int32),  # [1] clusters (threads beyond it or the capacity return)
    count: wp.array(dtype=wp.int32),
    bbox_min: wp.array2d(dtype=float),
    bbox_max: wp.array2d(dtype=float),
    time_first: wp.array(dtype=float),
    time_last: wp.array(dtype=float),
    sums: wp.array2d(dtype=wp.float64),
    refl_count: wp.array(dtype=wp.int32),
    refl_sum: wp.array(dtype=wp.float64),
    time_sum: wp.array(dtype=wp.float64),
    cov: wp.array2d(dtype=wp.float64),
    # outputs
    centroid_out: wp.array(dtype=wp.vec3),  # [C] [m]
    range_out: wp.array(dtype=float),  # [C] centroid distance to the sensor [m]
    refl_mean_out: wp.array(dtype=float),  # [C], NaN without reflectivity
    refl_max_out: wp.array(dtype=float),  # [C], set to NaN without reflectivity
    time_mean_out: wp.array(dtype=float),  # [C] [s]
    covariance_out: wp.array(dtype=wp.mat33),  # [C] population covariance [m^2]
    rows_out: wp.array2d(dtype=wp.float64),  # [C, ROW_WIDTH] the whole row, for one host copy
):
    c = wp.tid()
    if c >= cluster_count[0]:
        return
    inv = wp.float64(1.0) / wp.float64(count[c])
    x = sums[c, 0] * inv
    y = sums[c, 1] * inv
    z = sums[c, 2] * inv
    centroid_out[c] = wp.vec3(float(x), float(y), float(z))
    range_out[c] = float(wp.sqrt(x * x + y * y + z * z))
    nan = wp.nan
    if refl_count[c] > 0:
        refl_mean_out[c] = float(refl_sum[c] / wp.float64(refl_count[c]))
    else:
        refl_mean_out[c] = nan
        refl_max_out[c] = nan
    time_mean_out[c] = float(time_sum[c] * inv)
    xx = float(cov[c, 0] * inv)
    xy = float(cov[c, 1] * inv)
    xz = float(cov[c, 2] * inv)
    yy = float(cov[c, 3] * inv)
    yz = float(cov[c, 4] * inv)
    zz = float(cov[c, 5] * inv)
    cv = wp.mat33(xx, xy, xz, xy, yy, yz, xz, yz, zz)
    covariance_out[c] = cv
    # the row as the host table reads it (float64 holds every float32 and int32 exactly)
    rows_out[c, ROW_COUNT] = wp.float64(count[c])
    cen = centroid_out[c]
    for k in range(3):
        rows_out[c, ROW_CENTROID + k] = wp.float64(cen[k])
        rows_out[c, ROW_BBOX_MIN + k] = wp.float64(bbox_min[c, k])
        rows_out[c, ROW_BBOX_MAX + k] = wp.float64(bbox_max[c, k])
        for j in range(3):
            rows_out[c, ROW_COVARIANCE + 3 * k + j] = wp.float64(cv[k, j])
    rows_out[c, ROW_REFLECTIVITY_MEAN] = wp.float64(refl_mean_out[c])
    rows_out[c, ROW_REFLECTIVITY_MAX] = wp.float64(refl_max_out[c])
    rows_out[c, ROW_RANGE] = wp.float64(range_out[c])
    rows_out[c, ROW_OFFSET_FIRST] = wp.float64(time_first[c])
    rows_out[c, ROW_OFFSET_LAST] = wp.float64(time_last[c])
    rows_out[c, ROW_OFFSET_MEAN] = wp.float64(time_mean_out[c])
