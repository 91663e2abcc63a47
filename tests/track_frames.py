"""Test helper: a `TrackFrame` from plain `Track` objects (the fault detectors take only TrackFrames)."""

from __future__ import annotations

import numpy as np

from liswarm.tracking import LABEL_NAMES, STATE_NAMES, TrackFrame


def track_frame(tracks, time_s: float, frame: int = 0) -> TrackFrame:
    """The frame of ``tracks`` (a list of `liswarm.tracking.Track`) at ``time_s`` [s]. A track
    without a ``measurement`` was measured at its position when hit (misses 0), else not at all."""
    tracks = list(tracks)
    hit = np.array([tr.misses == 0 for tr in tracks], bool)
    position = np.array([tr.position for tr in tracks], np.float64).reshape(-1, 3)
    measured = [tr.measurement if tr.measurement is not None
                else (tr.position if tr.misses == 0 else np.full(3, np.nan)) for tr in tracks]
    return TrackFrame(
        time_s=float(time_s), frame=int(frame),
        track_id=np.array([tr.track_id for tr in tracks], np.int64),
        state=np.array([STATE_NAMES.index(tr.state) for tr in tracks], np.int8),
        position=position,
        velocity=np.array([tr.velocity for tr in tracks], np.float64).reshape(-1, 3),
        label=np.array([LABEL_NAMES.index(tr.label) for tr in tracks], np.int8),
        score=np.array([tr.score for tr in tracks], np.float64),
        points=np.array([tr.points for tr in tracks], np.int64),
        hits=np.array([tr.hits for tr in tracks], np.int64),
        misses=np.array([tr.misses for tr in tracks], np.int64),
        age=np.array([tr.age for tr in tracks], np.int64),
        measurement=np.array(measured, np.float64).reshape(-1, 3),
        measurement_time=np.where(hit, float(time_s), np.nan),
    )
