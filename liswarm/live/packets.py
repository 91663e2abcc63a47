"""Livox point packets off the wire (SDK1 and SDK2), a batch of datagrams decoded at once.

Layouts (little-endian, packed; Livox-SDK ``livox_def.h`` LivoxEthPacket, Livox-SDK2
``livox_lidar_def.h`` LivoxLidarEthernetPacket):

    SDK1  18 B  version u8 (5), slot u8, id u8, rsvd u8, err_code u32, timestamp_type u8,
                data_type u8, timestamp u64; then the points of the LVX v1 data types 0-8
                (the package of an LVX v1 file is this packet behind a device-index byte)
    SDK2  36 B  version u8 (0), length u16, time_interval u16 [0.1 µs], dot_num u16, udp_cnt u16,
                frame_cnt u8, data_type u8, time_type u8, rsvd 12 B, crc32 u32, timestamp u64;
                then dot_num points of type 1 (i32 mm), 2 (i16 cm) or 3 (spherical)

A batch is a [n, SLOT] byte buffer (one datagram a row, as `recv_into` left it) with each row's
size. Every header is read through one strided structured view of the buffer; the points of each
layout through `liswarm.io.livox`'s decoders (Cartesian rows copied from strided views, spherical
ones through `_slot_points`), so a packet is read once and the file readers and this decoder give
the same float32 values. A malformed datagram is counted by its reason and skipped.
"""

from __future__ import annotations

import zlib
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from liswarm.errors import InputError
from liswarm.io.livox import (
    _cartesian_rows,
    _slot_points,
    _slot_times,
    _timestamps_s,
    _to_metres,
)
from liswarm.io.livox_layout import (
    _PKG_V1,
    _V1_IMU,
    _V1_IMU_SIZE,
    _V1_TYPES,
    _V2_TYPES,
    _PointType,
)

__all__ = ["SDK1_HEADER", "SDK2_HEADER", "SLOT", "DecodedBatch", "PacketDecoder", "sdk1_dtype", "sdk2_dtype"]

SLOT = 2048  # bytes a datagram may take in a batch buffer; one this long is too long for any Livox packet
SDK1_HEADER, SDK2_HEADER = 18, 36
SDK1_VERSION, SDK2_VERSION = 5, 0
NOMINAL_SPACING_S = 1.0 / 240_000  # Tele-15 / Avia / Horizon slot period [s], until a stream's is measured

# the SDK1 packet header is the LVX v1 package header without its leading device index
_SDK1_HEAD = np.dtype(_PKG_V1[1:])
_SDK2_HEAD = np.dtype([("version", "u1"), ("length", "<u2"), ("time_interval", "<u2"), ("dot_num", "<u2"),
                       ("udp_cnt", "<u2"), ("frame_cnt", "u1"), ("data_type", "u1"), ("time_type", "u1"),
                       ("rsvd", "u1", (12,)), ("crc32", "<u4"), ("timestamp", "<u8")])
assert _SDK1_HEAD.itemsize == SDK1_HEADER and _SDK2_HEAD.itemsize == SDK2_HEADER
_SDK2_CRC_FROM = 28  # the CRC-32 covers timestamp + point data (Livox-SDK2 protocol: "timestamp + data")
_SDK2_IMU = 0  # kLivoxLidarImuData
_SDK2_TYPES = {1: _V2_TYPES[1], 2: _V2_TYPES[2],
               3: _PointType(_V1_TYPES[3].dtype, 0, 1, True, 1e-3)}  # LivoxLidarSpherPoint = SDK1 type 3
_SDK1_SIZE = np.zeros(256, np.int64)  # packet size by data type; 0 = unknown
for _t, _p in _V1_TYPES.items():
    _SDK1_SIZE[_t] = SDK1_HEADER + _p.slots * _p.dtype.itemsize
_SDK1_SIZE[_V1_IMU] = SDK1_HEADER + _V1_IMU_SIZE
_SDK2_POINT = np.zeros(256, np.int64)
for _t, _p in _SDK2_TYPES.items():
    _SDK2_POINT[_t] = _p.dtype.itemsize

# reasons a datagram is skipped (index into REASONS; 0 = a good point packet)
REASONS = ("ok", "short", "version", "type", "length", "crc", "timestamp")
_OK, _SHORT, _VERSION, _TYPE, _LENGTH, _CRC, _TIMESTAMP = range(len(REASONS))


def sdk1_dtype(data_type: int) -> np.dtype:
    """The packed dtype of a whole SDK1 packet of `data_type` (header + points)."""
    p = _V1_TYPES[data_type]
    return np.dtype([("head", _SDK1_HEAD), ("pts", p.dtype, (p.slots,))])


def sdk2_dtype(data_type: int, dot_num: int) -> np.dtype:
    """The packed dtype of a whole SDK2 packet of `data_type` with `dot_num` points."""
    return np.dtype([("head", _SDK2_HEAD), ("pts", _SDK2_TYPES[data_type].dtype, (dot_num,))])


@dataclass
class DecodedBatch:
    """The point packets of one batch, in arrival order, and their points (packet, slot, return order).

    Attributes:
        stream: int64 [P], sender index << 16 | SDK1 slot << 8 | id (SDK2: | 0xFFFF).
        stamp: int64 [P], the raw 8-byte timestamp field (duplicate key).
        seq: int64 [P], SDK2 frame_cnt << 16 | udp_cnt; -1 for SDK1.
        time_s: float64 [P], packet time [s].
        period_s: float64 [P], time the packet's slots span (slots x point spacing) [s].
        first: int64 [P], row of the packet's first point; count: int64 [P], its rows.
        points: float32 [N, 3] [m] ((0, 0, 0) = no return, dropped when frames are made).
        reflectivity: float32 [N]; times: float64 [N], absolute time of each point [s].
    """

    stream: np.ndarray
    stamp: np.ndarray
    seq: np.ndarray
    time_s: np.ndarray
    period_s: np.ndarray
    first: np.ndarray
    count: np.ndarray
    points: np.ndarray
    reflectivity: np.ndarray
    times: np.ndarray

    @property
    def packet_count(self) -> int:
        return int(self.time_s.size)


@dataclass
class DecodeStats:
    """What the decoder saw: datagrams, point packets, IMU packets, malformed ones by reason."""

    datagrams: int = 0
    point_packets: int = 0
    imu_packets: int = 0
    rows: int = 0  # point slots decoded (no-return rows included)
    malformed: Counter = field(default_factory=Counter)
    crc: str = "not seen"  # SDK2 CRC-32: "verified", "unverified (...)", "off" or "not seen"
    last_accel_g: tuple | None = None  # the latest IMU accelerometer reading [g] (SDK1 type 6, SDK2 type 0)


class PacketDecoder:
    """Decodes batches of Livox datagrams into `DecodedBatch` es.

    Args:
        sdk: 1 or 2 forces the protocol; None tells it per datagram by the version byte
            (5 = SDK1, 0 = SDK2).
        crc: SDK2 CRC-32 check. "on" enforces it, "off" skips it; "auto" enforces it once a packet's
            CRC matches zlib's CRC-32 over its timestamp and data, and stops checking (stats.crc
            says so) if the first 32 packets with a CRC all differ: a sensor whose CRC variant
            differs from this reading of the protocol is then still received.
        point_spacing_s: SDK1 point period [s]; None measures it per stream (median packet
            interval / slots over its first intervals, as the LVX reader does; 1/240k until then).
            SDK2 packets carry theirs (time_interval / dot_num).
    """

    def __init__(self, *, sdk: int | None = None, crc: str = "auto", point_spacing_s: float | None = None):
        if sdk not in (None, 1, 2):
            raise InputError(f"sdk: must be 1, 2 or None (auto), got {sdk!r}")
        if crc not in ("auto", "on", "off"):
            raise InputError(f"crc: must be 'auto', 'on' or 'off', got {crc!r}")
        if point_spacing_s is not None and not (0 < point_spacing_s < 1e-3):
            raise InputError(f"point_spacing_s: must be in (0, 1 ms), got {point_spacing_s!r}")
        self.sdk = sdk
        self.crc_mode = crc
        self._crc_misses = 0
        self.stats = DecodeStats(crc="off" if crc == "off" else "not seen")
        self.point_spacing_s = point_spacing_s
        self._spacing: dict[int, float] = {}  # SDK1 stream -> measured point spacing [s]
        self._intervals: dict[int, list[float]] = {}  # SDK1 stream -> interval / slots samples
        self._last: dict[int, float] = {}  # SDK1 stream -> time of its latest packet [s]

    def decode(self, buf: np.ndarray, sizes: np.ndarray, senders: np.ndarray | None = None) -> DecodedBatch | None:
        """Decodes rows 0..n-1 of `buf` ([rows, SLOT] uint8) of byte sizes `sizes` [n].

        `senders` [n] int: a small index of each datagram's sender address (None: all 0). The
        result holds no view into `buf`, which may be reused at once. None when no row is a
        good point packet.
        """
        sizes = np.asarray(sizes, np.int64)
        n = sizes.size
        self.stats.datagrams += n
        if n == 0:
            return None
        if buf.ndim != 2 or buf.shape[1] != SLOT or buf.dtype != np.uint8 or buf.shape[0] < n:
            raise InputError(f"decode: buffer must be uint8 [>= {n}, {SLOT}], got {buf.dtype} {list(buf.shape)}")
        senders = np.zeros(n, np.int64) if senders is None else np.asarray(senders, np.int64)
        base = buf.reshape(-1)
        reason = np.zeros(n, np.int64)
        version = buf[:n, 0]
        is2 = np.full(n, self.sdk == 2) if self.sdk else version == SDK2_VERSION
        is1 = np.full(n, self.sdk == 1) if self.sdk else version == SDK1_VERSION
        reason[~(is1 | is2)] = _VERSION
        reason[is1 & (sizes < SDK1_HEADER)] = _SHORT
        reason[is2 & (sizes < SDK2_HEADER)] = _SHORT
        parts = []
        rows1 = np.flatnonzero(is1 & (reason == 0))
        if rows1.size:
            parts += self._sdk1(base, rows1, sizes, senders, reason)
        rows2 = np.flatnonzero(is2 & (reason == 0))
        if rows2.size:
            parts += self._sdk2(base, rows2, sizes, senders, reason)
        bad = reason[reason > 0]
        if bad.size:
            for r, c in zip(*np.unique(bad, return_counts=True)):
                self.stats.malformed[REASONS[r]] += int(c)
        if not parts:
            return None
        batch = _assemble(parts)
        self.stats.rows += batch.points.shape[0]
        return batch

    # ------------------------------------------------------------------ SDK1
    def _sdk1(self, base, rows, sizes, senders, reason) -> list[dict]:
        heads = _rows_view(base, rows, _SDK1_HEAD)
        dt = heads["data_type"].astype(np.int64)
        want = _SDK1_SIZE[dt]
        bad_type = want == 0
        bad_len = ~bad_type & (want != sizes[rows])
        reason[rows[bad_type]] = _TYPE
        reason[rows[bad_len]] = _LENGTH
        imu = ~bad_type & ~bad_len & (dt == _V1_IMU)
        self._imu(base, rows, imu, SDK1_HEADER)
        good = ~bad_type & ~bad_len & ~imu
        utc = good & (heads["timestamp_type"] == 3)
        if utc.any():  # a UTC date-hour field must be a real date (as the LVX reader demands)
            raw = heads["timestamp"][utc].view(np.uint8).reshape(-1, 8)
            ok = (raw[:, 1] >= 1) & (raw[:, 1] <= 12) & (raw[:, 2] >= 1) & (raw[:, 2] <= 31) & (raw[:, 3] <= 23)
            where = np.flatnonzero(utc)[~ok]
            reason[rows[where]] = _TIMESTAMP
            good[where] = False
        sel = np.flatnonzero(good)
        if sel.size == 0:
            return []
        rows, heads, dt = rows[sel], heads[sel], dt[sel]
        self.stats.point_packets += rows.size
        pkg_time = _timestamps_s("udp", heads, rows * SLOT)
        stream = (senders[rows] << 16) | (heads["port_id"].astype(np.int64) << 8) | heads["lidar_index"]
        parts = []
        for t in _distinct(dt):
            g = np.flatnonzero(dt == t)
            ptype = _V1_TYPES[t]
            step = self._sdk1_spacing(stream[g], pkg_time[g], ptype)
            parts.append(_group(base, rows[g], ptype, ptype.slots, SDK1_HEADER, pkg_time[g], step, stream[g],
                                heads["timestamp"][g].view(np.int64), np.full(g.size, -1, np.int64), order=rows[g]))
        return parts

    def _imu(self, base, rows, imu: np.ndarray, head: int) -> None:
        """Counts IMU packets and keeps the latest accelerometer reading (gyro xyz, acc xyz: 6 x f32)."""
        if not imu.any():
            return
        self.stats.imu_packets += int(imu.sum())
        at = int(rows[np.flatnonzero(imu)[-1]]) * SLOT + head + 12
        acc = np.frombuffer(bytes(base[at : at + 12]), "<f4")
        if np.isfinite(acc).all():
            self.stats.last_accel_g = tuple(float(v) for v in acc)

    def _sdk1_spacing(self, stream: np.ndarray, pkg_time: np.ndarray, ptype: _PointType) -> np.ndarray:
        """Point spacing [s] per packet: given, measured per stream, or nominal until measured."""
        if self.point_spacing_s is not None:
            return np.full(stream.size, self.point_spacing_s)
        out = np.empty(stream.size)
        for s in _distinct(stream):
            sel = np.flatnonzero(stream == s)
            if s not in self._spacing:
                t = pkg_time[sel]
                prev = self._last.get(s)
                dt = np.diff(t if prev is None else np.r_[prev, t])
                samples = self._intervals.setdefault(s, [])
                samples += (dt[(dt > 0) & (dt < 0.1)] / ptype.slots).tolist()
                if len(samples) >= 8:
                    self._spacing[s] = float(min(np.median(samples), 1e-3))
            self._last[s] = float(pkg_time[sel[-1]])
            out[sel] = self._spacing.get(s, NOMINAL_SPACING_S)
        return out

    # ------------------------------------------------------------------ SDK2
    def _sdk2(self, base, rows, sizes, senders, reason) -> list[dict]:
        heads = _rows_view(base, rows, _SDK2_HEAD)
        dt = heads["data_type"].astype(np.int64)
        size = sizes[rows]
        imu = dt == _SDK2_IMU
        psize = _SDK2_POINT[dt]
        bad_type = ~imu & (psize == 0)
        bad_len = ~bad_type & ~imu & ((heads["length"] != size) | (SDK2_HEADER + heads["dot_num"] * psize != size))
        bad_len |= imu & (heads["length"] != size)
        reason[rows[bad_type]] = _TYPE
        reason[rows[bad_len]] = _LENGTH
        imu_ok = imu & ~bad_len & (size >= SDK2_HEADER + _V1_IMU_SIZE)
        bad_len |= imu & ~imu_ok
        reason[rows[imu & ~imu_ok]] = _LENGTH
        self._imu(base, rows, imu_ok, SDK2_HEADER)
        good = ~bad_type & ~bad_len & ~imu
        if self.crc_mode != "off" and good.any():
            good &= self._crc_ok(base, rows, size, heads["crc32"], good, reason)
        sel = np.flatnonzero(good)
        if sel.size == 0:
            return []
        rows, heads, dt = rows[sel], heads[sel], dt[sel]
        self.stats.point_packets += rows.size
        pkg_time = heads["timestamp"].astype(np.float64) * 1e-9
        dots = heads["dot_num"].astype(np.int64)
        step = heads["time_interval"].astype(np.float64) * 1e-7 / np.maximum(dots, 1)
        stream = (senders[rows] << 16) | 0xFFFF
        seq = (heads["frame_cnt"].astype(np.int64) << 16) | heads["udp_cnt"]
        stamp = heads["timestamp"].view(np.int64)
        parts = []
        for t in _distinct(dt):
            for d in _distinct(dots[dt == t]):
                g = np.flatnonzero((dt == t) & (dots == d))
                if d == 0:
                    continue
                parts.append(_group(base, rows[g], _SDK2_TYPES[t], d, SDK2_HEADER, pkg_time[g], step[g], stream[g],
                                    stamp[g], seq[g], order=rows[g]))
        return parts

    def _crc_ok(self, base, rows, size, crc, good, reason) -> np.ndarray:
        """Which packets pass the SDK2 CRC-32 (zlib's, over bytes 28..end), by the `crc` policy."""
        ok = np.ones(rows.size, bool)
        if self.stats.crc.startswith("unverified"):
            return ok
        mv = memoryview(base)
        for i in np.flatnonzero(good).tolist():
            at = int(rows[i]) * SLOT
            ok[i] = zlib.crc32(mv[at + _SDK2_CRC_FROM : at + int(size[i])]) == int(crc[i])
        if self.crc_mode == "auto" and self.stats.crc != "verified":
            if ok[good].any():
                self.stats.crc = "verified"
                # packets before the first match in this batch were checked under the same rule
            else:
                self._crc_misses += int(good.sum())
                if self._crc_misses >= 32:
                    self.stats.crc = "unverified (32 packets' CRC-32 differ from zlib's; check skipped)"
                return np.ones(rows.size, bool)
        reason[rows[good & ~ok]] = _CRC
        return ok


def _rows_view(base: np.ndarray, rows: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The records of `dtype` at the start of buffer rows `rows` (a copy: the buffer is reused)."""
    rows_all = base.size // SLOT
    view = np.ndarray((rows_all,), dtype, buffer=base, offset=0, strides=(SLOT,))
    return view[rows]


def _distinct(a: np.ndarray) -> list[int]:
    if a.size and bool((a == a[0]).all()):
        return [int(a[0])]
    return [int(v) for v in np.unique(a)]


def _group(base, rows, ptype: _PointType, slots: int, head: int, pkg_time, step, stream, stamp, seq, order) -> dict:
    """Points of the packets at buffer `rows` sharing one layout (`slots` slots of `ptype`)."""
    if ptype.spherical:
        pk = np.dtype([("head", np.void, head), ("pts", ptype.dtype, (slots,))])
        pts = _rows_view(base, rows, pk)["pts"]
        xyz, refl = _slot_points(pts, ptype)
        xyz, refl = xyz.reshape(-1, 3), refl.reshape(-1)
    else:
        ints, refl8 = _cartesian_rows(base, rows * SLOT, ptype, slots, head, SLOT)
        xyz = np.empty(ints.shape, np.float32)
        _to_metres(ints, ptype.scale, xyz)
        refl = refl8.astype(np.float32)
    times = _slot_times(pkg_time, step, slots, ptype.returns)
    per = slots * ptype.returns
    return {"order": order, "stream": stream, "stamp": stamp, "seq": seq, "time_s": pkg_time,
            "period_s": step * slots, "count": np.full(rows.size, per, np.int64), "points": xyz,
            "reflectivity": refl, "times": times}


def _assemble(parts: list[dict]) -> DecodedBatch:
    """One batch from the layout groups, packets back in arrival order."""
    if len(parts) == 1:
        p = parts[0]
        first = np.cumsum(p["count"]) - p["count"]
        return DecodedBatch(p["stream"], p["stamp"], p["seq"], p["time_s"], p["period_s"], first, p["count"],
                            p["points"], p["reflectivity"], p["times"])
    order = np.concatenate([p["order"] for p in parts])
    rank = np.argsort(order, kind="stable")  # group order -> arrival order
    cat = {k: np.concatenate([p[k] for p in parts])[rank] for k in ("stream", "stamp", "seq", "time_s", "period_s",
                                                                     "count")}
    first_g = np.cumsum(np.concatenate([p["count"] for p in parts]))
    first_g -= np.concatenate([p["count"] for p in parts])  # each packet's first row in group order
    xyz = np.concatenate([p["points"] for p in parts])
    refl = np.concatenate([p["reflectivity"] for p in parts])
    times = np.concatenate([p["times"] for p in parts])
    count = cat["count"]
    first = np.cumsum(count) - count
    rows = np.repeat(first_g[rank] - first, count) + np.arange(int(count.sum()))
    return DecodedBatch(cat["stream"], cat["stamp"], cat["seq"], cat["time_s"], cat["period_s"], first, count,
                        xyz[rows], refl[rows], times[rows])
