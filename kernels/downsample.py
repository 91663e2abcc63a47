"""Warp kernels of the distance-aware voxel grid (wrapper: liswarm/stages/downsample.py).

A point's voxel size is a step function of its range (band b: edges[b-1] <= range < edges[b]).
Its voxel key packs the band and the voxel coordinates, so voxels of different sizes never merge:
bits 62-60 band, 59-40 x, 39-20 y, 19-0 z (each coordinate offset by 2^19). A point whose voxel
coordinate does not fit 20 bits gets a key of its own (band field 7, its index below) and passes
through unmerged, so nothing is ever merged wrongly.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

_OFFSET = 524288  # 2^19
_PASS_BAND = 7


@wp.func
def _range_band(r2: float, edges: wp.array(dtype=float), edge_count: int):
    b = int(0)
    for k in range(edge_count):
        e = edges[k]
        if r2 >= e * e:
            b = k + 1
    return b


@wp.kernel
def compute_voxel_keys(
    points: wp.array(dtype=wp.vec3),  # [n] [m], sensor at the origin
    edges: wp.array(dtype=float),  # [B-1] band edges [m], ascending
    sizes: wp.array(dtype=float),  # [B] voxel edge per band [m]
    edge_count: int,
    count: wp.array(dtype=wp.int32),  # [1] points (rows past it get a key that sorts last)
    # outputs
    keys_out: wp.array(dtype=wp.int64),  # [2n] (radix sort scratch) packed voxel keys
    index_out: wp.array(dtype=wp.int32),  # [2n] point index carried through the sort
    passed_out: wp.array(dtype=wp.int32),  # [1] points whose voxel did not fit the key
):
    i = wp.tid()
    index_out[i] = i
    if i >= count[0]:
        # above every real key (whose top bits hold band <= 7 below bit 63): sorts after them
        keys_out[i] = wp.int64(9223372036854775807)
        return
    p = points[i]
    b = _range_band(wp.dot(p, p), edges, edge_count)
    v = sizes[b]
    fx = wp.floor(p[0] / v)
    fy = wp.floor(p[1] / v)
    fz = wp.floor(p[2] / v)
    lim = float(_OFFSET)
    key = wp.int64(0)
    if wp.max(wp.abs(fx), wp.max(wp.abs(fy), wp.abs(fz))) >= lim:
        key = (wp.int64(_PASS_BAND) << wp.int64(60)) | wp.int64(i)
        wp.atomic_add(passed_out, 0, 1)
    else:
        ix = wp.int64(int(fx) + _OFFSET)
        iy = wp.int64(int(fy) + _OFFSET)
        iz = wp.int64(int(fz) + _OFFSET)
        key = (wp.int64(b) << wp.int64(60)) | (ix << wp.int64(40)) | (iy << wp.int64(20)) | iz
    keys_out[i] = key


@wp.kernel
def mark_voxel_starts(
    keys: wp.array(dtype=wp.int64),  # [n] sorted keys
    count: wp.array(dtype=wp.int32),  # [1] points
    # outputs
    start_out: wp.array(dtype=wp.int32),  # [n] 1 where a voxel's run begins
):
    t = wp.tid()
    s = 0
    if t >= count[0]:
        s = 0
    elif t == 0:
        s = 1
    elif keys[t] != keys[t - 1]:
        s = 1
    start_out[t] = s


@wp.kernel
def reduce_voxels(
    keys: wp.array(dtype=wp.int64),  # [n] sorted keys
    index: wp.array(dtype=wp.int32),  # [n] point index of each sorted key
    start: wp.array(dtype=wp.int32),  # [n] run starts
    voxel_id: wp.array(dtype=wp.int32),  # [n] inclusive scan of the starts (voxel number + 1)
    points: wp.array(dtype=wp.vec3),
    reflectivity: wp.array(dtype=float),  # NaN = none
    offset_s: wp.array(dtype=float),
    count: wp.array(dtype=wp.int32),  # [1] points
    # outputs
    centroid_out: wp.array(dtype=wp.vec3),  # [V] mean position [m]
    reflectivity_out: wp.array(dtype=float),  # [V] mean finite reflectivity, NaN if none
    offset_out: wp.array(dtype=float),  # [V] earliest point time [s]
    count_out: wp.array(dtype=wp.int32),  # [V] points merged
    voxel_count_out: wp.array(dtype=wp.int32),  # [1]
):
    # one thread per run (its first sorted point) sums the run in input order: no atomics,
    # the same result on every device and every run
    t = wp.tid()
    n = count[0]
    if t >= n:
        if t == 0:
            voxel_count_out[0] = 0  # an empty frame
        return
    if t == n - 1:
        voxel_count_out[0] = voxel_id[t]
    if start[t] == 0:
        return
    key = keys[t]
    sx = wp.float64(0.0)
    sy = wp.float64(0.0)
    sz = wp.float64(0.0)
    rs = wp.float64(0.0)
    rc = int(0)
    first = float(3.0e38)
    c = int(0)
    u = t
    while u < n:
        if keys[u] != key:
            break
        i = index[u]
        p = points[i]
        sx += wp.float64(p[0])
        sy += wp.float64(p[1])
        sz += wp.float64(p[2])
        r = reflectivity[i]
        if wp.isfinite(r):
            rs += wp.float64(r)
            rc += 1
        first = wp.min(first, offset_s[i])
        c += 1
        u += 1
    v = voxel_id[t] - 1
    inv = wp.float64(1.0) / wp.float64(c)
    centroid_out[v] = wp.vec3(float(sx * inv), float(sy * inv), float(sz * inv))
    if rc > 0:
        reflectivity_out[v] = float(rs / wp.float64(rc))
    else:
        reflectivity_out[v] = wp.nan
    offset_out[v] = first
    count_out[v] = c
