"""Livox LVX (v1.1, Livox Viewer 1) and LVX2 (v2.0, Livox Viewer 2) recordings, pure NumPy.

The package walk (`liswarm.io.livox_layout`) finds the packages of a whole batch of frames
with a few NumPy calls. A file of one Cartesian layout (the usual) is then decoded block by
block: the x, y, z of every row copied from the file through strided views (one per run of
adjacent packages) into a packed integer buffer, (0, 0, 0) no-return rows dropped while the
rest is scaled to metres (`_decode_cartesian`). Other files (mixed layouts, spherical types)
decode every package of one layout at once, spherical ones through a sliding-window gather into
one array that a packed structured dtype reads. Each point's time is its package's timestamp
plus its slot times the point spacing (package interval / slots per package, measured per
device). Points are then regrouped into frames of ``frame_period_s``
(`liswarm.io.reframe.reframe`), which counts the dropped rows in each frame's ``dropped_empty``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from liswarm.frame import Frame
from liswarm.io._common import Chunk, _select_rows, bad
from liswarm.io.reframe import reframe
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


def _cartesian_rows(base: np.ndarray, offs: np.ndarray, ptype: _PointType, slots: int, head_size: int,
                    package_size: int, out=None) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates [N, 3] as stored (integer mm or cm) and reflectivity [N] uint8 of Cartesian packages.

    Rows in package, slot, return order. Packages that follow each other in the file (a run at the
    package stride) are copied straight from the file through strided views, one per run: the x, y,
    z of a return as one opaque item into a packed [N, 3] array, the reflectivity byte apart. NumPy
    copies opaque items from an unaligned file with a memcpy each, while it converts unaligned
    integers (and writes strided columns) through a ~3x slower buffered loop; the conversion to
    metres then runs over the packed copy.
    `out`: optional (coordinates, reflectivity) buffers of at least N rows to fill and return.
    """
    coord = ptype.dtype["x0"]  # <i4 (mm) or <i2 (cm)
    item = np.dtype((np.void, 3 * coord.itemsize))
    ret_size = ptype.dtype.itemsize // ptype.returns  # bytes of one return (x, y, z, refl[, tag])
    refl_at = ptype.dtype.fields["refl0"][1]
    per_pkg = slots * ptype.returns
    n = offs.size * per_pkg
    ints, refl = (np.empty((n, 3), coord), np.empty(n, np.uint8)) if out is None else (out[0][:n], out[1][:n])
    rows = ints.view(item).reshape(n)
    strides = (package_size, ptype.dtype.itemsize, ret_size)
    cuts = np.flatnonzero(np.diff(offs) != package_size) + 1
    firsts = [0] + cuts.tolist()
    for a, b, at in zip(firsts, firsts[1:] + [offs.size], offs[firsts].tolist()):
        shape = (b - a, slots, ptype.returns)
        at += head_size
        rows[a * per_pkg : b * per_pkg].reshape(shape)[...] = np.ndarray(shape, item, buffer=base, offset=at,
                                                                        strides=strides)
        refl[a * per_pkg : b * per_pkg].reshape(shape)[...] = np.ndarray(shape, np.uint8, buffer=base,
                                                                        offset=at + refl_at, strides=strides)
    return ints, refl


def _cartesian_points(base: np.ndarray, offs: np.ndarray, ptype: _PointType, slots: int, head_size: int,
                      package_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] float32 [m] and reflectivity [N] float32 of Cartesian packages at byte `offs`.

    `_cartesian_rows` scaled to metres (`_to_metres`): the same arithmetic as the
    structured-dtype decode (`_slot_points`), so the same float32 values.
    """
    ints, refl = _cartesian_rows(base, offs, ptype, slots, head_size, package_size)
    xyz = np.empty(ints.shape, np.float32)
    _to_metres(ints, ptype.scale, xyz)
    return xyz, refl.astype(np.float32)


def _to_metres(ints: np.ndarray, scale: float, out: np.ndarray) -> None:
    """out = float32(ints) x float32(scale), in float32.

    For |ints| < 2**24 (16 km in mm) this is the float32 nearest to ints x float32(scale), the
    value a float64 multiply rounded to float32 gives (a product of two float32 is exact in
    float64), at ~1.4x its speed; beyond, float32(ints) is rounded first (one ulp at most).
    """
    np.multiply(ints, np.float32(scale), out=out, dtype=np.float32, casting="unsafe")


def _zero_rows(xyz: np.ndarray) -> np.ndarray:
    """Sorted indices of the (0, 0, 0) rows of [N, 3] (no-return beams; -0.0 counts as 0).

    x == 0 first (one pass), then y and z only where x is 0: a handful of rows in most files.
    """
    rows = np.flatnonzero(xyz[:, 0] == 0)
    if rows.size:
        rows = rows[(xyz[rows, 1] == 0) & (xyz[rows, 2] == 0)]
    return rows


_SEGMENT_ROWS = 2048  # fewer kept runs than rows / this: copy run by run, else one boolean mask


class _Kept:
    """The rows of an [N] stream that are not in `dropped` (sorted row indices), taken from arrays.

    Padding rows mostly come in a few runs (a package's unused trailing slots), so the kept rows
    are copied run by run, converting in the same pass; scattered ones fall back to one mask.
    """

    def __init__(self, n: int, dropped: np.ndarray):
        self.n = n
        self.count = n - dropped.size
        self.dropped = dropped
        self.runs = None
        self.mask = None
        if dropped.size == 0:
            return
        # runs of dropped rows: [first, last]; the kept runs lie between them
        cut = np.flatnonzero(dropped[1:] != dropped[:-1] + 1)
        firsts = np.concatenate([dropped[:1], dropped[cut + 1]]).tolist()
        lasts = np.concatenate([dropped[cut], dropped[-1:]]).tolist()
        runs = [(s, e) for s, e in zip([0] + [x + 1 for x in lasts], firsts + [n]) if e > s]
        if len(runs) <= max(16, n // _SEGMENT_ROWS):
            self.runs = runs
        else:
            self.mask = np.ones(n, bool)
            self.mask[dropped] = False

    def take(self, a: np.ndarray, dtype, scale=None) -> np.ndarray:
        """a's kept rows as `dtype` (times `scale` if given); `a` itself when nothing changes."""
        if self.count == self.n and scale is None and a.dtype == dtype:
            return a
        out = np.empty((self.count,) + a.shape[1:], dtype)
        self.into(a, out, scale)
        return out

    def into(self, a: np.ndarray, out: np.ndarray, scale=None) -> None:
        """Writes a's kept rows (times `scale` if given) to `out` (`count` rows), converting."""
        if self.mask is not None:
            _convert(a[self.mask] if a.ndim == 1 else _select_rows(a, self.mask), out, scale)
        elif self.runs is not None:
            at = 0
            for s, e in self.runs:
                _convert(a[s:e], out[at : at + e - s], scale)
                at += e - s
        else:
            _convert(a, out, scale)


def _convert(a: np.ndarray, out: np.ndarray, scale) -> None:
    if scale is None:
        np.copyto(out, a, casting="unsafe")
    else:
        _to_metres(a, scale, out)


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
                t = ts[sel]
                order = sel if bool((t[1:] >= t[:-1]).all()) else sel[np.argsort(t, kind="stable")]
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
    """The points of the packages at byte `offs` (one batch of the walk), None if it has none."""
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
    applied = extrinsics and any(d.extrinsic_enable for d in header.devices)
    if len(groups) == 1 and not groups[0][1].spherical:
        # one Cartesian layout (the usual file): integer rows straight from the file, block by block
        _, ptype, slots = groups[0]
        sel_offs, head_size = offs[keep], hdr_dtype.itemsize
        _check_in_file(path, sel_offs, head_size + slots * ptype.dtype.itemsize, size)
        xyz, refl, times, empty_t, dropped, ordered = _decode_cartesian(base, sel_offs, ptype, slots, head_size,
                                                                        pkg_time[keep], step_all[keep])
        device_of = applied and np.delete(np.repeat(device[keep], slots * ptype.returns), dropped)
        return _chunk(xyz, refl, times, empty_t, device_of, header.devices, ordered)
    xyz, refl, times = _decode_groups(path, base, size, groups, keep, dtypes, slots_of, count_of, offs, hdr_dtype,
                                      pkg_time, step_all)
    kept = _Kept(times.size, _zero_rows(xyz))
    xyz, refl = kept.take(xyz, np.float32), kept.take(refl, np.float32)
    empty_t = times[kept.dropped]
    times = kept.take(times, np.float64)
    return _chunk(xyz, refl, times, empty_t, applied and np.delete(np.repeat(device, count_of), kept.dropped),
                  header.devices)


def _chunk(xyz, refl, times, empty_t, device_of, devices, ordered=False) -> Chunk:
    """A chunk of decoded points whose (0, 0, 0) rows were dropped (their times `empty_t` go along
    so that frames count them); extrinsics applied when `device_of` (each row's device) is given."""
    applied = device_of is not False
    if applied:
        _apply_extrinsics(xyz, device_of, devices)
    # integer coordinates times a scale and u64 or UTC package times are finite; finite but huge
    # extrinsics can still overflow float32, so then the frames check (and a point moved onto
    # (0, 0, 0) is padding to them too)
    finite = not applied or bool(np.isfinite(xyz).all())
    return Chunk(points=xyz, reflectivity=refl, time_s=times, finite=finite, clean=not applied, ordered=ordered,
                 empty_time_s=empty_t)


_BLOCK_ROWS = 1 << 16  # rows decoded at a time through scratch buffers reused from block to block


def _decode_cartesian(base: np.ndarray, offs: np.ndarray, ptype: _PointType, slots: int, head_size: int,
                      pkg_time: np.ndarray, step: np.ndarray) -> tuple:
    """Decodes Cartesian packages at byte `offs` (one layout), (0, 0, 0) rows dropped.

    Returns points [n, 3] float32 [m], reflectivity [n] float32, times [n] float64 [s], the times
    of the dropped rows and their row numbers, and whether the times never decrease. Block by
    block of whole packages, the integer rows (`_cartesian_rows`) and row times go through scratch
    buffers that are reused, and the kept rows are scaled straight into the outputs (run by run,
    `_Kept`). Batch-sized scratch arrays would double a read's fresh memory: glibc hands a free
    top of the heap larger than about twice its largest recent block back to the kernel, which
    then faults in and zeroes every page again on the next read (~20% of a read's time).
    """
    per = slots * ptype.returns
    n = offs.size * per
    block = max(1, _BLOCK_ROWS // per)  # packages per block
    xyz, refl, times = np.empty((n, 3), np.float32), np.empty(n, np.float32), np.empty(n, np.float64)
    rows = min(offs.size, block) * per
    scratch = (np.empty((rows, 3), ptype.dtype["x0"]), np.empty(rows, np.uint8))
    t_buf = np.empty(rows, np.float64)
    slot_s = np.repeat(np.arange(slots, dtype=np.float64), ptype.returns)  # slot of each row of a package
    one_step = bool((step == step[0]).all())
    # one device (the usual): row time = package time + the row's slot time, two flat passes (a
    # [packages, slots] broadcast costs a loop call per package)
    slot_rows = np.tile(step[0] * slot_s, min(offs.size, block)) if one_step else None
    package_size = head_size + slots * ptype.dtype.itemsize
    at, empty_t, dropped = 0, [], []
    ordered = True
    for a in range(0, offs.size, block):
        b = min(a + block, offs.size)
        ints, refl8 = _cartesian_rows(base, offs[a:b], ptype, slots, head_size, package_size, scratch)
        t = t_buf[: (b - a) * per]
        if one_step:
            np.add(np.repeat(pkg_time[a:b], per), slot_rows[: t.size], out=t)
        else:
            tt = t.reshape(b - a, per)
            np.multiply(step[a:b, None], slot_s[None, :], out=tt)
            tt += pkg_time[a:b, None]
        zero = _zero_rows(ints)
        kept = _Kept(ints.shape[0], zero)
        m = kept.count
        kept.into(ints, xyz[at : at + m], ptype.scale)
        kept.into(refl8, refl[at : at + m])
        kept.into(t, times[at : at + m])
        if zero.size:
            empty_t.append(t[zero])
            dropped.append(zero + a * per)
        if ordered and m:  # checked while the block is in cache (and then not again by `reframe`)
            ordered = bool((times[max(at - 1, 0) + 1 : at + m] >= times[max(at - 1, 0) : at + m - 1]).all())
        at += m
    return xyz[:at], refl[:at], times[:at], _joined(empty_t, np.float64), _joined(dropped, np.int64), ordered


def _joined(parts: list, dtype) -> np.ndarray:
    """The parts end to end, or an empty array of `dtype` when there are none."""
    return np.concatenate(parts) if parts else np.empty(0, dtype)


def _check_in_file(path, offs: np.ndarray, package_size: int, size: int) -> None:
    """The walk checked every package; this keeps the strided views inside the file regardless."""
    last = int(offs.max())
    if last + package_size > size:
        raise bad(path, f"byte {last}", "package runs past the end of the file")


def _slot_times(pkg_time: np.ndarray, step: np.ndarray, slots: int, returns: int) -> np.ndarray:
    """Point times [s], flat in package, slot, return order: package time + slot x spacing."""
    if step.size and bool((step == step[0]).all()):  # one device (the usual): one row of slot times
        t = pkg_time[:, None] + step[0] * np.arange(slots, dtype=np.float64)[None, :]
    else:
        t = pkg_time[:, None] + step[:, None] * np.arange(slots, dtype=np.float64)[None, :]
    if returns > 1:
        t = np.repeat(t, returns, axis=1)
    return t.reshape(-1)


def _decode_groups(path, base, size, groups, keep, dtypes, slots_of, count_of, offs, hdr_dtype, pkg_time,
                   step_all) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points [N, 3] float32, reflectivity [N] float32 and times [N] of every layout, file order."""
    first = np.cumsum(count_of) - count_of  # output row of each package's first point, file order
    total = int(count_of.sum())
    xyz = np.empty((total, 3), np.float32)
    refl = np.empty(total, np.float32)
    times = np.empty(total, np.float64)
    for t, ptype, slots in groups:
        sel = keep & (dtypes == t) & (slots_of == slots)
        pk_dtype = np.dtype([("head", hdr_dtype), ("pts", ptype.dtype, (slots,))])
        sel_offs = offs[sel]
        _check_in_file(path, sel_offs, pk_dtype.itemsize, size)
        if ptype.spherical:
            pts = _gather(base, sel_offs, pk_dtype)["pts"]  # [packages, slots]
            g_xyz, g_refl = _slot_points(pts, ptype)  # [packages, slots, returns, 3], [packages, slots, returns]
            g_xyz, g_refl = g_xyz.reshape(-1, 3), g_refl.reshape(-1)
        else:
            g_xyz, g_refl = _cartesian_points(base, sel_offs, ptype, slots, hdr_dtype.itemsize, pk_dtype.itemsize)
        g_t = _slot_times(pkg_time[sel], step_all[sel], slots, ptype.returns)
        if len(groups) == 1:  # one layout: already in file order
            return g_xyz, g_refl, g_t
        # several layouts: scatter each package's points to its place in file order
        rows = (first[sel][:, None] + np.arange(slots * ptype.returns)[None, :]).reshape(-1)
        xyz[rows] = g_xyz
        refl[rows] = g_refl
        times[rows] = g_t
    return xyz, refl, times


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
                _to_metres(pts[f"{axis}{r}"], ptype.scale, xyz[..., r, a])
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
        raise bad(path, f"byte {header.data_offset}",
                  "no point packages after the device info (empty or truncated file)")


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
