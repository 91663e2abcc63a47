"""How the runtime drives a pipeline's device work: a captured graph, or the pipeline's ``detect``.

`CapturedDetect` needs a detector that splits a frame into capturable launches
(`CapturableDetector`); `PlainDetect` calls the pipeline's ``detect(frame)`` and still gets the
pinned ring (its host→device copies read page-locked memory) and the overlap with host stages.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from liswarm.runtime.graph import GraphCache
from liswarm.runtime.streams import CopyStream, DeviceInputs

__all__ = ["CapturableDetector", "CapturedDetect", "PlainDetect", "Submitted", "is_capturable", "make_work"]


@runtime_checkable
class CapturableDetector(Protocol):
    """A detector whose per-frame device work can be captured in one CUDA graph and replayed.

    ``enqueue`` does device launches and copies only (no host read, no allocation); its inputs
    are capacity-long ``wp.array`` s on the device and ``count`` a ``wp.array(int32)`` [1] holding
    the frame's point count. ``collect`` makes the host reads after the enqueued work.
    """

    @property
    def capturable(self) -> bool:
        """Whether ``enqueue`` works for the detector's configuration."""

    def reserve(self, point_count: int) -> bool:
        """Grows every buffer to ``point_count`` points; True if any was reallocated."""

    def graph_key(self) -> Hashable:
        """What a captured graph depends on (the capacities)."""

    def enqueue(self, points, reflectivity, offset_s, count) -> None:
        """Enqueues the whole detection of one frame."""

    def collect(self, frame):
        """The detection of the last enqueued frame (a `DetectionResult`)."""


def is_capturable(detector) -> bool:
    """Whether ``detector`` follows `CapturableDetector` and can capture with its configuration."""
    return isinstance(detector, CapturableDetector) and bool(detector.capturable)


@dataclass
class Submitted:
    """A frame on its way through the device: its slot, its inputs and what is enqueued."""

    slot: object
    inputs: DeviceInputs | None = None
    upload_event: object = None
    done_event: object = None


class PlainDetect:
    """Runs the pipeline's ``detect`` on the slot's page-locked view of the frame."""

    uploads_ahead = False  # detect() does its own copies: nothing to upload early
    graphs = None

    def __init__(self, detect: Callable):
        self.detect = detect

    def upload(self, slot) -> Submitted:
        return Submitted(slot)

    def launch(self, sub: Submitted):
        pass

    def collect(self, sub: Submitted):
        return self.detect(sub.slot.view)


class CapturedDetect:
    """Uploads on a copy stream into double-buffered device inputs, replays the frame's graph.

    Frame k+1 is uploaded into the other input buffer while frame k computes; the compute stream
    waits on the upload's event and the next upload into a buffer waits on the event after the
    compute that read it, so no host sync orders the streams.

    Args:
        detector: a `CapturableDetector`.
        device: Warp device.
        cuda_graph: capture and replay (True) or launch directly (False).
        capacity: initial points of the input buffers.
        lock: the `CaptureLock` a capture holds exclusively.
    """

    uploads_ahead = True

    def __init__(self, detector: CapturableDetector, *, device: str, cuda_graph: bool = True,
                 capacity: int = 1 << 16, lock=None):
        from liswarm.device import init_warp

        self._wp = wp = init_warp()
        self.detector = detector
        self.device = device
        self.lock = lock
        self.copies = CopyStream(device=device)
        # the frame's own compute stream: replays do not queue behind (or ahead of) whatever the
        # caller's thread launches on the device's current stream meanwhile
        self.compute = wp.Stream(device) if self.copies.is_cuda else None
        self.graphs = GraphCache(device=device, enabled=cuda_graph)
        self.inputs = [DeviceInputs(capacity, device=device) for _ in range(2)]
        self._next = 0

    def upload(self, slot) -> Submitted:
        inputs = self.inputs[self._next]
        self._next ^= 1
        event = self.copies.upload(slot, inputs)
        return Submitted(slot, inputs, event)

    def launch(self, sub: Submitted):
        det, inputs = self.detector, sub.inputs
        grew = det.reserve(sub.slot.point_count)  # a reallocation changes graph_key(): recaptured below
        if self.compute is not None:
            if sub.upload_event is not None:
                self.compute.wait_event(sub.upload_event)
            if grew:  # the new buffers were zeroed on the device's current stream
                self.compute.wait_stream(self._wp.get_stream(self.device))
        key = (det.graph_key(), id(inputs), inputs.capacity)
        work = lambda: det.enqueue(inputs.points, inputs.reflectivity, inputs.offset_s, inputs.count)  # noqa: E731
        self.graphs.launch(key, work, stream=self.compute, lock=self.lock)
        if self.compute is not None:
            sub.done_event = inputs.free = self.compute.record_event()

    def collect(self, sub: Submitted):
        if sub.done_event is not None:
            self._wp.synchronize_event(sub.done_event)  # blocks this (device) thread only; releases the GIL
        return self.detector.collect(sub.slot.frame)


def make_work(pipeline, *, cuda_graph: bool = True, lock=None):
    """`CapturedDetect` of ``pipeline.detector`` when it is capturable, else `PlainDetect` of
    ``pipeline.detect``."""
    if is_capturable(pipeline.detector):
        return CapturedDetect(pipeline.detector, device=str(pipeline.device), cuda_graph=cuda_graph, lock=lock)
    return PlainDetect(pipeline.detect)
