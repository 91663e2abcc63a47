"""Tracking: Kalman + Hungarian multi-object tracker, trajectories and fault events."""

from liswarm.tracking.detections import Detections
from liswarm.tracking.faults import (
    FaultDetector, FaultEvent, MotionFaultDetector, PlanFaultDetector, make_fault_detector,
)
from liswarm.tracking.track_frame import LABEL_NAMES, STATE_NAMES, TrackFrame
from liswarm.tracking.tracker import Track, TrackList, Tracker

__all__ = ["LABEL_NAMES", "STATE_NAMES", "Detections", "FaultDetector", "FaultEvent", "MotionFaultDetector",
           "PlanFaultDetector", "Track", "TrackFrame", "TrackList", "Tracker", "make_fault_detector"]
