"""Offline tracklet linking for the exported tables: a track that ended and one that started later
are one drone when the second starts where the first's neighbours carried it over the gap.

With sparse returns a drone of a show goes unseen for a second or more, often while its
formation changes: its track is deleted and it comes back as a new one (the 500-drone show:
3.3 ids per drone). Whole-run tables know both ends. The drones of a swarm move alike, so over
the gap the lost drone moved as its neighbours did: the median displacement of the tracks seen
within ``neighbour_radius_m`` of its last detection, at both the gap's first and last frame.
Each ended track is joined to at most one later track whose first detection lies within
``max_distance_m`` of that prediction (without neighbours: of the ended track's own straight
line), by an optimal one-to-one matching of all ends to all starts (`assign_components`).
"""

from __future__ import annotations

import numpy as np
from liswarm.tracking.assign import assign_components

__all__ = ["link_tracklets"]


def link_tracklets(rows: dict, *, max_gap_frames: int = 100, max_distance_m: float = 0.8,
                   neighbour_radius_m: float = 8.0, max_speed_mps: float = 15.0, min_neighbours: int = 2) -> dict:
    """The rows of a filled track table (`interpolate_gaps`: every frame from first to last
    detection) with the tracks of one drone under one id (the earliest's).

    Args:
        rows: columns frame, track_id, time_s, x, y, z (and any others, carried along).
        max_gap_frames: longest gap bridged [frames].
        max_distance_m: a start this close to the predicted position continues the ended track [m].
        neighbour_radius_m: tracks this close to the ended track's last position are its neighbours [m].
        max_speed_mps: no drone moves faster over a gap (a coarse gate before the prediction) [m/s].
        min_neighbours: neighbours seen at both ends of the gap needed for their displacement.

    Returns:
        the same columns, ``track_id`` relabelled.
    """
    frame = np.asarray(rows["frame"]).astype(np.int64)
    tid = np.asarray(rows["track_id"]).astype(np.int64)
    if len(tid) == 0:
        return dict(rows)
    xyz = np.stack([np.asarray(rows[a], np.float64) for a in "xyz"], axis=1)
    t = np.asarray(rows["time_s"], np.float64)
    ids, first, last = _ends(frame, tid)
    ends, starts = last, first
    e_idx, s_idx = _candidates(frame, xyz, t, ends, starts, max_gap_frames, max_speed_mps, max_distance_m)
    if len(e_idx) == 0:
        return dict(rows)
    by_frame = _frame_index(frame)
    velocity = (np.stack([np.asarray(rows[a], np.float64) for a in ("vx", "vy", "vz")], axis=1)[ends]
                if all(a in rows for a in ("vx", "vy", "vz")) else np.zeros((len(ends), 3)))
    cost = np.empty(len(e_idx))
    for n, (e, s) in enumerate(zip(e_idx.tolist(), s_idx.tolist())):
        end_row, start_row = ends[e], starts[s]
        shift = _neighbour_shift(frame, tid, xyz, by_frame, end_row, frame[start_row], neighbour_radius_m,
                                 min_neighbours)
        if shift is None:
            shift = velocity[e] * (t[start_row] - t[end_row])
        cost[n] = np.linalg.norm(xyz[end_row] + shift - xyz[start_row])
    ok = cost <= max_distance_m
    matched_e, matched_s = assign_components(e_idx[ok], s_idx[ok], cost[ok] ** 2, len(ends), len(starts),
                                             threshold=max_distance_m**2 * (1 + 1e-9))
    parent = {int(ids[s]): int(ids[e]) for e, s in zip(matched_e.tolist(), matched_s.tolist())}
    root = {}
    for track in sorted(parent):  # ids grow with time: a chain's head is resolved first
        head = parent[track]
        root[track] = root.get(head, head)
    out = dict(rows)
    out["track_id"] = np.array([root.get(int(i), int(i)) for i in tid.tolist()], np.int64) if root else tid
    return out


def _candidates(frame, xyz, t, ends, starts, max_gap, max_speed, max_distance, block=4_000_000):
    """(end, start) pairs a drone could bridge: the start later by at most ``max_gap`` frames and
    within reach at ``max_speed``; computed in blocks of ends (15,000 tracks: no 15k x 15k matrix)."""
    out_e, out_s = [], []
    step = max(1, block // max(len(starts), 1))
    for lo in range(0, len(ends), step):
        e = ends[lo:lo + step]
        gap = frame[starts][None, :] - frame[e][:, None]
        dt = t[starts][None, :] - t[e][:, None]
        dist = np.linalg.norm(xyz[starts][None, :, :] - xyz[e][:, None, :], axis=2)
        ei, si = np.nonzero((gap > 0) & (gap <= max_gap) & (dist <= max_speed * dt + max_distance))
        out_e.append(ei + lo)
        out_s.append(si)
    return np.concatenate(out_e), np.concatenate(out_s)


def _ends(frame, tid):
    """Track ids and the row of each track's first and last frame."""
    order = np.lexsort((frame, tid))
    sorted_id = tid[order]
    cut = np.r_[True, sorted_id[1:] != sorted_id[:-1]]
    first = order[cut]
    last = order[np.r_[np.flatnonzero(cut)[1:] - 1, len(order) - 1]]
    return sorted_id[cut], first, last


def _frame_index(frame):
    order = np.argsort(frame, kind="stable")
    values = frame[order]
    return order, values


def _rows_at(by_frame, f):
    order, values = by_frame
    return order[np.searchsorted(values, f):np.searchsorted(values, f, side="right")]


def _neighbour_shift(frame, tid, xyz, by_frame, end_row, start_frame, radius, min_neighbours):
    """Median displacement, from the end's frame to ``start_frame``, of the tracks near the end."""
    here = _rows_at(by_frame, frame[end_row])
    here = here[(tid[here] != tid[end_row]) & (np.linalg.norm(xyz[here] - xyz[end_row], axis=1) <= radius)]
    if len(here) < min_neighbours:
        return None
    there = _rows_at(by_frame, start_frame)
    common, a, b = np.intersect1d(tid[here], tid[there], return_indices=True)
    if len(common) < min_neighbours:
        return None
    return np.median(xyz[there[b]] - xyz[here[a]], axis=0)
