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
The runtime calls nothing of the pipeline but ``detect`` (or its detector's capture protocol,
`liswarm.runtime.work.CapturableDetector`) and ``process``.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from liswarm.errors import InputError
from liswarm.runtime.feeder import END, POLL_S, FrameFeeder, Failure, get_until, put_until
from liswarm.runtime.locks import CaptureLock
from liswarm.runtime.ring import PinnedRing
from liswarm.runtime.work import CapturedDetect, make_work

__all__ = ["RuntimeStats", "StreamedRunner"]


@dataclass
class RuntimeStats:
    """Counters of the last `StreamedRunner.run`."""

    frames: int = 0
    wall_s: float = 0.0
    slot_growths: int = 0
    graph_captures: int = 0
    graph_replays: int = 0
    # "captured" (copy stream + graph replay) or "plain" (pipeline.detect on the device thread)
    mode: str = ""

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0


# the per-point device arrays of a `DetectionResult`: views of the detector's buffers, which the
# next frame's detection overwrites
DEVICE_ARRAYS = ("device_points", "device_reflectivity", "device_offset_s", "device_labels")


def _snapshot(detection) -> None:
    """Replaces the detection's per-point device arrays (views of the detector's buffers) by
    device copies, finished before this returns.

    The copies run on the device's current stream after the frame's work (its results were
    read already); waiting for them here, on the device thread, orders them before the next
    frame's launches on any stream. A detection holding no such arrays keeps what it has.
    """
    from liswarm.device import init_warp

    wp = init_warp()
    arrays = {name: getattr(detection, name, None) for name in DEVICE_ARRAYS}
    arrays = {name: a for name, a in arrays.items() if isinstance(a, wp.array)}
    for name, array in arrays.items():
        setattr(detection, name, wp.clone(array))
    devices = {a.device for a in arrays.values() if a.device.is_cuda}
    for device in devices:
        wp.synchronize_stream(wp.get_stream(device))


class _DeviceWorker(threading.Thread):
    """Uploads and detects frames in order; hands (frame, detection) to the caller."""

    def __init__(self, work, ring, filled, detected, stop, ahead, feeder):
        super().__init__(name="liswarm-device", daemon=True)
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
        queued = None  # END, a Failure or a frame already uploaded ahead (its copy overlapped the last compute)
        while not self.stop.is_set():
            if queued is not None:
                item, queued = queued, None
            else:
                item = self._next_slot(wait=True)
                if item is not END and not isinstance(item, Failure):
                    item = work.upload(item)
            if item is END or isinstance(item, Failure):
                put_until(self.detected, item, self.stop)
                return
            if not self._acquire_ahead():
                return
            work.launch(item)
            if work.uploads_ahead:
                nxt = self._next_slot(wait=False)
                if nxt is not None:
                    queued = nxt if (nxt is END or isinstance(nxt, Failure)) else work.upload(nxt)
            detection = work.collect(item)
            _snapshot(detection)
            # the device has read the slot (copied into the detector's or the runtime's buffers)
            frame = item.slot.frame
            self.ring.release(item.slot)
            if not put_until(self.detected, (frame, detection), self.stop):
                return


class StreamedRunner:
    """Runs a `SwarmPipeline` over a stream of frames with the device and host stages overlapped.

    The executor calls the pipeline's ``detect`` (or, when ``pipeline.detector`` is a
    `CapturableDetector`, captures its device work in a graph) on the device thread and its
    ``process(frame, detection)`` on the caller's thread.

    Args:
        pipeline: the pipeline whose stages (and state: tracker, accumulator) run the frames: it
            has ``config``, ``device``, ``detector``, ``detect(frame)`` and ``process(frame, detection)``.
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
            cuda_graph = bool(pipeline.config.runtime.cuda_graph)
        # shared by the caller's host stages and the frame source, exclusive for a graph capture:
        # a capture must not record their launches
        self.device_lock = CaptureLock()
        self.work = make_work(pipeline, cuda_graph=cuda_graph, lock=self.device_lock)
        self.timeout_s = float(timeout_s)
        self.capacity = int(capacity)
        self.ring = None
        self.stats = RuntimeStats(mode="captured" if isinstance(self.work, CapturedDetect) else "plain")

    def _cuda_device(self):
        """The Warp device of a CUDA pipeline (None on the CPU)."""
        from liswarm.device import init_warp

        device = init_warp().get_device(str(self.pipeline.device))
        return device if device.is_cuda else None

    def run(self, frames: Iterable) -> Iterator:
        """Yields ``pipeline.process(frame, detection)`` of every frame of ``frames``, in order.

        Raises:
            Whatever the frame source or a stage raised (re-raised here), or TimeoutError when no
            frame arrived for ``timeout_s``.
        """
        if self.ring is None:
            on_cpu = str(self.pipeline.device) == "cpu"  # no transfers to speed up: plain host memory
            self.ring = PinnedRing(self.ring_size, capacity=self.capacity, pinned=False if on_cpu else None)
        stop = threading.Event()
        filled: queue.Queue = queue.Queue(maxsize=self.ring_size)
        detected: queue.Queue = queue.Queue(maxsize=1)
        ahead = threading.Semaphore(2)  # frame k+2 starts on the device once frame k is finished
        feeder = FrameFeeder(frames, self.ring, filled, stop, lock=self.device_lock)
        worker = _DeviceWorker(self.work, self.ring, filled, detected, stop, ahead, feeder)
        graphs = self.work.graphs
        counts0 = (graphs.captures, graphs.replays) if graphs is not None else (0, 0)
        self.stats.frames, self.stats.graph_captures, self.stats.graph_replays = 0, 0, 0
        t0 = time.perf_counter()
        device = self._cuda_device()
        current = device.stream if device is not None else None
        feeder.start()
        worker.start()
        try:
            yield from self._results(detected, stop, worker, ahead, t0)
        finally:
            stop.set()
            worker.join(timeout=10.0)
            feeder.join(timeout=10.0)
            if current is not None and device.stream is not current:
                # the device thread switches the device's current stream (one per device, not
                # per thread) to its own while it captures; a run cut short inside that must not
                # leave it there: the stream dies with this runner
                device.set_stream(current, sync=False)
            self._finish_stats(feeder, worker, t0, counts0)

    def _results(self, detected, stop, worker, ahead, t0):
        while True:
            item = get_until(detected, stop, (worker,), timeout=self.timeout_s)
            if item is END:
                return
            if isinstance(item, Failure):
                raise item.exc
            frame, detection = item
            try:
                with self.device_lock.shared():
                    try:
                        result = self.pipeline.process(frame, detection)
                    finally:
                        # the detection's device arrays are freed here, under the lock: a free
                        # from this thread while the device thread captures a graph (after
                        # buffers grew) breaks the capture (CUDA error 906)
                        item = frame = detection = None
            finally:
                ahead.release()
            self.stats.frames += 1
            self.stats.wall_s = time.perf_counter() - t0
            yield result

    def _finish_stats(self, feeder, worker, t0, counts0):
        if worker.is_alive() or feeder.is_alive():
            self.ring = None  # a thread is stuck in a stage: never reuse slots it may hold
        else:
            self.ring.reset()
        stats = self.stats
        stats.wall_s = time.perf_counter() - t0
        stats.slot_growths = feeder.grown
        graphs = self.work.graphs
        if graphs is not None:  # counters of this run
            stats.graph_captures, stats.graph_replays = graphs.captures - counts0[0], graphs.replays - counts0[1]
