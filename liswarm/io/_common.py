"""Helpers shared by the readers: error text, optional imports, time fields, re-framing."""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame

__all__ = [
    "Chunk",
    "Cloud",
    "bad",
    "cloud_to_frame",
    "optional_import",
    "reframe",
    "split_time_field",
]

# A time field whose largest value is at most this many seconds is taken as offsets within the
# sweep (Ouster `t`, Livox `offset_time`); larger values are absolute times (epoch or since boot).
RELATIVE_TIME_MAX_S = 10.0


def bad(path, where: str, message: str) -> InputError:
    """One-line `InputError` naming the file, the place in it (byte offset, message index) and the fault."""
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
    """

    points: np.ndarray
    reflectivity: np.ndarray | None = None
    offset_s: np.ndarray | None = None
    time_s: float | None = None
    dropped_empty: int = 0


def split_time_field(values: np.ndarray, *, integer_ns: bool | None = None) -> tuple[np.ndarray, float | None]:
    """Turns a per-point time field into (offsets [s] float64, frame start [s] or None).

    Integer fields are nanoseconds (Ouster `t`, Livox `offset_time`); float fields are seconds,
    unless their magnitude only makes sense as nanoseconds (> 1e11). Values up to
    `RELATIVE_TIME_MAX_S` are offsets within the sweep; larger ones are absolute times, and the
    frame then starts at the earliest point.
    """
    if integer_ns is None:
        integer_ns = values.dtype.kind in "iu"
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


def cloud_to_frame(cloud: Cloud, *, index: int, default_time_s: float, source: str) -> Frame:
    """A `Frame` from a reader's cloud: drops and counts NaN/inf and (0, 0, 0) rows."""
    frame = Frame.from_arrays(
        cloud.points,
        reflectivity=cloud.reflectivity,
        offset_s=cloud.offset_s,
        time_s=default_time_s if cloud.time_s is None else cloud.time_s,
        index=index,
        drop_zero_rows=True,
        source=source,
    )
    frame.dropped_empty += cloud.dropped_empty
    return frame


@dataclass
class Chunk:
    """A run of points from a stream reader, each with an absolute time.

    Attributes:
        points: [N, 3] positions [m] (padding rows may still be in; they are dropped per frame).
        reflectivity: [N] 0-255 or None.
        time_s: [N] float64 absolute time of each point [s].
    """

    points: np.ndarray
    reflectivity: np.ndarray | None
    time_s: np.ndarray


def reframe(chunks: Iterable[Chunk], *, frame_period_s: float, source: str) -> Iterator[Frame]:
    """Regroups timestamped points into frames of `frame_period_s`.

    Frame k covers [k·P, (k+1)·P) in absolute time, so frames of different files and sensors
    line up; its `time_s` is k·P and each point's `offset_s` is its time minus that. Frames are
    emitted once a point more than one period past their end has been seen, which tolerates
    packages that arrive slightly out of order (several LiDARs in one file). A point older than
    an emitted frame is dropped and counted in that next frame's `dropped_invalid`. Bins with no
    points are skipped; `index` counts the frames emitted.
    """
    if not (frame_period_s > 0 and np.isfinite(frame_period_s)):
        raise InputError(f"frame_period_s: must be a positive number, got {frame_period_s}")
    period = float(frame_period_s)
    pending: list[tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]] = []
    has_refl = None
    emitted_upto = None  # bins below this were emitted
    late = 0
    index = 0

    def emit(upto_bin: int | None) -> Iterator[Frame]:
        nonlocal pending, index, late
        if not pending:
            return
        pts = np.concatenate([p[0] for p in pending])
        refl = None if not has_refl else np.concatenate([p[1] for p in pending])
        t = np.concatenate([p[2] for p in pending])
        bins = np.concatenate([p[3] for p in pending])
        ready = bins < upto_bin if upto_bin is not None else np.ones(bins.shape, bool)
        if not ready.any():
            return
        r_bins = bins[ready]
        if r_bins.size > 1 and (r_bins[1:] < r_bins[:-1]).any():
            order = np.argsort(r_bins, kind="stable")
        else:  # the usual case, time-ordered packages: no gather needed
            order = slice(None)
        r_pts, r_t, r_bins = pts[ready][order], t[ready][order], r_bins[order]
        r_refl = None if refl is None else refl[ready][order]
        keep = ~ready
        pending = [(pts[keep], None if refl is None else refl[keep], t[keep], bins[keep])] if keep.any() else []
        starts = np.flatnonzero(np.r_[True, r_bins[1:] != r_bins[:-1]])
        ends = np.r_[starts[1:], r_bins.size]
        for a, b in zip(starts, ends):
            start = float(r_bins[a]) * period
            frame = Frame.from_arrays(
                r_pts[a:b],
                reflectivity=None if r_refl is None else r_refl[a:b],
                offset_s=(r_t[a:b] - start),
                time_s=start,
                index=index,
                drop_zero_rows=True,
                source=source,
            )
            frame.dropped_invalid += late
            late = 0
            index += 1
            yield frame

    for chunk in chunks:
        if chunk.time_s.size == 0:
            continue
        if has_refl is None:
            has_refl = chunk.reflectivity is not None
        finite = np.isfinite(chunk.time_s)
        bins = np.full(chunk.time_s.shape, np.iinfo(np.int64).min, np.int64)
        bins[finite] = np.floor(chunk.time_s[finite] / period).astype(np.int64)
        valid = finite.copy()
        if emitted_upto is not None:
            valid &= bins >= emitted_upto
        late += int((~valid).sum())
        refl = chunk.reflectivity if has_refl else None
        if has_refl and refl is None:
            refl = np.full(chunk.time_s.shape, np.nan, np.float32)
        if not valid.all():
            pending.append((chunk.points[valid], None if refl is None else refl[valid], chunk.time_s[valid], bins[valid]))
        else:
            pending.append((chunk.points, refl, chunk.time_s, bins))
        if not valid.any():
            continue
        # one period of slack for out-of-order packages before a bin is closed
        upto = int(bins[valid].max()) - 1
        if emitted_upto is None or upto > emitted_upto:
            yield from emit(upto)
            emitted_upto = upto
    yield from emit(None)
