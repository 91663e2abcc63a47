"""Warp kernels of the exact hash-grid DBSCAN (wrapper: liswarm/stages/cluster.py).

Semantics follow scikit-learn: q is a neighbour of p when ||p - q|| <= eps (p counts itself), a
point is core with at least ``min_points`` neighbours, clusters are numbered by their smallest core
index and a border point joins the cluster of smallest number among its core neighbours.

Distances are tested in float32 first; pairs whose squared distance lies within a relative 1e-5 of
eps^2 are re-tested in float64 from the float32 coordinates, the arithmetic scikit-learn uses, so
near-ties are decided the same way.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _within_eps(
    p: wp.vec3,
    q: wp.vec3,
    eps2_lo: float,  # eps^2 (1 - 1e-5): surely inside below this [m^2]
    eps2_hi: float,  # eps^2 (1 + 1e-5): surely outside above this [m^2]
    eps2_64: wp.float64,  # eps^2 in float64, scikit-learn's threshold [m^2]
):
    d = p - q
    d2 = wp.dot(d, d)
    if d2 < eps2_lo:
        return True
    if d2 > eps2_hi:
        return False
    dx = wp.float64(p[0]) - wp.float64(q[0])
    dy = wp.float64(p[1]) - wp.float64(q[1])
    dz = wp.float64(p[2]) - wp.float64(q[2])
    return dx * dx + dy * dy + dz * dz <= eps2_64


@wp.func
def _find_root(parent: wp.array(dtype=wp.int32), i: int):
    # parents always point to smaller indices, so a stale read can only delay, never loop;
    # path halving writes only ancestors, which is a benign race
    p = parent[i]
    while p != i:
        gp = parent[p]
        if gp != p:
            parent[i] = gp
        i = p
        p = gp
    return i


@wp.func
def _union(parent: wp.array(dtype=wp.int32), a: int, b: int):
    # hook the larger root under the smaller: every final root is the smallest index of its set,
    # whatever order the threads run in
    while True:
        ra = _find_root(parent, a)
        rb = _find_root(parent, b)
        if ra == rb:
            return
        lo = wp.min(ra, rb)
        hi = wp.max(ra, rb)
        old = wp.atomic_cas(parent, hi, hi, lo)
        if old == hi:
            return
        # hi was hooked meanwhile; old is its current parent (read atomically), continue from there
        a = lo
        b = old


@wp.kernel
def mark_core_points(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),  # [n] positions [m]
    eps: float,  # query radius [m] (slightly above eps so no neighbour's cell is missed)
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    min_points: int,
    # outputs
    core_out: wp.array(dtype=wp.int32),  # [n] 1 = core
    parent_out: wp.array(dtype=wp.int32),  # [n] union-find parent, set to self
):
    t = wp.tid()
    i = wp.hash_grid_point_id(grid, t)  # visit points cell by cell for coherent memory access
    p = points[i]
    count = int(0)
    query = wp.hash_grid_query(grid, p, eps)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if _within_eps(p, points[j], eps2_lo, eps2_hi, eps2_64):
            count += 1
            if count >= min_points:
                break  # early exit: core is all we need to know
    core = 0
    if count >= min_points:
        core = 1
    core_out[i] = core
    parent_out[i] = i


@wp.kernel
def union_core_points(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    eps: float,
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    core: wp.array(dtype=wp.int32),
    # outputs
    parent_out: wp.array(dtype=wp.int32),
):
    t = wp.tid()
    i = wp.hash_grid_point_id(grid, t)
    if core[i] == 0:
        return
    p = points[i]
    query = wp.hash_grid_query(grid, p, eps)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        # each core pair once, from its larger index
        if j < i and core[j] != 0:
            # cheap test first: already in one set (the common case inside a dense cluster)
            if parent_out[j] != parent_out[i] or parent_out[i] == i:
                if _within_eps(p, points[j], eps2_lo, eps2_hi, eps2_64):
                    _union(parent_out, i, j)


@wp.kernel
def flatten_roots(
    core: wp.array(dtype=wp.int32),
    # outputs
    parent_out: wp.array(dtype=wp.int32),
    root_out: wp.array(dtype=wp.int32),  # [n] root of a core point, -1 otherwise
):
    i = wp.tid()
    r = int(-1)
    if core[i] != 0:
        r = _find_root(parent_out, i)
    root_out[i] = r


@wp.kernel
def assign_border_points(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    eps: float,
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    core: wp.array(dtype=wp.int32),
    # outputs
    root_out: wp.array(dtype=wp.int32),  # read at core points, written at the others
):
    t = wp.tid()
    i = wp.hash_grid_point_id(grid, t)
    if core[i] != 0:
        return
    p = points[i]
    best = int(-1)
    query = wp.hash_grid_query(grid, p, eps)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if core[j] != 0:
            r = root_out[j]
            if best < 0 or r < best:
                if _within_eps(p, points[j], eps2_lo, eps2_hi, eps2_64):
                    best = r
    root_out[i] = best


@wp.kernel
def flag_cluster_roots(
    core: wp.array(dtype=wp.int32),
    root: wp.array(dtype=wp.int32),
    # outputs
    flag_out: wp.array(dtype=wp.int32),  # [n] 1 where a cluster's smallest core index sits
):
    i = wp.tid()
    f = 0
    if core[i] != 0 and root[i] == i:
        f = 1
    flag_out[i] = f


@wp.kernel
def write_cluster_labels(
    root: wp.array(dtype=wp.int32),
    rank: wp.array(dtype=wp.int32),  # exclusive scan of the root flags
    flag: wp.array(dtype=wp.int32),
    n: int,
    # outputs
    labels_out: wp.array(dtype=wp.int32),  # [n] cluster number, -1 = noise
    cluster_count_out: wp.array(dtype=wp.int32),  # [1]
):
    i = wp.tid()
    r = root[i]
    label = int(-1)
    if r >= 0:
        label = rank[r]
    labels_out[i] = label
    if i == n - 1:
        cluster_count_out[0] = rank[i] + flag[i]


@wp.kernel
def check_finite_points(
    points: wp.array(dtype=wp.vec3),
    # outputs
    bad_out: wp.array(dtype=wp.int32),  # [1] smallest index of a NaN/inf row, or n
):
    i = wp.tid()
    p = points[i]
    if not (wp.isfinite(p[0]) and wp.isfinite(p[1]) and wp.isfinite(p[2])):
        wp.atomic_min(bad_out, 0, i)
