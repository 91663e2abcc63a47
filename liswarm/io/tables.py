"""Result tables (detections, tracks, faults) as CSV or Parquet."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.io._common import optional_import

__all__ = ["write_table"]


def write_table(rows: dict, path) -> Path:
    """Writes equal-length columns to ``.csv`` or ``.parquet`` (pyarrow, imported lazily).

    Args:
        rows: column name -> 1-D array or list, all of one length (column order kept).
        path: output file; the suffix picks the format.

    Returns:
        The path written.
    """
    path = Path(path)
    cols = {str(k): np.asarray(v) for k, v in rows.items()}
    lengths = {k: v.shape[0] if v.ndim else -1 for k, v in cols.items()}
    if any(v.ndim != 1 for v in cols.values()) or len(set(lengths.values())) > 1:
        raise InputError(f"write_table {path}: columns must be 1-D and of one length, got {lengths}")
    suffix = path.suffix.lower()
    if suffix == ".parquet":
        pa = optional_import("pyarrow", "Parquet")
        pq = optional_import("pyarrow.parquet", "Parquet")
        table = pa.table({k: pa.array(v) for k, v in cols.items()})
        pq.write_table(table, str(path))
        return path
    if suffix != ".csv":
        raise InputError(f"write_table {path}: unknown table format {suffix!r} (valid: .csv, .parquet)")
    n = next(iter(lengths.values()), 0)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols.keys())
        for i in range(n):  # result tables are small (one row per detection)
            w.writerow([_cell(v[i]) for v in cols.values()])
    return path


def _cell(x):
    if isinstance(x, (np.floating, float)):
        return repr(float(x))
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x
