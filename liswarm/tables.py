"""Every table liswarm writes or reads back: the column layouts, once, and their CSV writers.

Output tables of `liswarm run` (DESIGN.md): detections.csv, tracks.csv, faults.csv and
trajectories.csv, streamed row by row (`CsvTable`, floats with 4 decimals). Tables of a
`liswarm simulate` folder (truth.csv, objects.csv, faults.csv) and `liswarm.io.write_table` go
through `write_table` at once (CSV, or Parquet). `read_table` reads any of them back.

Users rely on these layouts: a new column is only ever appended to a tuple below, never inserted
or renamed.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from liswarm.errors import InputError

__all__ = [
    "DETECTION_COLUMNS",
    "FAULT_COLUMNS",
    "INJECTED_FAULT_COLUMNS",
    "OBJECT_COLUMNS",
    "TRACK_COLUMNS",
    "TRAJECTORY_COLUMNS",
    "CsvTable",
    "ParquetParts",
    "read_table",
    "write_table",
]

# outputs of `liswarm run` / `liswarm demo`
DETECTION_COLUMNS = ("time_s", "frame", "cluster", "x", "y", "z", "size_x", "size_y", "size_z", "points", "label",
                     "score")
# measured: 1 when the row is this frame's detection filtered, 0 when the track coasts on its
# prediction; sigma_m: the position's standard deviation along any axis [m] (Kalman covariance);
# plan_drone: the planned drone the track is tied to ("" when none or without a plan)
TRACK_COLUMNS = ("time_s", "frame", "track_id", "x", "y", "z", "vx", "vy", "vz", "label", "score", "points",
                 "measured", "sigma_m", "plan_drone")
FAULT_COLUMNS = ("time_s", "track_id", "kind", "x", "y", "z", "detail")
TRAJECTORY_COLUMNS = ("time_s", "frame", "track_id", "x", "y", "z")
# a `liswarm simulate` folder (truth.csv takes the simulator's truth columns as they come)
OBJECT_COLUMNS = ("object_id", "kind", "species", "span_m", "reflectivity")
INJECTED_FAULT_COLUMNS = ("time_s", "object_id", "kind", "x", "y", "z", "detail")


def _format(value) -> str:
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.4f}"
    return str(value)


class CsvTable:
    """A CSV file with a fixed header, written row by row (a long show never sits in memory as text).

    Args:
        path: the file (created or truncated).
        columns: the header, one of the layouts above.
    """

    def __init__(self, path: str | Path, columns: tuple[str, ...]):
        self.path = Path(path)
        self.columns = columns
        self.row_count = 0
        self._fh = open(self.path, "w", newline="")
        self._writer = csv.writer(self._fh)
        self._writer.writerow(columns)

    def append(self, **columns) -> None:
        """Appends rows: one value or one equal-length 1-D array per column (a scalar is repeated)."""
        missing = set(self.columns) - set(columns)
        if missing:
            raise KeyError(f"{self.path.name}: missing columns {sorted(missing)}")
        cols = [np.atleast_1d(np.asarray(columns[c], dtype=object)) for c in self.columns]
        n = max(len(c) for c in cols)
        cols = [np.repeat(c, n) if len(c) == 1 and n > 1 else c for c in cols]
        for row in zip(*cols):
            self._writer.writerow([_format(v) for v in row])
        self.row_count += n

    def flush(self) -> None:
        """Pushes the rows so far to the file (a reader of a live run sees them)."""
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class ParquetParts:
    """A table written as Parquet parts rotated by time: ``NAME.part-00000.parquet``, ...

    For long (live) runs, where one CSV would grow without end: a part holds the rows of
    ``rotate_s`` seconds of data time (the ``time_s`` column; a call's rows never straddle two
    parts), and is written (readable) when the next part starts or at `close`. The same
    append/flush/close as `CsvTable`; read the parts back in name order.

    Args:
        folder: where the parts go.
        name: table name ("tracks": tracks.part-00000.parquet).
        columns: the layout, one of the tuples above (the CSV's columns, in order).
        rotate_s: data time a part spans [s] (> 0).
    """

    def __init__(self, folder: str | Path, name: str, columns: tuple[str, ...], rotate_s: float):
        from liswarm.io._common import optional_import

        if not (rotate_s > 0 and np.isfinite(rotate_s)):
            raise InputError(f"--parquet-rotate-s: must be a positive number of seconds, got {rotate_s!r}")
        self._pa = optional_import("pyarrow", "Parquet")
        self._pq = optional_import("pyarrow.parquet", "Parquet")
        self.folder, self.name, self.columns, self.rotate_s = Path(folder), name, columns, float(rotate_s)
        self.row_count, self.parts = 0, []
        self._rows: list[dict] = []
        self._start: float | None = None

    def append(self, **columns) -> None:
        """Appends rows (as `CsvTable.append`); starts a new part once ``rotate_s`` of data time is held."""
        missing = set(self.columns) - set(columns)
        if missing:
            raise KeyError(f"{self.name}: missing columns {sorted(missing)}")
        n = max(np.size(columns[c]) for c in self.columns)
        rows = {c: np.broadcast_to(np.atleast_1d(np.asarray(columns[c])), (n,)) for c in self.columns}
        t = float(np.min(rows["time_s"])) if n else None
        if t is not None and self._start is not None and t - self._start >= self.rotate_s:
            self._write_part()
        if self._start is None:
            self._start = t
        self._rows.append(rows)
        self.row_count += n

    def _write_part(self) -> None:
        if not self._rows:
            return
        pa = self._pa
        cols = {}
        for c in self.columns:
            value = np.concatenate([r[c] for r in self._rows])
            cols[c] = pa.array(value.astype(str) if value.dtype == object else value)
        path = self.folder / f"{self.name}.part-{len(self.parts):05d}.parquet"
        self._pq.write_table(pa.table(cols), str(path))
        self.parts.append(path)
        self._rows, self._start = [], None

    def flush(self) -> None:
        """Nothing until a part is complete: a Parquet file is readable only once written whole."""

    def close(self) -> None:
        self._write_part()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def write_table(rows: dict, path, *, decimals: int | None = None) -> Path:
    """Writes equal-length columns to ``.csv`` or ``.parquet`` (pyarrow, imported lazily).

    Args:
        rows: column name -> 1-D array or list, all of one length (column order kept).
        path: output file; the suffix picks the format.
        decimals: CSV only: round float columns to this many decimals (None: every digit).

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
        from liswarm.io._common import optional_import

        pa = optional_import("pyarrow", "Parquet")
        pq = optional_import("pyarrow.parquet", "Parquet")
        pq.write_table(pa.table({k: pa.array(v) for k, v in cols.items()}), str(path))
        return path
    if suffix != ".csv":
        raise InputError(f"write_table {path}: unknown table format {suffix!r} (valid: .csv, .parquet)")
    # tolist() gives Python scalars: floats written as repr (shortest round trip), ints, bools, str
    data = [(np.round(v, decimals) if decimals is not None and v.dtype.kind == "f" else v).tolist()
            for v in cols.values()]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols.keys())
        w.writerows(zip(*data))
    return path


def read_table(path: str | Path) -> dict:
    """A CSV with a header row as a dict of numpy arrays (columns of numbers as float64, others
    as object arrays of str).

    Raises:
        InputError: an empty file, or a row with another number of fields than the header.
    """
    path = Path(path)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise InputError(f"{path}: empty table (no header)")
    header, body = rows[0], rows[1:]
    if any(len(r) != len(header) for r in body):
        raise InputError(f"{path}: a row has a different number of fields than the header")
    columns = {}
    for j, name in enumerate(header):
        raw = [r[j] for r in body]
        try:
            columns[name] = np.array([float(v) for v in raw])
        except ValueError:
            columns[name] = np.array(raw, dtype=object)
    return columns
