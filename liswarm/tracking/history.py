"""`TrackHistory`: one row of state per live track, shared by the fault detectors.

A track keeps its row while the tracker reports it; a deleted track's row is freed at the end of
the frame and handed to a new track (reset). The rows are looked up through two arrays sorted by
track id (a dict lookup per track per frame was a third of the fault stage at 15,000 tracks).
Besides its own columns (birth time, which fault kinds were reported, and a ring of the last
``window_s`` seconds of filtered state and raw detections), a history grows and resets the
`TrackColumns` that each detector attaches for its own per-track state.
"""

from __future__ import annotations

import math

import numpy as np

from liswarm.errors import InputError
from liswarm.tracking.track_frame import TrackFrame

__all__ = ["TrackColumns", "TrackHistory"]

_MAX_RING_FRAMES = 1024  # memory bound: rows x frames x 9 floats (a 1 kHz stream keeps only ~1 s)


class TrackColumns:
    """Named per-track arrays of one detector, one row per `TrackHistory` row.

    Args:
        **spec: ``name=(fill, shape)``: the fill value of a fresh row (its dtype is the column's)
            and the trailing shape of each row (``()`` for a scalar). Each becomes an attribute.
    """

    def __init__(self, **spec):
        self._spec = {name: (np.asarray(fill), tuple(shape)) for name, (fill, shape) in spec.items()}
        self.capacity = 0

    def grow(self, capacity: int) -> None:
        """Makes room for ``capacity`` rows (existing rows keep their values)."""
        for name, (fill, shape) in self._spec.items():
            new = np.full((capacity, *shape), fill, dtype=fill.dtype)
            if self.capacity:
                new[: self.capacity] = getattr(self, name)
            setattr(self, name, new)
        self.capacity = capacity

    def reset(self, rows: np.ndarray) -> None:
        """Puts ``rows`` back to their fill values (a new track takes them)."""
        for name, (fill, _) in self._spec.items():
            getattr(self, name)[rows] = fill


class TrackHistory:
    """Per-track rows of the fault detectors, with the last ``window_s`` seconds of each track.

    Args:
        window_s: seconds of past frames kept per track (0: rows only, no ring). The ring holds
            as many frames as the shortest frame step seen so far needs to cover them.
        kinds: the fault kinds whose "reported" flag each row carries.
        capacity: rows allocated at first (more are added as tracks arrive).

    Attributes:
        rows: the per-track columns: ``born_t`` (frame time of the track's first frame [s]),
            ``reported`` ([kinds] bool), and with a ring ``t``, ``position``, ``velocity`` (the
            filter state per kept frame) and ``meas_t``, ``meas_z`` (raw detections: time [s],
            height [m], NaN without one).
        column_t: frame time written to each ring column [s], NaN when never written.
        previous: the last frame's tracks (`TrackFrame`) and ``previous_rows`` their rows.
    """

    def __init__(self, *, window_s: float = 0.0, kinds: tuple[str, ...] = (), capacity: int = 256):
        self.window_s = float(window_s)
        self.kinds = tuple(kinds)
        self.frames = 0  # frames recorded
        self._min_step = math.inf
        self._last_t = None
        self._ids = np.zeros(0, np.int64)  # known track ids, sorted …
        self._id_rows = np.zeros(0, np.int64)  # … and their rows
        self._free: list[int] = []
        self.rows = TrackColumns(born_t=(np.nan, ()), reported=(False, (len(self.kinds),)))
        self.ring = TrackColumns()
        self.ring_frames = 0
        self.column_t = np.zeros(0)
        self._resize_ring(2 if self.window_s > 0 else 0)
        self._attached = [self.rows, self.ring]
        self.capacity = 0
        self._grow(capacity)
        self.previous: TrackFrame | None = None
        self.previous_rows = np.zeros(0, np.int64)

    def attach(self, columns: TrackColumns) -> TrackColumns:
        """Grows and resets ``columns`` with these rows from now on; returns it."""
        columns.grow(self.capacity)
        self._attached.append(columns)
        return columns

    def reported(self, kind: str) -> np.ndarray:
        """The "reported" flag of ``kind`` per row, [capacity] bool (a writable view)."""
        return self.rows.reported[:, self.kinds.index(kind)]

    # --------------------------------------------------------------- per frame
    def gone(self, tracks: TrackFrame) -> np.ndarray:
        """Which of last frame's tracks are no longer reported (deleted), [len(previous)] bool."""
        if self.previous is None:
            return np.zeros(0, bool)
        return ~np.isin(self.previous.track_id, tracks.track_id)

    def assign(self, tracks: TrackFrame) -> tuple[np.ndarray, np.ndarray]:
        """Rows of this frame's tracks [N]; new tracks get fresh rows. Also returns the indices
        of the new tracks in ``tracks``."""
        ids = np.asarray(tracks.track_id, np.int64)
        where = np.searchsorted(self._ids, ids)
        known = np.zeros(len(ids), bool)
        if len(self._ids):
            known = self._ids[np.minimum(where, len(self._ids) - 1)] == ids
        new = np.flatnonzero(~known)
        if len(new):
            if len(np.unique(ids[new])) < len(new):
                raise InputError("faults: a frame lists the same track_id twice")
            if len(new) > len(self._free):
                self._grow(max(2 * self.capacity, self.capacity + len(new)))
            taken = np.asarray(self._free[-len(new):][::-1], np.int64)  # the rows list.pop() would give
            del self._free[-len(new):]
            for columns in self._attached:
                columns.reset(taken)
            self.rows.born_t[taken] = tracks.time_s
            order = np.argsort(ids[new])
            at = np.searchsorted(self._ids, ids[new][order])  # keeps the ids sorted
            self._ids = np.insert(self._ids, at, ids[new][order])
            self._id_rows = np.insert(self._id_rows, at, taken[order])
            where = np.searchsorted(self._ids, ids)
        return self._id_rows[where], new

    def row_of(self, track_id: int) -> int:
        """The row of a track seen in this frame."""
        return int(self._id_rows[np.searchsorted(self._ids, track_id)])

    def record(self, tracks: TrackFrame, rows: np.ndarray) -> None:
        """Appends this frame's filtered state and raw detection to each track's ring."""
        t = tracks.time_s
        if self._last_t is not None and t > self._last_t:
            self._min_step = min(self._min_step, t - self._last_t)
        self._last_t = t
        if self.window_s > 0:
            if math.isfinite(self._min_step):
                need = min(math.ceil(self.window_s / self._min_step) + 2, _MAX_RING_FRAMES)
                if need > self.ring_frames:
                    self._resize_ring(need)
            ring, column = self.ring, self.frames % self.ring_frames
            self.column_t[column] = t
            ring.t[rows, column] = t
            ring.position[rows, column] = tracks.position
            ring.velocity[rows, column] = tracks.velocity
            ring.meas_t[rows, column] = np.where(np.isfinite(tracks.measurement_time), tracks.measurement_time,
                                                 np.where(tracks.misses == 0, t, np.nan))
            ring.meas_z[rows, column] = tracks.measurement[:, 2]
        self.frames += 1

    def end_frame(self, tracks: TrackFrame, rows: np.ndarray, gone: np.ndarray) -> None:
        """Frees the rows of the deleted tracks and keeps this frame as ``previous``."""
        if gone.any():
            keep = ~np.isin(self._ids, self.previous.track_id[gone])
            self._ids, self._id_rows = self._ids[keep], self._id_rows[keep]
            self._free += self.previous_rows[gone].tolist()
        self.previous, self.previous_rows = tracks, rows

    # ------------------------------------------------------------------ reads
    def reference(self, rows: np.ndarray, t: float, window: float, *, settle_s: float):
        """Filtered position [n, 3] and velocity [n, 3] about ``window`` seconds before ``t``, and
        the frame time they are from [n] (NaN where the track is younger than ``settle_s`` then).
        """
        target = t - window
        # A row holds every frame since its birth (a track missing from a frame is released and
        # comes back as a new row), NaN before, so the column nearest the target is the frame's
        # for every row; a row born after that frame would find its own nearest at its birth,
        # which the settle test below rejects anyway: NaN (no reference) either way.
        gap_all = np.abs(np.where(np.isnan(self.column_t), np.inf, self.column_t) - target)
        col = int(np.argmin(gap_all))
        ht = self.ring.t[rows, col]
        gap = np.abs(np.where(np.isnan(ht), np.inf, ht) - target)
        # a reference from the track's first second would carry the birth's unknown velocity
        ok = (gap <= 0.25 * window) & (ht - self.rows.born_t[rows] >= settle_s)
        p = np.where(ok[:, None], self.ring.position[rows, col], np.nan)
        v = np.where(ok[:, None], self.ring.velocity[rows, col], np.nan)
        return p, v, np.where(ok, ht, np.nan)

    # ---------------------------------------------------------------- private
    def _grow(self, capacity: int) -> None:
        for columns in self._attached:
            columns.grow(capacity)
        self._free += list(range(capacity - 1, self.capacity - 1, -1))
        self.capacity = capacity

    def _resize_ring(self, frames: int) -> None:
        """A ring of ``frames`` columns holding the last frames of the old one (same order)."""
        old, old_frames, old_t = self.ring, self.ring_frames, self.column_t
        new = TrackColumns(t=(np.nan, (frames,)), position=(np.nan, (frames, 3)), velocity=(np.nan, (frames, 3)),
                           meas_t=(np.nan, (frames,)), meas_z=(np.nan, (frames,)))
        new.grow(old.capacity)
        self.column_t = np.full(frames, np.nan)
        kept = np.arange(max(self.frames - min(old_frames, frames), 0), self.frames)
        if old_frames and len(kept):
            src, dst = kept % old_frames, kept % frames
            for name in ("t", "position", "velocity", "meas_t", "meas_z"):
                getattr(new, name)[:, dst] = getattr(old, name)[:, src]
            self.column_t[dst] = old_t[src]
        if hasattr(self, "_attached"):
            self._attached[self._attached.index(old)] = new
        self.ring, self.ring_frames = new, frames
