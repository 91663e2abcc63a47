"""Tracking: Kalman + Hungarian multi-object tracker, trajectories and fault events."""

from liswarm.tracking.detections import Detections
from liswarm.tracking.faults import FaultDetector, FaultEvent
from liswarm.tracking.tracker import Track, TrackList, Tracker

__all__ = ["Detections", "FaultDetector", "FaultEvent", "Track", "TrackList", "Tracker"]
