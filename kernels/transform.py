"""Warp kernel of the sensor pose (wrapper: liswarm/stages/preprocess.py, `Preprocessor.pose`).

A frame's points are levelled into the world (plan) frame before preprocessing: ``p' = R p + t``
with R the sensor-to-world rotation and t the sensor's position (`liswarm.config.SensorConfig`).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def transform_points(
    points: wp.array(dtype=wp.vec3),  # [n] sensor frame [m]
    count: wp.array(dtype=wp.int32),  # [1] points in the frame (threads beyond it return)
    rotation: wp.mat33,  # sensor-to-world rotation
    translation: wp.vec3,  # sensor position in the world [m]
    # outputs
    points_out: wp.array(dtype=wp.vec3),  # [n] world frame [m]
):
    i = wp.tid()
    if i >= count[0]:
        return
    points_out[i] = rotation * points[i] + translation
