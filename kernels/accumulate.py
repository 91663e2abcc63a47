"""Temporal accumulation kernels (device code only; wrapper: liswarm/stages/accumulate.py).

One frame, in launch order: group the clustered points by label into a ring slot (a stable radix
sort, then span marks), per-cluster float64 sums, the open predecessors of the last frames
predicted to now (flag, scan, fill), nearest-predecessor matching on a hash grid, predecessor
chains, least-squares velocities, and each cluster's segments and sums over its frames. The
padded [C, n, 4] gather itself is kernels/gather.py.

Tables of past frames are flat arrays indexed ``slot * cluster_capacity + cluster`` (chains:
times ``depth`` + step). ``age_slot[a]`` is the ring slot of the frame ``a`` frames back.
Every sum runs in the order of the host version it replaced (NumPy's pairwise order for row sums
over steps), so on the CPU backend the results are the same to the bit.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

NO_STEP = 1 << 28  # chain age past a chain's end: never below any frame limit

# columns of a per-cluster sample row, float64 [K, SAMPLE_ROW_WIDTH] (host decoder: liswarm/stages/accumulate.py)
SAMPLE_TOTAL = 0  # points accumulated over the cluster's frames
SAMPLE_FRAMES = 1  # frames they came from
SAMPLE_CENTRE = 2  # 2..4 mean of the accumulated (motion-compensated) points [m]
SAMPLE_RANGE = 5  # its distance to the sensor [m]
SAMPLE_VELOCITY = 6  # 6..8 least-squares velocity [m/s]
SAMPLE_ROW_WIDTH = 9

vec8d = wp.types.vector(length=8, dtype=wp.float64)


@wp.kernel
def compute_sort_keys(
    labels: wp.array(dtype=wp.int32),  # [M] cluster label, -1 = noise
    cluster_count: int,  # K: labels >= K are treated as noise
    # outputs
    keys_out: wp.array(dtype=wp.int32),  # [>= 2M] label, noise = K (sorts last)
    order_out: wp.array(dtype=wp.int32),  # [>= 2M] point index
):
    i = wp.tid()
    lab = labels[i]
    if lab < 0 or lab >= cluster_count:
        lab = cluster_count
    keys_out[i] = lab
    order_out[i] = i


@wp.kernel
def clear_cluster_spans(
    row_base: int,  # slot * cluster_capacity
    # outputs
    start_out: wp.array(dtype=wp.int32),  # table: first point of each cluster in its slot
    end_out: wp.array(dtype=wp.int32),  # [K] one past its last point
):
    c = wp.tid()
    start_out[row_base + c] = 0
    end_out[c] = 0


@wp.kernel
def mark_cluster_spans(
    keys: wp.array(dtype=wp.int32),  # [M] sorted labels (noise = K, last)
    point_count: int,  # M
    cluster_count: int,  # K
    row_base: int,  # slot * cluster_capacity
    # outputs
    start_out: wp.array(dtype=wp.int32),  # table
    end_out: wp.array(dtype=wp.int32),  # [K]
):
    i = wp.tid()
    k = keys[i]
    if k >= cluster_count:
        return
    if i == 0 or keys[i - 1] != k:
        start_out[row_base + k] = i
    if i == point_count - 1 or keys[i + 1] != k:
        end_out[k] = i + 1


@wp.kernel
def fill_cluster_ring(
    points: wp.array(dtype=wp.vec3),  # [M] clustered points [m]
    reflectivity: wp.array(dtype=wp.float32),  # [M] (NaN = none)
    offsets: wp.array(dtype=wp.float32),  # [M] point time after the frame start [s]
    keys: wp.array(dtype=wp.int32),  # [M] sorted labels
    order: wp.array(dtype=wp.int32),  # [M] point index of each sorted key
    cluster_count: int,  # K
    ring_base: int,  # slot * point_capacity
    # outputs
    ring_out: wp.array(dtype=wp.vec4),  # ring: x, y, z [m], reflectivity, grouped by cluster
    ring_offsets_out: wp.array(dtype=wp.float32),  # ring: point times [s]
):
    i = wp.tid()
    if keys[i] >= cluster_count:
        return
    src = order[i]
    p = points[src]
    ring_out[ring_base + i] = wp.vec4(p[0], p[1], p[2], reflectivity[src])
    ring_offsets_out[ring_base + i] = offsets[src]


@wp.kernel
def sum_cluster_rows(
    ring: wp.array(dtype=wp.vec4),
    ring_offsets: wp.array(dtype=wp.float32),
    ring_base: int,  # slot * point_capacity
    row_base: int,  # slot * cluster_capacity
    start: wp.array(dtype=wp.int32),  # table
    end: wp.array(dtype=wp.int32),  # [K]
    # outputs
    count_out: wp.array(dtype=wp.int32),  # table: points per cluster
    sums_out: wp.array(dtype=wp.vec3d),  # table: sum of xyz [m]
    offset_sums_out: wp.array(dtype=wp.float64),  # table: sum of point times [s]
    centroid_out: wp.array(dtype=wp.vec3d),  # table [m]
    has_child_out: wp.array(dtype=wp.int32),  # table: 1 once a later cluster continues it
):
    """Float64 sums over each cluster's points in input order (as np.bincount adds them)."""
    c = wp.tid()
    r = row_base + c
    first = start[r]
    last = end[c]
    sx = wp.float64(0.0)
    sy = wp.float64(0.0)
    sz = wp.float64(0.0)
    so = wp.float64(0.0)
    for i in range(first, last):
        p = ring[ring_base + i]
        sx += wp.float64(p[0])
        sy += wp.float64(p[1])
        sz += wp.float64(p[2])
        so += wp.float64(ring_offsets[ring_base + i])
    n = last - first
    d = wp.float64(wp.max(n, 1))
    count_out[r] = n
    sums_out[r] = wp.vec3d(sx, sy, sz)
    offset_sums_out[r] = so
    centroid_out[r] = wp.vec3d(sx / d, sy / d, sz / d)
    has_child_out[r] = 0


@wp.func
def _age_of(t: int, age_first: wp.array(dtype=wp.int32), ages: int):
    """Age (1..ages) whose candidate range [age_first[a - 1], age_first[a]) holds index t."""
    a = int(1)
    while a < ages and t >= age_first[a]:
        a += 1
    return a


@wp.kernel
def flag_open_candidates(
    age_first: wp.array(dtype=wp.int32),  # [ages + 1] first candidate index of age a + 1
    age_slot: wp.array(dtype=wp.int32),  # [ages + 1] ring slot of the frame a back
    has_child: wp.array(dtype=wp.int32),  # table
    ages: int,  # past frames in the history
    cluster_capacity: int,
    # outputs
    open_out: wp.array(dtype=wp.int32),  # [total] 1: a candidate predecessor
):
    """The previous frame's clusters, and older ones that nothing continued yet."""
    t = wp.tid()
    a = _age_of(t, age_first, ages)
    j = t - age_first[a - 1]
    flag = int(1)
    if a > 1 and has_child[age_slot[a] * cluster_capacity + j] != 0:
        flag = 0
    open_out[t] = flag


@wp.kernel
def fill_candidates(
    age_first: wp.array(dtype=wp.int32),
    age_slot: wp.array(dtype=wp.int32),
    age_time: wp.array(dtype=wp.float64),  # [ages + 1] frame times [s]
    open_flags: wp.array(dtype=wp.int32),  # [total]
    position: wp.array(dtype=wp.int32),  # [total] exclusive scan of open_flags
    centroid: wp.array(dtype=wp.vec3d),  # table
    velocity: wp.array(dtype=wp.vec3d),  # table
    chain_age: wp.array(dtype=wp.int32),  # table x depth: step 1 < NO_STEP when it had a predecessor
    ages: int,
    cluster_capacity: int,
    depth: int,
    time_s: wp.float64,  # the current frame's time [s]
    gate_m: wp.float64,  # gate one frame on, velocity known [m]
    growth_known_mps: wp.float64,  # the gate's growth with time, velocity known [m/s]
    growth_unknown_mps: wp.float64,  # and without a velocity estimate (a first sighting) [m/s]
    gate_max_m: wp.float64,
    # outputs
    cand_out: wp.array(dtype=wp.vec3d),  # [P] predicted position [m]
    cand_f32_out: wp.array(dtype=wp.vec3),  # [P] the same in float32 (hash grid)
    cand_age_out: wp.array(dtype=wp.int32),  # [P] frames back
    cand_idx_out: wp.array(dtype=wp.int32),  # [P] cluster index in that frame
    cand_gate2_out: wp.array(dtype=wp.float64),  # [P] squared gate of this candidate [m²]
):
    t = wp.tid()
    if open_flags[t] == 0:
        return
    a = _age_of(t, age_first, ages)
    j = t - age_first[a - 1]
    r = age_slot[a] * cluster_capacity + j
    dt = time_s - age_time[a]
    c = centroid[r]
    v = velocity[r]
    p = wp.vec3d(c[0] + v[0] * dt, c[1] + v[1] * dt, c[2] + v[2] * dt)
    k = position[t]
    cand_out[k] = p
    cand_f32_out[k] = wp.vec3(wp.float32(p[0]), wp.float32(p[1]), wp.float32(p[2]))
    cand_age_out[k] = a
    cand_idx_out[k] = j
    # the prediction's error grows with the time since the candidate was seen: slowly with a
    # velocity estimate, by up to the fastest target's speed for a first sighting
    growth = growth_unknown_mps
    if chain_age[r * depth + 1] < NO_STEP:
        growth = growth_known_mps
    g = wp.min(gate_m + growth * (time_s - age_time[a]), gate_max_m)
    cand_gate2_out[k] = g * g


@wp.kernel
def count_open_candidates(
    open_flags: wp.array(dtype=wp.int32),  # [total]
    position: wp.array(dtype=wp.int32),  # [total] exclusive scan
    total: int,
    # outputs
    count_out: wp.array(dtype=wp.int32),  # [1]
):
    count_out[0] = position[total - 1] + open_flags[total - 1]


@wp.kernel
def match_predecessors(
    grid: wp.uint64,  # HashGrid over cand_f32, cell width >= radius
    cand: wp.array(dtype=wp.vec3d),  # [P] predicted positions [m]
    cand_age: wp.array(dtype=wp.int32),  # [P]
    cand_idx: wp.array(dtype=wp.int32),  # [P]
    centroid: wp.array(dtype=wp.vec3d),  # table
    row_base: int,  # the current frame's slot * cluster_capacity
    cand_gate2: wp.array(dtype=wp.float64),  # [P] squared gate: a match is strictly nearer [m²]
    radius: float,  # grid lookup radius: the largest gate plus a float32 rounding margin [m]
    # outputs
    parent_out: wp.array(dtype=wp.int32),  # [K] predecessor's index in its frame, -1 none
    parent_age_out: wp.array(dtype=wp.int32),  # [K] frames back to it (0 none)
):
    """The youngest frame with a predicted cluster within its gate wins, then the nearest
    (exact float64; the grid only proposes), then the lower index: order-free."""
    c = wp.tid()
    q = centroid[row_base + c]
    best_age = int(1 << 30)
    best_idx = int(-1)
    best_d2 = wp.float64(0.0)
    query = wp.hash_grid_query(grid, wp.vec3(wp.float32(q[0]), wp.float32(q[1]), wp.float32(q[2])), radius)
    k = int(0)
    while wp.hash_grid_query_next(query, k):
        d = cand[k] - q
        d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        a = cand_age[k]
        j = cand_idx[k]
        if d2 < cand_gate2[k] and (
            a < best_age or (a == best_age and (d2 < best_d2 or (d2 == best_d2 and j < best_idx)))
        ):
            best_age = a
            best_idx = j
            best_d2 = d2
    if best_idx >= 0:
        parent_out[c] = best_idx
        parent_age_out[c] = best_age
    else:
        parent_out[c] = -1
        parent_age_out[c] = 0


@wp.kernel
def mark_continued(
    parent: wp.array(dtype=wp.int32),  # [K]
    parent_age: wp.array(dtype=wp.int32),  # [K]
    age_slot: wp.array(dtype=wp.int32),
    cluster_capacity: int,
    # outputs
    has_child_out: wp.array(dtype=wp.int32),  # table
):
    c = wp.tid()
    j = parent[c]
    if j >= 0:
        has_child_out[age_slot[parent_age[c]] * cluster_capacity + j] = 1


@wp.kernel
def link_cluster_chains(
    parent: wp.array(dtype=wp.int32),  # [K]
    parent_age: wp.array(dtype=wp.int32),  # [K]
    age_slot: wp.array(dtype=wp.int32),  # [L] after the current frame joined (age 0)
    history: int,  # L, frames in the history (the current one included)
    depth: int,  # steps per chain
    cluster_capacity: int,
    # outputs
    chain_age_out: wp.array(dtype=wp.int32),  # table x depth: frames back to step s
    chain_idx_out: wp.array(dtype=wp.int32),  # table x depth: cluster index of step s
):
    """Step 0 is the cluster itself; step s + 1 is step s of the parent's chain, its age raised by
    the parent's age (a parent in the frame that just left the history ends the chain)."""
    c = wp.tid()
    base = (age_slot[0] * cluster_capacity + c) * depth
    chain_age_out[base] = 0
    chain_idx_out[base] = c
    a = parent_age[c]
    j = parent[c]
    linked = j >= 0 and a < history
    pbase = int(0)
    if linked:
        pbase = (age_slot[a] * cluster_capacity + j) * depth
    for s in range(1, depth):
        if linked:
            chain_age_out[base + s] = wp.min(chain_age_out[pbase + s - 1] + a, NO_STEP)
            chain_idx_out[base + s] = chain_idx_out[pbase + s - 1]
        else:
            chain_age_out[base + s] = NO_STEP
            chain_idx_out[base + s] = 0


@wp.func
def _step_time(chain_age: wp.array(dtype=wp.int32), i: int, history: int, age_back: wp.array(dtype=wp.float64)):
    """Time of step i relative to now [s] (<= 0), 0 past the chain's end (as masked before)."""
    a = chain_age[i]
    if a < history:
        return age_back[a]
    return wp.float64(0.0)


@wp.kernel
def estimate_velocity(
    chain_age: wp.array(dtype=wp.int32),
    chain_idx: wp.array(dtype=wp.int32),
    centroid: wp.array(dtype=wp.vec3d),  # table
    age_slot: wp.array(dtype=wp.int32),  # [L]
    age_back: wp.array(dtype=wp.float64),  # [L] frame time - current time [s]
    history: int,  # L
    depth: int,
    cluster_capacity: int,
    # outputs
    velocity_out: wp.array(dtype=wp.vec3d),  # table [m/s]
):
    """Least-squares slope of the centroid chain over time. Row sums over the L steps follow
    NumPy's pairwise order (8 lanes from 8 steps on), [3]-vector sums run step by step."""
    c = wp.tid()
    r0 = age_slot[0] * cluster_capacity + c
    zero = wp.float64(0.0)
    if history < 2:
        velocity_out[r0] = wp.vec3d(zero, zero, zero)
        return
    base = r0 * depth
    n8 = int(0)
    if history >= 8:
        n8 = history - history % 8
    used = int(0)
    for s in range(history):
        if chain_age[base + s] < history:
            used += 1
    sw = wp.float64(used)
    # mean time: NumPy's pairwise row sum of w * t over the L steps
    lanes = vec8d()
    for s in range(n8):
        lanes[s % 8] = lanes[s % 8] + _step_time(chain_age, base + s, history, age_back)
    st = zero
    if n8 > 0:
        st = ((lanes[0] + lanes[1]) + (lanes[2] + lanes[3])) + ((lanes[4] + lanes[5]) + (lanes[6] + lanes[7]))
    for s in range(n8, history):
        st += _step_time(chain_age, base + s, history, age_back)
    tm = st / sw
    # mean position (valid steps form a prefix: ages rise along a chain)
    pm = wp.vec3d(zero, zero, zero)
    for s in range(used):
        p = centroid[age_slot[chain_age[base + s]] * cluster_capacity + chain_idx[base + s]]
        pm = wp.vec3d(pm[0] + p[0], pm[1] + p[1], pm[2] + p[2])
    pm = wp.vec3d(pm[0] / sw, pm[1] / sw, pm[2] / sw)
    # spread of the times, pairwise again
    lanes = vec8d()
    for s in range(n8):
        d = zero
        if s < used:
            d = _step_time(chain_age, base + s, history, age_back) - tm
        lanes[s % 8] = lanes[s % 8] + d * d
    den = zero
    if n8 > 0:
        den = ((lanes[0] + lanes[1]) + (lanes[2] + lanes[3])) + ((lanes[4] + lanes[5]) + (lanes[6] + lanes[7]))
    for s in range(n8, history):
        d = zero
        if s < used:
            d = _step_time(chain_age, base + s, history, age_back) - tm
        den += d * d
    num = wp.vec3d(zero, zero, zero)
    for s in range(used):
        p = centroid[age_slot[chain_age[base + s]] * cluster_capacity + chain_idx[base + s]]
        d = _step_time(chain_age, base + s, history, age_back) - tm
        num = wp.vec3d(num[0] + d * (p[0] - pm[0]), num[1] + d * (p[1] - pm[1]), num[2] + d * (p[2] - pm[2]))
    if den > wp.float64(1e-12):
        velocity_out[r0] = wp.vec3d(num[0] / den, num[1] / den, num[2] / den)
    else:
        velocity_out[r0] = wp.vec3d(zero, zero, zero)


@wp.kernel
def sum_cluster_samples(
    chain_age: wp.array(dtype=wp.int32),
    chain_idx: wp.array(dtype=wp.int32),
    count: wp.array(dtype=wp.int32),  # table
    start: wp.array(dtype=wp.int32),  # table
    sums: wp.array(dtype=wp.vec3d),  # table
    offset_sums: wp.array(dtype=wp.float64),  # table
    centroid: wp.array(dtype=wp.vec3d),  # table
    velocity: wp.array(dtype=wp.vec3d),  # table
    age_slot: wp.array(dtype=wp.int32),  # [L]
    age_ahead: wp.array(dtype=wp.float64),  # [L] current time - frame time [s]
    range_edges: wp.array(dtype=wp.float64),  # [E] band edges [m], ascending
    band_frames: wp.array(dtype=wp.int32),  # [E + 1] frames to accumulate per band
    forced_frames: int,  # > 0: this many frames for every cluster instead of by range
    motion_compensation: int,  # 1: shift older points by velocity x age
    history: int,  # L
    depth: int,
    cluster_capacity: int,
    point_capacity: int,
    # outputs
    seg_start_out: wp.array(dtype=wp.int32),  # [K * depth] first ring point of segment (c, s)
    seg_count_out: wp.array(dtype=wp.int32),  # [K * depth]
    seg_shift_out: wp.array(dtype=wp.vec3),  # [K * depth] motion compensation [m]
    sample_seg_out: wp.array(dtype=wp.int32),  # [K] first segment of sample c
    sample_total_out: wp.array(dtype=wp.int32),  # [K] points over its segments
    sample_centre_out: wp.array(dtype=wp.vec3),  # [K] mean of the moved points [m]
    sample_velocity_out: wp.array(dtype=wp.vec3),  # [K] [m/s] (0 without motion compensation)
    rows_out: wp.array2d(dtype=wp.float64),  # [K, SAMPLE_ROW_WIDTH] (SAMPLE_* columns)
):
    """Segments of each cluster over its chain's first frames (count by range band) and the
    mean of its motion-compensated points, summed frame by frame."""
    c = wp.tid()
    r0 = age_slot[0] * cluster_capacity + c
    base = r0 * depth
    zero = wp.float64(0.0)
    cen = centroid[r0]
    rng = wp.sqrt(cen[0] * cen[0] + cen[1] * cen[1] + cen[2] * cen[2])
    band = int(0)
    for e in range(range_edges.shape[0]):
        if range_edges[e] <= rng:
            band += 1
    want = band_frames[band]
    if forced_frames > 0:
        want = forced_frames
    limit = wp.min(want, history)
    v = velocity[r0]
    sx = zero
    sy = zero
    sz = zero
    total = wp.int64(0)
    used = int(0)
    for s in range(depth):
        a = chain_age[base + s]
        if a >= limit:
            break
        slot = age_slot[a]
        r = slot * cluster_capacity + chain_idx[base + s]
        n = count[r]
        q = c * depth + s
        seg_start_out[q] = slot * point_capacity + start[r]
        seg_count_out[q] = n
        shift = wp.vec3d(zero, zero, zero)
        if motion_compensation != 0:
            t = age_ahead[a]
            shift = wp.vec3d(v[0] * t, v[1] * t, v[2] * t)
        seg_shift_out[q] = wp.vec3(wp.float32(shift[0]), wp.float32(shift[1]), wp.float32(shift[2]))
        fn = wp.float64(n)
        moved = wp.vec3d(shift[0] * fn, shift[1] * fn, shift[2] * fn)
        if motion_compensation != 0:
            o = offset_sums[r]
            moved = wp.vec3d(moved[0] - v[0] * o, moved[1] - v[1] * o, moved[2] - v[2] * o)
        f = sums[r]
        sx += f[0] + moved[0]
        sy += f[1] + moved[1]
        sz += f[2] + moved[2]
        total += wp.int64(n)
        used += 1
    d = wp.float64(wp.max(total, wp.int64(1)))
    centre = wp.vec3d(sx / d, sy / d, sz / d)
    sample_seg_out[c] = c * depth
    sample_total_out[c] = wp.int32(total)
    sample_centre_out[c] = wp.vec3(wp.float32(centre[0]), wp.float32(centre[1]), wp.float32(centre[2]))
    if motion_compensation != 0:
        sample_velocity_out[c] = wp.vec3(wp.float32(v[0]), wp.float32(v[1]), wp.float32(v[2]))
    else:
        sample_velocity_out[c] = wp.vec3(0.0, 0.0, 0.0)
    rows_out[c, SAMPLE_TOTAL] = wp.float64(total)
    rows_out[c, SAMPLE_FRAMES] = wp.float64(used)
    for k in range(3):
        rows_out[c, SAMPLE_CENTRE + k] = centre[k]
        rows_out[c, SAMPLE_VELOCITY + k] = v[k]
    rows_out[c, SAMPLE_RANGE] = wp.sqrt(centre[0] * centre[0] + centre[1] * centre[1] + centre[2] * centre[2])
