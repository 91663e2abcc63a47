"""Livox LVX (v1.1) and LVX2 (v2.0) layouts: headers, device info, point types, the package walk.

Layouts: Livox SDK ``sdk_core/include/livox_def.h`` (LVX v1 structs, point data types 0-8) and
"LVX2 Specifications" v1.0 (2023). All little-endian and packed:

    public header   24 B  char[16] "livox_tech", u8[4] version, u32 magic 0xAC0EA767
    private header   5 B  u32 frame_duration [ms], u8 device_count
    device info     59 B (v1) / 63 B (v2) each; extrinsics roll, pitch, yaw [deg], x, y, z [m]
    frame           24 B  header u64 current_offset, u64 next_offset, u64 frame_index; packages
    package         19 B (v1) / 27 B (v2) header, then its points
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from liswarm.io._common import bad

__all__ = ["DeviceInfo", "LivoxHeader", "read_livox_header"]

MAGIC = 0xAC0EA767
SIGNATURE = b"livox_tech"
_BATCH_POINTS = 1 << 21  # decode this many points at once: amortises NumPy call overhead

# device info blocks
_DEV_V1 = np.dtype([("lidar_code", "S16"), ("hub_code", "S16"), ("device_index", "u1"), ("device_type", "u1"),
                    ("extrinsic_enable", "u1"), ("rpy", "<f4", (3,)), ("xyz", "<f4", (3,))])
_DEV_V2 = np.dtype([("lidar_code", "S16"), ("hub_code", "S16"), ("lidar_id", "<u4"), ("lidar_type", "u1"),
                    ("device_type", "u1"), ("extrinsic_enable", "u1"), ("rpy", "<f4", (3,)), ("xyz", "<f4", (3,))])
# package headers
_PKG_V1 = [("device_index", "u1"), ("version", "u1"), ("port_id", "u1"), ("lidar_index", "u1"), ("rsvd", "u1"),
           ("status_code", "<u4"), ("timestamp_type", "u1"), ("data_type", "u1"), ("timestamp", "<u8")]
_PKG_V2 = [("version", "u1"), ("lidar_id", "<u4"), ("lidar_type", "u1"), ("timestamp_type", "u1"),
           ("timestamp", "<u8"), ("udp_counter", "<u2"), ("data_type", "u1"), ("length", "<u4"),
           ("frame_counter", "u1"), ("reserved", "u1", (4,))]
_PKG_V1_SIZE, _PKG_V2_SIZE = 19, 27
assert np.dtype(_PKG_V1).itemsize == _PKG_V1_SIZE and np.dtype(_PKG_V2).itemsize == _PKG_V2_SIZE


def _ret(i: int, spherical: bool) -> list:
    if spherical:
        return [(f"depth{i}", "<u4"), (f"refl{i}", "u1"), (f"tag{i}", "u1")]
    return [(f"x{i}", "<i4"), (f"y{i}", "<i4"), (f"z{i}", "<i4"), (f"refl{i}", "u1"), (f"tag{i}", "u1")]


@dataclass(frozen=True)
class _PointType:
    dtype: np.dtype  # one slot (all returns of one beam)
    slots: int  # slots per package (v1: fixed by type; v2: length / size)
    returns: int
    spherical: bool
    scale: float  # coordinate unit [m]


# v1 data types (livox_def.h: LivoxRawPoint, LivoxSpherPoint, LivoxExtend*, LivoxDual*, LivoxTriple*)
_V1_TYPES = {
    0: _PointType(np.dtype([("x0", "<i4"), ("y0", "<i4"), ("z0", "<i4"), ("refl0", "u1")]), 100, 1, False, 1e-3),
    1: _PointType(np.dtype([("depth0", "<u4"), ("theta", "<u2"), ("phi", "<u2"), ("refl0", "u1")]), 100, 1, True, 1e-3),
    2: _PointType(np.dtype(_ret(0, False)), 96, 1, False, 1e-3),
    3: _PointType(np.dtype([("depth0", "<u4"), ("theta", "<u2"), ("phi", "<u2"), ("refl0", "u1"), ("tag0", "u1")]),
                  96, 1, True, 1e-3),
    4: _PointType(np.dtype(_ret(0, False) + _ret(1, False)), 48, 2, False, 1e-3),
    5: _PointType(np.dtype([("theta", "<u2"), ("phi", "<u2")] + _ret(0, True) + _ret(1, True)), 48, 2, True, 1e-3),
    7: _PointType(np.dtype(_ret(0, False) + _ret(1, False) + _ret(2, False)), 30, 3, False, 1e-3),
    8: _PointType(np.dtype([("theta", "<u2"), ("phi", "<u2")] + _ret(0, True) + _ret(1, True) + _ret(2, True)),
                  30, 3, True, 1e-3),
}
_V1_IMU = 6
_V1_IMU_SIZE = 24  # LivoxImuPoint: 6 x f32, one per package; skipped
_V1_SIZES = [0] * 256  # package byte size by data type; 0 = unknown type
for _t, _p in _V1_TYPES.items():
    _V1_SIZES[_t] = _PKG_V1_SIZE + _p.slots * _p.dtype.itemsize
_V1_SIZES[_V1_IMU] = _PKG_V1_SIZE + _V1_IMU_SIZE
_V1_SLOTS = np.array([_V1_TYPES[t].slots if t in _V1_TYPES else 0 for t in range(256)], np.int64)
_V1_RETURNS = np.array([_V1_TYPES[t].returns if t in _V1_TYPES else 0 for t in range(256)], np.int64)
# LVX2: type 1 = i32 mm xyz, refl, tag (14 B); type 2 = i16 cm xyz, refl, tag (8 B)
_V2_TYPES = {
    1: _PointType(np.dtype(_ret(0, False)), 0, 1, False, 1e-3),
    2: _PointType(np.dtype([("x0", "<i2"), ("y0", "<i2"), ("z0", "<i2"), ("refl0", "u1"), ("tag0", "u1")]),
                  0, 1, False, 1e-2),
}
assert [p.dtype.itemsize for p in _V1_TYPES.values()] == [13, 9, 14, 10, 28, 16, 42, 22]
assert [p.dtype.itemsize for p in _V2_TYPES.values()] == [14, 8]


@dataclass(frozen=True)
class DeviceInfo:
    """One device info block. Angles [deg], translation [m]."""

    lidar_code: str
    hub_code: str
    device_id: int  # v1: device_index; v2: lidar_id
    device_type: int
    extrinsic_enable: bool
    rpy_deg: tuple[float, float, float]
    xyz_m: tuple[float, float, float]

    def rotation(self) -> np.ndarray:
        """Livox's R = Rz(yaw)·Ry(pitch)·Rx(roll) (livox_ros_driver EulerAnglesToRotationMatrix)."""
        r, p, y = np.radians(np.asarray(self.rpy_deg, np.float64))
        cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
        return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                         [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                         [-sp, sr * cp, cr * cp]])


@dataclass(frozen=True)
class LivoxHeader:
    """The headers of an LVX/LVX2 file."""

    version: tuple[int, int, int, int]
    frame_duration_ms: int
    devices: tuple[DeviceInfo, ...]
    data_offset: int  # byte offset of the first frame header

    @property
    def major(self) -> int:
        return self.version[0]


def _open(path: Path):
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            return (mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""), size
    except OSError as err:
        raise bad(path, "", f"cannot read: {err.strerror}") from None


def _parse_header(path: Path, buf, size: int) -> LivoxHeader:
    if size < 24:
        raise bad(path, "byte 0", f"truncated public header: file has {size} bytes, header needs 24")
    if bytes(buf[:10]) != SIGNATURE:
        raise bad(path, "byte 0", f"wrong signature {bytes(buf[:16]).rstrip(bytes(1))!r}, expected b'livox_tech'")
    version = tuple(buf[16:20])
    (magic,) = struct.unpack_from("<I", buf, 20)
    if magic != MAGIC:
        raise bad(path, "byte 20", f"wrong magic code 0x{magic:08X}, expected 0x{MAGIC:08X}")
    if version[:2] == (1, 0):
        raise bad(path, "byte 16", "LVX version 1.0.x (Livox Viewer 0.x / Mid-100 'V0' layout) is not supported; "
                                   "re-save it with Livox Viewer 1")
    if version[0] not in (1, 2):
        shown = ".".join(map(str, version))
        raise bad(path, "byte 16", f"unsupported LVX version {shown} (readable: 1.1.x.x, 2.x.x.x)")
    if size < 29:
        raise bad(path, "byte 24", f"truncated private header: file ends at byte {size}, header needs 5 bytes")
    duration, count = struct.unpack_from("<IB", buf, 24)
    dev_dtype = _DEV_V1 if version[0] == 1 else _DEV_V2
    end = 29 + count * dev_dtype.itemsize
    if end > size:
        raise bad(path, "byte 29", f"truncated device info: {count} devices need {count * dev_dtype.itemsize} bytes, "
                                   f"{size - 29} follow")
    table = np.frombuffer(buf, dtype=dev_dtype, count=count, offset=29) if count else np.empty(0, dev_dtype)
    devices = []
    for i, d in enumerate(table):
        at = 29 + i * dev_dtype.itemsize
        ext = np.concatenate([d["rpy"], d["xyz"]])
        if d["extrinsic_enable"] and not np.isfinite(ext).all():
            field_at = at + dev_dtype.fields["rpy"][1]
            raise bad(path, f"byte {field_at}", f"device {i}: non-finite extrinsics {ext.tolist()}")
        devices.append(DeviceInfo(
            lidar_code=d["lidar_code"].decode("latin-1"),
            hub_code=d["hub_code"].decode("latin-1"),
            device_id=int(d["device_index"] if version[0] == 1 else d["lidar_id"]),
            device_type=int(d["device_type"]),
            extrinsic_enable=bool(d["extrinsic_enable"]),
            rpy_deg=tuple(float(v) for v in d["rpy"]),
            xyz_m=tuple(float(v) for v in d["xyz"]),
        ))
    return LivoxHeader(version=version, frame_duration_ms=int(duration), devices=tuple(devices), data_offset=end)


def read_livox_header(path) -> LivoxHeader:
    """The public/private headers and device info of an LVX or LVX2 file.

    Raises:
        InputError: a wrong signature, magic or version, or a truncated header (with its byte offset).
    """
    path = Path(path)
    buf, size = _open(path)
    return _parse_header(path, buf, size)


def _package_size(path, buf, p: int, end: int, major: int) -> int:
    """Checks the package header at byte `p` of a frame ending at `end`; returns the package size."""
    if major == 1:
        if p + _PKG_V1_SIZE > end:
            raise bad(path, f"byte {p}", f"package header runs past the frame end at byte {end}")
        dt = buf[p + 10]
        n = _V1_SIZES[dt]
        if not n:
            raise bad(path, f"byte {p + 10}", f"unknown point data type {dt} (valid: 0-8)")
        if p + n > end:
            raise bad(path, f"byte {p}", f"package of data type {dt} ({n} bytes) runs past the frame end at byte {end}")
        return n
    if p + _PKG_V2_SIZE > end:
        raise bad(path, f"byte {p}", f"package header runs past the frame end at byte {end}")
    dt, length = _V2_TAIL.unpack_from(buf, p + 17)
    if dt != 1 and dt != 2:
        raise bad(path, f"byte {p + 17}", f"unknown point data type {dt} (valid: 1, 2)")
    psize = 14 if dt == 1 else 8
    if length % psize:
        raise bad(path, f"byte {p + 18}",
                  f"length {length} is not a multiple of the {psize}-byte point of data type {dt}")
    if p + _PKG_V2_SIZE + length > end:
        raise bad(path, f"byte {p + 18}", f"package length {length} runs past the frame end at byte {end}")
    return _PKG_V2_SIZE + length


_V2_TAIL = struct.Struct("<BI")  # data_type, length at byte 17 of an LVX2 package header


def _frame_packages(path, buf, base: np.ndarray, start: int, end: int, major: int) -> list[np.ndarray]:
    """Offsets of the packages of one frame, run by run.

    A frame is mostly runs of identical packages (96 points of one data type). The header at
    a run's start is checked in full; the headers that follow at the same stride are compared
    with it in one strided view, and the run ends at the first that differs (an IMU package,
    an odd length), where checking starts again. Each run's packages are therefore exactly those
    a header-by-header walk would find.
    """
    out = []
    p = start
    tail = 10 if major == 1 else 17  # where data_type (v1) or data_type + length (v2) sit
    width = 1 if major == 1 else 5
    while p < end:
        stride = _package_size(path, buf, p, end, major)
        k = (end - p) // stride
        if k > 1:
            # the key bytes of each package as one opaque item (np.ndarray: ~10x less overhead than as_strided)
            keys = np.ndarray((k,), np.dtype((np.void, width)), buffer=base, offset=p + tail, strides=(stride,))
            same = keys == keys[0]
            m = k if same.all() else int(np.argmin(same))
        else:
            m = 1
        out.append(p + stride * np.arange(m, dtype=np.int64))
        p += m * stride
    return out


def _batch_packages(path, buf, base: np.ndarray, starts: list[int], ends: list[int], major: int) -> np.ndarray:
    """Offsets of the packages of several frames (first package byte, end byte each), file order.

    The first package is checked in full; every frame that is a whole number of packages of its
    size whose key bytes (data type, and length in v2) all equal its own is then taken at once,
    with one gather of those bytes: that is what the header-by-header walk would find there. Any
    other frame is walked run by run (`_frame_packages`), in file order, so the first bad package
    raises as it would in a plain walk.
    """
    lo, hi = np.asarray(starts, np.int64), np.asarray(ends, np.int64)
    filled = np.flatnonzero(hi > lo)
    if filled.size == 0:
        return np.empty(0, np.int64)
    f0 = int(filled[0])
    stride = _package_size(path, buf, starts[f0], ends[f0], major)
    tail, width = (10, 1) if major == 1 else (17, 5)  # data_type (v1) or data_type + length (v2)
    count = (hi - lo) // stride
    whole = count * stride == hi - lo
    # the key bytes as the low bytes of an unaligned u64 at each package (inside its header)
    words = np.ndarray((base.size - 7,), "<u8", buffer=base, strides=(1,))
    mask = np.uint64((1 << 8 * width) - 1)
    key = words[starts[f0] + tail] & mask
    for _ in range(2):
        k = np.where(whole, count, 0)
        first = np.cumsum(k) - k  # index of each frame's first package among the candidates
        offs = np.repeat(lo - stride * first, k) + stride * np.arange(int(k.sum()), dtype=np.int64)
        keys = words[offs + tail]
        keys &= mask
        odd = np.flatnonzero(keys != key)
        if odd.size == 0:
            break
        # a frame with another package kind (IMU, another length) is walked instead
        whole[np.unique(np.searchsorted(first, odd, side="right") - 1)] = False
    if whole.all():
        return offs
    out, at = [], 0
    for f in np.flatnonzero(~whole).tolist():
        out.append(offs[at : first[f]])  # the frames taken before f (f itself has none)
        out.extend(_frame_packages(path, buf, base, starts[f], ends[f], major))
        at = int(first[f])
    out.append(offs[at:])
    return np.concatenate(out)


def _frames(path, buf, size: int, header: LivoxHeader) -> Iterator[np.ndarray]:
    """Yields batches of package offsets, frame by frame, checking every frame header.

    The frame headers of a batch are read first (a few Python comparisons each), then its
    packages at once (`_batch_packages`); a bad frame header is raised after the packages of the
    frames before it, so errors come in file order as in a plain walk.
    """
    base = np.frombuffer(buf, np.uint8, size)
    frame_at = header.data_offset
    batch_bytes = _BATCH_POINTS * 14
    unpack = struct.Struct("<QQ").unpack_from
    while frame_at < size:
        starts, ends, error = [], [], None
        batch_end = frame_at + batch_bytes
        while frame_at < size and frame_at < batch_end:
            if frame_at + 24 > size:
                error = bad(path, f"byte {frame_at}", f"truncated frame header: file ends at byte {size}")
                break
            current, nxt = unpack(buf, frame_at)
            if current != frame_at:
                error = bad(path, f"byte {frame_at}",
                            f"frame header says current_offset {current}, expected {frame_at}")
                break
            if nxt > size:
                error = bad(path, f"byte {frame_at + 8}",
                            f"next_offset {nxt} points past the end of the file ({size} bytes)")
                break
            if nxt < frame_at + 24:
                error = bad(path, f"byte {frame_at + 8}", f"next_offset {nxt} is before the end of this frame header")
                break
            starts.append(frame_at + 24)
            ends.append(nxt)
            frame_at = nxt
        offs = _batch_packages(path, buf, base, starts, ends, header.major)
        if error is not None:
            raise error
        if offs.size:
            yield offs
