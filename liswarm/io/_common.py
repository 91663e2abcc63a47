"""Helpers shared by the readers: error text, optional imports, time fields, re-framing."""

from __future__ import annotations

import importlib
import math
from collections.abc import Iterable, Iterator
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
    "reframe",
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


def reframe(chunks: Iterable[Chunk], *, frame_period_s: float, source: str, slack_frames: int = 1) -> Iterator[Frame]:
    """Regroups timestamped points into frames of `frame_period_s`.

    Frame k covers [k·P, (k+1)·P) in absolute time, so frames of different files and sensors
    line up; its `time_s` is k·P and each point's `offset_s` is its time minus that. Frames are
    emitted once a point more than one period past their end has been seen, which tolerates
    packages that arrive slightly out of order (several LiDARs in one file). A point older than
    an emitted frame is dropped and counted in that next frame's `dropped_invalid`. Bins with no
    points are skipped; `index` counts the frames emitted. (0, 0, 0) rows a reader already dropped
    (`Chunk.empty_time_s`) are counted in their frame's `dropped_empty` as if they were still
    there: a bin holding only such rows still gives a frame, with no points. Time-ordered chunks
    (and, for chunks marked `finite`, chunks whose times only step back within a frame) are cut by
    binary search into slices, each chunk on its own (only a frame spanning chunks is copied);
    other chunks get per-point frame numbers and, if needed, one stable sort.
    `slack_frames` is that tolerance: 1 for files; 0 for a live stream whose packets were put in
    order before (`liswarm.live.framing`), so a frame is out as soon as a point of the next arrives.
    """
    if not (frame_period_s > 0 and np.isfinite(frame_period_s)):
        raise InputError(f"frame_period_s: must be a positive number, got {frame_period_s}")
    period = float(frame_period_s)
    # (points, reflectivity, times, per-point bins or None, run starts or None); see `emit`
    pending: list[tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None, np.ndarray | None]] = []
    has_refl = None
    emitted_upto = None  # bins below this were emitted
    late = 0
    index = 0

    inv_period = 1.0 / period
    all_finite = True  # every chunk so far promised finite points and times
    all_clean = True  # every chunk so far had its (0, 0, 0) rows dropped already
    empty_bins: list[np.ndarray] = []  # frame numbers of dropped (0, 0, 0) rows not yet counted

    def bins_of(t: np.ndarray) -> np.ndarray:
        # a point on a boundary (k·P up to float rounding) opens frame k, not k-1
        scaled = t * inv_period
        scaled += _BIN_EPS
        np.floor(scaled, out=scaled)
        return scaled.astype(np.int64)

    def boundary(b):  # earliest time of bin b under `bins_of`
        return (np.asarray(b, np.float64) - _BIN_EPS) * period

    def no_boundary_between(lo: np.ndarray, hi: np.ndarray) -> bool:
        """True when no frame boundary (as `boundary` computes it) lies in any (lo, hi]."""
        if lo.size == 0:
            return True
        if not ((hi - lo) < period).all():
            return False
        ks = np.floor(lo * inv_period)[:, None] + np.array([-1.0, 0.0, 1.0, 2.0])
        bs = (ks - _BIN_EPS) * period
        return not ((lo[:, None] < bs) & (bs <= hi[:, None])).any()

    def count_below(t: np.ndarray, runs: np.ndarray | None, b):
        """Points with time < b (scalar or array) in frame-ordered times made of sorted runs.

        Frame-ordered: the points before any frame boundary form a prefix of the array, although
        the times may step back inside a frame (the padding slots of a Livox package carry times
        past the next package's start). Each run is sorted, so a binary search per run counts them.
        """
        if runs is None:
            return np.searchsorted(t, b, side="left")
        ends = runs.tolist()
        total = np.searchsorted(t[: ends[0]], b, side="left")
        for a, e in zip(ends, ends[1:] + [t.size]):
            total = total + np.searchsorted(t[a:e], b, side="left")
        return total

    def runs_after(runs: np.ndarray | None, cut: int) -> np.ndarray | None:
        if runs is None:
            return None
        rest = runs[runs > cut] - cut
        return rest if rest.size else None

    def frame_of(pts, refl, t, a, b, bin_k, empty, monotone):
        nonlocal index, late
        start = float(bin_k) * period
        offs = np.empty(b - a, np.float32)
        np.subtract(t[a:b], start, out=offs, casting="unsafe")  # float64 difference, rounded once
        if b > a and (offs[0] if monotone else offs.min()) < 0:  # boundary points (within _BIN_EPS) start at 0
            np.maximum(offs, 0.0, out=offs)
        frame = make_frame(pts[a:b], None if refl is None else refl[a:b], offs, time_s=start, index=index,
                           source=source, dropped_invalid=late, dropped_empty=empty, finite=all_finite,
                           clean=all_clean)
        late = 0
        index += 1
        return frame

    def take_empties(e: np.ndarray | None) -> int | None:
        """Keeps the frame numbers of dropped (0, 0, 0) rows; returns the largest, or None."""
        nonlocal late
        if e is None or e.size == 0:
            return None
        usable = np.abs(e) * inv_period < _BIN_MAX  # NaN fails too
        if not usable.all():
            late += int(e.size - np.count_nonzero(usable))
            e = e[usable]
        eb = bins_of(e)
        if emitted_upto is not None and eb.size and int(eb.min()) < emitted_upto:
            old = eb < emitted_upto
            late += int(np.count_nonzero(old))
            eb = eb[~old]
        if eb.size == 0:
            return None
        empty_bins.append(eb)
        return int(eb.max())

    def emit(upto_bin: int | None) -> Iterator[Frame]:
        """Frames of every bin below `upto_bin` (all when None), the dropped (0, 0, 0) rows merged in."""
        nonlocal empty_bins
        specs = split(upto_bin) if pending else []
        ready = np.concatenate(empty_bins) if empty_bins else np.empty(0, np.int64)
        if upto_bin is not None and ready.size:
            rest = ready[ready >= upto_bin]
            ready = ready[ready < upto_bin]
            empty_bins = [rest] if rest.size else []
        else:
            empty_bins = []
        e_bins, e_counts = (np.unique(ready, return_counts=True) if ready.size else ((), ()))
        e_bins, e_counts = list(map(int, e_bins)), list(map(int, e_counts))
        i = 0
        for pts, refl, t, a, b, k, monotone in specs:
            while i < len(e_bins) and e_bins[i] < k:  # a bin of (0, 0, 0) rows only
                yield empty_frame(e_bins[i], e_counts[i])
                i += 1
            empty = 0
            if i < len(e_bins) and e_bins[i] == k:
                empty = e_counts[i]
                i += 1
            yield frame_of(pts, refl, t, a, b, k, empty, monotone)
        for k, c in zip(e_bins[i:], e_counts[i:]):
            yield empty_frame(k, c)

    def empty_frame(bin_k: int, empty: int) -> Frame:
        nonlocal index, late
        none = np.empty(0, np.float32)
        frame = make_frame(np.empty((0, 3), np.float32), none if has_refl else None, none,
                           time_s=float(bin_k) * period, index=index, source=source, dropped_invalid=late,
                           dropped_empty=empty, finite=True, clean=True)
        late = 0
        index += 1
        return frame

    def joins_ordered(parts) -> bool:
        """Frame-ordered parts stay so when joined; a step back at a join is allowed like one inside."""
        for i in range(len(parts) - 1):
            last, first = parts[i][2][-1], parts[i + 1][2][0]
            if last > first and not (all_finite and no_boundary_between(np.array([first]), np.array([last]))):
                return False
        return True

    def split_ordered(parts, upto_bin: int | None):
        """`split` for several frame-ordered parts: each is cut on its own, so only a frame that
        spans parts is copied (joining them all would copy every point). None after a time jump."""
        nonlocal pending
        spans = [(int(bins_of(p[2][:1])[0]), int(bins_of(p[2][-1:])[0])) for p in parts]
        if any(b1 - b0 >= 4096 for b0, b1 in spans):
            return None
        pieces, rest = [], []  # (bin, part, first row, end row); what stays pending
        for i, ((pts, refl, t, _, runs), (b0, b1)) in enumerate(zip(parts, spans)):
            cut = t.size if upto_bin is None else int(count_below(t, runs, boundary(upto_bin)))
            if cut < t.size:
                rest.append((pts[cut:], None if refl is None else refl[cut:], t[cut:], None, runs_after(runs, cut)))
            if cut == 0:
                continue
            edges = np.r_[0, np.minimum(count_below(t, runs, boundary(np.arange(b0 + 1, b1 + 1))), cut), cut]
            ks = np.flatnonzero(edges[1:] > edges[:-1])
            pieces += zip((b0 + ks).tolist(), [i] * ks.size, edges[ks].tolist(), edges[ks + 1].tolist())
        pending = rest
        specs = []
        j = 0
        while j < len(pieces):
            e = j + 1
            while e < len(pieces) and pieces[e][0] == pieces[j][0]:
                e += 1
            if e == j + 1:
                k, i, a, b = pieces[j]
                specs.append((parts[i][0], parts[i][1], parts[i][2], a, b, k, parts[i][4] is None))
            else:  # one frame over several parts
                group = [(parts[i], a, b) for _, i, a, b in pieces[j:e]]
                pts = np.concatenate([p[0][a:b] for p, a, b in group])
                refl = None if not has_refl else np.concatenate([p[1][a:b] for p, a, b in group])
                t = np.concatenate([p[2][a:b] for p, a, b in group])
                specs.append((pts, refl, t, 0, t.size, pieces[j][0], False))
            j = e
        return specs

    def split(upto_bin: int | None):
        """Frames (points, reflectivity, times, first row, end row, bin, times sorted) of the
        pending points below `upto_bin`, in bin order; the rest stays pending."""
        nonlocal pending
        parts = pending
        if len(parts) > 1 and all(p[3] is None for p in parts) and joins_ordered(parts):
            specs = split_ordered(parts, upto_bin)
            if specs is not None:
                return specs
        runs = None
        if len(parts) == 1:
            pts, refl, t, bins, runs = parts[0]
        else:
            pts = np.concatenate([p[0] for p in parts])
            refl = None if not has_refl else np.concatenate([p[1] for p in parts])
            t = np.concatenate([p[2] for p in parts])
            ordered = all(p[3] is None for p in parts)
            if ordered:
                # frame-ordered parts stay so when joined; a step back at a join is allowed like one inside
                at = np.cumsum([0] + [p[2].size for p in parts])
                starts = [p[4] + o for p, o in zip(parts, at[:-1].tolist()) if p[4] is not None]
                for i in range(len(parts) - 1):
                    last, first = parts[i][2][-1], parts[i + 1][2][0]
                    if last <= first:
                        continue
                    if not (all_finite and no_boundary_between(np.array([first]), np.array([last]))):
                        ordered = False
                        break
                    starts.append(np.array([at[i + 1]], np.int64))
                if ordered and starts:
                    runs = np.sort(np.concatenate(starts))
            bins = None if ordered else np.concatenate([bins_of(p[2]) if p[3] is None else p[3] for p in parts])
            if bins is not None:
                runs = None
        if bins is None:
            # time-ordered points (the usual recording): frames found by binary search on time
            b0, b1 = int(bins_of(t[:1])[0]), int(bins_of(t[-1:])[0])
            if b1 - b0 < 4096:
                split = t.size if upto_bin is None else int(count_below(t, runs, boundary(upto_bin)))
                pending = [(pts[split:], None if refl is None else refl[split:], t[split:], None,
                            runs_after(runs, split))] if split < t.size else []
                if split == 0:
                    return []
                below = count_below(t, runs, boundary(np.arange(b0 + 1, b1 + 1)))
                edges = np.r_[0, np.minimum(below, split), split]
                ks = np.flatnonzero(edges[1:] > edges[:-1])
                return [(pts, refl, t, a, b, k, runs is None)
                        for a, b, k in zip(edges[ks].tolist(), edges[ks + 1].tolist(), (b0 + ks).tolist())]
            bins = bins_of(t)  # a time jump inside the chunk: per-point bins
        if bins.size > 1 and (bins[1:] < bins[:-1]).any():  # out-of-order packages: sort once
            order = np.argsort(bins, kind="stable")
            pts, t, bins = pts[order], t[order], bins[order]
            refl = None if refl is None else refl[order]
        split = bins.size if upto_bin is None else int(np.searchsorted(bins, upto_bin, side="left"))
        # slices, not masks: the ready part is a prefix of the sorted points
        pending = [(pts[split:], None if refl is None else refl[split:], t[split:], bins[split:], None)] \
            if split < bins.size else []
        if split == 0:
            return []
        r_bins = bins[:split]
        cuts = np.r_[0, np.flatnonzero(r_bins[1:] != r_bins[:-1]) + 1, split]
        return [(pts, refl, t, a, b, k, False)
                for a, b, k in zip(cuts[:-1].tolist(), cuts[1:].tolist(), r_bins[cuts[:-1]].tolist())]

    def take_points(chunk: Chunk) -> int | None:
        """Queues a chunk's points (late ones counted); returns their largest frame number, or None."""
        nonlocal late, all_finite, all_clean, has_refl
        t = chunk.time_s
        if t.size == 0:
            return None
        all_finite = all_finite and chunk.finite
        all_clean = all_clean and chunk.clean
        if has_refl is None:
            has_refl = chunk.reflectivity is not None
        refl = chunk.reflectivity if has_refl else None
        if has_refl and refl is None:  # a chunk without reflectivity in a file that has it
            refl = np.full(t.shape, np.nan, np.float32)
        pts = chunk.points
        # sorted and finite (NaN fails the comparison) within the int64 frame range: no per-point bins
        runs = None
        ordered = t.size < 2 or chunk.ordered
        if not ordered and chunk.finite:  # no NaN: a step back is the only way to be unsorted
            down = np.flatnonzero(t[1:] < t[:-1])
            ordered = down.size == 0
            if not ordered and down.size <= 4096 and no_boundary_between(t[down + 1], t[down]):
                # frame-ordered (steps back that cross no frame boundary): sorted runs, still no bins
                runs = down + 1
                ordered = True
        elif not ordered:
            ordered = bool((t[1:] >= t[:-1]).all())
        ends = [0, -1] if runs is None else np.r_[0, runs - 1, runs, t.size - 1]
        ordered = ordered and bool((np.abs(t[ends]) * inv_period < _BIN_MAX).all())
        if ordered:
            lo, hi = int(bins_of(t[:1])[0]), int(bins_of(t[-1:])[0])
            if emitted_upto is not None and lo < emitted_upto:  # a prefix older than an emitted frame
                cut = int(count_below(t, runs, boundary(emitted_upto)))
                late += cut
                pts, t = pts[cut:], t[cut:]
                refl = None if refl is None else refl[cut:]
                runs = runs_after(runs, cut)
                if t.size == 0:
                    return None
            pending.append((pts, refl, t, None, runs))
        else:
            scaled = t * inv_period
            if not (np.abs(scaled) < _BIN_MAX).all():  # rare: drop points without a usable time (NaN, absurd)
                finite = np.abs(scaled) < _BIN_MAX
                late += int(t.size - np.count_nonzero(finite))
                pts, t = _select_rows(pts, finite), t[finite]
                refl = None if refl is None else refl[finite]
                if t.size == 0:
                    return None
            bins = bins_of(t)
            if emitted_upto is not None and int(bins.min()) < emitted_upto:  # older than an emitted frame
                valid = bins >= emitted_upto
                late += int(t.size - np.count_nonzero(valid))
                pts, t, bins = _select_rows(pts, valid), t[valid], bins[valid]
                refl = None if refl is None else refl[valid]
                if t.size == 0:
                    return None
            hi = int(bins.max())
            pending.append((pts, refl, t, bins, None))
        return hi

    for chunk in chunks:
        his = [h for h in (take_empties(chunk.empty_time_s), take_points(chunk)) if h is not None]
        if not his:
            continue
        # one period of slack for out-of-order packages before a bin is closed
        upto = max(his) - slack_frames
        if emitted_upto is None or upto > emitted_upto:
            yield from emit(upto)
            emitted_upto = upto
    yield from emit(None)
