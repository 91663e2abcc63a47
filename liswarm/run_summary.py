"""summary.json of a run: what it saw, how long each stage took, and (with truth) how well it did.

summary.json parses with a strict JSON parser: a value that is not a finite number (a MOTA of
-inf with no drone to track, a NaN mean of nothing) is written as null and named, with what it
was, under ``"non_finite"`` (`json_safe`).
"""

from __future__ import annotations

import json
import math
import platform
from pathlib import Path

import numpy as np

__all__ = ["DroppedRows", "distinct_drones", "json_safe", "live_coverage", "row_counts", "stage_stats",
           "track_metrics", "versions", "write_summary"]


def json_safe(value, notes: dict | None = None, where: str = ""):
    """``value`` with numpy scalars and arrays as Python ones and non-finite floats as None.

    Args:
        value: dicts, lists, tuples, numpy arrays and scalars, numbers, strings, None.
        notes: filled with ``{"path.to.key": "nan" | "inf" | "-inf"}`` for each value replaced.
        where: the path of ``value`` (for the notes).
    """
    notes = {} if notes is None else notes
    if isinstance(value, dict):
        return {str(k): json_safe(v, notes, f"{where}.{k}" if where else str(k)) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [json_safe(v, notes, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        notes[where] = repr(value)
        return None
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return str(value)


def write_summary(path: str | Path, summary: dict) -> Path:
    """Writes ``summary`` as strict JSON (`json_safe`; replaced values listed under ``non_finite``)."""
    notes: dict = {}
    data = json_safe(summary, notes)
    if notes:
        data["non_finite"] = notes
    path = Path(path)
    path.write_text(json.dumps(data, indent=2, allow_nan=False))
    return path


class DroppedRows:
    """Rows the readers dropped (NaN/inf coordinates, (0, 0, 0) padding), per input file."""

    def __init__(self):
        self.by_source: dict[str, dict[str, int]] = {}
        self.no_finite_point: list[dict] = []  # frames whose every row was dropped

    def add(self, frame) -> None:
        """Counts one frame's `Frame.dropped_invalid` / `dropped_empty` under its ``source``."""
        if frame is None:
            return
        invalid, empty = int(frame.dropped_invalid), int(frame.dropped_empty)
        if invalid or empty:
            counts = self.by_source.setdefault(frame.source or "input", {"invalid": 0, "empty": 0})
            counts["invalid"] += invalid
            counts["empty"] += empty
            if frame.point_count == 0:
                self.no_finite_point.append({"frame": int(frame.index), "source": frame.source or "input"})

    def summary(self) -> dict:
        """``dropped_rows`` of summary.json: totals, per file, and the frames left with no point."""
        return {
            "invalid": sum(c["invalid"] for c in self.by_source.values()),
            "empty": sum(c["empty"] for c in self.by_source.values()),
            "by_source": self.by_source,
            "frames_without_points": self.no_finite_point,
        }

    def message(self) -> str | None:
        """One console line when any row was dropped, else None."""
        if not self.by_source:
            return None
        s = self.summary()
        line = (f"dropped {s['invalid']} rows with NaN/inf coordinates or times and {s['empty']} (0, 0, 0) "
                f"padding rows in {len(self.by_source)} file(s)")
        if self.no_finite_point:
            names = sorted({f["source"] for f in self.no_finite_point})
            shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
            line += f"; {len(self.no_finite_point)} frame(s) had no finite point: {shown}"
        return line + " (summary.json: dropped_rows)"


def versions() -> dict:
    """Versions of Python and the libraries a run's numbers depend on."""
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("liswarm", "warp-lang", "numpy", "scipy", "torch"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = None
    return out


def stage_stats(samples: dict[str, list[float]]) -> dict:
    """Median and 95th percentile per stage [ms] of the per-frame times ``samples``."""
    return {
        name: {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95)), "frames": len(v)}
        for name, v in samples.items()
        if v
    }


def track_metrics(truth: dict, rows: dict, *, hota: bool = True) -> dict | None:
    """MOT metrics of drone tracks (rows: frame, id, x, y, z) against the drones the sensor saw
    (`liswarm.eval.truth.observed_drones`); None when it saw none (a scene of birds and clutter:
    MOTA, recall and the rest are undefined)."""
    from liswarm.eval.mot import score_tracks
    from liswarm.eval.truth import observed_drones

    drones = observed_drones(truth)
    if not len(drones["frame"]):
        return None
    return score_tracks(drones, rows, hota=hota)


def live_coverage(truth: dict, fresh_rows: dict) -> dict | None:
    """Share of the truth drone-frames in which the drone has a live confirmed track whose last
    detection is at most 1 s old: ``fresh_rows`` are those tracks' rows (frame, id, x, y, z), and a
    drone-frame counts when one of them is matched to it within 1 m (`score_tracks`' matching,
    one track to one drone). None without a drone in view."""
    metrics = track_metrics(truth, fresh_rows, hota=False)
    if metrics is None:
        return None
    return {"coverage": metrics["recall"], "drone_frames": metrics["gt_count"],
            "covered": metrics["gt_count"] - metrics["misses"], "fresh_s": 1.0, "max_distance_m": 1.0}


def row_counts(live: np.ndarray) -> dict:
    """``track_rows`` of summary.json: tracks.csv rows, measured this frame and coasted apart
    (live: [N, 2] measured 1/0, seconds since the track's last detection)."""
    measured = int(np.sum(live[:, 0] > 0)) if len(live) else 0
    return {"total": int(len(live)), "measured": measured, "coasted": int(len(live)) - measured}


def distinct_drones(hyps: np.ndarray, labels: np.ndarray, live: np.ndarray, *, fresh_s: float = 1.0) -> int:
    """An estimate of how many distinct drones a run saw: the most drone tracks (confirmed, not
    bird or clutter) alive at once whose last detection is at most ``fresh_s`` old.

    Not the number of tracks: a drone whose track broke and restarted is one drone, and sparse
    returns break tracks often (a 500-drone show gave 1,101 tracks). Counting at one instant
    counts each drone once, and the freshness bound keeps tracks coasting on nothing (ghosts of
    a drone already tracked anew) out. It undercounts a swarm none of whose instants sees every
    drone within ``fresh_s``, and counts a duplicate track of one drone twice.

    Args:
        hyps: tracks.csv rows [N, 5] (frame, track_id, x, y, z).
        labels: label of each row [N].
        live: [N, 2] measured 1/0, seconds since the track's last detection.
    """
    if not len(hyps):
        return 0
    drone = ~np.isin(np.asarray(labels).astype(str), ("bird", "clutter")) & (live[:, 1] <= fresh_s)
    frames = hyps[drone, 0].astype(np.int64)
    return int(np.bincount(frames - frames.min()).max()) if len(frames) else 0
