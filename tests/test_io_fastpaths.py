"""The reader fast paths (helper E2) give exactly what the general paths give."""

from __future__ import annotations

import dataclasses
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

import liswarm.io.livox as livox
import liswarm.io.livox_layout as layout
from liswarm.errors import InputError
from liswarm.io._common import Chunk
from liswarm.io.reframe import reframe
from liswarm.io.livox import _cartesian_points, _decode_cartesian, _gather, _slot_points, _slot_times
from liswarm.io.livox_layout import _PKG_V1, _PKG_V2, _V1_TYPES, _V2_TYPES
from liswarm.io.pcd import load_pcd

sys.path.insert(0, str(Path(__file__).parent))
from test_io_livox import make_v1, make_v2  # noqa: E402  (the struct-packed spec writer)


def frames_equal(a, b):
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        for name in ("points", "reflectivity", "offset_s"):
            np.testing.assert_array_equal(getattr(fa, name), getattr(fb, name))
        assert (fa.time_s, fa.index, fa.dropped_invalid, fa.dropped_empty) == \
            (fb.time_s, fb.index, fb.dropped_invalid, fb.dropped_empty)


def padded_stream(rng, packages=400, slots=96, step=1e-5, interval=1e-3, t0=1000.0):
    """Livox-like: package times every `interval`, slots `step` apart; every 50th package is padded
    with (0, 0, 0) slots whose times run past the next package (times step back afterwards)."""
    times = t0 + interval * np.arange(packages)[:, None] + step * np.arange(slots)[None, :]
    pts = rng.integers(-5000, 5000, (packages, slots, 3)).astype(np.float32) * np.float32(1e-3)
    last = np.arange(49, packages, 50)
    pts[last, 40:] = 0.0
    times[last, 40:] += 2 * interval  # padding slots: times past the next package's start
    pts = pts.reshape(-1, 3)
    pts[rng.random(pts.shape[0]) < 0.01] = 0.0  # scattered no-return beams too
    return pts, rng.uniform(0, 255, pts.shape[0]).astype(np.float32), times.reshape(-1)


@pytest.mark.parametrize("cut", [1000, 4800, 7000, 38400])  # 4800: chunks end where time steps back
def test_reframe_frame_ordered_runs_equal_per_point_bins(rng, cut):
    pts, refl, t = padded_stream(rng)
    assert (np.diff(t) < 0).any()  # the stream does step back
    for period in (0.1, 0.05, 0.013):
        fast = [Chunk(points=pts[i : i + cut], reflectivity=refl[i : i + cut], time_s=t[i : i + cut], finite=True)
                for i in range(0, t.size, cut)]
        slow = [dataclasses.replace(c, finite=False) for c in fast]  # general path: per-point bins
        got = list(reframe(fast, frame_period_s=period, source="x"))
        frames_equal(got, list(reframe(slow, frame_period_s=period, source="x")))
        assert sum(f.point_count + f.dropped_empty for f in got) == t.size


def test_reframe_step_back_across_a_boundary_falls_back(rng):
    # a package older than the previous one by more than a frame boundary: must not be sliced as runs
    t = np.r_[np.linspace(0.0, 0.25, 500), np.linspace(0.05, 0.3, 500)]
    pts = rng.uniform(1, 2, (t.size, 3)).astype(np.float32)
    fast = list(reframe([Chunk(points=pts, reflectivity=None, time_s=t, finite=True)], frame_period_s=0.1,
                        source="x"))
    slow = list(reframe([Chunk(points=pts, reflectivity=None, time_s=t)], frame_period_s=0.1, source="x"))
    frames_equal(fast, slow)
    bins = np.floor(t / 0.1 + 1e-6)
    assert [f.point_count for f in fast] == [int((bins == k).sum()) for k in np.unique(bins)]


CARTESIAN = [(1, t, p) for t, p in _V1_TYPES.items() if not p.spherical] + [(2, t, p) for t, p in _V2_TYPES.items()]


def _package_layout(major, ptype, *, odd_gap):
    # 40 packages in runs of adjacent ones separated by gaps (frame headers, other packages),
    # one gap at an odd offset when asked: (package header dtype, slots, package dtype, offsets, end)
    head = np.dtype(_PKG_V1 if major == 1 else _PKG_V2)
    slots = ptype.slots or 96
    pk = np.dtype([("head", head), ("pts", ptype.dtype, (slots,))])
    offs, at = [], 25
    for i in range(40):
        offs.append(at)
        at += pk.itemsize + (24 if i % 7 == 6 else 0) + (3 if odd_gap and i == 20 else 0)
    return head, slots, pk, np.asarray(offs, np.int64), at


@pytest.mark.parametrize("major,data_type,ptype", CARTESIAN, ids=[f"v{m}-type{t}" for m, t, _ in CARTESIAN])
def test_cartesian_points_equal_structured_decode(rng, major, data_type, ptype):
    head, slots, pk, offs, at = _package_layout(major, ptype, odd_gap=True)
    base = rng.integers(0, 256, at + 5, dtype=np.uint8)
    xyz, refl = _cartesian_points(base, offs, ptype, slots, head.itemsize, pk.itemsize)
    want_xyz, want_refl = _slot_points(_gather(base, offs, pk)["pts"], ptype)  # structured-dtype decode
    np.testing.assert_array_equal(xyz, want_xyz.reshape(-1, 3))
    np.testing.assert_array_equal(refl, want_refl.reshape(-1))


def pcd_bytes(comment: str, rec: np.ndarray, fields, sizes, types) -> bytes:
    head = (f"# .PCD v0.7{comment}\nVERSION 0.7\nFIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\n"
            f"TYPE {' '.join(types)}\nCOUNT {' '.join('1' * len(fields))}\nWIDTH {rec.size}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {rec.size}\nDATA binary\n")
    return head.encode() + rec.tobytes()


def test_pcd_binary_any_alignment_and_layouts(tmp_path, rng):
    n = 257
    layouts = [
        ([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("t", "<f4")], "F F F F F", [4] * 5),
        ([("rgb", "<f4"), ("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("i", "u1"), ("timestamp", "<f8")],
         "F F F F U F", [4, 8, 8, 8, 1, 8]),
        ([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("reflectivity", "<u2"), ("t", "<u4")], "F F F U U",
         [4, 4, 4, 2, 4]),
    ]
    for k, (fields, types, sizes) in enumerate(layouts):
        rec = np.zeros(n, fields)
        for name in ("x", "y", "z"):
            rec[name] = rng.uniform(-50, 50, n)
        names = [f[0] for f in fields]
        tname = next(f for f in names if f in ("t", "timestamp"))
        iname = next(f for f in names if f in ("intensity", "i", "reflectivity"))
        rec[iname] = rng.integers(0, 255, n)
        rec[tname] = np.sort(rng.uniform(0, 0.1, n)) if rec[tname].dtype.kind == "f" else np.arange(n) * 1000
        for pad in range(8):  # every body alignment
            path = tmp_path / f"l{k}_{pad}.pcd"
            path.write_bytes(pcd_bytes(" " * pad, rec, names, sizes, types.split()))
            cloud = load_pcd(path)
            want = np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float32)
            np.testing.assert_array_equal(cloud.points, want)
            np.testing.assert_array_equal(cloud.reflectivity, rec[iname].astype(np.float32))
            assert cloud.points.flags.c_contiguous
            if rec[tname].dtype.kind == "f":
                np.testing.assert_array_equal(cloud.offset_s, rec[tname])
            else:
                np.testing.assert_allclose(cloud.offset_s, rec[tname] * 1e-9)


@pytest.mark.parametrize("finite", [True, False])
def test_make_frame_fast_checks_equal_from_arrays(rng, finite):
    from liswarm.frame import Frame
    from liswarm.io._common import make_frame

    pts = rng.uniform(-5, 5, (3000, 3)).astype(np.float32)  # no zero coordinate at all
    offs = rng.uniform(0, 0.1, 3000).astype(np.float32)
    cases = [pts.copy()]
    with_zero = pts.copy()
    with_zero[100:140] = 0.0
    with_zero[7] = -0.0
    with_zero[9, 1] = 0.0  # a zero coordinate in a non-zero row
    cases.append(with_zero)
    for p in cases:
        a = make_frame(p, offs * 255, offs, time_s=1.0, index=2, source="s", finite=finite)
        b = Frame.from_arrays(p, reflectivity=offs * 255, offset_s=offs, time_s=1.0, index=2, drop_zero_rows=True)
        for name in ("points", "reflectivity", "offset_s"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.dropped_invalid, a.dropped_empty) == (b.dropped_invalid, b.dropped_empty)


@pytest.mark.parametrize("major,data_type,ptype", CARTESIAN, ids=[f"v{m}-type{t}" for m, t, _ in CARTESIAN])
@pytest.mark.parametrize("block_rows", [1, 500, 1 << 16])
def test_block_decode_equals_whole_decode(rng, monkeypatch, major, data_type, ptype, block_rows):
    # `_decode_cartesian` (blocks through scratch buffers, padding dropped on the way) against the
    # plain decode of every row, then a mask; runs of padding and scattered padding (the mask path)
    monkeypatch.setattr(livox, "_BLOCK_ROWS", block_rows)
    head, slots, pk, offs, at = _package_layout(major, ptype, odd_gap=False)
    base = rng.integers(0, 256, at, dtype=np.uint8)  # the last package ends at the end of the buffer
    for i, o in enumerate(offs.tolist()):
        pts = np.ndarray((slots,), ptype.dtype, buffer=base, offset=o + head.itemsize)
        for r in range(ptype.returns):
            if i % 5 == 4:  # a padded package: its last slots have no return
                for axis in "xyz":
                    pts[f"{axis}{r}"][slots // 3 :] = 0
            if i == 11:  # scattered no-returns
                for axis in "xyz":
                    pts[f"{axis}{r}"][::3] = 0
    count = len(offs)
    pkg_time = 5.0 + 1e-3 * np.arange(count)
    step = np.full(count, 1e-3 / slots)
    want_xyz, want_refl = _cartesian_points(base, offs, ptype, slots, head.itemsize, pk.itemsize)
    want_t = _slot_times(pkg_time, step, slots, ptype.returns)
    zero = (want_xyz == 0).all(axis=1)
    xyz, refl, times, empty_t, dropped, ordered = _decode_cartesian(base, offs, ptype, slots, head.itemsize,
                                                                    pkg_time, step)
    np.testing.assert_array_equal(xyz, want_xyz[~zero])
    np.testing.assert_array_equal(refl, want_refl[~zero])
    np.testing.assert_array_equal(times, want_t[~zero])
    np.testing.assert_array_equal(empty_t, want_t[zero])
    np.testing.assert_array_equal(dropped, np.flatnonzero(zero))
    assert ordered == bool((np.diff(want_t[~zero]) >= 0).all())


def test_reframe_counts_dropped_rows_as_if_kept(rng):
    # a reader that drops its (0, 0, 0) rows and hands over their times gets the same frames as
    # one that leaves them in, bins of padding only included (an empty frame each)
    pts, refl, t = padded_stream(rng)
    pts[9000:16000] = 0.0  # ~70 ms with no return at all: whole frames of 10 and 13 ms
    zero = (pts == 0).all(axis=1)
    for period in (0.1, 0.01, 0.013):
        for cut in (1000, 4800, 38400):
            kept = [Chunk(points=pts[i : i + cut], reflectivity=refl[i : i + cut], time_s=t[i : i + cut],
                          finite=True) for i in range(0, t.size, cut)]
            dropped = [Chunk(points=c.points[~z], reflectivity=c.reflectivity[~z], time_s=c.time_s[~z], finite=True,
                             clean=True, ordered=bool((np.diff(c.time_s[~z]) >= 0).all()), empty_time_s=c.time_s[z])
                       for c, z in ((c, zero[i : i + cut]) for c, i in zip(kept, range(0, t.size, cut)))]
            want = list(reframe(kept, frame_period_s=period, source="x"))
            got = list(reframe(dropped, frame_period_s=period, source="x"))
            frames_equal(got, want)
            if period < 0.05:
                assert any(f.point_count == 0 and f.dropped_empty > 0 for f in got)


def plain_walk(path, buf, size, header):
    """The header-by-header walk the batched one replaces (`_frame_packages` frame by frame)."""
    base = np.frombuffer(buf, np.uint8, size)
    frame_at, parts = header.data_offset, []
    while frame_at < size:
        if frame_at + 24 > size:
            raise layout.bad(path, f"byte {frame_at}", f"truncated frame header: file ends at byte {size}")
        current, nxt, _ = struct.unpack_from("<QQQ", buf, frame_at)
        if current != frame_at:
            raise layout.bad(path, f"byte {frame_at}",
                             f"frame header says current_offset {current}, expected {frame_at}")
        if nxt > size:
            raise layout.bad(path, f"byte {frame_at + 8}",
                             f"next_offset {nxt} points past the end of the file ({size} bytes)")
        if nxt < frame_at + 24:
            raise layout.bad(path, f"byte {frame_at + 8}", f"next_offset {nxt} is before the end of this frame header")
        parts.extend(layout._frame_packages(path, buf, base, frame_at + 24, nxt, header.major))
        frame_at = nxt
    return np.concatenate(parts) if parts else np.empty(0, np.int64)


def walk_or_error(fn, path):
    buf, size = layout._open(path)
    try:
        header = layout._parse_header(path, buf, size)
        return fn(path, buf, size, header)
    except InputError as err:
        return str(err)


@pytest.mark.parametrize("batch_points", [1, 100, 1 << 21])
def test_batched_walk_equals_plain_walk(tmp_path, rng, monkeypatch, batch_points):
    monkeypatch.setattr(layout, "_BATCH_POINTS", batch_points)

    def batched(path, buf, size, header):
        return np.concatenate([np.empty(0, np.int64)] + list(layout._frames(path, buf, size, header)))

    seeds = [make_v1(rng, [2], frames=4)[0], make_v1(rng, [0, 2, 4, 7], imu=False, frames=3)[0],
             make_v2(rng, 1, frames=4)[0], make_v2(rng, 2, frames=3, slots=50)[0]]
    for k, data in enumerate(seeds):
        path = tmp_path / f"f{k}.lvx"
        path.write_bytes(data)
        packages = walk_or_error(plain_walk, path)
        tail = 10 if data[16] == 1 else 17  # the key bytes: data type (v1), data type and length (v2)
        for case in range(60):
            raw = bytearray(data)
            if case % 3 == 1:  # a key byte of some package: the run of identical packages breaks there
                raw[int(rng.choice(packages)) + tail + int(rng.integers(0, 5 if tail == 17 else 1))] ^= 1 << int(
                    rng.integers(0, 8))
            elif case % 3 == 2:  # a cut anywhere
                raw = raw[: int(rng.integers(29, len(raw)))]
            elif case:  # any byte
                raw[int(rng.integers(29, len(raw)))] = int(rng.integers(0, 256))
            path = tmp_path / f"f{k}_{case}.lvx"
            path.write_bytes(bytes(raw))
            got, want = walk_or_error(batched, path), walk_or_error(plain_walk, path)
            if isinstance(want, str):
                assert got == want
            else:
                np.testing.assert_array_equal(got, want)


def test_livox_batches_join_into_the_same_frames(tmp_path, rng, monkeypatch):
    # a recording read in many small batches (frames then span batches) reads as in one
    from liswarm.io import read_frames

    for k, data in enumerate([make_v2(rng, 1, frames=8)[0], make_v1(rng, [2, 4], frames=6)[0]]):
        path = tmp_path / f"rec{k}.lvx"
        path.write_bytes(data)
        for period in (0.1, 0.002):
            want = list(read_frames(path, frame_period_s=period))
            monkeypatch.setattr(layout, "_BATCH_POINTS", 50)
            got = list(read_frames(path, frame_period_s=period))
            monkeypatch.setattr(layout, "_BATCH_POINTS", 1 << 21)
            frames_equal(got, want)
