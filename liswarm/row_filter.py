"""`--track-rows changed`: a tracks.csv row only when a track is measured or changes state or label.

At 15,000 drones tracks.csv grows by about 50 GB an hour with a row per track per frame; most of
a coasting track's rows repeat its prediction. `ChangedTrackRows` keeps a row when the track was
measured this frame (a detection associated: ``points > 0``), is new, or its state or label differs
from its previous row. It remembers only the tracks of the previous frame (bounded state).
"""

from __future__ import annotations

import numpy as np

__all__ = ["TRACK_ROW_MODES", "ChangedTrackRows"]

TRACK_ROW_MODES = ("every", "changed")


class ChangedTrackRows:
    """Which of a frame's reported tracks get a row (`keep`)."""

    def __init__(self):
        self._ids = np.zeros(0, np.int64)
        self._state = np.zeros(0, np.int64)
        self._label = np.zeros(0, np.int64)

    def keep(self, shown) -> np.ndarray:
        """Mask [N] bool over ``shown`` (a `liswarm.tracking.TrackFrame`, the reported tracks)."""
        ids = np.asarray(shown.track_id, np.int64)
        state = np.asarray(shown.state, np.int64)
        label = np.asarray(shown.label, np.int64)
        order = np.argsort(self._ids)
        at = np.searchsorted(self._ids[order], ids)
        at = np.minimum(at, max(len(order) - 1, 0))
        known = np.zeros(len(ids), bool)
        if len(order):
            prev = order[at]
            known = self._ids[prev] == ids
            same = known & (self._state[prev] == state) & (self._label[prev] == label)
        else:
            same = known
        self._ids, self._state, self._label = ids, state, label
        return (np.asarray(shown.points) > 0) | ~same
