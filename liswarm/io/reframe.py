"""Re-framing: regroups the timestamped point chunks of stream readers into frames of one period.

Every stream reader (LVX/LVX2, LAS, ROS bags, array stacks, ...) and the live UDP framing
(`liswarm.live.framing`) hands its points here as `Chunk` runs. `Reframer` keeps the points not yet
framed; `reframe` is the generator the readers call. Time-ordered points are cut into frames by
binary search, as slices of the chunk they came in (no copy); only a frame spanning chunks, and
chunks out of order, are joined or sorted.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io._common import _BIN_EPS, _BIN_MAX, Chunk, _select_rows, make_frame

__all__ = ["Reframer", "reframe"]

# A time span of this many frames or more inside one chunk is a jump: per-point frame numbers
# then, not one binary search per frame boundary
_MAX_SPAN_BINS = 4096

# A queued run of points: (points [N, 3], reflectivity [N] or None, times [N] [s],
# per-point frame numbers [N] or None (None: frame-ordered), starts of sorted runs or None (one run))
_Part = tuple
# One frame to make: (points, reflectivity, times, first row, end row, frame number, times sorted)
_Spec = tuple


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
    yield from Reframer(frame_period_s=float(frame_period_s), source=source, slack_frames=slack_frames).run(chunks)


def _count_below(t: np.ndarray, runs: np.ndarray | None, b):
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


def _runs_after(runs: np.ndarray | None, cut: int) -> np.ndarray | None:
    """The run starts of ``t[cut:]``, given those of ``t``."""
    if runs is None:
        return None
    rest = runs[runs > cut] - cut
    return rest if rest.size else None


class Reframer:
    """The state of one `reframe` call: points queued until their frame closes, and the counters.

    Args:
        frame_period_s: frame period P [s], positive and finite (checked by `reframe`).
        source: file or stream name given to each frame.
        slack_frames: frames a bin stays open after a later point was seen (see `reframe`).
    """

    def __init__(self, *, frame_period_s: float, source: str, slack_frames: int = 1):
        self.period = frame_period_s
        self.inv_period = 1.0 / frame_period_s
        self.source = source
        self.slack_frames = slack_frames
        self.pending: list[_Part] = []  # points not yet framed, in arrival order
        self.has_refl: bool | None = None  # set by the first chunk with points
        self.emitted_upto: int | None = None  # bins below this were emitted
        self.late = 0  # points dropped since the last frame (counted in the next one's dropped_invalid)
        self.index = 0  # frames emitted
        self.all_finite = True  # every chunk so far promised finite points and times
        self.all_clean = True  # every chunk so far had its (0, 0, 0) rows dropped already
        self.empty_bins: list[np.ndarray] = []  # frame numbers of dropped (0, 0, 0) rows not yet counted

    def run(self, chunks: Iterable[Chunk]) -> Iterator[Frame]:
        """Frames of `chunks`, each emitted once the chunks have moved `slack_frames` past it."""
        for chunk in chunks:
            his = [h for h in (self.take_empties(chunk.empty_time_s), self.take_points(chunk)) if h is not None]
            if not his:
                continue
            # one period of slack for out-of-order packages before a bin is closed
            upto = max(his) - self.slack_frames
            if self.emitted_upto is None or upto > self.emitted_upto:
                yield from self.emit(upto)
                self.emitted_upto = upto
        yield from self.emit(None)

    # -- frame numbers ---------------------------------------------------------------------------

    def bins_of(self, t: np.ndarray) -> np.ndarray:
        """Frame number of each time [s]."""
        # a point on a boundary (k·P up to float rounding) opens frame k, not k-1
        scaled = t * self.inv_period
        scaled += _BIN_EPS
        np.floor(scaled, out=scaled)
        return scaled.astype(np.int64)

    def boundary(self, b):
        """Earliest time [s] of bin b (scalar or array) under `bins_of`."""
        return (np.asarray(b, np.float64) - _BIN_EPS) * self.period

    def no_boundary_between(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        """True when no frame boundary (as `boundary` computes it) lies in any (lo, hi]."""
        if lo.size == 0:
            return True
        if not ((hi - lo) < self.period).all():
            return False
        ks = np.floor(lo * self.inv_period)[:, None] + np.array([-1.0, 0.0, 1.0, 2.0])
        bs = (ks - _BIN_EPS) * self.period
        return not ((lo[:, None] < bs) & (bs <= hi[:, None])).any()

    # -- taking chunks in ------------------------------------------------------------------------

    def take_empties(self, e: np.ndarray | None) -> int | None:
        """Keeps the frame numbers of dropped (0, 0, 0) rows; returns the largest, or None."""
        if e is None or e.size == 0:
            return None
        usable = np.abs(e) * self.inv_period < _BIN_MAX  # NaN fails too
        if not usable.all():
            self.late += int(e.size - np.count_nonzero(usable))
            e = e[usable]
        eb = self.bins_of(e)
        if self.emitted_upto is not None and eb.size and int(eb.min()) < self.emitted_upto:
            old = eb < self.emitted_upto
            self.late += int(np.count_nonzero(old))
            eb = eb[~old]
        if eb.size == 0:
            return None
        self.empty_bins.append(eb)
        return int(eb.max())

    def take_points(self, chunk: Chunk) -> int | None:
        """Queues a chunk's points (late ones counted); returns their largest frame number, or None."""
        t = chunk.time_s
        if t.size == 0:
            return None
        self.all_finite = self.all_finite and chunk.finite
        self.all_clean = self.all_clean and chunk.clean
        if self.has_refl is None:
            self.has_refl = chunk.reflectivity is not None
        refl = chunk.reflectivity if self.has_refl else None
        if self.has_refl and refl is None:  # a chunk without reflectivity in a file that has it
            refl = np.full(t.shape, np.nan, np.float32)
        ordered, runs = self._frame_order(chunk)
        if ordered:
            return self._queue_ordered(chunk.points, refl, t, runs)
        return self._queue_binned(chunk.points, refl, t)

    def _frame_order(self, chunk: Chunk) -> tuple[bool, np.ndarray | None]:
        """(frame-ordered, starts of its sorted runs or None) for a chunk's times.

        Frame-ordered means sorted, or (for `finite` chunks) stepping back only within a frame,
        with finite first and last times within the int64 frame range: then no per-point bins.
        """
        t = chunk.time_s
        runs = None
        ordered = t.size < 2 or chunk.ordered
        if not ordered and chunk.finite:  # no NaN: a step back is the only way to be unsorted
            down = np.flatnonzero(t[1:] < t[:-1])
            ordered = down.size == 0
            if not ordered and down.size <= _MAX_SPAN_BINS and self.no_boundary_between(t[down + 1], t[down]):
                # frame-ordered (steps back that cross no frame boundary): sorted runs, still no bins
                runs = down + 1
                ordered = True
        elif not ordered:
            ordered = bool((t[1:] >= t[:-1]).all())  # NaN fails the comparison
        ends = [0, -1] if runs is None else np.r_[0, runs - 1, runs, t.size - 1]
        ordered = ordered and bool((np.abs(t[ends]) * self.inv_period < _BIN_MAX).all())
        return ordered, runs

    def _queue_ordered(self, pts, refl, t, runs) -> int | None:
        """Queues frame-ordered points, less a prefix older than an emitted frame (a slice)."""
        lo, hi = int(self.bins_of(t[:1])[0]), int(self.bins_of(t[-1:])[0])
        if self.emitted_upto is not None and lo < self.emitted_upto:  # a prefix older than an emitted frame
            cut = int(_count_below(t, runs, self.boundary(self.emitted_upto)))
            self.late += cut
            pts, t = pts[cut:], t[cut:]
            refl = None if refl is None else refl[cut:]
            runs = _runs_after(runs, cut)
            if t.size == 0:
                return None
        self.pending.append((pts, refl, t, None, runs))
        return hi

    def _queue_binned(self, pts, refl, t) -> int | None:
        """Queues unordered points with per-point frame numbers, less those without a usable or
        recent enough time."""
        scaled = t * self.inv_period
        if not (np.abs(scaled) < _BIN_MAX).all():  # rare: drop points without a usable time (NaN, absurd)
            finite = np.abs(scaled) < _BIN_MAX
            self.late += int(t.size - np.count_nonzero(finite))
            pts, t = _select_rows(pts, finite), t[finite]
            refl = None if refl is None else refl[finite]
            if t.size == 0:
                return None
        bins = self.bins_of(t)
        if self.emitted_upto is not None and int(bins.min()) < self.emitted_upto:  # older than an emitted frame
            valid = bins >= self.emitted_upto
            self.late += int(t.size - np.count_nonzero(valid))
            pts, t, bins = _select_rows(pts, valid), t[valid], bins[valid]
            refl = None if refl is None else refl[valid]
            if t.size == 0:
                return None
        hi = int(bins.max())
        self.pending.append((pts, refl, t, bins, None))
        return hi

    # -- making frames ---------------------------------------------------------------------------

    def emit(self, upto_bin: int | None) -> Iterator[Frame]:
        """Frames of every bin below `upto_bin` (all when None), the dropped (0, 0, 0) rows merged in."""
        specs = self.split(upto_bin) if self.pending else []
        ready = np.concatenate(self.empty_bins) if self.empty_bins else np.empty(0, np.int64)
        if upto_bin is not None and ready.size:
            rest = ready[ready >= upto_bin]
            ready = ready[ready < upto_bin]
            self.empty_bins = [rest] if rest.size else []
        else:
            self.empty_bins = []
        e_bins, e_counts = (np.unique(ready, return_counts=True) if ready.size else ((), ()))
        e_bins, e_counts = list(map(int, e_bins)), list(map(int, e_counts))
        i = 0
        for pts, refl, t, a, b, k, monotone in specs:
            while i < len(e_bins) and e_bins[i] < k:  # a bin of (0, 0, 0) rows only
                yield self.empty_frame(e_bins[i], e_counts[i])
                i += 1
            empty = 0
            if i < len(e_bins) and e_bins[i] == k:
                empty = e_counts[i]
                i += 1
            yield self.frame_of(pts, refl, t, a, b, k, empty, monotone)
        for k, c in zip(e_bins[i:], e_counts[i:]):
            yield self.empty_frame(k, c)

    def frame_of(self, pts, refl, t, a: int, b: int, bin_k: int, empty: int, monotone: bool) -> Frame:
        """The frame of rows [a, b) (times sorted when `monotone`), which lie in bin `bin_k`."""
        start = float(bin_k) * self.period
        offs = np.empty(b - a, np.float32)
        np.subtract(t[a:b], start, out=offs, casting="unsafe")  # float64 difference, rounded once
        if b > a and (offs[0] if monotone else offs.min()) < 0:  # boundary points (within _BIN_EPS) start at 0
            np.maximum(offs, 0.0, out=offs)
        frame = make_frame(pts[a:b], None if refl is None else refl[a:b], offs, time_s=start, index=self.index,
                           source=self.source, dropped_invalid=self.late, dropped_empty=empty,
                           finite=self.all_finite, clean=self.all_clean)
        self.late = 0
        self.index += 1
        return frame

    def empty_frame(self, bin_k: int, empty: int) -> Frame:
        """A frame with no points for a bin that held only dropped (0, 0, 0) rows."""
        none = np.empty(0, np.float32)
        frame = make_frame(np.empty((0, 3), np.float32), none if self.has_refl else None, none,
                           time_s=float(bin_k) * self.period, index=self.index, source=self.source,
                           dropped_invalid=self.late, dropped_empty=empty, finite=True, clean=True)
        self.late = 0
        self.index += 1
        return frame

    # -- cutting the queue into frames -------------------------------------------------------------

    def split(self, upto_bin: int | None) -> list[_Spec]:
        """Frames (points, reflectivity, times, first row, end row, bin, times sorted) of the
        pending points below `upto_bin`, in bin order; the rest stays pending."""
        parts = self.pending
        if len(parts) > 1 and all(p[3] is None for p in parts) and self._joins_ordered(parts):
            specs = self._split_parts(parts, upto_bin)
            if specs is not None:
                return specs
        pts, refl, t, bins, runs = parts[0] if len(parts) == 1 else self._join(parts)
        if bins is None:
            specs = self._split_ordered(pts, refl, t, runs, upto_bin)
            if specs is not None:
                return specs
            bins = self.bins_of(t)  # a time jump inside the chunk: per-point bins
        return self._split_binned(pts, refl, t, bins, upto_bin)

    def _joins_ordered(self, parts: list[_Part]) -> bool:
        """Frame-ordered parts stay so when joined; a step back at a join is allowed like one inside."""
        for i in range(len(parts) - 1):
            last, first = parts[i][2][-1], parts[i + 1][2][0]
            if last > first and not (self.all_finite
                                     and self.no_boundary_between(np.array([first]), np.array([last]))):
                return False
        return True

    def _join(self, parts: list[_Part]) -> _Part:
        """The parts as one (a copy); frame-ordered (with its runs) when each part is and every join is."""
        pts = np.concatenate([p[0] for p in parts])
        refl = None if not self.has_refl else np.concatenate([p[1] for p in parts])
        t = np.concatenate([p[2] for p in parts])
        runs = None
        ordered = all(p[3] is None for p in parts)
        if ordered:
            # frame-ordered parts stay so when joined; a step back at a join is allowed like one inside
            at = np.cumsum([0] + [p[2].size for p in parts])
            starts = [p[4] + o for p, o in zip(parts, at[:-1].tolist()) if p[4] is not None]
            for i in range(len(parts) - 1):
                last, first = parts[i][2][-1], parts[i + 1][2][0]
                if last <= first:
                    continue
                if not (self.all_finite and self.no_boundary_between(np.array([first]), np.array([last]))):
                    ordered = False
                    break
                starts.append(np.array([at[i + 1]], np.int64))
            if ordered and starts:
                runs = np.sort(np.concatenate(starts))
        bins = None if ordered else np.concatenate([self.bins_of(p[2]) if p[3] is None else p[3] for p in parts])
        if bins is not None:
            runs = None
        return pts, refl, t, bins, runs

    def _cut(self, t: np.ndarray, runs, upto_bin: int | None) -> int:
        """Rows of frame-ordered times `t` below bin `upto_bin` (all when None)."""
        return t.size if upto_bin is None else int(_count_below(t, runs, self.boundary(upto_bin)))

    def _edges(self, t: np.ndarray, runs, b0: int, b1: int, cut: int) -> tuple[np.ndarray, np.ndarray]:
        """(row edges, indices of the non-empty bins b0 + i) of frame-ordered times spanning bins b0..b1,
        the first `cut` rows only."""
        edges = np.r_[0, np.minimum(_count_below(t, runs, self.boundary(np.arange(b0 + 1, b1 + 1))), cut), cut]
        return edges, np.flatnonzero(edges[1:] > edges[:-1])

    def _split_ordered(self, pts, refl, t, runs, upto_bin: int | None) -> list[_Spec] | None:
        """`split` of one frame-ordered part by binary search on time: slices, no copy.
        None (and the queue left alone) after a time jump."""
        # time-ordered points (the usual recording): frames found by binary search on time
        b0, b1 = int(self.bins_of(t[:1])[0]), int(self.bins_of(t[-1:])[0])
        if b1 - b0 >= _MAX_SPAN_BINS:
            return None
        cut = self._cut(t, runs, upto_bin)
        self.pending = [(pts[cut:], None if refl is None else refl[cut:], t[cut:], None,
                         _runs_after(runs, cut))] if cut < t.size else []
        if cut == 0:
            return []
        edges, ks = self._edges(t, runs, b0, b1, cut)
        return [(pts, refl, t, a, b, k, runs is None)
                for a, b, k in zip(edges[ks].tolist(), edges[ks + 1].tolist(), (b0 + ks).tolist())]

    def _split_binned(self, pts, refl, t, bins: np.ndarray, upto_bin: int | None) -> list[_Spec]:
        """`split` of one part with per-point bins: one stable sort if out of order, then slices."""
        if bins.size > 1 and (bins[1:] < bins[:-1]).any():  # out-of-order packages: sort once
            order = np.argsort(bins, kind="stable")
            pts, t, bins = pts[order], t[order], bins[order]
            refl = None if refl is None else refl[order]
        cut = bins.size if upto_bin is None else int(np.searchsorted(bins, upto_bin, side="left"))
        # slices, not masks: the ready part is a prefix of the sorted points
        self.pending = [(pts[cut:], None if refl is None else refl[cut:], t[cut:], bins[cut:], None)] \
            if cut < bins.size else []
        if cut == 0:
            return []
        r_bins = bins[:cut]
        cuts = np.r_[0, np.flatnonzero(r_bins[1:] != r_bins[:-1]) + 1, cut]
        return [(pts, refl, t, a, b, k, False)
                for a, b, k in zip(cuts[:-1].tolist(), cuts[1:].tolist(), r_bins[cuts[:-1]].tolist())]

    def _split_parts(self, parts: list[_Part], upto_bin: int | None) -> list[_Spec] | None:
        """`split` for several frame-ordered parts: each is cut on its own, so only a frame that
        spans parts is copied (joining them all would copy every point). None (and the queue left
        alone) after a time jump."""
        spans = [(int(self.bins_of(p[2][:1])[0]), int(self.bins_of(p[2][-1:])[0])) for p in parts]
        if any(b1 - b0 >= _MAX_SPAN_BINS for b0, b1 in spans):
            return None
        pieces, rest = [], []  # (bin, part, first row, end row); what stays pending
        for i, ((pts, refl, t, _, runs), (b0, b1)) in enumerate(zip(parts, spans)):
            cut = self._cut(t, runs, upto_bin)
            if cut < t.size:
                rest.append((pts[cut:], None if refl is None else refl[cut:], t[cut:], None, _runs_after(runs, cut)))
            if cut == 0:
                continue
            edges, ks = self._edges(t, runs, b0, b1, cut)
            pieces += zip((b0 + ks).tolist(), [i] * ks.size, edges[ks].tolist(), edges[ks + 1].tolist())
        self.pending = rest
        return self._specs_of_pieces(parts, pieces)

    def _specs_of_pieces(self, parts: list[_Part], pieces: list[tuple[int, int, int, int]]) -> list[_Spec]:
        """One spec per bin of `pieces` (bin, part, first row, end row), in bin order: a slice of its
        part, or the pieces of a bin spread over several parts joined (a copy)."""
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
                refl = None if not self.has_refl else np.concatenate([p[1][a:b] for p, a, b in group])
                t = np.concatenate([p[2][a:b] for p, a, b in group])
                specs.append((pts, refl, t, 0, t.size, pieces[j][0], False))
            j = e
        return specs
