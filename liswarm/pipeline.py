"""`SwarmPipeline`: one frame through every stage, top to bottom (the paper's Figure 3).

    source ─ Frame ─► preprocess ─► downsample ─► cluster ─► reduce ─► accumulate  (Warp kernels, on device)
                  ─► classify ─► track ─► faults              (torch on the device; host: numpy, scipy)
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from liswarm.config import Config
from liswarm.frame import Frame

__all__ = ["FrameResult", "SwarmPipeline"]

STAGES = ("preprocess", "downsample", "cluster", "reduce", "accumulate", "classify", "track", "faults")


@dataclass
class FrameResult:
    """What one frame produced: detections (one row per cluster), live tracks and new fault events.

    The tracks come as the tracker's arrays (``track_frame``, a `liswarm.tracking.TrackFrame`);
    ``tracks``, the same as `Track` objects, is built on first use (thousands of objects cost more
    than tracking).
    """

    index: int
    time_s: float
    detections: object  # liswarm.tracking.Detections
    track_frame: object  # liswarm.tracking.TrackFrame
    faults: list
    timings_ms: dict = field(default_factory=dict)
    points_in: int = 0
    points_clustered: int = 0
    # with a plan: the planned drone (plan row) each track of ``track_frame`` is tied to (-1: none),
    # int [tracks], and whether a fault was reported for each planned drone so far, bool [drones]
    plan_slots: np.ndarray | None = None
    faulty_slots: np.ndarray | None = None
    # the input frame (its points for a viewer, its source and dropped-row counts for the summary)
    frame: Frame | None = field(default=None, repr=False, compare=False)

    @cached_property
    def tracks(self):
        """The live tracks as a `liswarm.tracking.TrackList`."""
        from liswarm.tracking import TrackList

        return TrackList.from_frame(self.track_frame)


class SwarmPipeline:
    """Detects, recognises and tracks every drone of a swarm, frame by frame.

    Args:
        config: the effective configuration (`liswarm.config.Config`).
        device: Warp device for the kernels and the classifier ("cpu", "cuda:0", None = default).
        plan: optional show plan (``.positions(t_s)``, ``.drone_ids``; a `liswarm.plans.Plan`) for the
            fault tests, read on the recording's clock (``config.sensor.clock_offset_s``).
        level_points: apply the [sensor] pose to the points before preprocessing (a recording in
            the sensor's frame); False for frames in the world frame already (the simulator's).

    Attributes:
        plan: the plan on the recording's clock (`liswarm.plans.clock.on_recording_clock`), or None.
        sensor_pose: the `liswarm.plans.SensorPose` applied to the points, or None.
    """

    def __init__(self, config: Config | None = None, *, device=None, plan=None, level_points: bool = True):
        from liswarm.device import resolve_device
        from liswarm.recognition import Classifier
        from liswarm.stages.accumulate import Accumulator
        from liswarm.stages.detect import Detector
        from liswarm.tracking import Tracker, make_fault_detector

        from liswarm.plans.clock import on_recording_clock
        from liswarm.plans.pose import SensorPose

        self.config = config or Config()
        self.device = resolve_device(device)
        self.sensor_pose = SensorPose.from_config(self.config.sensor) if level_points else None
        pose = None if self.sensor_pose is None else self.sensor_pose.matrix()
        self.detector = Detector.from_config(self.config, device=self.device, pose=pose)
        self.accumulator = Accumulator.from_config(self.config.accumulate, device=self.device)
        self.classifier = Classifier.from_config(self.config.classify, device=self.device)
        from liswarm.recognition.settled import SettledLabels

        self.settled = SettledLabels.from_config(self.config.classify, depth=self.accumulator.depth)
        self.plan = on_recording_clock(plan, self.config.sensor.clock_offset_s)
        # --- plan-aided tracking (track.plan_aided, with a plan only): each planned drone is one
        # track, id = its plan row, named after it; the rest goes to a plan-free Tracker inside
        if self.plan is not None and self.config.track.plan_aided:
            from liswarm.tracking.plan_tracker import PlanTracker

            self.tracker = PlanTracker.from_config(self.config.track, plan=self.plan)
        else:
            self.tracker = Tracker.from_config(self.config.track)
        # --- end plan-aided tracking
        self.fault_detector = make_fault_detector(self.config.faults, plan=self.plan)
        # which planned drone a track follows: the plan-aided tracker's own ties (track id = plan
        # row), else the plan fault detector's; None without a plan
        self._plan_ties = None
        if self.plan is not None:
            self._plan_ties = self.tracker if self.config.track.plan_aided else self.fault_detector

    def step(self, frame: Frame) -> FrameResult:
        """Runs every stage on one frame and returns its detections, tracks and fault events."""
        return self.process(frame, self.detect(frame))

    def detect(self, frame: Frame):
        """The device part (stages 1-4: preprocess, downsample, cluster, reduce; Warp kernels):
        a `DetectionResult` whose cluster rows are on the host."""
        return self.detector.detect(frame)

    def process(self, frame: Frame, detection) -> FrameResult:
        """The host part (stages 5-8) on a frame whose detection ran already (the streamed runtime
        runs detection of the next frame on the device meanwhile)."""
        timings = dict(detection.timings_ms)
        clusters = detection.clusters

        # 5. accumulate each cluster's points over 1/3/5/10 frames, chosen by its range (on the
        #    device, from the detector's clustered points; only per-cluster rows come back)
        t0 = time.perf_counter()
        samples = self.accumulator.update(detection, frame.time_s)
        timings["accumulate"] = (time.perf_counter() - t0) * 1e3

        # 6. classify drone / bird (unknown below a point count); a cluster whose predecessor's
        #    label has settled keeps it without the network
        t0 = time.perf_counter()
        if self.config.classify.settled_frames > 0:
            parent, parent_age = self.accumulator.predecessors()  # a device read: only when used
            labels, scores = self.settled.predict(self.classifier, samples, parent, parent_age)
        else:
            labels, scores = self.classifier.predict(samples)
        timings["classify"] = (time.perf_counter() - t0) * 1e3

        # 7. track: each detection is filtered at its own measurement time; clusters wider than
        #    any drone or bird (trees, walls, poles) are clutter and never reach the tracker
        t0 = time.perf_counter()
        detections = self._detections(frame, clusters, labels, scores)
        track_frame = self.tracker.step(detections, frame.time_s, frame=frame.index)
        timings["track"] = (time.perf_counter() - t0) * 1e3

        # 8. fault events: fall, drift, freeze, vanish, split
        t0 = time.perf_counter()
        events = self.fault_detector.update(track_frame)
        plan_slots = faulty_slots = None
        if self._plan_ties is not None:  # read now: the ties move on with the next frame
            plan_slots = self._plan_ties.tied_slots(track_frame.track_id)
            faulty_slots = self.fault_detector.faulty_slots()
        timings["faults"] = (time.perf_counter() - t0) * 1e3

        return FrameResult(
            index=frame.index,
            time_s=frame.time_s,
            detections=detections,
            track_frame=track_frame,
            faults=events,
            plan_slots=plan_slots,
            faulty_slots=faulty_slots,
            timings_ms=timings,
            points_in=frame.point_count,
            # every point with a label >= 0 is in one cluster's count: no per-point host read
            points_clustered=int(np.asarray(clusters.count, np.int64).sum()),
            frame=frame,
        )

    def _detections(self, frame: Frame, clusters, labels, scores):
        """Stage 7's input: the cluster rows as `liswarm.tracking.Detections`, without clutter-wide
        clusters and their fragments, with the fragments of one airframe joined."""
        from liswarm.tracking import Detections

        extent = np.asarray(clusters.bbox_max, np.float64) - np.asarray(clusters.bbox_min, np.float64)
        keep = extent.reshape(-1, 3).max(axis=1, initial=0.0) <= self.config.cluster.max_extent_m
        if self.config.track.clutter_extent_m > 0:
            # small fragments next to wide clutter (leaves by a tree, a lamp on a pole) are clutter too
            from liswarm.stages.clutter import near_clutter

            keep &= ~near_clutter(np.asarray(clusters.centroid, np.float64), extent,
                                  clutter_extent_m=self.config.track.clutter_extent_m,
                                  radius_m=self.config.track.clutter_radius_m)
        # fragments of one airframe (split just over eps) join into one detection (host, cluster rows)
        from liswarm.tracking.fragments import fragment_groups, join_fragments

        lo = np.asarray(clusters.bbox_min, np.float64).reshape(-1, 3)[keep]
        hi = np.asarray(clusters.bbox_max, np.float64).reshape(-1, 3)[keep]
        rows = join_fragments(fragment_groups(lo, hi, airframe_max_m=self.config.track.airframe_max_m),
                              count=np.asarray(clusters.count, np.int64)[keep],
                              centroid=np.asarray(clusters.centroid, np.float64)[keep],
                              time_s=frame.time_s + np.asarray(clusters.offset_mean_s, np.float64)[keep],
                              bbox_min=lo, bbox_max=hi, label=np.asarray(labels)[keep],
                              score=np.asarray(scores, np.float64)[keep],
                              cluster=np.arange(clusters.cluster_count)[keep])
        if self.config.track.clutter_contact_m > 0:
            # returns of no detection beside a detection's box: it stands on structure (a tree top)
            from liswarm.tracking.clutter import background_gap

            rows["background_gap_m"] = background_gap(frame.points, rows["position"], rows["size"],
                                                      reach_m=self.config.track.clutter_contact_m)
        return Detections(**rows)

    def run(self, frames: Iterable[Frame], *, streamed: bool | None = None) -> Iterator[FrameResult]:
        """`FrameResult` s of every frame of ``frames``, in order.

        Args:
            frames: any iterable of `Frame` (read lazily).
            streamed: through the streamed runtime (`liswarm.runtime.StreamedRunner`: pinned ring,
                copy stream, CUDA graph, detection of the next frame beside the host stages of this
                one) or frame by frame with `step`; None = ``config.runtime.streamed``. Both give
                the same results.
        """
        if streamed is None:
            streamed = self.config.runtime.streamed
        if not streamed:
            return map(self.step, frames)
        from liswarm.runtime import StreamedRunner

        runtime = self.config.runtime
        return StreamedRunner(self, ring_size=runtime.ring_size, cuda_graph=runtime.cuda_graph).run(frames)
