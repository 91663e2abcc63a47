"""Accuracy, precision and recall of the classifiers by range, speed and frames accumulated.

Clusters with fewer than ``unknown_below_points`` accumulated points are labelled "unknown" by
design; they are counted (``unknown``) and left out of accuracy, for every model alike.
Precision and recall take "drone" as the positive class.
"""

from __future__ import annotations

import numpy as np

__all__ = ["POINT_BANDS", "RANGE_BANDS", "SPEED_BANDS", "band_report", "heading_extent", "score"]

RANGE_BANDS = {"<50": (0.0, 50.0), "50-100": (50.0, 100.0), "100-200": (100.0, 200.0), ">200": (200.0, np.inf)}
SPEED_BANDS = {"static": (0.0, 0.05), "0-5": (0.05, 5.0), "5-10": (5.0, 10.0), "10-20": (10.0, np.inf)}
# points accumulated: what a range band's accuracy comes down to (a far band holds more of the
# few-point samples, whatever the frames)
POINT_BANDS = {"<6": (0, 6), "6-9": (6, 10), "10-19": (10, 20), "20+": (20, np.inf)}


def score(pred: np.ndarray, truth: np.ndarray) -> dict:
    """accuracy, precision, recall (drone = class 0 positive) and sample count."""
    n = len(truth)
    if n == 0:
        return {"accuracy": None, "precision": None, "recall": None, "samples": 0}
    tp = int(((pred == 0) & (truth == 0)).sum())
    fp = int(((pred == 0) & (truth == 1)).sum())
    fn = int(((pred != 0) & (truth == 0)).sum())
    return {
        "accuracy": float((pred == truth).mean()),
        "precision": tp / (tp + fp) if tp + fp else None,
        "recall": tp / (tp + fn) if tp + fn else None,
        "samples": n,
    }


def band_report(pred: np.ndarray, data, known: np.ndarray) -> dict:
    """Scores overall and per band; ``pred`` [S] class index, ``known`` [S] bool (not "unknown").

    Returns ``{"overall": acc, "frames": {k: acc}, "range": {band: acc}, "speed": {band: acc},
    "points": {band: acc}, "range_by_frames": {k: {band: acc}}, "detail": {group: {band: score
    dict + unknown}}}``
    (``detail["range_by_frames"][k][band]`` likewise).
    """
    truth = data.label
    rng_m = data.samples.range_m
    groups = {
        "frames": {str(k): data.frames_wanted == k for k in np.unique(data.frames_wanted)},
        "range": {b: (rng_m >= lo) & (rng_m < hi) for b, (lo, hi) in RANGE_BANDS.items()},
        "speed": {b: (data.speed >= lo) & (data.speed < hi) for b, (lo, hi) in SPEED_BANDS.items()},
        "points": {b: (data.samples.point_total >= lo) & (data.samples.point_total < hi)
                   for b, (lo, hi) in POINT_BANDS.items()},
    }
    out = {"overall": score(pred[known], truth[known])["accuracy"], "detail": {}}
    for group, bands in groups.items():
        out[group] = {}
        out["detail"][group] = {}
        for band, sel in bands.items():
            s = score(pred[sel & known], truth[sel & known])
            s["unknown"] = int((sel & ~known).sum())
            out[group][band] = s["accuracy"]
            out["detail"][group][band] = s
    out["range_by_frames"], out["detail"]["range_by_frames"] = {}, {}
    for k, fsel in groups["frames"].items():
        out["range_by_frames"][k], out["detail"]["range_by_frames"][k] = {}, {}
        for b, rsel in groups["range"].items():
            s = score(pred[fsel & rsel & known], truth[fsel & rsel & known])
            s["unknown"] = int((fsel & rsel & ~known).sum())
            out["range_by_frames"][k][b] = s["accuracy"]
            out["detail"]["range_by_frames"][k][b] = s
    return out


def heading_extent(samples) -> np.ndarray:
    """Horizontal extent [m] of each sample's valid points along its estimated heading.

    NaN for a sample slower than the model's ``MOVING_MPS`` (heading unknown) or without points.
    Without motion compensation a k-frame sample of an object at v m/s streaks about
    v·(k-1)·0.1 s along its heading: the smear that compensation removes.
    """
    from liswarm.recognition.model import MOVING_MPS
    from liswarm.recognition.train import batch_inputs

    # the network's own descriptor (0 where slow or empty: NaN here, so a median skips them)
    ext = batch_inputs(samples, np.arange(len(samples)), names=("extent_along_heading",))[2][:, 0].numpy()
    moving = np.linalg.norm(np.asarray(samples.velocity, np.float64)[:, :2], axis=1) > MOVING_MPS
    return np.where(moving & (np.asarray(samples.counts) > 0), ext.astype(np.float64), np.nan)
