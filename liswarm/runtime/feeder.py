"""`FrameFeeder`: a thread that pulls frames from any iterable into `PinnedRing` slots.

Reading (or simulating, or decoding) the next frame and copying it into page-locked memory runs
beside the device and host work of the frames before it. Every blocking wait has a timeout and
checks a stop flag, so a consumer that stops early, or a source that raises, never leaves a thread
hanging: the source's exception is re-raised in the consumer.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable

from liswarm.runtime.ring import HostSlot, PinnedRing

__all__ = ["END", "FrameFeeder", "Failure", "get_until"]

POLL_S = 0.05  # how often a blocked wait re-checks the stop flag and its peer threads


class _End:
    def __repr__(self):
        return "END"


END = _End()  # the source is exhausted


class Failure:
    """An exception raised in a worker thread, carried to the consumer."""

    def __init__(self, exc: BaseException, where: str):
        self.exc, self.where = exc, where


def get_until(q: queue.Queue, stop: threading.Event, peers=(), *, timeout: float | None = None):
    """``q.get`` that wakes every `POLL_S` to check ``stop`` and whether the producer threads
    ``peers`` died without a word; returns END when stopped or a producer vanished."""
    waited = 0.0
    while True:
        try:
            return q.get(timeout=POLL_S)
        except queue.Empty:
            waited += POLL_S
            if stop.is_set():
                return END
            if peers and not any(t.is_alive() for t in peers) and q.empty():
                return Failure(RuntimeError("runtime: a worker thread exited without a result"), "runtime")
            if timeout is not None and waited >= timeout:
                return Failure(TimeoutError(f"runtime: no frame for {timeout:.0f} s"), "runtime")


def put_until(q: queue.Queue, item, stop: threading.Event) -> bool:
    """``q.put`` that gives up (returns False) once ``stop`` is set."""
    while not stop.is_set():
        try:
            q.put(item, timeout=POLL_S)
            return True
        except queue.Full:
            continue
    return False


class FrameFeeder(threading.Thread):
    """Fills ring slots from ``frames`` in order and queues them (END last, or a `Failure`).

    Args:
        frames: any iterable of `liswarm.Frame`.
        ring: the slots to fill; each queued slot must be released by the consumer.
        out: queue of filled `HostSlot` s.
        stop: set by the consumer to make the thread return.
        lock: a `CaptureLock` held shared while the source makes a frame (a source may launch
            device work of its own, e.g. the simulator, which a graph capture must not record).
    """

    def __init__(self, frames: Iterable, ring: PinnedRing, out: queue.Queue, stop: threading.Event, *, lock=None):
        super().__init__(name="liswarm-frame-feeder", daemon=True)
        self.frames, self.ring, self.out, self.stop, self.lock = frames, ring, out, stop, lock
        self.grown = 0  # slot reallocations (frames larger than any before)

    def _acquire(self) -> HostSlot | None:
        while not self.stop.is_set():
            try:
                return self.ring.acquire(timeout=POLL_S)
            except queue.Empty:
                continue
        return None

    def _frames(self):
        it = iter(self.frames)
        while True:
            if self.lock is None:
                frame = next(it, END)
            else:
                with self.lock.shared():
                    frame = next(it, END)
            if frame is END:
                return
            yield frame

    def run(self):
        try:
            for frame in self._frames():
                slot = self._acquire()
                if slot is None:
                    return
                try:
                    self.grown += slot.fill(frame)
                except BaseException:
                    self.ring.release(slot)
                    raise
                if not put_until(self.out, slot, self.stop):
                    self.ring.release(slot)
                    return
            put_until(self.out, END, self.stop)
        except BaseException as exc:  # noqa: BLE001 - carried to the consumer and re-raised there
            put_until(self.out, Failure(exc, "frame source"), self.stop)
