"""eval-classifier's sections of issue 16: by sensor, range band, airframe family and reflectivity,
calibration error and coverage.

As everywhere in the evaluation, samples under ``unknown_below_points`` are left out (their label
is "unknown" by design); every other "unknown" (a calibrated score under ``unknown_below_score``)
counts as wrong, so abstaining cannot raise an accuracy. Coverage, the share of those scored
samples that got a label, is reported beside it.
"""

from __future__ import annotations

import numpy as np

from liswarm.recognition.evaluate import POINT_BANDS, score

__all__ = ["WIDE_RANGE_BANDS", "calibration_report", "has_reflectivity", "predictions", "wide_report"]

WIDE_RANGE_BANDS = {"<10": (0.0, 10.0), "10-50": (10.0, 50.0), "50-100": (50.0, 100.0), "100-200": (100.0, 200.0),
                    "200-300": (200.0, np.inf)}


def has_reflectivity(samples) -> np.ndarray:
    """bool [S]: the sample's points carry reflectivity (what the has_reflectivity descriptor sees)."""
    return np.isfinite(samples.numpy_points()[:, :, 3]).any(axis=1)


def predictions(clf, data) -> dict:
    """The classifier on ``data``: class index per sample (-1 unknown), calibrated and raw
    probabilities [S, 2], and the scored mask (point_total >= unknown_below_points)."""
    from liswarm.recognition.calibration import softmax_scores
    from liswarm.recognition.classifier import CLASSES

    logits = clf.logits(data.samples).cpu().numpy()
    labels, _ = clf.predict(data.samples)
    index = {c: i for i, c in enumerate(CLASSES)}
    return {"pred": np.array([index.get(s, -1) for s in labels]), "prob": softmax_scores(logits, clf.temperature),
            "raw": softmax_scores(logits), "known": data.samples.point_total >= clf.unknown_below_points}


def calibration_report(p: dict, data, *, bins: int = 15) -> dict:
    """ECE of the calibrated and the raw scores on the scored samples, and the coverage."""
    from liswarm.recognition.calibration import expected_calibration_error

    known, y = p["known"], data.label
    out = {"bins": bins, "samples": int(known.sum())}
    for key, prob in (("ece", p["prob"]), ("ece_raw", p["raw"])):
        conf, hit = prob[known].max(axis=1), prob[known].argmax(axis=1) == y[known]
        out[key] = expected_calibration_error(conf, hit, bins=bins) if known.any() else None
    out["coverage"] = float((p["pred"][known] >= 0).mean()) if known.any() else None
    return out


def _cell(p, data, sel) -> dict:
    known = p["known"]
    s = score(p["pred"][sel & known], data.label[sel & known])
    s["unknown"] = int((sel & ~known).sum())
    s["coverage"] = float((p["pred"][sel & known] >= 0).mean()) if (sel & known).any() else None
    return s


def _points_table(p, data, sel) -> dict:
    total = data.samples.point_total
    return {b: _cell(p, data, sel & (total >= lo) & (total < hi)) for b, (lo, hi) in POINT_BANDS.items()}


def wide_report(clf, data) -> dict:
    """The issue-16 sections of ``clf`` on ``data`` (a `Dataset` with ``sensor`` and ``family``).

    Returns ``{"by_sensor": {name: {"overall", "frames": {k: score}, "points": {band: score}}},
    "by_range_band": {band: score}, "by_family": {family: {"overall", "frames", "below_10m_1_frame"}},
    "by_reflectivity": {"present" / "absent": {"overall", "points"}}, "calibration": {...}}``;
    every score dict holds accuracy, precision, recall, samples, unknown and coverage.
    """
    p = predictions(clf, data)
    everything = np.ones(len(data), bool)
    frames = {str(k): data.frames_wanted == k for k in np.unique(data.frames_wanted)}
    out = {"by_sensor": {}, "by_range_band": {}, "by_family": {}, "by_reflectivity": {}}
    for name in sorted(set(data.sensor.tolist())):
        sel = data.sensor == name
        out["by_sensor"][name] = {"overall": _cell(p, data, sel), "points": _points_table(p, data, sel),
                                  "frames": {k: _cell(p, data, sel & f) for k, f in frames.items()}}
    rng_m = data.samples.range_m
    for band, (lo, hi) in WIDE_RANGE_BANDS.items():
        out["by_range_band"][band] = _cell(p, data, (rng_m >= lo) & (rng_m < hi))
    near = (rng_m < 10.0) & (data.frames_wanted == 1)
    for fam in sorted(set(data.family.tolist())):
        sel = data.family == fam
        out["by_family"][fam] = {"overall": _cell(p, data, sel), "below_10m_1_frame": _cell(p, data, sel & near),
                                 "frames": {k: _cell(p, data, sel & f) for k, f in frames.items()}}
    has = has_reflectivity(data.samples)
    for key, sel in (("present", has), ("absent", ~has)):
        out["by_reflectivity"][key] = {"overall": _cell(p, data, sel), "points": _points_table(p, data, sel)}
    out["calibration"] = calibration_report(p, data)
    out["overall"] = _cell(p, data, everything)
    return out
