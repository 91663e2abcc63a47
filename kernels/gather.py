"""The gather of per-cluster accumulated points into the padded [C, n, 4] network input (device
code only; the rest of temporal accumulation is kernels/accumulate.py)."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.func
def _write_slot(
    points: wp.array(dtype=wp.vec4),
    offsets: wp.array(dtype=wp.float32),
    seg_shift: wp.array(dtype=wp.vec3),
    sample_centre: wp.array(dtype=wp.vec3),
    sample_velocity: wp.array(dtype=wp.vec3),
    c: int,
    j: int,
    s: int,
    i: int,
    out: wp.array(dtype=wp.float32, ndim=3),
):
    """Slot j of sample c takes ring point i of segment s, motion-compensated and centred."""
    p = points[i]
    # the sensor fires each beam at its own time: undo the object's motion since the frame start
    q = wp.vec3(p[0], p[1], p[2]) + seg_shift[s] - sample_velocity[c] * offsets[i] - sample_centre[c]
    out[c, j, 0] = q[0]
    out[c, j, 1] = q[1]
    out[c, j, 2] = q[2]
    out[c, j, 3] = p[3]


@wp.kernel
def gather_cluster_points(
    points: wp.array(dtype=wp.vec4),  # ring of cluster points: x, y, z [m], reflectivity
    offsets: wp.array(dtype=wp.float32),  # ring: point time after its frame's start [s]
    seg_start: wp.array(dtype=wp.int32),  # [S] first point of each segment in `points`
    seg_count: wp.array(dtype=wp.int32),  # [S] points in the segment
    seg_shift: wp.array(dtype=wp.vec3),  # [S] motion compensation added to the segment [m]
    sample_seg: wp.array(dtype=wp.int32),  # [C + 1] segments of sample c: sample_seg[c] .. sample_seg[c+1]
    sample_total: wp.array(dtype=wp.int32),  # [C] points over all segments of sample c
    sample_centre: wp.array(dtype=wp.vec3),  # [C] subtracted from every point [m]
    sample_velocity: wp.array(dtype=wp.vec3),  # [C] motion compensation within a frame [m/s] (0 = off)
    # outputs
    out: wp.array(dtype=wp.float32, ndim=3),  # [C, n, 4] centred xyz + reflectivity
):
    c, j = wp.tid()
    n = out.shape[1]
    total = sample_total[c]
    if total == 0:
        for k in range(4):
            out[c, j, k] = 0.0
        return
    # up to n points: all of them, the tail padded by repeating (max-pooling ignores repeats);
    # more: an even stride over the segments, which spreads the slots over all frames
    v = j % total
    if total > n:
        v = (j * total) // n
    s = sample_seg[c]
    while v >= seg_count[s]:
        v -= seg_count[s]
        s += 1
    _write_slot(points, offsets, seg_shift, sample_centre, sample_velocity, c, j, s, seg_start[s] + v, out)


@wp.kernel
def gather_cluster_rows(
    points: wp.array(dtype=wp.vec4),  # ring of cluster points: x, y, z [m], reflectivity
    offsets: wp.array(dtype=wp.float32),  # ring: point time after its frame's start [s]
    seg_start: wp.array(dtype=wp.int32),  # [S] first point of each segment in `points`
    seg_count: wp.array(dtype=wp.int32),  # [S] points in the segment
    seg_shift: wp.array(dtype=wp.vec3),  # [S] motion compensation added to the segment [m]
    sample_seg: wp.array(dtype=wp.int32),  # [C + 1] segments of sample c: sample_seg[c] .. sample_seg[c+1]
    sample_total: wp.array(dtype=wp.int32),  # [C] points over all segments of sample c
    sample_centre: wp.array(dtype=wp.vec3),  # [C] subtracted from every point [m]
    sample_velocity: wp.array(dtype=wp.vec3),  # [C] motion compensation within a frame [m/s] (0 = off)
    # outputs
    out: wp.array(dtype=wp.float32, ndim=3),  # [C, n, 4] centred xyz + reflectivity
):
    """`gather_cluster_points` with one thread per sample walking its n slots: the same slots
    and arithmetic, for the CPU backend, where a thread per slot costs more than the work."""
    c = wp.tid()
    n = out.shape[1]
    total = sample_total[c]
    if total == 0:
        for j in range(n):
            for k in range(4):
                out[c, j, k] = 0.0
        return
    first = sample_seg[c]
    s = first
    base = int(0)  # points in the segments before s
    for j in range(n):
        v = j % total
        if total > n:
            v = (j * total) // n
        # slots rise with j (but for the wrap of the repeats): walk on from the last segment
        if v < base:
            s = first
            base = 0
        while v - base >= seg_count[s]:
            base += seg_count[s]
            s += 1
        _write_slot(points, offsets, seg_shift, sample_centre, sample_velocity, c, j, s, seg_start[s] + v - base, out)
