"""Which simulated objects a tracker can be asked to report, frame by frame.

A drone that has never returned a single point cannot be known to exist, and one that stopped
returning (left the field of view, landed behind a tree) cannot be followed for ever. The
ground truth for MOT metrics is therefore each drone's *observed span*: in the field of view and
between the first and the last frame in which it returned at least one point.
"""

from __future__ import annotations

import numpy as np

__all__ = ["observed_drones"]


def observed_drones(truth: dict, *, kinds: tuple[str, ...] = ("drone",)) -> dict:
    """Truth rows to score against: dict of arrays frame, id, x, y, z.

    Args:
        truth: the simulator's per object per frame rows (frame, object_id, kind, x, y, z,
            in_fov, points).
        kinds: object kinds that count (debris and birds are not drones).
    """
    frame = np.asarray(truth["frame"]).astype(np.int64)
    ids = np.asarray(truth["object_id"]).astype(np.int64)
    keep = np.isin(np.asarray(truth["kind"]).astype(str), kinds)
    if "in_fov" in truth:
        keep &= np.asarray(truth["in_fov"]).astype(bool)
    if "points" in truth:
        seen = (np.asarray(truth["points"]) > 0) & keep
        _, inv = np.unique(ids, return_inverse=True)
        first = np.full(inv.max() + 1 if len(inv) else 0, np.iinfo(np.int64).max)
        last = np.full(len(first), -1)
        np.minimum.at(first, inv[seen], frame[seen])
        np.maximum.at(last, inv[seen], frame[seen])
        keep &= (frame >= first[inv]) & (frame <= last[inv])
    out = {"frame": frame[keep], "id": ids[keep]}
    for axis in "xyz":
        out[axis] = np.asarray(truth[axis], np.float64)[keep]
    return out
