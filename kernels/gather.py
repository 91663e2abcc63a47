"""Gather of per-cluster accumulated points into a padded [C, n, 4] network input (device code only)."""

import warp as wp

wp.set_module_options({"enable_backward": False})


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
    i = seg_start[s] + v
    p = points[i]
    # the sensor fires each beam at its own time: undo the object's motion since the frame start
    q = wp.vec3(p[0], p[1], p[2]) + seg_shift[s] - sample_velocity[c] * offsets[i] - sample_centre[c]
    out[c, j, 0] = q[0]
    out[c, j, 1] = q[1]
    out[c, j, 2] = q[2]
    out[c, j, 3] = p[3]
