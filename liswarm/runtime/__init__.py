"""Real-time streamed runtime (paper §4): pinned ring, copy stream, CUDA graphs, overlapped stages.

    from liswarm.pipeline import SwarmPipeline

    pipeline = SwarmPipeline(config, device="cuda:0")
    for result in pipeline.run(frames, streamed=True):   # a StreamedRunner; same results as step()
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
from liswarm.runtime.work import CapturableDetector, CapturedDetect, PlainDetect, is_capturable

__all__ = [
    "CapturableDetector",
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
    "is_capturable",
]
