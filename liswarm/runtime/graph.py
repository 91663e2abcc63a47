"""`GraphCache`: one frame's device launches captured once and replayed (`wp.ScopedCapture`).

A Warp launch costs ~17 µs of Python on the host; a captured graph replays every launch of a frame
in one call. A graph bakes in buffer addresses and launch sizes, so it is keyed by what fixes
them (the buffers' capacities and identities): when a frame outgrows the buffers they are
reallocated, the key changes and the work is captured again. Warp records graphs on the CPU device
too (replayed in C++), so the same path runs, and is tested, without a GPU.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

__all__ = ["GraphCache"]


class GraphCache:
    """Captures ``work()`` per key and replays it.

    Args:
        device: Warp device the work launches on.
        enabled: False runs ``work()`` directly every time (the plain path).
        max_graphs: graphs kept; older keys are dropped first (buffers that grew are never reused).
    """

    def __init__(self, *, device: str, enabled: bool = True, max_graphs: int = 4):
        from liswarm.device import init_warp

        self._wp = init_warp()
        self.device = device
        self.enabled = enabled
        self.max_graphs = max_graphs
        self._graphs: dict[Hashable, object] = {}
        self.captures = 0  # how many times work was captured (first use and after each growth)
        self.replays = 0

    def launch(self, key: Hashable, work: Callable[[], None], *, stream=None, lock=None):
        """Runs ``work`` (device launches and copies only, no host reads) through the graph of ``key``.

        Args:
            key: what fixes the graph (capacities, buffer identities).
            work: enqueues the frame's launches on the device's current stream.
            stream: CUDA stream to capture and replay on (None: the device's current stream).
            lock: held while ``work`` is captured or run directly: a capture records every launch
                issued on the device (CPU) or on the capturing stream (CUDA), so no other thread
                may launch while it is open.
        """
        wp = self._wp
        graph = self._graphs.get(key) if self.enabled else None
        if graph is None:
            with lock if lock is not None else _NoLock(), wp.ScopedStream(stream, sync_enter=False):
                if not self.enabled:
                    work()
                    return
                # a capture records instead of running: the first frame of a key is replayed too
                with wp.ScopedCapture(device=self.device, stream=stream) as capture:
                    work()
            graph = capture.graph
            if len(self._graphs) >= self.max_graphs:
                self._graphs.pop(next(iter(self._graphs)))
            self._graphs[key] = graph
            self.captures += 1
        wp.capture_launch(graph, stream=stream)
        self.replays += 1

    def clear(self):
        self._graphs.clear()


class _NoLock:
    def __enter__(self):
        return None

    def __exit__(self, *exc):
        return False
