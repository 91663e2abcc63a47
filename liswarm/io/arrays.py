"""NumPy (.npy, .npz) and CSV point files.

* ``.npy``: [N, 3] x y z, [N, 4] + intensity, [N, >=5] + intensity, time; or a stack
  [F, N, C] of F frames (as the MMAUD Avia dumps, zero-padded rows dropped).
* ``.npz``: ``points`` ([N, 3] or [F, N, 3]) with optional ``reflectivity``/``intensity``,
  ``offset_s``/``t`` (same leading shape) and ``time_s`` (scalar or [F]).
* ``.csv``: a header row naming columns x y z, optional intensity/reflectivity, a time column
  (t / time / timestamp / offset_s / offset_time) and ``frame`` (rows grouped into frames by it).
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io._common import Chunk, Cloud, bad, cloud_to_frame, split_time_field
from liswarm.io.reframe import reframe

__all__ = ["load_csv", "load_npy", "load_npz", "read_csv", "read_npy", "read_npz"]

_INTENSITY = ("reflectivity", "intensity", "i")
_TIME = ("offset_s", "t", "time", "timestamp", "offset_time", "time_offset")


def _load(path: Path, **kw):
    try:
        return np.load(path, allow_pickle=False, **kw)
    except Exception as err:  # np.load raises ValueError, OSError, EOFError, SyntaxError, TokenError...
        raise bad(path, "", f"not a readable NumPy file: {type(err).__name__}: {err}") from None


def _cloud_from_columns(path, arr: np.ndarray) -> Cloud:
    if arr.dtype.kind not in "fiu" or arr.ndim != 2 or arr.shape[1] < 3:
        raise bad(path, "", f"expected a numeric [N, >=3] array (x y z [intensity [time]]), "
                            f"got {arr.dtype} {list(arr.shape)}")
    refl = arr[:, 3].astype(np.float32) if arr.shape[1] >= 4 else None
    if arr.shape[1] >= 5:
        offs, start = split_time_field(arr[:, 4].astype(np.float64), integer_ns=False)
        return Cloud(points=arr[:, :3], reflectivity=refl, offset_s=offs, time_s=start)
    return Cloud(points=arr[:, :3], reflectivity=refl)


def load_npy(path) -> Cloud:
    """One .npy file as one frame ([N, C]; a [F, N, C] stack is merged into one frame)."""
    path = Path(path)
    arr = _load(path)
    if arr.ndim == 3:
        arr = arr.reshape(-1, arr.shape[-1])
    return _cloud_from_columns(path, arr)


def read_npy(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """A .npy file: one frame, or F frames of a [F, N, C] stack (frame f at f * frame_period_s)."""
    path = Path(path)
    arr = _load(path, mmap_mode="r")
    stack = arr if arr.ndim == 3 else arr[None]
    for f in range(stack.shape[0]):
        cloud = _cloud_from_columns(path, np.asarray(stack[f]))
        yield cloud_to_frame(cloud, index=f, default_time_s=f * frame_period_s, source=str(path))


def _npz_clouds(path: Path) -> list[Cloud]:
    try:
        return _npz_clouds_unchecked(path)
    except InputError:
        raise
    except Exception as err:  # a damaged archive fails lazily, on first access (BadZipFile, zlib.error...)
        raise bad(path, "", f"not a readable .npz file: {type(err).__name__}: {err}") from None


def _npz_clouds_unchecked(path: Path) -> list[Cloud]:
    with _load(path) as z:
        if "points" not in z.files:
            raise bad(path, "", f"no 'points' array (arrays: {' '.join(z.files)})")
        pts = z["points"]
        if pts.ndim == 2:
            pts = pts[None]
        if pts.ndim != 3 or pts.shape[-1] != 3 or pts.dtype.kind not in "fiu":
            raise bad(path, "points",
                      f"expected numeric [N, 3] or [F, N, 3], got {pts.dtype} {list(z['points'].shape)}")
        lead = pts.shape[:2]

        def opt(names):
            for n in names:
                if n in z.files:
                    a = z[n]
                    a = a[None] if a.ndim == 1 else a
                    if a.shape != lead:
                        raise bad(path, n, f"shape {list(z[n].shape)} does not match points {list(z['points'].shape)}")
                    return a
            return None

        refl, offs = opt(("reflectivity", "intensity")), opt(("offset_s", "t"))
        times = np.atleast_1d(z["time_s"]).astype(np.float64) if "time_s" in z.files else None
        if times is not None and times.shape != (lead[0],):
            raise bad(path, "time_s", f"has {times.size} values for {lead[0]} frames")
    return [Cloud(points=pts[f], reflectivity=None if refl is None else refl[f],
                  offset_s=None if offs is None else offs[f],
                  time_s=None if times is None else float(times[f])) for f in range(lead[0])]


def load_npz(path) -> Cloud:
    """One .npz file as one frame (its first frame if it holds several)."""
    return _npz_clouds(Path(path))[0]


def read_npz(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """A .npz file: its frames, each at its ``time_s`` or index * frame_period_s."""
    path = Path(path)
    for f, cloud in enumerate(_npz_clouds(path)):
        yield cloud_to_frame(cloud, index=f, default_time_s=f * frame_period_s, source=str(path))


def _csv_table(path: Path) -> dict[str, np.ndarray]:
    try:
        with open(path, newline="") as fh:
            header = next(csv.reader(fh), None)
            if not header:
                raise bad(path, "line 1", "empty file; expected a header row with x,y,z")
            names = [h.strip().lower() for h in header]
            try:
                data = np.loadtxt(fh, delimiter=",", ndmin=2, dtype=np.float64)
            except ValueError as err:
                raise bad(path, "data", f"non-numeric value or ragged row: {err}") from None
    except OSError as err:
        raise bad(path, "", f"cannot read: {err.strerror}") from None
    except UnicodeDecodeError as err:
        raise bad(path, f"byte {err.start}", "not a text file") from None
    if data.size and data.shape[1] != len(names):
        raise bad(path, "data", f"rows have {data.shape[1]} values, header names {len(names)} columns")
    missing = [a for a in "xyz" if a not in names]
    if missing:
        raise bad(path, "line 1", f"no {'/'.join(missing)} column (columns: {','.join(names)})")
    if not data.size:
        data = np.zeros((0, len(names)))
    return {n: data[:, i] for i, n in enumerate(names)}


def _csv_cloud(path, cols, rows=slice(None)) -> Cloud:
    xyz = np.stack([cols[a][rows] for a in "xyz"], axis=1)
    refl = next((cols[k][rows] for k in _INTENSITY if k in cols), None)
    tname = next((k for k in _TIME if k in cols), None)
    if tname is None:
        return Cloud(points=xyz, reflectivity=refl)
    offs, start = split_time_field(cols[tname][rows], integer_ns=tname == "offset_time")
    return Cloud(points=xyz, reflectivity=refl, offset_s=offs, time_s=start)


def load_csv(path) -> Cloud:
    """One CSV file as one frame."""
    path = Path(path)
    return _csv_cloud(path, _csv_table(path))


def read_csv(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """A CSV file: grouped by its ``frame`` column, or regrouped by absolute time, or one frame."""
    path = Path(path)
    cols = _csv_table(path)
    if "frame" in cols:
        ids = cols["frame"]
        for i, fid in enumerate(np.unique(ids)):
            cloud = _csv_cloud(path, cols, ids == fid)
            yield cloud_to_frame(cloud, index=i, default_time_s=float(fid) * frame_period_s, source=str(path))
        return
    cloud = _csv_cloud(path, cols)
    if cloud.time_s is not None:  # absolute times: a recording, regrouped by time
        chunk = Chunk(points=cloud.points, reflectivity=cloud.reflectivity, time_s=cloud.offset_s + cloud.time_s)
        yield from reframe([chunk], frame_period_s=frame_period_s, source=str(path))
        return
    yield cloud_to_frame(cloud, index=0, default_time_s=0.0, source=str(path))
