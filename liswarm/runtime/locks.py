"""`CaptureLock`: graph captures exclusive, every other use of the device shared.

While a graph is being captured, Warp records every launch issued on the device (CPU) or on the
capturing stream (CUDA, which is the device's current stream inside the capture), whichever thread
issues it. Threads that launch work of their own (the caller's host stages, a frame source that
simulates on the device) hold the lock shared; a capture holds it exclusively, so it waits for
them and they wait for it. Captures are rare (first frame, after buffers grow), so nobody waits
in steady state.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager

__all__ = ["CaptureLock"]


class CaptureLock:
    """A readers-writer lock: ``shared()`` for device users, ``exclusive()`` for a capture."""

    def __init__(self):
        self._cond = threading.Condition()
        self._readers = 0
        self._writer = False

    @contextmanager
    def shared(self):
        with self._cond:
            while self._writer:
                self._cond.wait()
            self._readers += 1
        try:
            yield
        finally:
            with self._cond:
                self._readers -= 1
                if self._readers == 0:
                    self._cond.notify_all()

    @contextmanager
    def exclusive(self):
        with self._cond:
            while self._writer:
                self._cond.wait()
            self._writer = True  # new readers wait from here on
            while self._readers:
                self._cond.wait()
        try:
            yield
        finally:
            with self._cond:
                self._writer = False
                self._cond.notify_all()

    # a capture uses it as a plain context manager
    def __enter__(self):
        self._exclusive = self.exclusive()
        return self._exclusive.__enter__()

    def __exit__(self, *exc):
        return self._exclusive.__exit__(*exc)
