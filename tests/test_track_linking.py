"""Offline tracklet linking: a drone's broken track is rejoined by its neighbours' motion over the gap."""

from __future__ import annotations

import numpy as np

from liswarm.tracking.linking import link_tracklets


def _formation(rng, *, gap=(30, 50), velocity=(0.0, 2.0, 0.0)):
    """A 4 x 4 formation 1.85 m apart flying at ``velocity`` [m/s] for 100 frames (10 Hz); drone 5's
    track breaks over the frames ``gap`` (it returns as track 100), drone 6's ends for good."""
    rows = {k: [] for k in ("frame", "track_id", "time_s", "x", "y", "z")}
    for d in range(16):
        base = np.array([100.0, 1.85 * (d % 4), 30.0 + 1.85 * (d // 4)])
        for f in range(100):
            if d == 5 and gap[0] <= f < gap[1] or d == 6 and f >= gap[0]:
                continue
            tid = 100 if d == 5 and f >= gap[1] else d
            pos = base + np.asarray(velocity) * 0.1 * f + rng.normal(0, 0.03, 3)
            for name, value in zip(rows, (f, tid, 0.1 * f, *pos)):
                rows[name].append(value)
    return {k: np.asarray(v) for k, v in rows.items()}


def test_broken_track_rejoins_by_its_neighbours_motion(rng):
    rows = _formation(rng)  # over the 2 s gap the formation moved 4 m: twice the spacing
    out = link_tracklets(rows)
    assert set(np.unique(out["track_id"][rows["track_id"] == 100])) == {5}
    # every other track keeps its id, and drone 6's ended track takes nobody's
    keep = rows["track_id"] != 100
    assert np.array_equal(out["track_id"][keep], rows["track_id"][keep])
    assert len(np.unique(out["track_id"])) == 16


def test_without_neighbours_motion_a_far_start_is_a_new_track(rng):
    # the same gap, but the rest of the formation is not there to say where it went: its own
    # velocity (zero: no vx column) predicts no motion, 4 m off
    rows = _formation(rng)
    lone = np.isin(rows["track_id"], (5, 100))
    out = link_tracklets({k: v[lone] for k, v in rows.items()})
    assert len(np.unique(out["track_id"])) == 2


def test_static_formation_break_is_rejoined_and_nothing_else_links(rng):
    rows = _formation(rng, velocity=(0.0, 0.0, 0.0))
    out = link_tracklets(rows)
    assert len(np.unique(out["track_id"])) == 16
    assert link_tracklets({k: v[:0] for k, v in rows.items()})["track_id"].size == 0
