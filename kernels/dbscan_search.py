"""Warp kernels of DBSCAN's two neighbour searches (wrapper: liswarm/stages/cluster.py).

Each search loops over a point's candidates and hands them to the shared phase functions of
kernels/dbscan.py (core count, union, border root), so both give the same labels.

- Hash grid (`*_grid`): `wp.HashGrid` queries on points gathered into grid-cell order.
- Sorted cells (`*_cells`, `union_core_subcells`): points sorted by an exact cell key; each
  cell's 9 neighbour runs are tight index ranges. The sorted-cell kernels also use octant
  sub-cells (diagonal < eps; see liswarm/stages/cluster.py): a dense sub-cell's points are hooked
  to its first sorted point, and the union runs a thread per sub-cell, each sub-cell's core
  points one node.
"""

import warp as wp

from liswarm.kernels.dbscan import (
    _closer_root,
    _find_root,
    _join_core_neighbor,
    _scatter_core_point,
    _union,
    _within_eps,
    _write_core,
)

wp.set_module_options({"enable_backward": False})


# ---- hash-grid neighbour search ---------------------------------------------------------------

@wp.kernel
def gather_points_by_cell(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),  # [n] positions in input order [m]
    # outputs
    sorted_out: wp.array(dtype=wp.vec3),  # [n] positions in grid-cell order [m]
    order_out: wp.array(dtype=wp.int32),  # [n] input index of each sorted point
):
    # working in cell order makes every neighbour loop read contiguous memory
    t = wp.tid()
    i = wp.hash_grid_point_id(grid, t)
    sorted_out[t] = points[i]
    order_out[t] = i


@wp.kernel
def mark_core_points_grid(
    grid: wp.uint64,  # built on the cell-sorted points
    points: wp.array(dtype=wp.vec3),  # [n] cell-sorted positions [m]
    radius: float,  # query radius [m]: eps plus a rounding margin so no neighbour's cell is missed
    point_count: wp.array(dtype=wp.int32),  # [1] points (the launch has exactly as many threads)
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    min_points: int,
    # outputs
    core_out: wp.array(dtype=wp.int32),  # [n] 1 = core
    parent_out: wp.array(dtype=wp.int32),  # [n] union-find parent: self for core points, -1 otherwise
):
    i = wp.tid()
    p = points[i]
    count = int(0)
    query = wp.hash_grid_query(grid, p, radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if _within_eps(p, points[j], eps2_lo, eps2_hi, eps2_64):
            count += 1
            if count >= min_points:
                break  # early exit: core is all we need to know
    _write_core(i, count, min_points, core_out, parent_out)


@wp.kernel
def union_core_points_grid(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    radius: float,
    point_count: wp.array(dtype=wp.int32),
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    core: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),  # [n] input index of each sorted point
    # outputs
    parent_out: wp.array(dtype=wp.int32),  # -1 marks a non-core point
):
    i = wp.tid()
    if core[i] == 0:
        return
    mate = parent_out[i]
    mate2 = i
    query = wp.hash_grid_query(grid, points[i], radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        if j < i:
            mate2 = _join_core_neighbor(points, i, j, mate, mate2, eps2_lo, eps2_hi, eps2_64, order, parent_out)


@wp.kernel
def assign_border_points_grid(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    radius: float,
    point_count: wp.array(dtype=wp.int32),  # [1] points (threads beyond it return)
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    core: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    # outputs
    root_out: wp.array(dtype=wp.int32),  # sorted order: read at core points, written at the others
    core_in_order_out: wp.array(dtype=wp.int32),  # [n] input order
    flag_out: wp.array(dtype=wp.int32),  # input order, zeroed before: 1 at each cluster root
):
    t = wp.tid()
    if _scatter_core_point(t, point_count[0], core, root_out, order, core_in_order_out, flag_out) == 0:
        return
    p = points[t]
    best = int(-1)
    query = wp.hash_grid_query(grid, p, radius)
    j = int(0)
    while wp.hash_grid_query_next(query, j):
        best = _closer_root(best, p, j, points, core, root_out, eps2_lo, eps2_hi, eps2_64)
    root_out[t] = best


# ---- sorted-cell neighbour search ------------------------------------------------------------
# Points sorted by a 64-bit cell key (x, y, z: `bits` each, offset by 2^(bits-1)) make the three cells
# (x+dx, y+dy, z-1..z+1) one contiguous run of sorted points; each cell stores its 9 runs, so a
# neighbour loop is 9 tight index ranges instead of a hash-grid iterator (no aliasing either).

@wp.func
def _pack_cell(ix: int, iy: int, iz: int, bits: int):
    # bits <= 21; the wrapper checks that every coordinate fits with two cells to spare
    offset = 1 << (bits - 1)
    b = wp.int64(bits)
    return (wp.int64(ix + offset) << (b + b)) | (wp.int64(iy + offset) << b) | wp.int64(iz + offset)


@wp.func
def _lower_bound_in(keys: wp.array(dtype=wp.int64), lo: int, hi: int, key: wp.int64):
    # first index in [lo, hi) whose key is >= key (hi if none); keys ascending
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@wp.func
def _lower_bound(keys: wp.array(dtype=wp.int64), n: int, key: wp.int64):
    return _lower_bound_in(keys, 0, n, key)


@wp.func
def _lower_bound_from(keys: wp.array(dtype=wp.int64), lo: int, n: int, key: wp.int64):
    # lower bound in [lo, n) by galloping from lo: O(log distance), for a key known to lie near
    step = int(1)
    hi = lo
    while hi < n:
        if keys[hi] >= key:
            break
        lo = hi + 1
        hi = hi + step
        step = step * 2
    return _lower_bound_in(keys, lo, wp.min(hi, n), key)


@wp.kernel
def compute_cell_keys(
    points: wp.array(dtype=wp.vec3),  # [n] input order [m]
    count: wp.array(dtype=wp.int32),
    cell_width: float,  # eps plus the rounding margin [m]; |coordinate| / width < 2^(bits-1) - 4
    bits: int,  # key bits per axis
    shift: int,  # 3: the low key bits hold the point's octant sub-cell (side cell_width / 2); 0: none
    # outputs
    keys_out: wp.array(dtype=wp.int64),  # [2n] (radix sort scratch)
    index_out: wp.array(dtype=wp.int32),  # [2n]
):
    i = wp.tid()
    index_out[i] = i
    if i >= count[0]:
        # rows past the count sort last: all key bits set, a pattern no cell in range has
        keys_out[i] = (wp.int64(1) << wp.int64(3 * bits + shift)) - wp.int64(1)
        return
    p = points[i]
    ix = int(wp.floor(p[0] / cell_width))
    iy = int(wp.floor(p[1] / cell_width))
    iz = int(wp.floor(p[2] / cell_width))
    key = _pack_cell(ix, iy, iz, bits)
    if shift > 0:
        # the octant within the cell; clamped so a rounding near a face never changes the cell
        # (the wrapper's sub-cell diagonal margin covers such a point being a hair outside)
        h = cell_width * 0.5
        ox = wp.clamp(int(wp.floor(p[0] / h)) - 2 * ix, 0, 1)
        oy = wp.clamp(int(wp.floor(p[1] / h)) - 2 * iy, 0, 1)
        oz = wp.clamp(int(wp.floor(p[2] / h)) - 2 * iz, 0, 1)
        key = (key << wp.int64(3)) | wp.int64(ox * 4 + oy * 2 + oz)
    keys_out[i] = key


@wp.kernel
def gather_points_by_key(
    keys: wp.array(dtype=wp.int64),  # [n] sorted
    index: wp.array(dtype=wp.int32),  # [n] input index per sorted key
    points: wp.array(dtype=wp.vec3),
    count: wp.array(dtype=wp.int32),
    shift: int,  # key bits below the cell key (the octant)
    # outputs
    sorted_out: wp.array(dtype=wp.vec3),
    order_out: wp.array(dtype=wp.int32),
    cell_start_out: wp.array(dtype=wp.int32),  # [n] 1 where a cell's run begins
    sub_start_out: wp.array(dtype=wp.int32),  # [n] 1 where a sub-cell's run begins
):
    t = wp.tid()
    if t >= count[0]:
        cell_start_out[t] = 0
        sub_start_out[t] = 0
        return
    i = index[t]
    sorted_out[t] = points[i]
    order_out[t] = i
    s = 0
    u = 0
    if t == 0:
        s = 1
        u = 1
    elif keys[t] != keys[t - 1]:
        u = 1
        if (keys[t] >> wp.int64(shift)) != (keys[t - 1] >> wp.int64(shift)):
            s = 1
    cell_start_out[t] = s
    sub_start_out[t] = u


@wp.kernel
def list_cells(
    keys: wp.array(dtype=wp.int64),  # [n] sorted
    cell_start: wp.array(dtype=wp.int32),
    cell_id: wp.array(dtype=wp.int32),  # [n] inclusive scan of cell_start (cell number + 1)
    sub_start: wp.array(dtype=wp.int32),
    sub_id: wp.array(dtype=wp.int32),  # [n] inclusive scan of sub_start (sub-cell number + 1)
    count: wp.array(dtype=wp.int32),
    shift: int,  # key bits below the cell key
    # outputs
    cell_key_out: wp.array(dtype=wp.int64),  # [cells] key of each occupied cell, ascending
    cell_begin_out: wp.array(dtype=wp.int32),  # [cells] first sorted point of the cell
    cell_end_out: wp.array(dtype=wp.int32),  # [cells] one past its last
    sub_begin_out: wp.array(dtype=wp.int32),  # [sub-cells] first sorted point
    sub_end_out: wp.array(dtype=wp.int32),  # [sub-cells] one past its last
):
    t = wp.tid()
    n = count[0]
    if t >= n:
        return
    c = cell_id[t] - 1
    if cell_start[t] != 0:
        cell_key_out[c] = keys[t] >> wp.int64(shift)
        cell_begin_out[c] = t
    u = sub_id[t] - 1
    if sub_start[t] != 0:
        sub_begin_out[u] = t
    if t == n - 1:
        cell_end_out[c] = n
        sub_end_out[u] = n
    else:
        if cell_start[t + 1] != 0:
            cell_end_out[c] = t + 1
        if sub_start[t + 1] != 0:
            sub_end_out[u] = t + 1


@wp.kernel
def find_neighbor_runs(
    cell_key: wp.array(dtype=wp.int64),
    cell_begin: wp.array(dtype=wp.int32),
    cell_end: wp.array(dtype=wp.int32),
    cell_start: wp.array(dtype=wp.int32),
    cell_id: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),
    bits: int,
    # outputs
    runs_out: wp.array2d(dtype=wp.vec2i),  # [cells, 9] sorted-point ranges [begin, end)
):
    # a thread per occupied cell (threads past the cell count return): no idle lanes
    c = wp.tid()
    n = count[0]
    if n <= 0:
        return
    cells = cell_id[n - 1]
    if c >= cells:
        return
    key = cell_key[c]
    offset = 1 << (bits - 1)
    sh = wp.int64(bits)
    mask = (wp.int64(1) << sh) - wp.int64(1)
    iz = int(key & mask) - offset
    iy = int((key >> sh) & mask) - offset
    ix = int(key >> (sh + sh)) - offset
    r = int(0)
    for dx in range(-1, 2):
        m = int(0)
        for dy in range(-1, 2):
            hi_key = _pack_cell(ix + dx, iy + dy, iz + 1, bits)
            lo_key = _pack_cell(ix + dx, iy + dy, iz - 1, bits)
            if dy == -1:
                m = _lower_bound(cell_key, cells, lo_key)
            else:
                # the next row (y + 1) starts a few occupied cells further on: gallop from here
                m = _lower_bound_from(cell_key, m, cells, lo_key)
            b = int(0)
            e = int(0)
            # the row's (at most 3) occupied cells are consecutive in key order and in points
            if m < cells:
                if cell_key[m] <= hi_key:
                    b = cell_begin[m]
                    e = cell_end[m]
                    m += 1
                    while m < cells:
                        if cell_key[m] > hi_key:
                            break
                        e = cell_end[m]
                        m += 1
            runs_out[c, r] = wp.vec2i(b, e)
            r += 1


@wp.kernel
def mark_core_points_cells(
    points: wp.array(dtype=wp.vec3),  # [n] cell-sorted [m]
    cell_id: wp.array(dtype=wp.int32),
    runs: wp.array2d(dtype=wp.vec2i),
    point_count: wp.array(dtype=wp.int32),  # [1] points (threads beyond it return)
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    min_points: int,
    sub_id: wp.array(dtype=wp.int32),  # [n] sub-cell number + 1 of each sorted point
    sub_begin: wp.array(dtype=wp.int32),  # [sub-cells] first sorted point
    sub_end: wp.array(dtype=wp.int32),  # [sub-cells] one past the last
    blocks: int,  # 1: sub-cells on (octant keys, diagonal < eps); 0: off, no sub-cell is dense
    # outputs
    core_out: wp.array(dtype=wp.int32),
    parent_out: wp.array(dtype=wp.int32),  # self for core points, -1 otherwise; dense: the sub-cell's first
    block_end_out: wp.array(dtype=wp.int32),  # [n] at a sub-cell's first point its end (sub-cells on), else 0
):
    i = wp.tid()
    if i >= point_count[0]:
        return
    s = sub_id[i] - 1
    sb = sub_begin[s]
    se = sub_end[s]
    be = 0
    if i == sb and blocks != 0:
        be = se
    block_end_out[i] = be
    if blocks != 0 and se - sb >= min_points:
        # a dense sub-cell's points are all within eps of each other (diagonal < eps): all core,
        # one set; its first sorted point has the smallest input index (stable sort), so hooking
        # the others under it keeps every parent below its child in input order
        core_out[i] = 1
        parent_out[i] = sb
        return
    p = points[i]
    c = cell_id[i] - 1
    count = int(0)
    for r in range(9):
        run = runs[c, r]
        for j in range(run[0], run[1]):
            if _within_eps(p, points[j], eps2_lo, eps2_hi, eps2_64):
                count += 1
                if count >= min_points:
                    break
        if count >= min_points:
            break  # early exit: core is all we need to know
    _write_core(i, count, min_points, core_out, parent_out)


@wp.func
def _first_core(parent: wp.array(dtype=wp.int32), b: int, e: int):
    # the first core point (parent >= 0) in [b, e), or e; a sub-cell that is not dense has fewer
    # than min_points points, so this is short
    f = b
    while f < e:
        if parent[f] >= 0:
            return f
        f += 1
    return e


@wp.kernel
def union_core_points_cells(
    points: wp.array(dtype=wp.vec3),
    cell_id: wp.array(dtype=wp.int32),
    runs: wp.array2d(dtype=wp.vec2i),
    point_count: wp.array(dtype=wp.int32),  # [1] points (threads beyond it return)
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    order: wp.array(dtype=wp.int32),
    # outputs
    parent_out: wp.array(dtype=wp.int32),  # -1 marks a non-core point
):
    # sub-cells off: a thread per core point, every earlier core neighbour candidate on its own
    i = wp.tid()
    if i >= point_count[0]:
        return
    mate = parent_out[i]
    if mate < 0:
        return  # not core
    mate2 = i
    c = cell_id[i] - 1
    for r in range(9):
        run = runs[c, r]
        # each core pair once, from its larger sorted index: runs are sorted, so clip them at i
        for j in range(run[0], wp.min(run[1], i)):
            mate2 = _join_core_neighbor(points, i, j, mate, mate2, eps2_lo, eps2_hi, eps2_64, order, parent_out)


@wp.func
def _subcell_coord(key: wp.int64, bits: int):
    # integer octant coordinates (2 * cell + octant) of a sorted key with 3 octant bits
    offset = 1 << (bits - 1)
    sh = wp.int64(bits)
    mask = (wp.int64(1) << sh) - wp.int64(1)
    c = key >> wp.int64(3)
    o = int(key & wp.int64(7))
    iz = int(c & mask) - offset
    iy = int((c >> sh) & mask) - offset
    ix = int(c >> (sh + sh)) - offset
    return wp.vec3i(2 * ix + o // 4, 2 * iy + (o // 2) % 2, 2 * iz + o % 2)


@wp.func
def _subcell_gap(a: int, b: int, side: float, slack: float):
    # a lower bound on the distance along one axis between points of sub-cells a and b [m]
    g = wp.max(wp.abs(a - b) - 1, 0)
    return wp.max(float(g) * side - slack, 0.0)


@wp.kernel
def union_core_subcells(
    points: wp.array(dtype=wp.vec3),  # [n] cell-sorted [m]
    cell_id: wp.array(dtype=wp.int32),
    runs: wp.array2d(dtype=wp.vec2i),
    point_count: wp.array(dtype=wp.int32),  # [1] points
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    keys: wp.array(dtype=wp.int64),  # [n] sorted keys, 3 octant bits
    sub_id: wp.array(dtype=wp.int32),
    sub_begin: wp.array(dtype=wp.int32),
    sub_end: wp.array(dtype=wp.int32),
    block_end: wp.array(dtype=wp.int32),  # from mark_core_points_cells (sub-cells on)
    order: wp.array(dtype=wp.int32),
    bits: int,
    side: float,  # sub-cell side [m]
    slack: float,  # float32 binning slack per side [m]
    # outputs
    parent_out: wp.array(dtype=wp.int32),  # -1 marks a non-core point
):
    # a thread per occupied sub-cell: the core points of a sub-cell are mutually within eps, so
    # each sub-cell is one node (its first core point, the smallest input index of them), joined
    # to an earlier neighbouring sub-cell when some core pair of the two lies within eps
    u = wp.tid()
    n = point_count[0]
    if n <= 0:
        return
    if u >= sub_id[n - 1]:
        return
    b = sub_begin[u]
    e = sub_end[u]
    f = _first_core(parent_out, b, e)
    if f >= e:
        return
    for k in range(f + 1, e):
        # only this thread writes these points (no other thread ever unions them), and the
        # stable sort put f before them in input order
        if parent_out[k] >= 0:
            parent_out[k] = f
    own = _subcell_coord(keys[b], bits)
    gap2 = eps2_hi
    c = cell_id[b] - 1
    for r in range(9):
        run = runs[c, r]
        j = run[0]
        stop = wp.min(run[1], b)  # each pair of sub-cells once, from the later one
        while j < stop:
            de = block_end[j]
            t = _subcell_coord(keys[j], bits)
            gx = _subcell_gap(own[0], t[0], side, slack)
            gy = _subcell_gap(own[1], t[1], side, slack)
            gz = _subcell_gap(own[2], t[2], side, slack)
            if gx * gx + gy * gy + gz * gz <= gap2:
                g = _first_core(parent_out, j, de)
                if g < de:
                    if _find_root(parent_out, g) != _find_root(parent_out, f):
                        joined = int(0)
                        for s in range(f, e):
                            if parent_out[s] >= 0:
                                p = points[s]
                                for q in range(g, de):
                                    if parent_out[q] >= 0:
                                        if _within_eps(p, points[q], eps2_lo, eps2_hi, eps2_64):
                                            joined = 1
                                            break
                            if joined != 0:
                                break
                        if joined != 0:
                            _union(parent_out, order, f, g)
            j = de


@wp.kernel
def assign_border_points_cells(
    points: wp.array(dtype=wp.vec3),
    cell_id: wp.array(dtype=wp.int32),
    runs: wp.array2d(dtype=wp.vec2i),
    point_count: wp.array(dtype=wp.int32),  # [1] points (threads beyond it return)
    eps2_lo: float,
    eps2_hi: float,
    eps2_64: wp.float64,
    core: wp.array(dtype=wp.int32),
    order: wp.array(dtype=wp.int32),
    # outputs
    root_out: wp.array(dtype=wp.int32),  # sorted order: read at core points, written at the others
    core_in_order_out: wp.array(dtype=wp.int32),  # [n] input order
    flag_out: wp.array(dtype=wp.int32),  # input order, zeroed before: 1 at each cluster root
):
    t = wp.tid()
    if _scatter_core_point(t, point_count[0], core, root_out, order, core_in_order_out, flag_out) == 0:
        return
    p = points[t]
    c = cell_id[t] - 1
    best = int(-1)
    for r in range(9):
        run = runs[c, r]
        for j in range(run[0], run[1]):
            best = _closer_root(best, p, j, points, core, root_out, eps2_lo, eps2_hi, eps2_64)
    root_out[t] = best
