"""Writes frames as a Livox LVX2 file (the format of Livox Viewer 2, Mid-360 and HAP)."""

from __future__ import annotations

import struct
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame

__all__ = ["write_lvx2"]

_POINT = np.dtype([("x", "<i4"), ("y", "<i4"), ("z", "<i4"), ("refl", "u1"), ("tag", "u1")])  # data type 1
_PACKAGE_POINTS = 96  # as Mid-360 and HAP packages
_FRAME_S = 0.05  # LVX2 frames are 50 ms (the spec fixes the field at 50)


def _device_info(lidar_id: int, device_type: int) -> bytes:
    return struct.pack("<16s16sIBBB6f", b"LISWARMSIM000001", b"", lidar_id, 0, device_type, 0, 0, 0, 0, 0, 0, 0)


def write_lvx2(path, frames: Iterable[Frame], *, lidar_id: int = 0xC0A8_0164, device_type: int = 9) -> Path:
    """Writes frames as an LVX2 v2.0.0.0 file: one device, data type 1 (mm), 96-point packages.

    Points are sorted by time and cut into 50 ms LVX2 frames by absolute time; each package's
    timestamp is its first point's time [ns] (timestamp type 0); the last package of a 50 ms frame
    is padded to 96 points with (0, 0, 0) rows, as the sensor pads beams with no return (readers
    drop and count them). Reflectivity is rounded and
    clipped to 0-255 (NaN → 0). Coordinates are rounded to whole millimetres.

    Args:
        path: output file.
        frames: frames in time order.
        lidar_id: the LiDAR id of the device info and packages (Livox files use the IP as u32).
        device_type: 9 = Mid-360, 10 = HAP.

    Returns:
        The path written.
    """
    path = Path(path)
    with open(path, "wb") as f:
        f.write(b"livox_tech".ljust(16, b"\0") + bytes([2, 0, 0, 0]) + struct.pack("<I", 0xAC0EA767))
        f.write(struct.pack("<IB", 50, 1))
        f.write(_device_info(lidar_id, device_type))
        frame_index = 0
        pending: list[tuple[np.ndarray, np.ndarray]] = []  # (times ns, points) not yet written
        for frame in frames:
            if not isinstance(frame, Frame):
                raise InputError(f"write_lvx2: expected Frame objects, got {type(frame).__name__}")
            t_ns = np.round((frame.time_s + frame.offset_s.astype(np.float64)) * 1e9).astype(np.int64)
            if t_ns.size and t_ns.min() < 0:
                raise InputError(f"write_lvx2: frame {frame.index} has negative times; LVX2 timestamps are unsigned")
            rec = np.zeros(frame.point_count, _POINT)
            mm = np.round(frame.points.astype(np.float64) * 1000.0)
            rec["x"], rec["y"], rec["z"] = mm[:, 0], mm[:, 1], mm[:, 2]
            rec["refl"] = np.clip(np.nan_to_num(np.round(frame.reflectivity), nan=0.0), 0, 255)
            pending.append((t_ns, rec))
            t_all = np.concatenate([p[0] for p in pending])
            r_all = np.concatenate([p[1] for p in pending])
            order = np.argsort(t_all, kind="stable")
            t_all, r_all = t_all[order], r_all[order]
            bins = t_all // int(_FRAME_S * 1e9)
            # write every complete 50 ms bin (all but the last, which the next frame may extend)
            if bins.size:
                last = bins[-1]
                done = bins < last
                frame_index = _write_bins(f, t_all[done], r_all[done], bins[done], frame_index, lidar_id)
                pending = [(t_all[~done], r_all[~done])]
        if pending:
            t_all = np.concatenate([p[0] for p in pending])
            r_all = np.concatenate([p[1] for p in pending])
            _write_bins(f, t_all, r_all, t_all // int(_FRAME_S * 1e9), frame_index, lidar_id)
    return path


def _write_bins(f, t_ns: np.ndarray, rec: np.ndarray, bins: np.ndarray, frame_index: int, lidar_id: int) -> int:
    if not t_ns.size:
        return frame_index
    starts = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
    ends = np.r_[starts[1:], bins.size]
    for a, b in zip(starts, ends):
        body = bytearray()
        for p in range(a, b, _PACKAGE_POINTS):
            q = min(p + _PACKAGE_POINTS, b)
            data = rec[p:q].tobytes()
            if q - p < _PACKAGE_POINTS:  # pad as the sensor does: (0, 0, 0) = no return
                data += bytes(_POINT.itemsize * (_PACKAGE_POINTS - (q - p)))
            body += struct.pack("<BIBBQHBIB4s", 0, lidar_id, 8, 0, int(t_ns[p]), 0, 1, len(data), 0, b"\0" * 4)
            body += data
        here = f.tell()
        f.write(struct.pack("<QQQ", here, here + 24 + len(body), frame_index))
        f.write(body)
        frame_index += 1
    return frame_index
