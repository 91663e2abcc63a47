"""`liswarm run --fit-pose`: the sensor pose and clock offset fitted to the plan before the run.

The first ``seconds`` of the recording go through detection alone, in the sensor's own frame
(no pose applied); drone-sized clusters are registered to the plan by
`liswarm.plans.fit_sensor_pose`, starting from the [sensor] pose and clock offset given (roughly
right: within about a slot spacing, 1.85 m, and a degree). The fit's residual is reported; a
residual that stays large refuses the run with the fit's one-line message.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from liswarm.errors import InputError

__all__ = ["fit_run_pose", "sensor_frame_detections"]

FIT_SECONDS = 3.0  # recording time whose detections the fit reads [s]


def sensor_frame_detections(frames, config, *, device=None, seconds: float = FIT_SECONDS):
    """Centres [N, 3] [m] (sensor frame) and times [N] [s] of the drone-sized clusters of the
    frames in the first ``seconds``."""
    from liswarm.stages.detect import Detector

    detector = Detector.from_config(config, device=device)  # no pose: the sensor's frame
    xyz, times, start = [], [], None
    for frame in frames:
        start = frame.time_s if start is None else start
        if frame.time_s - start > seconds:
            break
        c = detector.detect(frame).clusters
        extent = np.asarray(c.bbox_max, np.float64) - np.asarray(c.bbox_min, np.float64)
        keep = extent.reshape(-1, 3).max(axis=1, initial=0.0) <= config.cluster.max_extent_m
        xyz.append(np.asarray(c.centroid, np.float64).reshape(-1, 3)[keep])
        times.append(frame.time_s + np.asarray(c.offset_mean_s, np.float64)[keep])
    if not xyz:
        return np.zeros((0, 3)), np.zeros(0)
    return np.concatenate(xyz), np.concatenate(times)


def fit_run_pose(source, config, *, device=None, echo: bool = True, seconds: float = FIT_SECONDS):
    """``config`` with its [sensor] pose and clock offset fitted to ``source.plan``.

    Args:
        source: a `liswarm.sources.Source` in the sensor's frame, with a plan; its frames are read.
        config: the run's config; its [sensor] pose and clock offset are where the fit starts.
        device: Warp device of the detection.
        echo: print the fitted pose and residual (stderr).
        seconds: recording time to fit on [s].

    Raises:
        InputError: no plan, frames already in the plan frame, too few detections, or a residual
            that stays large.
    """
    from liswarm.plans import SensorPose, fit_sensor_pose

    if source.plan is None:
        raise InputError(f"--fit-pose: {source.description} has no plan (give --plan FILE)")
    if source.world_frame:
        raise InputError(f"--fit-pose: the frames of {source.description} are in the plan frame already")
    frames = itertools.islice(source.frames, 100_000)
    xyz, times = sensor_frame_detections(frames, config, device=device, seconds=seconds)
    s = config.sensor
    start = SensorPose.from_config(s) or SensorPose()
    fit = fit_sensor_pose(xyz, times, source.plan, start, clock_offset_s=s.clock_offset_s)
    p = fit.pose
    if echo:
        import sys

        print(f"liswarm: sensor pose fit on {len(times)} detections of {seconds:g} s: position "
              f"({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) m, yaw/pitch/roll ({p.yaw:.3f}, {p.pitch:.3f}, {p.roll:.3f})°, "
              f"clock offset {fit.clock_offset_s:.3f} s; residual median {fit.residual_median_m:.3f} m, "
              f"p90 {fit.residual_p90_m:.3f} m, {fit.inliers.mean():.0%} inliers", file=sys.stderr)
    sensor = dataclasses.replace(s, position=(p.x, p.y, p.z), yaw_deg=p.yaw, pitch_deg=p.pitch, roll_deg=p.roll,
                                 clock_offset_s=fit.clock_offset_s)
    return dataclasses.replace(config, sensor=sensor)
