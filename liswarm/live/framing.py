"""Decoded packets -> frames of 1/frame_rate by timestamp, as the LVX readers make them.

Two steps. `PacketOrder` holds each packet for a short reorder window and releases packets in
timestamp order once the newest packet seen is a window past them: packets that arrived out of
order inside the window are put back (counted as reordered), a packet seen before (same stream,
timestamp and SDK2 counters) is dropped as a duplicate, one older than what was already released
is dropped as late, and the gaps of each stream are counted as lost packets (SDK2: udp_cnt;
SDK1: timestamp steps of more than one packet period). `Framer` then bins the released points
with the file readers' own `liswarm.io.reframe.reframe` (same frame times, offsets and
(0, 0, 0) counting), a frame out as soon as a point of the next one arrives; an idle sensor
(a stop mid-frame) or the end of the stream flushes the partial frame.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io._common import _BIN_EPS, Chunk
from liswarm.io.reframe import reframe
from liswarm.live.packets import DecodedBatch

__all__ = ["Framer", "OrderStats", "PacketOrder"]

_SEEN_KEYS = 16384  # duplicate keys remembered (~7 s of one sensor's packets)
_COUNTER_RESET = 32768  # an SDK2 counter jump this large is a sensor restart, not loss
_CLOCK_JUMP_S = 1.0  # a packet this far before what was released: the clock stepped back, not a late packet


@dataclass
class OrderStats:
    """Packet bookkeeping of the reorder stage."""

    packets: int = 0  # point packets released into frames
    duplicates: int = 0
    reordered: int = 0  # arrived after a later packet (RFC 4737's count), put back in order
    late: int = 0  # arrived after their place was released (beyond the reorder window)
    lost: int = 0  # missing by the stream's counters (SDK2) or timestamps (SDK1)
    counter_resets: int = 0
    clock_jumps: int = 0  # the packet clock stepped back (a sensor reboot, a new time sync)


class PacketOrder:
    """Reorder window, duplicate and loss bookkeeping over `DecodedBatch` es.

    Args:
        reorder_s: how long [s] of packet time a packet waits for earlier ones.
    """

    def __init__(self, *, reorder_s: float = 0.01):
        if not (reorder_s >= 0 and np.isfinite(reorder_s)):
            raise InputError(f"reorder_s: must be a finite number >= 0, got {reorder_s!r}")
        self.reorder_s = float(reorder_s)
        self.stats = OrderStats()
        self._entries: list[tuple[DecodedBatch, np.ndarray]] = []  # (batch, its packets still pending)
        self._newest = -np.inf  # newest packet time seen [s]
        self.floor_s = -np.inf  # packets older than this are late
        self._seen: set = set()
        self._seen_order: deque = deque()
        self._last: dict[int, tuple[int, float, float]] = {}  # stream -> (seq, time, period) released last
        self.jumped: tuple[DecodedBatch, int] | None = None  # a batch whose packets from i on follow a step back

    def add(self, batch: DecodedBatch | None) -> Chunk | None:
        """Takes a batch; returns the points now released (time order), or None.

        A packet more than a second older than what was released means the sensor clock stepped
        back: the packets before it are taken, `jumped` is set, and the caller flushes and calls
        `restart`, which takes the rest on a fresh clock.
        """
        if batch is not None and batch.packet_count:
            back = np.flatnonzero(batch.time_s < self.floor_s - _CLOCK_JUMP_S)
            if back.size:
                self.stats.clock_jumps += 1
                self.jumped = (batch, int(back[0]))
            self._take(batch, stop=int(back[0]) if back.size else None)
        return self._release(self._newest - self.reorder_s)

    def restart(self) -> None:
        """After a clock step back (and a flush): forget the old clock, take the held packets."""
        batch, first = self.jumped
        self.jumped = None
        self._newest, self.floor_s = -np.inf, -np.inf
        self._last.clear()
        self._take(batch, start=first)

    def flush(self) -> Chunk | None:
        """Releases every pending packet (an idle sensor, the end of the stream)."""
        return self._release(np.inf)

    def _take(self, batch: DecodedBatch, *, start: int = 0, stop: int | None = None) -> None:
        """Takes packets start..stop-1 of a batch (duplicates and late ones counted and dropped)."""
        stop = batch.packet_count if stop is None else stop
        keep = np.zeros(batch.packet_count, bool)
        keep[start:stop] = True
        keys = zip(batch.stream[start:stop].tolist(), batch.stamp[start:stop].tolist(), batch.seq[start:stop].tolist())
        seen, order = self._seen, self._seen_order
        for i, key in enumerate(keys, start):
            if key in seen:
                keep[i] = False
                self.stats.duplicates += 1
                continue
            seen.add(key)
            order.append(key)
        while len(order) > _SEEN_KEYS:
            seen.discard(order.popleft())
        t = batch.time_s
        late = keep & (t < self.floor_s)
        self.stats.late += int(late.sum())
        keep &= ~late
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            return
        tk = t[idx]
        before = np.maximum.accumulate(np.concatenate([[self._newest], tk]))[:-1]  # newest seen before each
        self.stats.reordered += int((tk < before).sum())
        self._newest = max(self._newest, float(tk.max()))
        self._entries.append((batch, idx))

    def _release(self, cutoff: float) -> Chunk | None:
        if not self._entries:
            return None
        parts = []  # (entry number, packet index) of the released packets
        rest = []
        for e, (batch, idx) in enumerate(self._entries):
            t = batch.time_s[idx]
            if t.max() <= cutoff:  # all of it (the usual)
                parts.append((e, idx))
                continue
            out = t <= cutoff
            if out.any():
                parts.append((e, idx[out]))
            rest.append((batch, idx[~out]))
        if not parts:
            return None
        entries = self._entries
        self._entries = rest
        # every per-packet field of the released packets at once, in release (time) order
        cat = {name: _join([getattr(entries[e][0], name)[p] for e, p in parts])
               for name in ("time_s", "stream", "seq", "period_s", "first", "count")}
        cat["entry"] = _join([np.full(p.size, e) for e, p in parts])
        order = np.argsort(cat["time_s"], kind="stable")
        if (order[1:] < order[:-1]).any():
            cat = {k: v[order] for k, v in cat.items()}
        self.floor_s = max(self.floor_s, float(cat["time_s"][-1]))
        self.stats.packets += order.size
        self._count_lost(cat)
        return self._points(entries, cat)

    def _count_lost(self, cat: dict) -> None:
        stream, seq, period, time_s = cat["stream"], cat["seq"], cat["period_s"], cat["time_s"]
        streams = _distinct(stream)
        for s in streams:
            sel = None if len(streams) == 1 else np.flatnonzero(stream == s)
            q, t, p = (seq, time_s, period) if sel is None else (seq[sel], time_s[sel], period[sel])
            prev = self._last.get(s)
            if prev is not None:
                q, t, p = (np.concatenate([[v], a]) for v, a in zip(prev, (q, t, p)))
            self._last[s] = (int(q[-1]), float(t[-1]), float(p[-1]))
            if q.size < 2:
                continue
            if q[-1] >= 0:  # SDK2: udp_cnt steps (frame_cnt changes with a reset to 0 or a running count)
                frame, udp = q >> 16, q & 0xFFFF
                gap = (udp[1:] - udp[:-1] - 1) % 65536
                reset = (frame[1:] != frame[:-1]) & (udp[1:] < udp[:-1])
                gap = np.where(reset, udp[1:], gap)
                jump = gap >= _COUNTER_RESET
                self.stats.counter_resets += int(jump.sum())
                self.stats.lost += int(gap[~jump].sum())
            else:  # SDK1: a step of k packet periods means k - 1 packets missing
                steps = np.diff(t) / np.maximum(p[:-1], 1e-9)
                missing = np.where(steps > 1.5, np.rint(steps) - 1, 0)
                self.stats.lost += int(missing.sum())

    def _points(self, entries, cat: dict) -> Chunk:
        """The released packets' points, in release order, as one chunk (slices where runs allow)."""
        ent, firsts, counts = cat["entry"], cat["first"], cat["count"]
        # runs: consecutive packets of one entry whose rows follow each other
        cut = (np.flatnonzero((ent[1:] != ent[:-1]) | (firsts[1:] != firsts[:-1] + counts[:-1])) + 1).tolist()
        pts, refl, times = [], [], []
        for a, b in zip([0] + cut, cut + [ent.size]):
            batch = entries[int(ent[a])][0]
            lo, hi = int(firsts[a]), int(firsts[b - 1] + counts[b - 1])
            pts.append(batch.points[lo:hi])
            refl.append(batch.reflectivity[lo:hi])
            times.append(batch.times[lo:hi])
        return Chunk(points=_join(pts), reflectivity=_join(refl), time_s=_join(times), finite=True)


def _join(parts: list[np.ndarray]) -> np.ndarray:
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def _distinct(a: np.ndarray) -> list[int]:
    if a.size and bool((a == a[0]).all()):
        return [int(a[0])]
    return [int(v) for v in np.unique(a)]


class Framer:
    """Frames of `frame_period_s` from a stream of decoded batches.

    Args:
        frame_period_s: frame length [s] (1 / frame rate).
        reorder_s: the reorder window [s] of `PacketOrder`.
        source: the name frames carry (e.g. "udp://0.0.0.0:56001").
    """

    def __init__(self, *, frame_period_s: float = 0.1, reorder_s: float = 0.01, source: str = "udp"):
        if not (frame_period_s > 0 and np.isfinite(frame_period_s)):
            raise InputError(f"frame_period_s: must be a positive number, got {frame_period_s!r}")
        self.period = float(frame_period_s)
        self.order = PacketOrder(reorder_s=reorder_s)
        self.source = source
        self.frames_out = 0
        self.flushes = 0  # partial frames closed by an idle sensor

    def frames(self, batches: Iterable[DecodedBatch | None]) -> Iterator[Frame]:
        """Frames of `batches`; a None in the stream means "the sensor went idle": flush.

        Each flush closes the frame of the newest point; a packet later found in or before it is
        late (a frame is never emitted twice).
        """
        it = iter(batches)
        state = {"end": False}
        while not state["end"]:
            segment = reframe(self._chunks(it, state), frame_period_s=self.period, source=self.source,
                              slack_frames=0)
            for frame in segment:
                frame.index = self.frames_out
                self.frames_out += 1
                yield frame

    def _chunks(self, it, state) -> Iterator[Chunk]:
        """Chunks until an idle mark (then the rest, flushed) or the end of `it`."""
        for batch in it:
            if batch is None:
                chunk = self.order.flush()
                if chunk is not None:
                    self.flushes += 1
                    yield chunk
                    self._close_bin(chunk)
                return
            chunk = self.order.add(batch)
            if chunk is not None:
                yield chunk
            if self.order.jumped is not None:  # the clock stepped back: close every frame, start afresh
                chunk = self.order.flush()
                if chunk is not None:
                    yield chunk
                self.order.restart()
                return
        chunk = self.order.flush()
        if chunk is not None:
            yield chunk
        state["end"] = True

    def _close_bin(self, chunk: Chunk) -> None:
        """After a flush nothing may join the flushed frames: later packets before its end are late."""
        last_bin = np.floor(chunk.time_s.max() / self.period + _BIN_EPS)
        self.order.floor_s = max(self.order.floor_s, float((last_bin + 1 - _BIN_EPS) * self.period))
