"""The offline track table: a tracker's recorded frames as the columns of tracks.csv.

`Tracker.table` calls `history_table` on the `TrackFrame`s it kept (``keep_history``); what the
table knows that the live frames could not (a tentative track turned out real, the straight line
between two sparse detections) is filled in here.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from liswarm.errors import InputError
from liswarm.tracking.track_frame import STATE_NAMES, TENTATIVE, TrackFrame

__all__ = ["TABLE_COLUMNS", "history_rows", "history_table"]

TABLE_COLUMNS = ("time_s", "frame", "track_id", "x", "y", "z", "vx", "vy", "vz", "label", "score", "points")


def history_table(history: Sequence[TrackFrame], *, states: tuple[str, ...] = ("confirmed", "lost"),
                  backfill: bool = True, fill_gaps: bool = False) -> dict[str, np.ndarray]:
    """The frames ``history`` as CSV columns (`TABLE_COLUMNS`): rows of tracks in ``states``.

    With ``backfill`` a track that got confirmed also keeps the rows of its tentative frames
    (an offline table knows what the live output could not yet: that the track was real).
    With ``fill_gaps`` the frames between two detections of a track get positions on the
    straight line between them instead of the coasting prediction, and coasted rows after a
    track's last detection are dropped (`liswarm.tracking.trajectory.interpolate_gaps`): with
    sparse returns (a drone seen every few frames) the offline table is then far closer to
    the truth than the live filter state.
    """
    table, _ = history_rows(history, states=states, backfill=backfill)
    if fill_gaps:
        from liswarm.tracking.trajectory import interpolate_gaps

        filled = interpolate_gaps(table)
        table = {name: filled[name] for name in TABLE_COLUMNS}
    return table


def history_rows(history: Sequence[TrackFrame], *, states: tuple[str, ...] = ("confirmed", "lost"),
                 backfill: bool = True) -> tuple[dict[str, np.ndarray], list[np.ndarray]]:
    """`history_table` without gap filling, and the mask of the rows each frame gave (a caller with
    per-frame flags of its own, such as `PlanTracker`, reads them for the same rows)."""
    for state in states:
        if state not in STATE_NAMES:
            raise InputError(f"tracker.table: unknown state {state!r} (valid: {', '.join(STATE_NAMES)})")
    codes = [STATE_NAMES.index(state) for state in states]
    real = np.zeros(0, np.int64)
    if backfill:
        real = np.unique(np.concatenate([f.track_id[f.state != TENTATIVE] for f in history]
                                        or [np.zeros(0, np.int64)]))
    out, keeps = {name: [] for name in TABLE_COLUMNS}, []
    for tracks in history:
        keep = np.isin(tracks.state, codes)
        if backfill:
            keep |= (tracks.state == TENTATIVE) & np.isin(tracks.track_id, real)
        keeps.append(keep)
        count = int(keep.sum())
        out["time_s"].append(np.full(count, tracks.time_s))
        out["frame"].append(np.full(count, tracks.frame, np.int64))
        out["label"].append(tracks.label_names[keep])
        for name in ("track_id", "score", "points"):
            out[name].append(getattr(tracks, name)[keep])
        for axis, name in enumerate("xyz"):
            out[name].append(tracks.position[keep, axis])
            out["v" + name].append(tracks.velocity[keep, axis])
    empty = {"label": np.zeros(0, "<U7"), "frame": np.zeros(0, np.int64), "track_id": np.zeros(0, np.int64),
             "points": np.zeros(0, np.int64)}
    table = {name: np.concatenate(parts) if parts else empty.get(name, np.zeros(0)) for name, parts in out.items()}
    return table, keeps
