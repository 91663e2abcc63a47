"""A thread that receives Livox point packets on a UDP port and turns them into frames.

The socket is bound passively to HOST:PORT (the sensor already sends there; no handshake) with a
large SO_RCVBUF, non-blocking: the thread drains every datagram waiting with `recvfrom_into`
into rows of one preallocated [batch, SLOT] buffer, decodes the batch at once
(`PacketDecoder`), orders and frames it (`Framer`), and appends finished frames to a bounded
queue. When the consumer falls behind, the queue drops its OLDEST whole frame (counted): the
socket is never left unread for the consumer's sake. An idle port (no datagram for `idle_s`)
flushes a partial frame; `duration_s` or `stop()` ends the stream, flushing the rest.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.live.framing import Framer
from liswarm.live.packets import SLOT, PacketDecoder
from liswarm.live.replay import parse_udp_url

__all__ = ["LiveStats", "UdpReceiver", "open_udp_source"]

_POLL_S = 0.02  # how long the thread waits for a datagram before it checks stop/idle/duration


@dataclass
class LiveStats:
    """What arrived and what was lost, as one snapshot.

    Attributes:
        datagrams: UDP datagrams read; packets: point packets put into frames; imu_packets: skipped.
        points: points in frames emitted ((0, 0, 0) no-return rows not counted; see empty_rows).
        lost: packets missing by the streams' counters (SDK2) or timestamps (SDK1).
        malformed: skipped datagrams by reason (short, version, type, length, crc, timestamp).
        duplicates, reordered, late: see `liswarm.live.framing.OrderStats`.
        frames: frames emitted; frames_dropped: whole frames the queue dropped (consumer behind).
        partial_flushes: frames closed early because the sensor went idle.
        rcvbuf_bytes: the SO_RCVBUF the kernel granted (Linux reports twice the request it honours).
        crc: the SDK2 CRC-32 state.
        accel_g: the latest IMU accelerometer reading (x, y, z) [g] in the sensor frame, or None:
            its direction is gravity's, for levelling the cloud when no sensor pose is given.
    """

    datagrams: int = 0
    packets: int = 0
    imu_packets: int = 0
    points: int = 0
    empty_rows: int = 0
    lost: int = 0
    malformed: dict = field(default_factory=dict)
    duplicates: int = 0
    reordered: int = 0
    late: int = 0
    frames: int = 0
    frames_dropped: int = 0
    partial_flushes: int = 0
    rcvbuf_bytes: int = 0
    crc: str = ""
    accel_g: tuple | None = None
    seconds: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


class UdpReceiver:
    """Receives on udp://HOST:PORT in its own thread; `frames` yields the frames it makes.

    Args:
        host, port: the address to bind (the port the sensor sends its point data to).
        sdk: 1 or 2 forces the protocol; None tells it by each packet's header.
        frame_rate: frames per second [Hz].
        duration_s: stop after this many seconds (None: until `stop()`).
        queue_frames: frames the queue holds before it drops the oldest.
        rcvbuf_bytes: SO_RCVBUF to ask for (the kernel caps it at net.core.rmem_max).
        batch_packets: datagrams decoded at once at most.
        reorder_s: reorder window [s] of packet time.
        idle_s: no datagram for this long flushes a partial frame (default: 2 frame periods).
        crc: SDK2 CRC-32 policy ("auto", "on", "off"; see `PacketDecoder`).
        gather_s: a batch is decoded at most this long [s] after its first datagram.
        handshake: an SDK1 sensor's IP: discover it, hand it this port and keep it streaming
            (`liswarm.live.handshake.SensorLink`; `handshake_options` go to it). None: passive.
    """

    def __init__(self, host: str, port: int, *, sdk: int | None = None, frame_rate: float = 10.0,
                 duration_s: float | None = None, queue_frames: int = 16, rcvbuf_bytes: int = 64 << 20,
                 batch_packets: int = 256, reorder_s: float = 0.01, idle_s: float | None = None,
                 crc: str = "auto", handshake: str | None = None, handshake_options: dict | None = None,
                 gather_s: float = 0.005):
        if not (frame_rate > 0 and np.isfinite(frame_rate)):
            raise InputError(f"frame_rate: must be a positive number, got {frame_rate!r}")
        if duration_s is not None and not (duration_s > 0):
            raise InputError(f"duration_s: must be > 0, got {duration_s!r}")
        if queue_frames < 1 or batch_packets < 1:
            raise InputError(f"queue_frames and batch_packets must be >= 1, got {queue_frames}, {batch_packets}")
        self.decoder = PacketDecoder(sdk=sdk, crc=crc)
        self.sdk, self.frame_rate, self.duration_s = sdk, float(frame_rate), duration_s
        self.idle_s = 2.0 / frame_rate if idle_s is None else float(idle_s)
        self.gather_s = float(gather_s)
        self._sock = _bind(host, port, rcvbuf_bytes)
        self.rcvbuf_bytes = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self.port = self._sock.getsockname()[1]  # the bound port (port 0 picks a free one)
        self.address = f"udp://{host}:{self.port}"
        self.framer = Framer(frame_period_s=1.0 / frame_rate, reorder_s=reorder_s, source=self.address)
        self.link = None
        if handshake is not None:
            from liswarm.live.handshake import SensorLink

            try:
                self.link = SensorLink(handshake, self.port, **(handshake_options or {}))
                self.link.start()
            except BaseException:
                self._sock.close()
                raise
        self._buf = np.zeros((batch_packets, SLOT), np.uint8)
        self._views = [memoryview(self._buf[i]) for i in range(batch_packets)]
        self._queue: deque[Frame] = deque()
        self._queue_max = int(queue_frames)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._done = False
        self._error: BaseException | None = None
        self._senders: dict = {}
        self._counts = {"points": 0, "empty": 0, "frames": 0, "dropped": 0}
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name=f"liswarm-udp-{self.port}", daemon=True)
        self._thread.start()

    @property
    def description(self) -> str:
        sdk = f"SDK{self.sdk}" if self.sdk else "SDK1/SDK2 by header"
        mode = "passive" if self.link is None else f"handshake with {self.link.sensor[0]}"
        return (f"{self.address} (Livox {sdk}, {mode}; {self.frame_rate:g} Hz frames; "
                f"SO_RCVBUF {self.rcvbuf_bytes} B)")

    @property
    def stats(self) -> LiveStats:
        d, o = self.decoder.stats, self.framer.order.stats
        return LiveStats(datagrams=d.datagrams, packets=o.packets, imu_packets=d.imu_packets,
                         points=self._counts["points"], empty_rows=self._counts["empty"], lost=o.lost,
                         malformed=dict(d.malformed), duplicates=o.duplicates, reordered=o.reordered, late=o.late,
                         frames=self._counts["frames"], frames_dropped=self._counts["dropped"],
                         partial_flushes=self.framer.flushes, rcvbuf_bytes=self.rcvbuf_bytes, crc=d.crc,
                         accel_g=d.last_accel_g,
                         seconds=time.monotonic() - self._t0)

    @property
    def frames(self) -> Iterator[Frame]:
        """Frames as they are made; ends after `stop()`, `duration_s`, once the queue is empty."""
        return self._consume()

    def stop(self) -> None:
        """Stops receiving (the partial frame is flushed) and closes the socket."""
        self._stop.set()

    def close(self) -> None:
        self.stop()
        self._thread.join(timeout=5.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------------ consumer side
    def _consume(self) -> Iterator[Frame]:
        while True:
            with self._cond:
                while not self._queue and not self._done:
                    self._cond.wait(0.1)
                if self._queue:
                    frame = self._queue.popleft()
                elif self._error is not None:
                    raise self._error
                else:
                    return
            yield frame

    def _put(self, frame: Frame) -> None:
        with self._cond:
            if len(self._queue) >= self._queue_max:
                self._queue.popleft()  # the consumer is behind: drop the oldest whole frame
                self._counts["dropped"] += 1
            self._queue.append(frame)
            self._cond.notify()

    # ------------------------------------------------------------------ receiver thread
    def _run(self) -> None:
        try:
            for frame in self.framer.frames(self._batches()):
                self._counts["points"] += frame.point_count
                self._counts["empty"] += frame.dropped_empty
                self._counts["frames"] += 1
                self._put(frame)
        except BaseException as err:  # noqa: BLE001 - handed to the consumer thread, which raises it
            self._error = err
        finally:
            self._sock.close()
            if self.link is not None:
                self.link.stop()
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def _batches(self):
        """Decoded batches as datagrams arrive; None marks an idle port (flush).

        A batch is decoded when the buffer is full or `gather_s` after its first datagram: a
        decode costs about a millisecond whatever its size, so at one sensor's rate a batch of a
        few ms of packets keeps the thread's load low, and under a burst batches grow to the buffer.
        """
        sock, views, buf = self._sock, self._views, self._buf
        sizes = np.zeros(len(views), np.int64)
        senders = np.zeros(len(views), np.int64)
        deadline = None if self.duration_s is None else self._t0 + self.duration_s
        last_rx, first_rx, dirty, n = time.monotonic(), 0.0, False, 0
        while not self._stop.is_set():
            got = n
            while n < len(views):
                try:
                    size, addr = sock.recvfrom_into(views[n])
                except BlockingIOError:
                    break
                sizes[n] = size
                senders[n] = self._senders.setdefault(addr, len(self._senders))
                n += 1
            now = time.monotonic()
            if deadline is not None and now >= deadline:
                break
            if n > got:
                first_rx = now if got == 0 else first_rx
                last_rx, dirty = now, True
            if n and (n == len(views) or now - first_rx >= self.gather_s):
                batch = self.decoder.decode(buf, sizes[:n], senders[:n])
                n = 0
                if batch is not None:
                    yield batch
                continue
            if not n and dirty and now - last_rx >= self.idle_s:
                dirty = False
                yield None  # the sensor stopped: flush the partial frame
            wait = self.gather_s - (now - first_rx) if n else _POLL_S
            if deadline is not None:
                wait = min(wait, deadline - now)
            select.select([sock], [], [], max(0.0, wait))
        if n:  # datagrams read before the end
            batch = self.decoder.decode(buf, sizes[:n], senders[:n])
            if batch is not None:
                yield batch


def _bind(host: str, port: int, rcvbuf_bytes: int) -> socket.socket:
    try:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf_bytes))
        sock.bind((host, int(port)))
    except OSError as err:
        raise InputError(f"udp://{host}:{port}: cannot bind: {err.strerror or err}") from None
    sock.setblocking(False)
    return sock


def open_udp_source(url: str, *, sdk: int | None = None, frame_rate: float = 10.0, duration_s: float | None = None,
                    **options) -> UdpReceiver:
    """Starts receiving Livox packets on udp://HOST:PORT (HOST 0.0.0.0 = every interface).

    Returns:
        The running `UdpReceiver`: `.frames` (iterator of Frame), `.stats` (`LiveStats`),
        `.description`, `.stop()`. Other options: see `UdpReceiver`.

    Raises:
        InputError: a malformed url, an sdk other than 1/2, or an address that cannot be bound.
    """
    host, port = parse_udp_url(url)
    return UdpReceiver(host, port, sdk=sdk, frame_rate=frame_rate, duration_s=duration_s, **options)
