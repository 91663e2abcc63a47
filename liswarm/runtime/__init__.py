"""Real-time streamed runtime (paper §4): pinned ring, copy stream, CUDA graphs, overlapped stages.

    from liswarm.runtime import StreamedRunner

    runner = StreamedRunner(SwarmPipeline(config, device="cuda:0"), ring_size=2)
    for result in runner.run(frames):   # same results as pipeline.step(frame), in frame order
        ...

Pieces: `PinnedRing` (page-locked host slots), `FrameFeeder` (the source thread), `CopyStream`
(uploads on their own stream, ordered by events), `GraphCache` (capture once, replay per frame).
"""

from liswarm.runtime.graph import GraphCache
from liswarm.runtime.locks import CaptureLock
from liswarm.runtime.ring import HostSlot, PinnedRing
from liswarm.runtime.streamed import RuntimeStats, StreamedRunner
from liswarm.runtime.feeder import FrameFeeder
from liswarm.runtime.streams import CopyStream, DeviceInputs
from liswarm.runtime.work import CapturedDetect, PlainDetect, UploadedDetect, is_capturable

__all__ = [
    "CaptureLock",
    "CapturedDetect",
    "CopyStream",
    "DeviceInputs",
    "FrameFeeder",
    "GraphCache",
    "HostSlot",
    "PinnedRing",
    "PlainDetect",
    "RuntimeStats",
    "StreamedRunner",
    "UploadedDetect",
    "is_capturable",
]
