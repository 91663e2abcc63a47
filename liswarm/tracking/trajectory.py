"""Exported trajectories (paper §3.3): gaps filled by linear interpolation, then Gaussian smoothing.

The live output is the filter state; these functions post-process a whole run's track table
(the columns of tracks.csv, `liswarm.tracking.track_table.TABLE_COLUMNS`) track by track.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from liswarm.errors import InputError

__all__ = ["export_trajectories", "interpolate_gaps", "smooth"]

_XYZ = ("x", "y", "z")
_NEEDED = ("frame", "track_id", "time_s", "x", "y", "z")


def interpolate_gaps(rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every frame between a track's first and last detection, positions linearly interpolated.

    Rows where the track had a detection (``points > 0``; every row when there is no ``points``
    column) are kept as measured; frames in between that are missing or only coasted on the
    filter's prediction get positions from straight lines between the detected frames (np.interp
    over frame index). Coasted rows after the last detection are dropped. Times are interpolated
    the same way; velocities are recomputed from the positions; the label and score of a filled
    row are those of the detection before it, with ``points`` 0.

    Args:
        rows: columns of equal length; needs frame, track_id, time_s, x, y, z.

    Returns:
        columns of the same names, sorted by track_id then frame.
    """
    rows = _checked(rows)
    detected = rows["points"] > 0 if "points" in rows else np.ones(len(rows["frame"]), bool)
    parts = []
    for idx in _per_track(rows, detected):
        frames = rows["frame"][idx]
        full = np.arange(frames[0], frames[-1] + 1)
        out = {"frame": full, "track_id": np.full(len(full), rows["track_id"][idx[0]])}
        for name in ("time_s", *_XYZ):
            out[name] = np.interp(full, frames, rows[name][idx].astype(np.float64))
        # carry the other columns forward from the last detected row
        last = idx[np.searchsorted(frames, full, side="right") - 1]
        measured = np.isin(full, frames)
        for name in rows:
            if name not in out:
                out[name] = rows[name][last].copy()
        if "points" in rows:
            out["points"] = np.where(measured, rows["points"][last], 0)
        parts.append(out)
    result = _concat(parts, rows)
    return _with_velocity(result)


def smooth(rows: dict[str, np.ndarray], sigma_frames: float) -> dict[str, np.ndarray]:
    """Gaussian smoothing of x, y, z along each track (scipy.ndimage.gaussian_filter1d, mode "nearest").

    Each run of consecutive frames of a track is smoothed on its own (interpolate first to join
    runs). Velocities are recomputed from the smoothed positions.

    Args:
        rows: columns with frame, track_id, time_s, x, y, z.
        sigma_frames: standard deviation of the kernel [frames]; 0 returns the rows unchanged.
    """
    if not np.isfinite(sigma_frames) or sigma_frames < 0:
        raise InputError(f"track.smoothing_sigma_frames: must be >= 0, got {sigma_frames!r}")
    rows = _checked(rows)
    order = np.lexsort((rows["frame"], rows["track_id"]))
    out = {name: np.asarray(col)[order].copy() for name, col in rows.items()}
    if sigma_frames == 0 or len(order) == 0:
        return out
    tid, frame = out["track_id"], out["frame"]
    breaks = np.flatnonzero((tid[1:] != tid[:-1]) | (frame[1:] != frame[:-1] + 1)) + 1
    bounds = np.r_[0, breaks, len(tid)]
    for start, stop in zip(bounds[:-1], bounds[1:]):
        for name in _XYZ:
            out[name][start:stop] = gaussian_filter1d(out[name][start:stop].astype(np.float64), sigma_frames,
                                                      mode="nearest")
    return _with_velocity(out)


def export_trajectories(track_rows: dict[str, np.ndarray], *, sigma_frames: float = 1.5) -> dict[str, np.ndarray]:
    """Interpolated, then smoothed trajectories of a run's track table (the paper's reconstruction)."""
    return smooth(interpolate_gaps(track_rows), sigma_frames)


def _checked(rows) -> dict[str, np.ndarray]:
    if not isinstance(rows, dict):
        raise InputError(f"trajectory rows: expected a dict of columns, got {type(rows).__name__}")
    missing = [name for name in _NEEDED if name not in rows]
    if missing:
        raise InputError(f"trajectory rows: missing column {missing[0]!r}")
    out = {name: np.asarray(col) for name, col in rows.items()}
    lengths = {len(col) for col in out.values()}
    if len(lengths) > 1:
        raise InputError(f"trajectory rows: columns of different lengths {sorted(lengths)}")
    return out


def _per_track(rows, keep) -> list[np.ndarray]:
    """Row indices of each track's kept rows, sorted by frame (tracks in id order)."""
    idx = np.flatnonzero(keep)
    idx = idx[np.lexsort((rows["frame"][idx], rows["track_id"][idx]))]
    tid = rows["track_id"][idx]
    cuts = np.flatnonzero(tid[1:] != tid[:-1]) + 1
    return [part for part in np.split(idx, cuts) if len(part)]


def _concat(parts, like) -> dict[str, np.ndarray]:
    if not parts:
        return {name: np.asarray(col)[:0] for name, col in like.items()}
    return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}


def _with_velocity(rows) -> dict[str, np.ndarray]:
    """vx, vy, vz as the time derivative of x, y, z along each track (np.gradient)."""
    tid, t = rows["track_id"], rows["time_s"].astype(np.float64)
    cuts = np.r_[0, np.flatnonzero(tid[1:] != tid[:-1]) + 1, len(tid)]
    for axis in _XYZ:
        v = np.zeros(len(tid))
        for start, stop in zip(cuts[:-1], cuts[1:]):
            if stop - start >= 2:
                v[start:stop] = np.gradient(rows[axis][start:stop], t[start:stop])
        rows["v" + axis] = v
    return rows
