"""`CopyStream`: host→device uploads on their own CUDA stream, ordered by events.

The compute stream (the device's current stream, where every stage launches) waits on an event
recorded after the upload, and the upload into a device buffer waits on an event recorded after
the last compute that read it: the GPU orders the two streams, the host never blocks. On the CPU
device there are no streams: copies are plain and synchronous and events are None.
"""

from __future__ import annotations

from liswarm.capacity import grown_capacity

__all__ = ["CopyStream", "DeviceInputs"]


class DeviceInputs:
    """Device buffers one frame is uploaded into: points, reflectivity, offsets and the count.

    Attributes:
        points: ``wp.array(vec3)`` [capacity]; reflectivity, offset_s: ``wp.array(float32)``.
        count: ``wp.array(int32)`` [1], the frame's point count on the device.
        free: event after the last device work that read these buffers (None: free now).
    """

    def __init__(self, capacity: int, *, device: str):
        from liswarm.device import init_warp

        self.device = device
        self.capacity = 0
        self.free = None
        self._wp = init_warp()
        self.reserve(max(int(capacity), 1))

    def reserve(self, count: int) -> bool:
        """Grows the buffers to ``count`` points (`liswarm.capacity.grown_capacity`); True if they were reallocated."""
        if count <= self.capacity:
            return False
        wp, dev = self._wp, self.device
        capacity = grown_capacity(count, self.capacity)
        self.capacity = capacity
        self.points = wp.zeros(capacity, dtype=wp.vec3, device=dev)
        self.reflectivity = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.offset_s = wp.zeros(capacity, dtype=wp.float32, device=dev)
        self.count = wp.zeros(1, dtype=wp.int32, device=dev)
        return True


class CopyStream:
    """Uploads ring slots into `DeviceInputs` on a dedicated stream (CUDA) or directly (CPU).

    Args:
        device: the Warp device the inputs live on.
    """

    def __init__(self, *, device: str):
        from liswarm.device import init_warp

        self._wp = wp = init_warp()
        self.device = device
        self.is_cuda = device.startswith("cuda")
        self.stream = wp.Stream(device) if self.is_cuda else None
        self.bytes_uploaded = 0

    def upload(self, slot, inputs: DeviceInputs):
        """Enqueues the copy of ``slot``'s first ``slot.point_count`` rows into ``inputs``.

        Waits (on the GPU) for ``inputs.free`` first. Returns the event recorded after the copy
        (None on the CPU, where the copy has finished on return).
        """
        wp = self._wp
        n = slot.point_count
        if n > inputs.capacity and inputs.free is not None:
            wp.synchronize_event(inputs.free)  # rare (growth): the old buffers may be freed now
        grew = inputs.reserve(n)
        if self.stream is not None:
            if grew:  # new buffers were zeroed on the device's current stream: copy after that
                self.stream.wait_stream(wp.get_stream(self.device))
            elif inputs.free is not None:
                self.stream.wait_event(inputs.free)
        stream = self.stream
        if n:
            wp.copy(inputs.points, slot.points, count=n, stream=stream)
            wp.copy(inputs.reflectivity, slot.reflectivity, count=n, stream=stream)
            wp.copy(inputs.offset_s, slot.offset_s, count=n, stream=stream)
        wp.copy(inputs.count, slot.count, stream=stream)
        self.bytes_uploaded += n * 20 + 4
        return stream.record_event() if stream is not None else None

    def order_compute_after(self, event):
        """Makes the device's current (compute) stream wait for ``event`` without blocking the host."""
        if event is not None:
            self._wp.get_stream(self.device).wait_event(event)

    def record_compute(self):
        """An event on the compute stream after everything enqueued so far (None on the CPU)."""
        if not self.is_cuda:
            return None
        return self._wp.get_stream(self.device).record_event(self._wp.Event(self.device))
