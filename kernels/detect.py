"""Warp kernels of the detection frame (wrapper: liswarm/stages/detect.py).

One frame's counts and ground plane gathered into one small float64 array, so the host reads
them with one copy after the frame's device work (a captured graph) has run.
"""

import warp as wp

from liswarm.kernels.preprocess import GROUND_WIDTH, REMOVED_WIDTH

wp.set_module_options({"enable_backward": False})

# slots of the frame summary, float64 [SUMMARY_WIDTH] (host decoder: liswarm/stages/detect.py)
SUMMARY_INPUT = 0  # points in the frame
SUMMARY_KEPT = 1  # points after preprocessing
SUMMARY_CLUSTERED = 2  # points clustered (voxels, or the kept points without downsampling)
SUMMARY_CLUSTERS = 3  # DBSCAN clusters
SUMMARY_REMOVED = 4  # REMOVED_WIDTH slots: removed per reason (kernels/preprocess.py REMOVED_*)
SUMMARY_GROUND = SUMMARY_REMOVED + REMOVED_WIDTH  # GROUND_WIDTH slots: the ground state (GROUND_*)
SUMMARY_WIDTH = SUMMARY_GROUND + GROUND_WIDTH


@wp.kernel
def write_detection_summary(
    input_count: wp.array(dtype=wp.int32),  # [1]
    kept_count: wp.array(dtype=wp.int32),  # [1]
    clustered_count: wp.array(dtype=wp.int32),  # [1]
    cluster_count: wp.array(dtype=wp.int32),  # [1]
    removed: wp.array(dtype=wp.int32),  # [REMOVED_WIDTH]
    ground: wp.array(dtype=wp.float64),  # [GROUND_WIDTH]
    # outputs
    summary_out: wp.array(dtype=wp.float64),  # [SUMMARY_WIDTH]
):
    summary_out[SUMMARY_INPUT] = wp.float64(input_count[0])
    summary_out[SUMMARY_KEPT] = wp.float64(kept_count[0])
    summary_out[SUMMARY_CLUSTERED] = wp.float64(clustered_count[0])
    summary_out[SUMMARY_CLUSTERS] = wp.float64(cluster_count[0])
    for k in range(REMOVED_WIDTH):
        summary_out[SUMMARY_REMOVED + k] = wp.float64(removed[k])
    for k in range(GROUND_WIDTH):
        summary_out[SUMMARY_GROUND + k] = ground[k]


@wp.kernel
def clamp_count(
    count: wp.array(dtype=wp.int32),  # [1] rows a stage is handed
    capacity: int,  # rows the stage's buffers hold
    # outputs
    count_out: wp.array(dtype=wp.int32),  # [1] min(count, capacity): what the stage works on
):
    # a stage never reads or writes past its buffers; the wrapper compares the true count (in the
    # summary) with the capacity after the frame, grows and runs the stage again: never truncated
    count_out[0] = wp.min(count[0], capacity)
