"""`TrackFrame`: one frame of the tracker's output as arrays, one row per live track.

States and labels are small integer codes into `STATE_NAMES` and `LABEL_NAMES` (comparisons on
15,000 tracks a frame are integer compares, not string compares); `state_names` and
`label_names` give the strings that tracks.csv and `Track` carry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from liswarm.tracking.detections import LABELS

__all__ = ["BIRD", "CLUTTER", "CONFIRMED", "DRONE", "LABEL_NAMES", "LOST", "NOT_DRONE", "STATE_NAMES", "TENTATIVE",
           "TrackFrame"]

STATE_NAMES = ("tentative", "confirmed", "lost")
TENTATIVE, CONFIRMED, LOST = range(len(STATE_NAMES))
# the tracker's vote columns, in order ("drone", "bird", "unknown"), then "clutter": a track the
# tracker itself judged static structure (liswarm/tracking/clutter.py); no detection votes for it
LABEL_NAMES = (*LABELS, "clutter")
DRONE, BIRD, CLUTTER = (LABEL_NAMES.index(name) for name in ("drone", "bird", "clutter"))
NOT_DRONE = (BIRD, CLUTTER)  # labels the fault detectors and the drone outputs leave out

_STATE_STRINGS = np.asarray(STATE_NAMES, dtype="<U9")
_LABEL_STRINGS = np.asarray(LABEL_NAMES, dtype="<U7")


@dataclass(frozen=True)
class TrackFrame:
    """The live tracks of one frame, predicted to the frame time.

    Attributes:
        time_s: frame reference time [s].
        frame: frame index.
        track_id: unique track ids, shape [N] int64.
        state: codes into `STATE_NAMES` [N] int8: tentative (not yet confirm_hits hits),
            confirmed (hit this frame), lost (confirmed, missed this frame, coasting).
        position: [m], shape [N, 3].
        velocity: [m/s], shape [N, 3].
        label: codes into `LABEL_NAMES` [N] int8, the class smoothed over the track's history.
        score: share of the score-weighted votes that the label holds, in [0, 1], [N].
        points: points of this frame's detection (0 when missed) [N] int64.
        hits: frames with a detection since birth [N] int64.
        misses: consecutive frames without a detection [N] int64.
        age: frames since birth (1 in the frame of birth) [N] int64.
        measurement: this frame's raw detection position [m], shape [N, 3] (NaN: missed).
        measurement_time: that detection's measurement time [s], [N] (NaN: missed).
        position_sigma: standard deviation of ``position`` along any axis [m], [N]: the square
            root of the Kalman position variance predicted to ``time_s`` (the filter's covariance
            is isotropic, so this is both sqrt(max eigenvalue) and sqrt(trace / 3)); NaN unknown.
        last_measurement_s: time of the track's latest detection [s], [N] (NaN unknown).
    """

    time_s: float
    frame: int
    track_id: np.ndarray
    state: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    label: np.ndarray
    score: np.ndarray
    points: np.ndarray
    hits: np.ndarray
    misses: np.ndarray
    age: np.ndarray
    measurement: np.ndarray
    measurement_time: np.ndarray
    position_sigma: np.ndarray | None = None
    last_measurement_s: np.ndarray | None = None

    def __post_init__(self) -> None:
        # frames built without the filter's covariance (tests, older callers): unknown, NaN
        for name in ("position_sigma", "last_measurement_s"):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.full(len(self.track_id), np.nan))

    def __len__(self) -> int:
        return len(self.track_id)

    @classmethod
    def empty(cls, time_s: float = 0.0, frame: int = 0) -> TrackFrame:
        """A frame without tracks."""
        ints, none3 = np.zeros(0, np.int64), np.zeros((0, 3))
        return cls(float(time_s), int(frame), ints, np.zeros(0, np.int8), none3, none3, np.zeros(0, np.int8),
                   np.zeros(0), ints, ints, ints, ints, none3, np.zeros(0))

    @property
    def state_names(self) -> np.ndarray:
        """The state of each track as a string ("tentative" | "confirmed" | "lost"), [N] <U9."""
        return _STATE_STRINGS[self.state]

    @property
    def label_names(self) -> np.ndarray:
        """The label of each track as a string ("drone" | "bird" | "unknown" | "clutter"), [N] <U7."""
        return _LABEL_STRINGS[self.label]

    def select(self, keep: np.ndarray) -> TrackFrame:
        """The tracks where ``keep`` (a bool mask or indices), same frame and time."""
        columns = {f.name: getattr(self, f.name)[keep] for f in dataclasses.fields(self)
                   if f.name not in ("time_s", "frame")}
        return TrackFrame(self.time_s, self.frame, **columns)

    @property
    def measured(self) -> np.ndarray:
        """Whether each track took a detection this frame (else it coasts on its prediction), [N] bool."""
        return self.misses == 0

    def reported(self) -> TrackFrame:
        """The tracks that go to tracks.csv: confirmed, hit this frame or coasting ("lost")."""
        return self.select(self.state != TENTATIVE)
