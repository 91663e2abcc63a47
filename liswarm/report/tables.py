"""Streaming CSV writers for the per-frame outputs (detections.csv, tracks.csv, faults.csv).

Rows are appended frame by frame so a long show never sits in memory as text.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

__all__ = ["DETECTION_COLUMNS", "FAULT_COLUMNS", "TRACK_COLUMNS", "CsvTable"]

DETECTION_COLUMNS = ("time_s", "frame", "cluster", "x", "y", "z", "size_x", "size_y", "size_z", "points", "label", "score")
TRACK_COLUMNS = ("time_s", "frame", "track_id", "x", "y", "z", "vx", "vy", "vz", "label", "score", "points")
FAULT_COLUMNS = ("time_s", "track_id", "kind", "x", "y", "z", "detail")


def _format(value) -> str:
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.4f}"
    return str(value)


class CsvTable:
    """A CSV file with a fixed header; `append` takes equal-length columns."""

    def __init__(self, path: str | Path, columns: tuple[str, ...]):
        self.path = Path(path)
        self.columns = columns
        self.row_count = 0
        self._fh = open(self.path, "w", newline="")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(columns)

    def append(self, **columns) -> None:
        missing = set(self.columns) - set(columns)
        if missing:
            raise KeyError(f"{self.path.name}: missing columns {sorted(missing)}")
        cols = [np.atleast_1d(np.asarray(columns[c], dtype=object)) for c in self.columns]
        n = max(len(c) for c in cols)
        cols = [np.repeat(c, n) if len(c) == 1 and n > 1 else c for c in cols]
        for row in zip(*cols):
            self._writer.writerow([_format(v) for v in row])
        self.row_count += n

    def close(self) -> None:
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
