"""`StreamedRunner`: `SwarmPipeline` on a stream of frames, with every stage kept busy.

Three threads, each one step of the frame loop ahead of the next::

    feeder thread   frame k+2 ─► pinned ring slot            (read / simulate / decode + copy)
    device thread   frame k+1 ─► upload (copy stream) ─► detect (graph replay or plain launches)
    caller thread   frame k   ─► accumulate ─► classify ─► track ─► faults ─► yield FrameResult

Results come out in frame order and equal `SwarmPipeline.step` on each frame: the same detector,
accumulator, classifier and tracker objects run every frame in order (the device thread starts
frame k+2 only after the caller has finished frame k). What overlaps is detection of frame k+1
with the stages after detection of frame k, so the device thread snapshots a `DetectionResult`'s
per-point arrays (device copies of the detector's buffers, which the next frame overwrites) before
it moves on; the accumulator reads those on the device, and host copies are made only on demand.
A detection without device arrays gets its per-point host copies made instead.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError
from liswarm.runtime.locks import CaptureLock
from liswarm.runtime.ring import PinnedRing
from liswarm.runtime.feeder import END, POLL_S, FrameFeeder, Failure, get_until, put_until
from liswarm.runtime.work import make_work

__all__ = ["RuntimeStats", "StreamedRunner"]


@dataclass
class RuntimeStats:
    """Counters of the last `StreamedRunner.run`."""

    frames: int = 0
    wall_s: float = 0.0
    slot_growths: int = 0
    graph_captures: int = 0
    graph_replays: int = 0
    # "captured" (copy stream + graph replay), "uploaded" (copy stream + plain launches) or
    # "plain" (detector.detect on the device thread)
    mode: str = ""

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0


class _Handoff:
    """Stands in for the pipeline's detector during one ``step`` on the caller's thread: ``detect``
    returns the result the device thread already computed for that frame."""

    def __init__(self):
        self.pending = None

    def detect(self, frame):
        detection, self.pending = self.pending, None
        if detection is None:
            raise RuntimeError("StreamedRunner: no detection handed over for this frame")
        return detection


# per-point host copies a DetectionResult makes lazily from the detector's device buffers; made
# here, on the device thread, before the next frame's detection overwrites those buffers, when
# the detection has no device arrays to snapshot
HOST_COPIES = ("points", "reflectivity", "offset_s", "labels")
DEVICE_ARRAYS = ("device_points", "device_reflectivity", "device_offset_s", "device_labels")


def _snapshot(detection) -> bool:
    """Replaces the detection's per-point device arrays (views of the detector's buffers) by
    device copies, finished before this returns; False if it has no such arrays.

    The copies run on the device's current stream after the frame's work (its results were
    read already); waiting for them here, on the device thread, orders them before the next
    frame's launches on any stream.
    """
    from liswarm.device import init_warp

    wp = init_warp()
    arrays = [getattr(detection, name, None) for name in DEVICE_ARRAYS]
    if not all(isinstance(a, wp.array) for a in arrays):
        return False
    for name, array in zip(DEVICE_ARRAYS, arrays):
        setattr(detection, name, wp.clone(array))
    device = arrays[0].device
    if device.is_cuda:
        wp.synchronize_stream(wp.get_stream(device))
    return True


def _materialize(detection, *, own: bool) -> list:
    """Snapshots the detection's device arrays (`_snapshot`, returns []) or, without them, forces
    its host copies; returns those (numpy arrays).

    With ``own`` (the CPU device, where ``wp.array.numpy()`` is a view of the Warp buffer, not a
    copy) arrays that do not own their memory are replaced by copies of their own.
    """
    if _snapshot(detection):
        return []
    made = []
    for name in HOST_COPIES:
        value = getattr(detection, name, None)
        if own and isinstance(value, np.ndarray) and not value.flags.owndata:
            value = value.copy()
            try:
                setattr(detection, name, value)
            except AttributeError:  # a read-only property: the cached value lives in __dict__
                detection.__dict__[name] = value
        if value is not None:
            made.append(value)
    grouping = getattr(type(detection), "_grouping", None)
    if grouping is not None:
        getattr(detection, "_grouping")
    return made


class _DeviceWorker(threading.Thread):
    """Uploads and detects frames in order; hands (frame, detection, slot still held) to the caller."""

    def __init__(self, work, ring, filled, detected, stop, ahead, feeder, *, own_copies: bool):
        super().__init__(name="liswarm-device", daemon=True)
        self.own_copies = own_copies
        self.work, self.ring, self.filled, self.detected = work, ring, filled, detected
        self.stop, self.ahead, self.feeder = stop, ahead, feeder

    def _next_slot(self, *, wait: bool):
        if not wait:
            try:
                return self.filled.get_nowait()
            except queue.Empty:
                return None
        return get_until(self.filled, self.stop, (self.feeder,))

    def _acquire_ahead(self) -> bool:
        while not self.stop.is_set():
            if self.ahead.acquire(timeout=POLL_S):
                return True
        return False

    def run(self):
        try:
            self._loop()
        except BaseException as exc:  # noqa: BLE001 - carried to the caller and re-raised there
            put_until(self.detected, Failure(exc, "device"), self.stop)

    def _loop(self):
        work = self.work
        queued = None  # a frame already uploaded ahead (its copy overlapped the last compute)
        while not self.stop.is_set():
            item = queued if queued is not None else self._next_slot(wait=True)
            queued = None
            if item is END or isinstance(item, Failure):
                put_until(self.detected, item, self.stop)
                return
            sub = item if not hasattr(item, "point_count") else work.upload(item)
            if not self._acquire_ahead():
                return
            work.launch(sub)
            if work.uploads_ahead:
                nxt = self._next_slot(wait=False)
                if nxt is not None:
                    queued = nxt if (nxt is END or isinstance(nxt, Failure)) else work.upload(nxt)
            detection = work.collect(sub)
            slot = sub.slot
            host = _materialize(detection, own=self.own_copies)
            # the slot can be refilled now unless the result still points into its memory
            aliased = any(slot.holds(array) for array in host)
            frame = slot.frame
            if not aliased:
                self.ring.release(slot)
            if not put_until(self.detected, (frame, detection, None if not aliased else slot), self.stop):
                return


class StreamedRunner:
    """Runs a `SwarmPipeline` over a stream of frames with the device and host stages overlapped.

    Args:
        pipeline: the pipeline whose stages (and state: tracker, accumulator) run the frames.
        ring_size: pinned host slots (>= 2).
        cuda_graph: capture the per-frame device work in a graph when the detector allows it
            (default: ``pipeline.config.runtime.cuda_graph``).
        timeout_s: longest wait for one frame before the run fails instead of hanging [s].
        capacity: points per ring slot before it grows.
    """

    def __init__(
        self,
        pipeline,
        *,
        ring_size: int = 2,
        cuda_graph: bool | None = None,
        timeout_s: float = 600.0,
        capacity: int = 1 << 16,
    ):
        if isinstance(ring_size, bool) or not isinstance(ring_size, int) or ring_size < 2:
            raise InputError(f"runtime.ring_size: must be an integer >= 2, got {ring_size!r}")
        self.pipeline = pipeline
        self.ring_size = ring_size
        if cuda_graph is None:
            cuda_graph = bool(getattr(getattr(pipeline.config, "runtime", None), "cuda_graph", True))
        # shared by the caller's host stages and the frame source, exclusive for a graph capture:
        # a capture must not record their launches
        self.device_lock = CaptureLock()
        self.work = make_work(pipeline.detector, device=str(pipeline.device), cuda_graph=cuda_graph,
                              lock=self.device_lock)
        self.timeout_s = float(timeout_s)
        self.capacity = int(capacity)
        self.ring = None
        mode = {"CapturedDetect": "captured", "UploadedDetect": "uploaded"}.get(type(self.work).__name__, "plain")
        self.stats = RuntimeStats(mode=mode)
        self._handoff = _Handoff()

    def _cuda_device(self):
        """The Warp device of a CUDA pipeline (None on the CPU)."""
        from liswarm.device import init_warp

        device = init_warp().get_device(str(self.pipeline.device))
        return device if device.is_cuda else None

    def _finish(self, frame, detection):
        """The host stages of ``pipeline.step`` on a detection made by the device thread."""
        pipeline = self.pipeline
        finish = getattr(pipeline, "finish", None)
        if callable(finish):  # a pipeline that splits step() into detect + finish
            return finish(frame, detection)
        # run step() itself with the detector swapped for the hand-off for this one call: every
        # host stage and its state are the very objects a plain `pipeline.step` uses
        detector, pipeline.detector = pipeline.detector, self._handoff
        self._handoff.pending = detection
        try:
            return pipeline.step(frame)
        finally:
            pipeline.detector = detector

    def run(self, frames: Iterable) -> Iterator:
        """Yields one `FrameResult` per frame of ``frames``, in order.

        Raises:
            Whatever the frame source or a stage raised (re-raised here), or TimeoutError when no
            frame arrived for ``timeout_s``.
        """
        if self.ring is None:
            on_cpu = str(self.pipeline.device) == "cpu"  # no transfers to speed up: plain host memory
            self.ring = PinnedRing(self.ring_size, capacity=self.capacity, pinned=False if on_cpu else None)
        ring = self.ring
        stop = threading.Event()
        filled: queue.Queue = queue.Queue(maxsize=self.ring_size)
        detected: queue.Queue = queue.Queue(maxsize=1)
        ahead = threading.Semaphore(2)  # frame k+2 starts on the device once frame k is finished
        feeder = FrameFeeder(frames, ring, filled, stop, lock=self.device_lock)
        worker = _DeviceWorker(self.work, ring, filled, detected, stop, ahead, feeder,
                               own_copies=str(self.pipeline.device) == "cpu")
        stats = self.stats
        graphs = getattr(self.work, "graphs", None)
        captures0, replays0 = (graphs.captures, graphs.replays) if graphs is not None else (0, 0)
        stats.frames, stats.graph_captures, stats.graph_replays, t0 = 0, 0, 0, time.perf_counter()
        device = self._cuda_device()
        current = device.stream if device is not None else None
        feeder.start()
        worker.start()
        try:
            while True:
                item = get_until(detected, stop, (worker,), timeout=self.timeout_s)
                if item is END:
                    break
                if isinstance(item, Failure):
                    raise item.exc
                frame, detection, held = item
                try:
                    with self.device_lock.shared():
                        try:
                            result = self._finish(frame, detection)
                        finally:
                            # the detection's device arrays are freed here, under the lock: a
                            # free from this thread while the device thread captures a graph
                            # (after buffers grew) breaks the capture (CUDA error 906)
                            item = frame = detection = None
                finally:
                    if held is not None:
                        ring.release(held)
                    ahead.release()
                stats.frames += 1
                stats.wall_s = time.perf_counter() - t0
                yield result
        finally:
            stop.set()
            worker.join(timeout=10.0)
            feeder.join(timeout=10.0)
            if current is not None and device.stream is not current:
                # the device thread switches the device's current stream (one per device, not
                # per thread) to its own while it captures; a run cut short inside that must not
                # leave it there: the stream dies with this runner
                device.set_stream(current, sync=False)
            if worker.is_alive() or feeder.is_alive():
                self.ring = None  # a thread is stuck in a stage: never reuse slots it may hold
            else:
                self.ring.reset()
            stats.wall_s = time.perf_counter() - t0
            stats.slot_growths = feeder.grown
            graphs = getattr(self.work, "graphs", None)
            if graphs is not None:  # counters of this run
                stats.graph_captures, stats.graph_replays = graphs.captures - captures0, graphs.replays - replays0
