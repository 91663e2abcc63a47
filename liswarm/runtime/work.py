"""How the runtime drives a detector's device work: captured in a graph, or through ``detect``.

`CapturedDetect` needs a detector that splits a frame into capturable launches (the protocol
below); `PlainDetect` works with any ``detect(frame) -> DetectionResult`` and still gets the pinned
ring (its host→device copies read page-locked memory) and the overlap with host stages.

Capturable-detector protocol (duck-typed)::

    detector.capturable = True
    detector.reserve(point_count) -> bool      # grow every buffer; True if any was reallocated
    detector.graph_key() -> hashable           # what a captured graph depends on (capacities)
    detector.enqueue(points, reflectivity, offset_s, count)
        # device launches/copies only: no host reads, no allocation; inputs are capacity-long
        # wp.arrays on the device and ``count`` a wp.array(int32) [1] holding the point count
    detector.collect(frame) -> DetectionResult # host reads after the enqueued work (cluster rows)
"""

from __future__ import annotations

from dataclasses import dataclass

from liswarm.runtime.graph import GraphCache
from liswarm.runtime.streams import CopyStream, DeviceInputs

__all__ = ["CapturedDetect", "PlainDetect", "Submitted", "UploadedDetect", "is_capturable", "make_work"]


def is_capturable(detector) -> bool:
    return bool(getattr(detector, "capturable", False)) and all(
        callable(getattr(detector, name, None)) for name in ("reserve", "graph_key", "enqueue", "collect")
    )


@dataclass
class Submitted:
    """A frame on its way through the device: its slot, its inputs and what is enqueued."""

    slot: object
    inputs: DeviceInputs | None = None
    upload_event: object = None
    done_event: object = None
    launched: bool = False


class PlainDetect:
    """Runs ``detector.detect`` on the slot's page-locked view of the frame."""

    uploads_ahead = False  # detect() does its own copies: nothing to upload early

    def __init__(self, detector):
        self.detector = detector

    def upload(self, slot) -> Submitted:
        return Submitted(slot)

    def launch(self, sub: Submitted):
        sub.launched = True

    def collect(self, sub: Submitted):
        return self.detector.detect(sub.slot.view)


class CapturedDetect:
    """Uploads on a copy stream into double-buffered device inputs, replays the frame's graph.

    Frame k+1 is uploaded into the other input buffer while frame k computes; the compute stream
    waits on the upload's event and the next upload into a buffer waits on the event after the
    compute that read it, so no host sync orders the streams.

    Args:
        detector: an object with the capturable-detector protocol (module docstring).
        device: Warp device.
        cuda_graph: capture and replay (True) or launch directly (False).
        capacity: initial points of the input buffers.
    """

    uploads_ahead = True

    def __init__(self, detector, *, device: str, cuda_graph: bool = True, capacity: int = 1 << 16, lock=None):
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
        sub.launched = True

    def collect(self, sub: Submitted):
        done = getattr(sub, "done_event", None)
        if done is not None:
            self._wp.synchronize_event(done)  # blocks this (device) thread only; releases the GIL
        return self.detector.collect(sub.slot.frame)


class UploadedDetect:
    """Uploads on the copy stream ahead of time, then ``detector.detect_uploaded`` (plain launches).

    For a detector that cannot be captured but can start from inputs already on the device::

        detector.detect_uploaded(frame, points, reflectivity, offset_s) -> DetectionResult
            # like detect(frame), the first frame.point_count rows already on the device

    Frame k+1's copy overlaps frame k's compute; the device's current stream waits on the copy's
    event before the detector's first launch.
    """

    uploads_ahead = True

    def __init__(self, detector, *, device: str, capacity: int = 1 << 16):
        self.detector = detector
        self.device = device
        self.copies = CopyStream(device=device)
        self.inputs = [DeviceInputs(capacity, device=device) for _ in range(2)]
        self._next = 0

    def upload(self, slot) -> Submitted:
        inputs = self.inputs[self._next]
        self._next ^= 1
        return Submitted(slot, inputs, self.copies.upload(slot, inputs))

    def launch(self, sub: Submitted):
        self.copies.order_compute_after(sub.upload_event)
        sub.launched = True

    def collect(self, sub: Submitted):
        inputs = sub.inputs
        result = self.detector.detect_uploaded(sub.slot.frame, inputs.points, inputs.reflectivity, inputs.offset_s)
        inputs.free = self.copies.record_compute()
        return result


def make_work(detector, *, device: str, cuda_graph: bool = True, lock=None):
    """`CapturedDetect` when the detector has the capture protocol, `UploadedDetect` when it can
    start from device inputs, else `PlainDetect`."""
    if is_capturable(detector):
        return CapturedDetect(detector, device=device, cuda_graph=cuda_graph, lock=lock)
    if callable(getattr(detector, "detect_uploaded", None)):
        return UploadedDetect(detector, device=device)
    return PlainDetect(detector)
