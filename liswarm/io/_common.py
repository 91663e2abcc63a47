"""Helpers shared by the readers: error text, optional imports, time fields, frames from points.

`reframe` (stream chunks into frames) lives in `liswarm.io.reframe`, which builds on this module.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame

__all__ = [
    "Chunk",
    "Cloud",
    "bad",
    "cloud_to_frame",
    "make_frame",
    "optional_import",
    "split_time_field",
]

# A time field whose largest value is at most this many seconds is taken as offsets within the
# sweep (Ouster `t`, Livox `offset_time`); larger values are absolute times (epoch or since boot).
RELATIVE_TIME_MAX_S = 10.0
_BIN_EPS = 1e-6  # [frame periods]
_BIN_MAX = 2.0**62  # frame numbers beyond this cannot be real times (and would overflow int64)


def bad(path, where: str, message: str) -> InputError:
    """One-line `InputError` naming the file, the place in it (byte offset, message index) and the fault."""
    # library errors can span lines (rosbags quotes message definitions): keep one short line
    message = " ".join(str(message).split())
    if len(message) > 300:
        message = message[:297] + "..."
    return InputError(f"{path}: {where}: {message}" if where else f"{path}: {message}")


def optional_import(module: str, fmt: str):
    """Imports an optional reader library, or raises `InputError` naming the extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise InputError(
            f"reading/writing {fmt} needs the Python package '{module.split('.')[0]}' "
            f"({err}); install it with: pip install liswarm[io]"
        ) from None


@dataclass
class Cloud:
    """One frame's worth of points as a reader found them (before `Frame.from_arrays`).

    Attributes:
        points: positions [m], shape [N, 3], any float dtype.
        reflectivity: [N] on the Livox 0-255 scale, or None where the format has none.
        offset_s: [N] time after the frame start [s], or None.
        time_s: frame start [s] when the file carries it, else None (the caller numbers frames).
        dropped_empty: rows the reader already dropped as (0, 0, 0) padding.
        finite_offsets: True when the reader knows every offset is finite (skips that pass).
    """

    points: np.ndarray
    reflectivity: np.ndarray | None = None
    offset_s: np.ndarray | None = None
    time_s: float | None = None
    dropped_empty: int = 0
    finite_offsets: bool = False


def split_time_field(values: np.ndarray, *, integer_ns: bool | None = None) -> tuple[np.ndarray, float | None]:
    """Turns a per-point time field into (offsets [s], frame start [s] or None).

    Integer fields are nanoseconds (Ouster `t`, Livox `offset_time`); float fields are seconds,
    unless their magnitude only makes sense as nanoseconds (> 1e11). Values up to
    `RELATIVE_TIME_MAX_S` are offsets within the sweep; larger ones are absolute times, and the
    frame then starts at the earliest point. `values` itself comes back (no copy) only when they
    are such offsets already, their min and max found finite: then every value is finite.
    """
    if integer_ns is None:
        integer_ns = values.dtype.kind in "iu"
    if not integer_ns and values.dtype.kind == "f" and values.size:
        lo, hi = values.min(), values.max()  # NaN propagates: then the general path below
        if np.isfinite(lo) and np.isfinite(hi) and hi <= RELATIVE_TIME_MAX_S and max(-lo, hi) <= 1e11:
            return values, None  # offsets in seconds already (the common case): no conversion pass
    t = values.astype(np.float64)
    finite = np.isfinite(t)
    if not finite.any():
        return t, None
    if integer_ns or np.abs(t[finite]).max() > 1e11:
        t = t * 1e-9
    if t[finite].max() <= RELATIVE_TIME_MAX_S:
        return t, None
    start = float(t[finite].min())
    return t - start, start


def make_frame(points, reflectivity=None, offset_s=None, *, time_s: float, index: int, source: str,
               dropped_invalid: int = 0, dropped_empty: int = 0, finite: bool = False, clean: bool = False,
               finite_offsets: bool = False) -> Frame:
    """`Frame.from_arrays(..., drop_zero_rows=True)` for reader output, column-wise for speed.

    Same rules: rows with a NaN/inf coordinate or offset are dropped and counted in
    ``dropped_invalid``, (0, 0, 0) rows in ``dropped_empty``; missing reflectivity is NaN,
    missing offsets 0. Tests compare it with `Frame.from_arrays`. It tests the three columns
    separately because NumPy's row-wise ``all(axis=1)`` over [N, 3] runs ~10x slower.
    ``finite=True`` says the caller knows every coordinate and offset is finite (integer file
    data times a scale), which skips the NaN/inf pass; ``clean=True`` says no row is (0, 0, 0)
    (the reader dropped them), which skips that pass; ``finite_offsets=True`` says the same of
    the offsets alone.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3 or pts.dtype.kind not in "fiu":
        raise InputError(f"{source}: points: expected numeric shape [N, 3], got {pts.dtype} {list(pts.shape)}")
    # contiguous first: every check below then runs over packed rows, not a file's strided records
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    n = pts.shape[0]
    refl = (np.full(n, np.nan, np.float32) if reflectivity is None
            else np.asarray(reflectivity).astype(np.float32, copy=False))
    offs = np.zeros(n, np.float32) if offset_s is None else np.asarray(offset_s).astype(np.float32, copy=False)
    if refl.shape != (n,) or offs.shape != (n,):
        raise InputError(f"{source}: reflectivity/offset_s must have {n} rows, got {refl.shape} and {offs.shape}")
    keep = None  # None: every row finite
    if not finite and not (np.isfinite(pts).all() and (offset_s is None or finite_offsets
                                                         or np.isfinite(offs).all())):
        keep = np.isfinite(pts[:, 0])
        keep &= np.isfinite(pts[:, 1])
        keep &= np.isfinite(pts[:, 2])
        if offset_s is not None:
            keep &= np.isfinite(offs)
    invalid = 0 if keep is None else n - int(np.count_nonzero(keep))
    empty = 0
    # no coordinate is 0 (one fast reduction) → no (0, 0, 0) row; Livox frames (`finite`) usually
    # hold padding rows, so they skip this test
    if not clean and (finite or not pts.all()):
        # (x, y, z) == 0 row by row: compare all at once, then AND the three bytes of each row
        eq = (pts == 0).view(np.uint8).reshape(n, 3)
        zero = eq[:, 0] & eq[:, 1]
        zero &= eq[:, 2]
        zero = zero.view(bool)
        if keep is not None:
            zero &= keep
        empty = int(np.count_nonzero(zero))
    if empty:
        keep = ~zero if keep is None else keep & ~zero
    if invalid or empty:
        pts, refl, offs = _select_rows(pts, keep), refl[keep], offs[keep]
    pts, refl, offs = (_owned(a) for a in (pts, refl, offs))
    # every row left is finite (checked above, or promised by `finite`): no second pass in Frame
    return Frame._of_finite_points(pts, refl, offs, time_s=float(time_s), index=int(index),
                                   dropped_invalid=invalid + dropped_invalid, dropped_empty=empty + dropped_empty,
                                   source=source)


def _owned(a: np.ndarray) -> np.ndarray:
    """Contiguous and writeable (a view into a read-only file buffer or memmap is copied)."""
    a = np.ascontiguousarray(a)
    return a if a.flags.writeable else a.copy()


def _select_rows(pts: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``pts[keep]`` for an [N, 3] array: masking whole-row records is ~10x faster in NumPy."""
    pts = np.ascontiguousarray(pts)
    rows = pts.view(np.dtype((np.void, 3 * pts.dtype.itemsize))).reshape(-1)
    return rows[keep].view(pts.dtype).reshape(-1, 3)


def cloud_to_frame(cloud: Cloud, *, index: int, default_time_s: float, source: str) -> Frame:
    """A `Frame` from a reader's cloud: drops and counts NaN/inf and (0, 0, 0) rows."""
    time_s = default_time_s if cloud.time_s is None else cloud.time_s
    if not math.isfinite(time_s):
        raise InputError(f"{source}: frame time is not finite ({time_s})")
    return make_frame(cloud.points, cloud.reflectivity, cloud.offset_s, time_s=time_s, index=index, source=source,
                      dropped_empty=cloud.dropped_empty, finite_offsets=cloud.finite_offsets)


@dataclass
class Chunk:
    """A run of points from a stream reader, each with an absolute time.

    Attributes:
        points: [N, 3] positions [m] (padding rows may still be in; they are dropped per frame).
        reflectivity: [N] 0-255 or None.
        time_s: [N] float64 absolute time of each point [s].
        finite: True when the reader guarantees every coordinate and time is finite.
        clean: True when the reader has already dropped every (0, 0, 0) row (skips that pass).
        ordered: True when the reader knows `time_s` never decreases (skips that pass).
        empty_time_s: [M] float64 times of the (0, 0, 0) rows the reader dropped, or None; each
            is counted in `Frame.dropped_empty` of its frame, as if it had stayed in `points`.
    """

    points: np.ndarray
    reflectivity: np.ndarray | None
    time_s: np.ndarray
    finite: bool = False  # the reader guarantees finite points and times (skips the NaN/inf pass)
    clean: bool = False
    ordered: bool = False
    empty_time_s: np.ndarray | None = None

