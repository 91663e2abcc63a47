"""`PinnedRing`: a ring of host staging buffers (page-locked on CUDA machines) that frames land in.

Host→device copies are asynchronous (DMA, no staging by the driver) only from page-locked memory,
so the frame source writes every frame into one of these slots first. Slots are allocated once and
grown geometrically when a frame is larger; a slot stays busy until the device has consumed it and
nothing downstream still reads it, then goes back to the free list.
"""

from __future__ import annotations

import queue
import threading

import numpy as np

from liswarm.capacity import grown_capacity
from liswarm.errors import InputError
from liswarm.frame import Frame

__all__ = ["HostSlot", "PinnedRing"]


class HostSlot:
    """One staging buffer: points, reflectivity and offsets of up to ``capacity`` points.

    Attributes:
        index: position in the ring.
        capacity: points the buffers hold.
        points, reflectivity, offset_s: ``wp.array`` on the host (vec3 / float32), capacity-long.
        count: ``wp.array(int32)`` [1] host copy of the point count (uploaded with the points, so
            device work can read the count without a host→device round trip).
        frame: the caller's frame last written here (metadata: index, time, truth).
        view: a `Frame` whose arrays are views of this slot's buffers (same values as ``frame``).
    """

    def __init__(self, index: int, capacity: int, *, pinned: bool):
        from liswarm.device import init_warp

        self.index = index
        self.pinned = pinned
        self.capacity = 0
        self.frame: Frame | None = None
        self.view: Frame | None = None
        self.point_count = 0
        self._wp = init_warp()
        self._allocate(max(int(capacity), 1))

    def _allocate(self, capacity: int):
        wp = self._wp
        host = dict(device="cpu", pinned=self.pinned)
        self.capacity = capacity
        self.points = wp.empty(capacity, dtype=wp.vec3, **host)
        self.reflectivity = wp.empty(capacity, dtype=wp.float32, **host)
        self.offset_s = wp.empty(capacity, dtype=wp.float32, **host)
        self.count = wp.zeros(1, dtype=wp.int32, **host)
        # numpy views share the page-locked memory: filling them fills what the DMA reads
        self._points_np = self.points.numpy().reshape(capacity, 3)
        self._refl_np = self.reflectivity.numpy()
        self._offset_np = self.offset_s.numpy()
        self._count_np = self.count.numpy()

    def fill(self, frame: Frame) -> bool:
        """Copies ``frame`` into the slot (growing it by `grown_capacity`); True if it grew."""
        if not isinstance(frame, Frame):
            raise InputError(f"frame source: expected liswarm.Frame items, got {type(frame).__name__}")
        n = frame.point_count
        grew = n > self.capacity
        if grew:
            self._allocate(grown_capacity(n, self.capacity))
        np.copyto(self._points_np[:n], frame.points)
        np.copyto(self._refl_np[:n], frame.reflectivity)
        np.copyto(self._offset_np[:n], frame.offset_s)
        self._count_np[0] = n
        self.point_count = n
        self.frame = frame
        # the frame's checks already ran on the same values: build the view without re-running them
        view = object.__new__(Frame)
        view.__dict__.update(frame.__dict__)
        view.points, view.reflectivity, view.offset_s = self._points_np[:n], self._refl_np[:n], self._offset_np[:n]
        self.view = view
        return grew

    def holds(self, array) -> bool:
        """Whether a numpy array shares memory with this slot (then the slot must stay busy)."""
        if not isinstance(array, np.ndarray):
            return False
        return any(np.shares_memory(array, own) for own in (self._points_np, self._refl_np, self._offset_np))


class PinnedRing:
    """A fixed number of `HostSlot` s handed out and returned in any order.

    Args:
        size: slots (>= 2: one being filled while another is uploaded or computed).
        capacity: points per slot before it grows.
        pinned: page-locked memory (default: when a CUDA device is present).
    """

    def __init__(self, size: int = 2, *, capacity: int = 1 << 16, pinned: bool | None = None):
        if isinstance(size, bool) or not isinstance(size, int) or size < 2:
            raise InputError(f"runtime.ring_size: must be an integer >= 2, got {size!r}")
        if pinned is None:
            from liswarm.device import init_warp

            pinned = init_warp().is_cuda_available()
        self.size = size
        self.pinned = bool(pinned)
        self.slots = [HostSlot(i, capacity, pinned=self.pinned) for i in range(size)]
        self._free: queue.Queue[HostSlot] = queue.Queue()
        for slot in self.slots:
            self._free.put(slot)
        self._lock = threading.Lock()
        self._busy: set[int] = set()

    def acquire(self, *, timeout: float | None = None) -> HostSlot:
        """A free slot; waits up to ``timeout`` seconds. Raises `queue.Empty` on timeout."""
        slot = self._free.get(timeout=timeout)
        with self._lock:
            self._busy.add(slot.index)
        return slot

    def release(self, slot: HostSlot):
        """Returns ``slot`` to the free list (once; a second release is an error)."""
        with self._lock:
            if slot.index not in self._busy:
                raise RuntimeError(f"PinnedRing: slot {slot.index} released twice")
            self._busy.discard(slot.index)
        slot.frame = slot.view = None
        self._free.put(slot)

    def reset(self):
        """Marks every slot free (only once no thread uses the ring any more)."""
        with self._lock:
            self._busy.clear()
            self._free = queue.Queue()
            for slot in self.slots:
                slot.frame = slot.view = None
                self._free.put(slot)

    @property
    def free_count(self) -> int:
        return self._free.qsize()
