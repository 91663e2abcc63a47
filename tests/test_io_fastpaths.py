"""The reader fast paths (helper E2) give exactly what the general paths give."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from liswarm.io._common import Chunk, reframe
from liswarm.io.livox import _cartesian_points, _gather, _slot_points
from liswarm.io.livox_layout import _PKG_V1, _PKG_V2, _V1_TYPES, _V2_TYPES
from liswarm.io.pcd import load_pcd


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


@pytest.mark.parametrize("major,data_type,ptype", CARTESIAN, ids=[f"v{m}-type{t}" for m, t, _ in CARTESIAN])
def test_cartesian_points_equal_structured_decode(rng, major, data_type, ptype):
    head = np.dtype(_PKG_V1 if major == 1 else _PKG_V2)
    slots = ptype.slots or 96
    pk = np.dtype([("head", head), ("pts", ptype.dtype, (slots,))])
    # runs of adjacent packages separated by gaps (frame headers, other packages) at odd offsets
    count, offs, at = 40, [], 25
    for i in range(count):
        offs.append(at)
        at += pk.itemsize + (24 if i % 7 == 6 else 0) + (3 if i == 20 else 0)
    offs = np.asarray(offs, np.int64)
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
