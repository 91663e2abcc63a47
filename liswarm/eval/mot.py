"""Multi-object tracking metrics on 3-D centroids: CLEAR MOT and IDF1 (py-motmetrics), HOTA (TrackEval).

Nothing here is hand-rolled: per frame the ground-truth and hypothesis positions go into a
``motmetrics.MOTAccumulator`` through ``norm2squared_matrix`` (pairs beyond ``max_distance_m``
cannot match), and into TrackEval's ``HOTA`` metric with the similarity max(0, 1 - d / r).
Both libraries are imported lazily (TrackEval pulls in OpenCV).
"""

from __future__ import annotations

import numpy as np

from liswarm.errors import InputError

__all__ = ["score_tracks"]

_HOTA_MAX_PAIRS = 4_000_000  # objects × hypotheses in one frame; beyond, HOTA is left NaN
_ID_KEYS = {"truth": ("id", "object_id"), "hyps": ("id", "track_id")}


def score_tracks(truth: dict, hyps: dict, *, max_distance_m: float = 1.0, hota: bool = True) -> dict:
    """Scores tracks against ground truth.

    Args:
        truth: columns ``frame``, ``id`` (or ``object_id``), ``x``, ``y``, ``z`` [m].
        hyps: columns ``frame``, ``id`` (or ``track_id``), ``x``, ``y``, ``z`` [m].
        max_distance_m: a hypothesis farther than this from an object cannot be its match [m].
        hota: also compute HOTA (TrackEval); False skips it (it is the slow part).

    Returns:
        dict with ``mota``, ``motp`` (mean distance of matched pairs [m]), ``position_rmse_m``,
        ``idf1``, ``id_switches``, ``hota``, ``deta``, ``assa`` (means over TrackEval's α
        thresholds; NaN when skipped, with the reason in ``hota_note``: asked not to, TrackEval
        missing, or a frame with more than 4e6 object × hypothesis pairs), ``precision``,
        ``recall``, ``num_frames``, ``gt_count`` (object-frames), ``hyp_count``, ``gt_ids``,
        ``hyp_ids``, ``false_positives``, ``misses``.
    """
    import motmetrics as mm

    if not max_distance_m > 0:
        raise InputError(f"score_tracks: max_distance_m must be > 0, got {max_distance_m!r}")
    gt = _columns(truth, "truth")
    hy = _columns(hyps, "hyps")
    frames = np.union1d(gt["frame"], hy["frame"])
    gt_slices, hy_slices = _by_frame(gt, frames), _by_frame(hy, frames)
    acc = mm.MOTAccumulator(auto_id=False)
    r2 = max_distance_m**2
    per_frame = []
    for k, frame in enumerate(frames.tolist()):
        g, h = gt_slices[k], hy_slices[k]
        d2 = mm.distances.norm2squared_matrix(gt["xyz"][g], hy["xyz"][h], max_d2=r2)
        acc.update(gt["id"][g], hy["id"][h], d2, frameid=frame)
        per_frame.append((g, h))
    names = ["mota", "idf1", "num_switches", "precision", "recall", "num_frames", "num_objects",
             "num_predictions", "num_false_positives", "num_misses", "num_unique_objects"]
    summary = mm.metrics.create().compute(acc, metrics=names, name="run")
    row = summary.loc["run"]
    events = acc.mot_events
    matched = events[events["Type"] == "MATCH"]["D"].to_numpy(dtype=np.float64)  # squared distances
    result = {
        "mota": float(row["mota"]),
        "motp": float(np.sqrt(matched).mean()) if len(matched) else float("nan"),
        "position_rmse_m": float(np.sqrt(matched.mean())) if len(matched) else float("nan"),
        "idf1": float(row["idf1"]),
        "id_switches": int(row["num_switches"]),
        "precision": float(row["precision"]),
        "recall": float(row["recall"]),
        "num_frames": int(len(frames)),
        "gt_count": int(row["num_objects"]),
        "hyp_count": int(row["num_predictions"]),
        "gt_ids": int(len(np.unique(gt["id"]))),
        "hyp_ids": int(len(np.unique(hy["id"]))),
        "false_positives": int(row["num_false_positives"]),
        "misses": int(row["num_misses"]),
        "hota": float("nan"),
        "deta": float("nan"),
        "assa": float("nan"),
    }
    largest = max((len(range(*g.indices(len(gt["id"])))) * len(range(*h.indices(len(hy["id"]))))
                   for g, h in per_frame), default=0)
    if hota and largest > _HOTA_MAX_PAIRS:  # TrackEval works on dense per-frame matrices
        result["hota_note"] = f"skipped: {largest} object x hypothesis pairs in one frame"
    elif hota:
        try:
            result.update(_hota(gt, hy, per_frame, max_distance_m))
        except ImportError:  # TrackEval is optional (it pulls in OpenCV)
            result["hota_note"] = "skipped: trackeval is not installed (pip install trackeval)"
    return result


def _hota(gt, hy, per_frame, radius) -> dict:
    """TrackEval's HOTA on distance similarity max(0, 1 - d/r); ids remapped to 0..n-1."""
    from trackeval.metrics import HOTA

    gt_u, gt_idx = np.unique(gt["id"], return_inverse=True)
    hy_u, hy_idx = np.unique(hy["id"], return_inverse=True)
    data = {"num_timesteps": len(per_frame), "num_gt_ids": len(gt_u), "num_tracker_ids": len(hy_u),
            "num_gt_dets": len(gt["id"]), "num_tracker_dets": len(hy["id"]),
            "gt_ids": [], "tracker_ids": [], "similarity_scores": []}
    for g, h in per_frame:
        a, b = gt["xyz"][g], hy["xyz"][h]
        d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)) if len(a) and len(b) else np.zeros((len(a), len(b)))
        data["gt_ids"].append(gt_idx[g])
        data["tracker_ids"].append(hy_idx[h])
        data["similarity_scores"].append(np.maximum(0.0, 1.0 - d / radius))
    res = HOTA().eval_sequence(data)
    return {"hota": float(np.mean(res["HOTA"])), "deta": float(np.mean(res["DetA"])),
            "assa": float(np.mean(res["AssA"]))}


def _columns(table: dict, which: str) -> dict:
    if not isinstance(table, dict):
        raise InputError(f"score_tracks: {which} must be a dict of columns, got {type(table).__name__}")
    key = next((k for k in _ID_KEYS[which] if k in table), None)
    missing = [k for k in ("frame", "x", "y", "z") if k not in table] + ([] if key else [_ID_KEYS[which][0]])
    if missing:
        raise InputError(f"score_tracks: {which} has no column {missing[0]!r}")
    frame = np.asarray(table["frame"], np.int64)
    xyz = np.stack([np.asarray(table[c], np.float64) for c in "xyz"], axis=1).reshape(-1, 3)
    ids = np.asarray(table[key], np.int64)
    if not (len(frame) == len(ids) == len(xyz)):
        raise InputError(f"score_tracks: {which} columns have different lengths")
    order = np.argsort(frame, kind="stable")
    return {"frame": frame[order], "id": ids[order], "xyz": xyz[order]}


def _by_frame(table, frames) -> list[slice]:
    lo = np.searchsorted(table["frame"], frames, side="left")
    hi = np.searchsorted(table["frame"], frames, side="right")
    return [slice(a, b) for a, b in zip(lo.tolist(), hi.tolist())]
