"""LAS / LAZ point clouds via laspy (LAZ through the lazrs backend).

Intensity: LAS stores 16 bits. liswarm writes the Livox 0-255 reflectivity unchanged (as
Livox's own LAS export does); on reading, a file whose intensities fit 0-255 in its first
chunk is taken as that scale, otherwise 16-bit values are scaled by 255/65535. Every LAS point
has an intensity (0 when unknown), so LAS reflectivity is never NaN; NaN is written as 0.
With ``gps_time`` (point formats 1, 3, 5-10) points are regrouped into frames of
``frame_period_s`` by time; without it the file is one frame.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io._common import Chunk, Cloud, bad, make_frame, optional_import, split_time_field
from liswarm.io.reframe import reframe

__all__ = ["load_las", "read_las", "write_las"]

_CHUNK = 1 << 20


def _check_header(path: Path) -> None:
    """Checks the LAS header counts laspy would trust (it loops over a claimed VLR count even past
    the end of the file, which a damaged header turns into a near-endless read)."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(375)
    except OSError as err:
        raise bad(path, "", f"cannot read: {err.strerror}") from None
    if len(head) < 227 or head[:4] != b"LASF":
        raise bad(path, "byte 0", "not a LAS/LAZ file (no 'LASF' signature or header shorter than 227 bytes)")
    major, minor = head[24], head[25]
    header_size, point_offset, vlr_count = struct.unpack_from("<HII", head, 94)
    if major != 1 or minor > 4:
        raise bad(path, "byte 24", f"unsupported LAS version {major}.{minor} (readable: 1.0-1.4)")
    if not 227 <= header_size <= min(point_offset, size):
        raise bad(path, "byte 94", f"header size {header_size} outside 227..{min(point_offset, size)}")
    if point_offset > size:
        raise bad(path, "byte 96", f"offset to point data {point_offset} points past the end ({size} bytes)")
    if vlr_count * 54 > point_offset - header_size:  # a VLR header alone is 54 bytes
        raise bad(path, "byte 100", f"{vlr_count} VLRs cannot fit in the {point_offset - header_size} bytes "
                                    "before the point data")
    if minor >= 4 and len(head) >= 247:
        evlr_start, evlr_count = struct.unpack_from("<QI", head, 235)
        if evlr_count and evlr_start + evlr_count * 60 > size:  # an EVLR header is 60 bytes
            raise bad(path, "byte 235", f"{evlr_count} EVLRs from byte {evlr_start} run past the end ({size} bytes)")


def _open(path: Path):
    laspy = optional_import("laspy", "LAS/LAZ")
    _check_header(path)
    try:
        return laspy.open(str(path))
    except Exception as err:  # laspy raises LaspyException, ValueError, struct errors for bad headers
        raise bad(path, "header", f"not a readable LAS/LAZ file: {type(err).__name__}: {err}") from None


def _columns(path, points, scale_16bit: bool | None):
    xyz = np.stack([np.asarray(points.x, np.float64), np.asarray(points.y, np.float64),
                    np.asarray(points.z, np.float64)], axis=1)
    inten = np.asarray(points.intensity, np.float32)
    if scale_16bit is None:
        scale_16bit = bool(inten.size and inten.max() > 255)
    refl = inten * np.float32(255.0 / 65535.0) if scale_16bit else inten
    names = set(points.point_format.dimension_names)
    t = np.asarray(points.gps_time, np.float64) if "gps_time" in names else None
    return xyz, refl, t, scale_16bit


def _chunks(path: Path, reader) -> Iterator[tuple]:
    scale = None
    read = 0
    total = reader.header.point_count
    try:
        for pts in reader.chunk_iterator(_CHUNK):
            xyz, refl, t, scale = _columns(path, pts, scale)
            read += xyz.shape[0]
            yield xyz, refl, t
    except InputError:
        raise
    except Exception as err:
        raise bad(path, f"point {read}", f"corrupt point data: {type(err).__name__}: {err}") from None
    if read != total:
        raise bad(path, f"point {read}", f"file ends after {read} of {total} points (truncated)")


def read_las(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """Reads a LAS/LAZ file as frames (by gps_time) or as one frame (without it)."""
    path = Path(path)
    with _open(path) as reader:
        if "gps_time" not in reader.header.point_format.dimension_names:
            cloud = load_las(path)
            yield make_frame(cloud.points, cloud.reflectivity, None, time_s=0.0, index=0, source=str(path))
            return
        chunks = (Chunk(points=xyz, reflectivity=refl, time_s=t) for xyz, refl, t in _chunks(path, reader))
        yield from reframe(chunks, frame_period_s=frame_period_s, source=str(path))


def load_las(path) -> Cloud:
    """One LAS/LAZ file as one frame (for folders of per-frame files)."""
    path = Path(path)
    with _open(path) as reader:
        parts = list(_chunks(path, reader))
    xyz = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, 3))
    refl = np.concatenate([p[1] for p in parts]) if parts else np.zeros(0, np.float32)
    t = None if not parts or parts[0][2] is None else np.concatenate([p[2] for p in parts])
    if t is None:
        return Cloud(points=xyz, reflectivity=refl)
    offs, start = split_time_field(t, integer_ns=False)
    return Cloud(points=xyz, reflectivity=refl, offset_s=offs, time_s=start)


def write_las(path, frames: Iterable[Frame], *, scale_m: float = 1e-4) -> Path:
    """Writes frames as one LAS 1.4 file (point format 6: intensity, gps_time = time_s + offset_s).

    A ``.laz`` suffix writes compressed LAZ (needs lazrs). Coordinates are stored at `scale_m`
    resolution [m] around offset 0 (±214 km at the default 0.1 mm).
    """
    path = Path(path)
    laspy = optional_import("laspy", "LAS/LAZ")
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([scale_m] * 3)
    header.offsets = np.zeros(3)
    compress = path.suffix.lower() == ".laz"
    if compress:
        optional_import("lazrs", "LAZ")
    with laspy.open(str(path), mode="w", header=header, do_compress=compress) as writer:
        for frame in frames:
            if not isinstance(frame, Frame):
                raise InputError(f"write_las: expected Frame objects, got {type(frame).__name__}")
            rec = laspy.ScaleAwarePointRecord.zeros(frame.point_count, header=header)
            rec.x, rec.y, rec.z = (frame.points[:, i].astype(np.float64) for i in range(3))
            rec.intensity = np.clip(np.nan_to_num(np.round(frame.reflectivity), nan=0.0), 0, 65535).astype(np.uint16)
            rec.gps_time = frame.time_s + frame.offset_s.astype(np.float64)
            writer.write_points(rec)
    return path
