"""Livox LVX (v1.1, Livox Viewer 1) and LVX2 (v2.0, Livox Viewer 2) recordings, pure NumPy.

The package walk (`liswarm.io.livox_layout`) finds every package with a few NumPy calls per
run of identical packages; then every package of one layout is decoded at once: Cartesian
points through strided views of the file, one per run of adjacent packages; spherical ones
through a sliding-window gather into one array that a packed structured dtype reads. Each
point's time is its package's timestamp plus its slot times the point spacing (package
interval / slots per package, measured per device). Points are then regrouped into frames of
``frame_period_s`` (`liswarm.io._common.reframe`).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from liswarm.frame import Frame
from liswarm.io._common import Chunk, bad, reframe
from liswarm.io.livox_layout import (
    _PKG_V1,
    _PKG_V2,
    _V1_IMU,
    _V1_RETURNS,
    _V1_SLOTS,
    _V1_TYPES,
    _V2_TYPES,
    DeviceInfo,
    LivoxHeader,
    _frames,
    _open,
    _parse_header,
    _PointType,
    read_livox_header,
)

__all__ = ["DeviceInfo", "LivoxHeader", "read_livox", "read_livox_header", "read_lvx", "read_lvx2"]


def _gather(base: np.ndarray, offs: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Records of `dtype` at byte offsets `offs` of `base` (uint8), as one structured array.

    A sliding-window view of opaque `itemsize`-byte items (item i = bytes i .. i+itemsize) turns
    the gather into one fancy index that copies whole items (a memcpy each, ~2x faster than rows
    of a uint8 window); the walk has checked that every record lies inside the file.
    """
    k = dtype.itemsize
    window = np.ndarray((base.size - k + 1,), np.dtype((np.void, k)), buffer=base, strides=(1,))
    return window[offs].view(dtype)


def _cartesian_points(base: np.ndarray, offs: np.ndarray, ptype: _PointType, slots: int, head_size: int,
                      package_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] float32 [m] and reflectivity [N] float32 of Cartesian packages at byte `offs`.

    Rows in package, slot, return order. Packages that follow each other in the file (a run at the
    package stride) are read as strided views straight from the file, one per axis: three
    int → float multiplies per run, no gathered copy of the records first (that copy plus an
    aligned multiply costs more than NumPy's buffered unaligned conversion). Same arithmetic as
    the structured-dtype decode (`_slot_points`), so the same float32 values.
    """
    coord = ptype.dtype["x0"]  # <i4 (mm) or <i2 (cm)
    ret_size = ptype.dtype.itemsize // ptype.returns  # bytes of one return (x, y, z, refl[, tag])
    refl_at = ptype.dtype.fields["refl0"][1]
    per_pkg = slots * ptype.returns
    n = offs.size * per_pkg
    xyz = np.empty((n, 3), np.float32)
    refl = np.empty(n, np.float32)
    scale = np.float32(ptype.scale)
    strides = (package_size, ptype.dtype.itemsize, ret_size)
    cuts = np.flatnonzero(np.diff(offs) != package_size) + 1
    starts, ends = [0] + cuts.tolist(), cuts.tolist() + [offs.size]
    for a, b in zip(starts, ends):
        at = int(offs[a]) + head_size
        shape = (b - a, slots, ptype.returns)
        rows = slice(a * per_pkg, b * per_pkg)
        out = xyz[rows].reshape(shape + (3,))
        for axis in range(3):
            src = np.ndarray(shape, coord, buffer=base, offset=at + axis * coord.itemsize, strides=strides)
            np.multiply(src, scale, out=out[..., axis], casting="unsafe")
        refl[rows].reshape(shape)[...] = np.ndarray(shape, np.uint8, buffer=base, offset=at + refl_at, strides=strides)
    return xyz, refl


class _Spacing:
    """Point spacing [s] per device: median over its consecutive point packages of interval / slots.

    Measured once per device (on the first batch with two of its packages) so that every
    batch of a file uses the same spacing; capped at 1 ms (a gap in the recording is not a spacing).
    """

    def __init__(self):
        self.known: dict[int, float] = {}

    def get(self, device: np.ndarray, ts: np.ndarray, slots: np.ndarray) -> np.ndarray:
        out = np.zeros(ts.shape, np.float64)
        for dev in _distinct(device):
            sel = np.flatnonzero(device == dev)
            key = int(dev)
            if key not in self.known:
                order = sel[np.argsort(ts[sel], kind="stable")]
                dt = np.diff(ts[order])
                ok = dt > 0
                if not ok.any():
                    continue
                self.known[key] = float(min(np.median(dt[ok] / slots[order[:-1]][ok]), 1e-3))
            out[sel] = self.known[key]
        return out


def _distinct(a: np.ndarray) -> list[int]:
    """Sorted distinct values; a file of one layout (the usual) costs one comparison pass."""
    if a.size and bool((a == a[0]).all()):
        return [int(a[0])]
    return [int(v) for v in np.unique(a)]


def _timestamps_s(path, pk: np.ndarray, offs: np.ndarray) -> np.ndarray:
    """Package times [s]: nanoseconds, or (v1 type 3) a UTC date-hour plus microseconds."""
    ts = pk["timestamp"]
    kind = pk["timestamp_type"]
    out = ts.astype(np.float64) * 1e-9
    utc = kind == 3
    if utc.any():
        raw = ts[utc].view(np.uint8).reshape(-1, 8).astype(np.int64)
        year, month, day, hour = 2000 + raw[:, 0], raw[:, 1], raw[:, 2], raw[:, 3]
        micro = ts[utc] >> np.uint64(32)
        ok = (month >= 1) & (month <= 12) & (day >= 1) & (day <= 31) & (hour <= 23)
        if not ok.all():
            at = int(offs[utc][~ok][0]) + 11
            raise bad(path, f"byte {at}", "invalid UTC timestamp (month/day/hour out of range)")
        months = ((year - 1970) * 12 + month - 1).astype("datetime64[M]")
        days = months.astype("datetime64[D]").astype(np.int64) + day - 1
        out[utc] = days * 86400.0 + hour * 3600.0 + micro.astype(np.float64) * 1e-6
    return out


def _decode(path, buf, size: int, header: LivoxHeader, offs: np.ndarray, spacing: _Spacing,
            extrinsics: bool) -> Chunk | None:
    if offs.size == 0:
        return None
    base = np.frombuffer(buf, np.uint8, size)
    major = header.major
    hdr_dtype = np.dtype(_PKG_V1 if major == 1 else _PKG_V2)
    # headers of every package first (to group by layout), then the points of each group
    heads = _gather(base, offs, hdr_dtype)
    dtypes = heads["data_type"].astype(np.int64)
    if major == 1:
        keep = dtypes != _V1_IMU
        groups = [(t, _V1_TYPES[t], _V1_TYPES[t].slots) for t in _distinct(dtypes[keep])]
        slots_of = _V1_SLOTS[dtypes]
    else:
        keep = np.ones(offs.size, bool)
        psize = np.where(dtypes == 1, 14, 8)
        slots_of = heads["length"].astype(np.int64) // psize
        keep &= slots_of > 0
        groups = [(t, _V2_TYPES[t], int(s)) for t in _distinct(dtypes[keep])
                  for s in _distinct(slots_of[keep & (dtypes == t)])]
    if not keep.any():
        return None
    pkg_time = _timestamps_s(path, heads, offs)
    device = heads["device_index"].astype(np.int64) if major == 1 else heads["lidar_id"].astype(np.int64)
    step_all = np.zeros(offs.size)
    step_all[keep] = spacing.get(device[keep], pkg_time[keep], slots_of[keep])
    returns_of = (_V1_RETURNS[dtypes] if major == 1 else np.ones(offs.size, np.int64)) * keep
    count_of = slots_of * returns_of  # points per package (0 for IMU)
    first = np.cumsum(count_of) - count_of  # output row of each package's first point, file order
    total = int(count_of.sum())
    xyz = np.empty((total, 3), np.float32)
    refl = np.empty(total, np.float32)
    times = np.empty(total, np.float64)
    for t, ptype, slots in groups:
        sel = keep & (dtypes == t) & (slots_of == slots)
        pk_dtype = np.dtype([("head", hdr_dtype), ("pts", ptype.dtype, (slots,))])
        sel_offs = offs[sel]
        if int(sel_offs.max()) + pk_dtype.itemsize > size:  # the walk checked this; keep the view in bounds
            raise bad(path, f"byte {int(sel_offs.max())}", "package runs past the end of the file")
        if ptype.spherical:
            pts = _gather(base, sel_offs, pk_dtype)["pts"]  # [packages, slots]
            g_xyz, g_refl = _slot_points(pts, ptype)  # [packages, slots, returns, 3], [packages, slots, returns]
            g_xyz, g_refl = g_xyz.reshape(-1, 3), g_refl.reshape(-1)
        else:
            g_xyz, g_refl = _cartesian_points(base, sel_offs, ptype, slots, hdr_dtype.itemsize, pk_dtype.itemsize)
        step = step_all[sel]
        if step.size and bool((step == step[0]).all()):  # one device (the usual): one row of slot times
            g_t = pkg_time[sel][:, None] + step[0] * np.arange(slots, dtype=np.float64)[None, :]
        else:
            g_t = pkg_time[sel][:, None] + step[:, None] * np.arange(slots, dtype=np.float64)[None, :]
        if ptype.returns > 1:
            g_t = np.repeat(g_t, ptype.returns, axis=1)
        if len(groups) == 1:  # one layout (the usual file): already in file order
            xyz, refl, times = g_xyz, g_refl, g_t.reshape(-1)
            break
        # several layouts: scatter each package's points to its place in file order
        rows = (first[sel][:, None] + np.arange(slots * ptype.returns)[None, :]).reshape(-1)
        xyz[rows] = g_xyz
        refl[rows] = g_refl
        times[rows] = g_t.reshape(-1)
    applied = extrinsics and any(d.extrinsic_enable for d in header.devices)
    if applied:
        dev_all = np.repeat(device, count_of)
        empty = (xyz == 0).all(axis=1)  # no-return rows stay (0, 0, 0) so frames drop and count them
        _apply_extrinsics(xyz, dev_all, header.devices)
        xyz[empty] = 0.0
    # integer coordinates times a scale and u64 or UTC package times are finite; finite but huge
    # extrinsics can still overflow float32, so then the frames check
    finite = not applied or bool(np.isfinite(xyz).all())
    return Chunk(points=xyz, reflectivity=refl, time_s=times, finite=finite)


def _slot_points(pts: np.ndarray, ptype: _PointType) -> tuple[np.ndarray, np.ndarray]:
    shape = pts.shape + (ptype.returns,)
    xyz = np.empty(shape + (3,), np.float32)
    refl = np.empty(shape, np.float32)
    if ptype.spherical:
        theta = np.radians(pts["theta"].astype(np.float32) * np.float32(0.01))
        phi = np.radians(pts["phi"].astype(np.float32) * np.float32(0.01))
        dirs = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1)
        for r in range(ptype.returns):
            depth = pts[f"depth{r}"].astype(np.float32) * np.float32(ptype.scale)
            xyz[..., r, :] = dirs * depth[..., None]
            refl[..., r] = pts[f"refl{r}"]
    else:
        for r in range(ptype.returns):
            for a, axis in enumerate("xyz"):
                np.multiply(pts[f"{axis}{r}"], np.float32(ptype.scale), out=xyz[..., r, a], casting="unsafe")
            refl[..., r] = pts[f"refl{r}"]
    return xyz, refl


def _apply_extrinsics(xyz: np.ndarray, device: np.ndarray, devices: tuple[DeviceInfo, ...]) -> None:
    for dev in devices:
        if not dev.extrinsic_enable:
            continue
        sel = device == dev.device_id
        if sel.any():
            rot = dev.rotation().astype(np.float32)
            xyz[sel] = xyz[sel] @ rot.T + np.asarray(dev.xyz_m, np.float32)


def _chunks(path: Path, *, extrinsics: bool) -> Iterator[Chunk]:
    buf, size = _open(path)
    header = _parse_header(path, buf, size)
    spacing = _Spacing()
    any_points = False
    for offs in _frames(path, buf, size, header):
        chunk = _decode(path, buf, size, header, offs, spacing, extrinsics)
        if chunk is not None:
            any_points = True
            yield chunk
    if not any_points:
        raise bad(path, f"byte {header.data_offset}", "no point packages after the device info (empty or truncated file)")


def read_livox(path, *, frame_period_s: float = 0.1, extrinsics: bool = True) -> Iterator[Frame]:
    """Reads an LVX (v1.1) or LVX2 file as frames of `frame_period_s`, version from its header.

    Args:
        path: the .lvx / .lvx2 file.
        frame_period_s: output frame length [s] (Livox files hold 50 ms frames).
        extrinsics: apply each device's extrinsics where its info block enables them.

    Yields:
        Frames with reflectivity 0-255, per-point `offset_s`, (0, 0, 0) no-return rows dropped and
        counted; IMU packages skipped.

    Raises:
        InputError: bad signature/magic/version, truncation, an unknown data type, or a length or
            offset that points past the end; the message names the file and byte offset.
    """
    path = Path(path)
    yield from reframe(_chunks(path, extrinsics=extrinsics), frame_period_s=frame_period_s,
                       source=str(path))


def read_lvx(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """LVX v1 reader entry of the registry (an LVX2 file given here is read as LVX2)."""
    return read_livox(path, frame_period_s=frame_period_s)


def read_lvx2(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """LVX2 reader entry of the registry (an LVX v1 file given here is read as v1)."""
    return read_livox(path, frame_period_s=frame_period_s)
