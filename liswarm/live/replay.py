"""Any readable recording played as Livox SDK1 or SDK2 packets to udp://HOST:PORT.

The encoder is the decoder's inverse (`liswarm.live.packets` layouts): points in time order are
cut into packets of the data type's slot count (the last one padded with (0, 0, 0) no-return
rows, as a sensor pads), coordinates rounded to whole millimetres, reflectivity rounded and
clipped to 0-255 (NaN -> 0). A packet's timestamp is its first point's time [ns]; a point's time
on the wire is that plus its slot times the point spacing (SDK2: time_interval / dot_num, the
packet's own spacing; SDK1: the stream's), so the times come back exactly for evenly spaced
points (a sensor's, an LVX file's) and to within a packet's spread otherwise. Packets are sent
when their last point was sampled, at the recorded pace divided by `rate` (0 = at once).
"""

from __future__ import annotations

import socket
import time
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.live.packets import (
    _SDK2_CRC_FROM,
    SDK1_VERSION,
    SDK2_VERSION,
    sdk1_dtype,
    sdk2_dtype,
)

__all__ = ["PacketEncoder", "ReplayStats", "parse_udp_url", "replay", "send_packets"]

SDK2_DOTS = 96  # points of a Mid-360 / HAP packet


def parse_udp_url(url: str) -> tuple[str, int]:
    """(host, port) of "udp://HOST:PORT"; InputError naming the url otherwise."""
    text = str(url)
    if not text.startswith("udp://"):
        raise InputError(f"{text}: expected udp://HOST:PORT")
    host, sep, port = text[len("udp://"):].rpartition(":")
    if not sep or not port.isdigit() or not (0 <= int(port) <= 65535):
        raise InputError(f"{text}: expected udp://HOST:PORT with a port 0-65535")
    return (host.strip("[]") or "0.0.0.0"), int(port)


class PacketEncoder:
    """Encodes a time-ordered point stream as packets; keeps SDK2 udp_cnt/frame_cnt across calls.

    Args:
        sdk: 1 or 2.
        data_type: SDK1 Cartesian 0 (13 B x 100) or 2 (extended, 14 B x 96: Tele-15 / Avia
            default); SDK2 1 (i32 mm). Default 2 for SDK1, 1 for SDK2.
        slot, lidar_id: SDK1 header fields.

    udp_cnt counts every packet (wrapping at 65536); frame_cnt is the recording frame's index
    (mod 256).
    """

    def __init__(self, *, sdk: int = 1, data_type: int | None = None, slot: int = 1, lidar_id: int = 1):
        if sdk not in (1, 2):
            raise InputError(f"sdk: must be 1 or 2, got {sdk!r}")
        data_type = (2 if sdk == 1 else 1) if data_type is None else data_type
        if (sdk == 1 and data_type not in (0, 2)) or (sdk == 2 and data_type != 1):
            raise InputError(f"data_type: the encoder writes SDK1 types 0 and 2 and SDK2 type 1, got {data_type!r}")
        self.sdk, self.data_type, self.slot, self.lidar_id = sdk, data_type, slot, lidar_id
        self.dtype = sdk1_dtype(data_type) if sdk == 1 else sdk2_dtype(data_type, SDK2_DOTS)
        self.slots = self.dtype["pts"].shape[0]
        self.udp_cnt = 0

    def encode(self, times_s: np.ndarray, points: np.ndarray, reflectivity: np.ndarray | None = None,
               *, frame_cnt: int = 0) -> tuple[list[bytes], np.ndarray]:
        """Packets of points [N, 3] [m] at absolute times [N] [s] (sorted here, stably).

        Returns:
            (packets, send times [s]: each packet's last real point).
        """
        t = np.asarray(times_s, np.float64)
        pts = np.asarray(points, np.float64)
        if pts.shape != (t.size, 3):
            raise InputError(f"encode: points must be [{t.size}, 3], got {list(pts.shape)}")
        if t.size == 0:
            return [], np.empty(0)
        if not (np.isfinite(t).all() and np.isfinite(pts).all()):
            raise InputError("encode: points and times must be finite")
        if t.min() < 0:
            raise InputError(f"encode: negative time {t.min()} s; packet timestamps are unsigned ns")
        order = np.argsort(t, kind="stable")
        t, pts = t[order], pts[order]
        refl = np.zeros(t.size) if reflectivity is None else np.asarray(reflectivity, np.float64)[order]
        mm = np.round(pts * 1000.0)
        if np.abs(mm).max() >= 2**31:
            raise InputError("encode: a coordinate beyond ±2147 km does not fit a packet's int32 mm")
        k = self.slots
        count = -(-t.size // k)
        pk = np.zeros(count, self.dtype)
        flat = np.zeros(count * k, self.dtype["pts"].base)  # pk["pts"] is strided: fill a packed copy
        flat["x0"][: t.size], flat["y0"][: t.size], flat["z0"][: t.size] = mm[:, 0], mm[:, 1], mm[:, 2]
        flat["refl0"][: t.size] = np.clip(np.nan_to_num(np.round(refl), nan=0.0), 0, 255)
        pk["pts"] = flat.reshape(count, k)
        first = np.arange(count) * k
        last = np.minimum(first + k, t.size) - 1
        t_ns = np.round(t * 1e9).astype(np.uint64)
        head = pk["head"]
        head["timestamp"] = t_ns[first]
        if self.sdk == 1:
            head["version"], head["port_id"], head["lidar_index"] = SDK1_VERSION, self.slot, self.lidar_id
            head["data_type"] = self.data_type
        else:
            n_real = last - first + 1
            span_ns = (t_ns[last] - t_ns[first]).astype(np.float64)
            step_ns = np.where(n_real > 1, span_ns / np.maximum(n_real - 1, 1), 0.0)
            head["version"], head["length"], head["dot_num"] = SDK2_VERSION, self.dtype.itemsize, k
            head["time_interval"] = np.clip(np.round(step_ns * k / 100.0), 0, 65535)
            head["udp_cnt"] = (self.udp_cnt + np.arange(count)) % 65536
            head["frame_cnt"] = frame_cnt % 256
            head["data_type"] = self.data_type
            raw = pk.view(np.uint8).reshape(count, self.dtype.itemsize)
            head["crc32"] = [zlib.crc32(raw[i, _SDK2_CRC_FROM:]) for i in range(count)]
        self.udp_cnt = (self.udp_cnt + count) % 65536
        blob = pk.tobytes()
        size = self.dtype.itemsize
        return [blob[i * size : (i + 1) * size] for i in range(count)], t[last]


@dataclass
class ReplayStats:
    """What a replay sent: packets, points, frames, seconds of wall time."""

    packets: int = 0
    points: int = 0
    frames: int = 0
    seconds: float = 0.0


def send_packets(packets: Iterable[tuple[bytes, float]], url: str, *, rate: float = 1.0,
                 stop=None) -> ReplayStats:
    """Sends (packet, send time [s]) pairs to udp://HOST:PORT at the recorded pace / `rate` (0: at once).

    `stop`: optional threading.Event that ends the replay early.
    """
    if not (rate >= 0 and np.isfinite(rate)):
        raise InputError(f"rate: must be a finite number >= 0, got {rate!r}")
    addr = parse_udp_url(url)
    stats = ReplayStats()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wall0 = time.perf_counter()
    t0 = None
    try:
        for data, t_send in packets:
            if stop is not None and stop.is_set():
                break
            if rate > 0:
                t0 = t_send if t0 is None else t0
                ahead = (t_send - t0) / rate - (time.perf_counter() - wall0)
                if ahead > 0.001:  # sleep only when worth it; otherwise send in a burst
                    time.sleep(ahead)
            sock.sendto(data, addr)
            stats.packets += 1
    except OSError as err:
        raise InputError(f"{url}: cannot send: {err.strerror or err}") from None
    finally:
        sock.close()
    stats.seconds = time.perf_counter() - wall0
    return stats


def frame_packets(frames: Iterable[Frame], encoder: PacketEncoder,
                  counter: ReplayStats) -> Iterator[tuple[bytes, float]]:
    """(packet, send time) of every frame's points in turn; frames must come in time order."""
    for frame in frames:
        t = frame.time_s + frame.offset_s.astype(np.float64)
        packets, send = encoder.encode(t, frame.points, frame.reflectivity, frame_cnt=frame.index)
        counter.frames += 1
        counter.points += frame.point_count
        yield from zip(packets, send.tolist())


def replay(path, url: str, *, sdk: int = 1, rate: float = 1.0, data_type: int | None = None, stop=None,
           **read_kwargs) -> ReplayStats:
    """Plays a recording (anything `liswarm.io.read_frames` reads) as packets to udp://HOST:PORT.

    Args:
        path: the recording.
        url: "udp://HOST:PORT" to send to.
        sdk: 1 (SDK1 packets, data type 2 by default) or 2 (SDK2, data type 1).
        rate: pace multiplier (2 = twice as fast); 0 sends as fast as possible.
        data_type: see `PacketEncoder`.
        stop: optional threading.Event that ends the replay early.
        read_kwargs: passed to `read_frames` (e.g. frame_period_s).

    Returns:
        ReplayStats (packets, points, frames, seconds).
    """
    from liswarm.io import read_frames

    encoder = PacketEncoder(sdk=sdk, data_type=data_type)
    parse_udp_url(url)
    counted = ReplayStats()
    sent = send_packets(frame_packets(read_frames(path, **read_kwargs), encoder, counted), url, rate=rate, stop=stop)
    sent.points, sent.frames = counted.points, counted.frames
    return sent
