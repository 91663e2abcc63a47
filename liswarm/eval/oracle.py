"""The oracle ceiling of a simulated run: this run's own detections, associated by the truth.

How much of the tracking loss is association? The detections a run made are given the ids of
the simulated objects they belong to (each detection to the nearest object within
``max_distance_m`` of it at the detection's own measurement time, one object to at most one
detection a frame: an optimal matching), and those truth-associated rows go through the
pipeline's own filling and smoothing (`liswarm.tracking.trajectory.export_trajectories`). What
the run's exported trajectories score below that is lost by the association, not the returns.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from liswarm.errors import InputError

__all__ = ["truth_associated_rows"]


def truth_associated_rows(truth: dict, detections: dict, *, max_distance_m: float = 1.0,
                          kinds: tuple[str, ...] = ("drone",)) -> dict:
    """Detections with the id of the truth object each belongs to, as a track table.

    Args:
        truth: the simulator's per object per frame rows (frame, object_id, kind, x, y, z at the
            frame time, and vx, vy, vz [m/s] when present, to move them to a detection's time).
        detections: columns frame, time_s, x, y, z [m] (detections.csv of the run).
        max_distance_m: a detection farther than this from every object belongs to none [m].
        kinds: object kinds whose rows are returned (detections of the others, birds and
            debris, are matched to them too, so they cannot be given to a drone, then dropped).

    Returns:
        columns frame, track_id (the object id), time_s, x, y, z, points (1: all detected), sorted
        by track then frame: a table `liswarm.tracking.trajectory.export_trajectories` takes.
    """
    if not max_distance_m > 0:
        raise InputError(f"oracle: max_distance_m must be > 0, got {max_distance_m!r}")
    t_frame = np.asarray(truth["frame"]).astype(np.int64)
    t_id = np.asarray(truth["object_id"]).astype(np.int64)
    t_xyz = np.stack([np.asarray(truth[a], np.float64) for a in "xyz"], axis=1)
    t_vel = (np.stack([np.asarray(truth[a], np.float64) for a in ("vx", "vy", "vz")], axis=1)
             if all(a in truth for a in ("vx", "vy", "vz")) else np.zeros_like(t_xyz))
    t_time = np.asarray(truth["time_s"], np.float64) if "time_s" in truth else None
    t_kind = np.isin(np.asarray(truth["kind"]).astype(str), kinds)
    d_frame = np.asarray(detections["frame"]).astype(np.int64)
    d_time = np.asarray(detections["time_s"], np.float64)
    d_xyz = np.stack([np.asarray(detections[a], np.float64) for a in "xyz"], axis=1).reshape(-1, 3)
    out_rows, out_ids = [], []
    t_order, d_order = np.argsort(t_frame, kind="stable"), np.argsort(d_frame, kind="stable")
    t_sorted, d_sorted = t_frame[t_order], d_frame[d_order]
    for frame in np.unique(d_sorted):
        ti = t_order[np.searchsorted(t_sorted, frame):np.searchsorted(t_sorted, frame, side="right")]
        di = d_order[np.searchsorted(d_sorted, frame):np.searchsorted(d_sorted, frame, side="right")]
        if len(ti) == 0:
            continue
        rows, cols = _nearest_matching(t_xyz[ti], t_vel[ti], None if t_time is None else t_time[ti], d_xyz[di],
                                       d_time[di], max_distance_m)
        keep = t_kind[ti[rows]]
        out_rows.append(di[cols[keep]])
        out_ids.append(t_id[ti[rows[keep]]])
    sel = np.concatenate(out_rows) if out_rows else np.zeros(0, np.int64)
    ids = np.concatenate(out_ids) if out_ids else np.zeros(0, np.int64)
    order = np.lexsort((d_frame[sel], ids))
    sel, ids = sel[order], ids[order]
    return {"frame": d_frame[sel], "track_id": ids, "time_s": d_time[sel], "x": d_xyz[sel, 0],
            "y": d_xyz[sel, 1], "z": d_xyz[sel, 2], "points": np.ones(len(sel), np.int64)}


def _nearest_matching(obj_xyz, obj_vel, obj_time, det_xyz, det_time, radius):
    """Optimal one-to-one matching (least summed squared distance) of objects to detections
    within ``radius``; object positions moved to each detection's time by their velocity."""
    from liswarm.tracking.assign import assign_components

    if len(det_xyz) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # the detections' times differ by at most a frame: pairs are found at the frame's times,
    # with the radius widened by how far the fastest object moves in that spread
    t0 = obj_time[0] if obj_time is not None else float(np.median(det_time))
    spread = float(np.abs(det_time - t0).max())
    widen = float(np.linalg.norm(obj_vel, axis=1).max(initial=0.0)) * spread
    pairs = cKDTree(obj_xyz).query_ball_point(det_xyz, radius + widen)
    cols = np.repeat(np.arange(len(det_xyz)), [len(p) for p in pairs])
    rows = np.concatenate([np.asarray(p, np.int64) for p in pairs]) if len(cols) else np.zeros(0, np.int64)
    if len(rows) == 0:
        return rows, cols
    moved = obj_xyz[rows] + obj_vel[rows] * (det_time[cols] - t0)[:, None]
    d2 = np.sum((moved - det_xyz[cols]) ** 2, axis=1)
    near = d2 <= radius**2
    rows, cols, d2 = rows[near], cols[near], d2[near]
    if len(rows) == 0:
        return rows, cols
    return assign_components(rows, cols, d2, len(obj_xyz), len(det_xyz))
