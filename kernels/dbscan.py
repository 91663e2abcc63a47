"""Warp kernels of the exact DBSCAN: the phases both neighbour searches share, the labels
(wrapper: liswarm/stages/cluster.py; the searches: kernels/dbscan_search.py).

Semantics follow scikit-learn: q is a neighbour of p when ||p - q|| <= eps (p counts itself), a
point is core with at least ``min_points`` neighbours, clusters are numbered by their smallest core
index and a border point joins the cluster of smallest number among its core neighbours.

Distances are tested in float32 first; pairs whose squared distance lies within a relative 1e-5 of
eps^2 are re-tested in float64 from the float32 coordinates, the arithmetic scikit-learn uses, so
near-ties are decided the same way. (On CUDA the compiler may fuse that float64 sum into FMAs;
this can only matter for a squared distance within one float64 ulp of eps^2 that is not exactly
representable, a case random or grid-aligned data does not produce.)

Each search (sorted cells, hash grid) loops over a point's candidates in its own kernels and hands
each candidate to the phase functions here (`_write_core`, `_join_core_neighbor`,
`_scatter_core_point`, `_closer_root`), so the core, union and border rules are written once.
Parent -1 marks a non-core point throughout.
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
    # parents always have a smaller input index, so a stale read can only delay, never loop;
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
def _union(parent: wp.array(dtype=wp.int32), order: wp.array(dtype=wp.int32), a: int, b: int):
    # hook the root of larger input index under the smaller: every final root is the point of
    # smallest input index in its set, whatever order the threads run in; returns a root the
    # merged set had (a point that stays in the set: a cheap same-set witness for the caller)
    while True:
        ra = _find_root(parent, a)
        rb = _find_root(parent, b)
        if ra == rb:
            return ra
        lo = ra
        hi = rb
        if order[rb] < order[ra]:
            lo = rb
            hi = ra
        old = wp.atomic_cas(parent, hi, hi, lo)
        if old == hi:
            return lo
        # hi was hooked meanwhile; old is its current parent (read atomically), continue from there
        a = lo
        b = old


# ---- the phases both searches share: a neighbour search loops over a point's candidates and
# hands each to these

@wp.func
def _write_core(
    i: int,
    neighbors: int,  # neighbours found within eps (the count may stop at min_points)
    min_points: int,
    # outputs
    core_out: wp.array(dtype=wp.int32),
    parent_out: wp.array(dtype=wp.int32),
):
    # core phase: a core point starts as its own set, a non-core point carries parent -1
    if neighbors >= min_points:
        core_out[i] = 1
        parent_out[i] = i
    else:
        core_out[i] = 0
        parent_out[i] = -1


@wp.func
def _join_core_neighbor(
    points: wp.array(dtype=wp.vec3),
    i: int,  # the thread's core point (sorted index)
    j: int,  # a candidate with j < i (each pair once, from its larger sorted index)
    mate: int,  # i's parent when the thread began
    mate2: int,  # a root i's set had at its last union (i itself before any)
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    order: wp.array(dtype=wp.int32),
    # outputs
    parent_out: wp.array(dtype=wp.int32),  # -1 marks a non-core point
):
    # union phase: any point that was ever an ancestor of i stays in i's set, so a candidate whose
    # parent is one of these witnesses is already joined (no find, no distance test); returns
    # the witness to keep
    pj = parent_out[j]
    if pj >= 0 and pj != mate and pj != mate2 and pj != i:
        if _within_eps(points[i], points[j], eps2_lo, eps2_hi, eps2_64):
            return _union(parent_out, order, i, j)
    return mate2


@wp.func
def _scatter_core_point(
    t: int,  # sorted index
    count: int,
    core: wp.array(dtype=wp.int32),  # sorted order
    root: wp.array(dtype=wp.int32),  # sorted order: input index of a core point's root
    order: wp.array(dtype=wp.int32),
    # outputs
    core_in_order_out: wp.array(dtype=wp.int32),  # [n] input order
    flag_out: wp.array(dtype=wp.int32),  # input order, zeroed before: 1 at each cluster root
):
    # border phase, first part: core flags to input order and the (sparse) root flags; returns
    # 1 for a non-core point, whose root the search then looks for among its core neighbours
    if t >= count:
        core_in_order_out[t] = 0  # rows past the count (a capacity-wide launch)
        return 0
    i = order[t]
    if core[t] != 0:
        core_in_order_out[i] = 1
        if root[t] == i:
            flag_out[i] = 1
        return 0
    core_in_order_out[i] = 0
    return 1


@wp.func
def _closer_root(
    best: int,  # smallest root found so far, -1 = none
    p: wp.vec3,  # the border point
    j: int,  # a candidate
    points: wp.array(dtype=wp.vec3),
    core: wp.array(dtype=wp.int32),
    root: wp.array(dtype=wp.int32),
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
):
    # border phase: a border point joins the cluster of smallest root among its core neighbours
    if core[j] != 0:
        rj = root[j]
        if best < 0 or rj < best:
            if _within_eps(p, points[j], eps2_lo, eps2_hi, eps2_64):
                return rj
    return best


@wp.kernel
def flatten_roots(
    core: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    # outputs
    parent_out: wp.array(dtype=wp.int32),
    root_out: wp.array(dtype=wp.int32),  # [n] input index of a core point's root, -1 otherwise
):
    i = wp.tid()
    if i >= count[0]:
        return
    r = int(-1)
    if core[i] != 0:
        r = order[_find_root(parent_out, i)]
    root_out[i] = r


@wp.kernel
def write_cluster_labels(
    root: wp.array(dtype=wp.int32),  # [n] sorted order: input index of the cluster root, -1 = noise
    order: wp.array(dtype=wp.int32),
    rank: wp.array(dtype=wp.int32),  # input order: exclusive scan of the root flags
    flag: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),  # [1] points (threads beyond it return)
    # outputs
    labels_out: wp.array(dtype=wp.int32),  # [n] input order: cluster number, -1 = noise
    cluster_count_out: wp.array(dtype=wp.int32),  # [1]
):
    t = wp.tid()
    n = count[0]
    if t >= n:
        if t == 0:
            cluster_count_out[0] = 0  # an empty frame
        return
    r = root[t]
    label = int(-1)
    if r >= 0:
        label = rank[r]
    labels_out[order[t]] = label
    if t == n - 1:
        cluster_count_out[0] = rank[n - 1] + flag[n - 1]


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


@wp.kernel
def max_abs_coordinate(
    points: wp.array(dtype=wp.vec3),
    # outputs
    bound_out: wp.array(dtype=float),  # [1] largest |coordinate| [m]
):
    i = wp.tid()
    p = points[i]
    wp.atomic_max(bound_out, 0, wp.max(wp.abs(p[0]), wp.max(wp.abs(p[1]), wp.abs(p[2]))))
