"""The re-framer and the fast frame builder shared by the readers."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io._common import Chunk, make_frame, split_time_field
from liswarm.io.reframe import reframe


def test_make_frame_equals_from_arrays(rng):
    pts = rng.uniform(-5, 5, (1000, 3)).astype(np.float32)
    pts[::7] = 0.0
    pts[3, 1] = np.nan
    pts[10, 2] = np.inf
    pts[14] = -0.0  # negative zero is padding too
    refl = rng.uniform(0, 255, 1000)
    offs = rng.uniform(0, 0.1, 1000)
    offs[20] = np.nan
    for r, o in [(refl, offs), (None, None), (refl, None)]:
        a = make_frame(pts, r, o, time_s=2.0, index=4, source="s")
        b = Frame.from_arrays(pts, reflectivity=r, offset_s=o, time_s=2.0, index=4, drop_zero_rows=True, source="s")
        for name in ("points", "reflectivity", "offset_s"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.dropped_invalid, a.dropped_empty, a.time_s, a.index) == (b.dropped_invalid, b.dropped_empty, 2.0, 4)
    with pytest.raises(InputError):
        make_frame(np.zeros((3, 2)), None, None, time_s=0.0, index=0, source="s")


def brute_force(times, period):
    bins = np.floor(times / period + 1e-6).astype(np.int64)
    return {int(k): np.sort(times[bins == k]) for k in np.unique(bins)}


def test_reframe_matches_brute_force_binning(rng):
    t = np.sort(rng.uniform(1000.0, 1001.0, 5000))
    pts = rng.uniform(1, 2, (5000, 3))
    chunks = [Chunk(points=pts[i : i + 700], reflectivity=None, time_s=t[i : i + 700]) for i in range(0, 5000, 700)]
    frames = list(reframe(chunks, frame_period_s=0.1, source="x"))
    want = brute_force(t, 0.1)
    assert [round(f.time_s / 0.1) for f in frames] == sorted(want)
    for f in frames:
        got = np.sort(f.time_s + f.offset_s.astype(np.float64))
        np.testing.assert_allclose(got, want[round(f.time_s / 0.1)], atol=1e-6)
        assert f.offset_s.min() >= 0 and f.offset_s.max() < 0.1
    assert [f.index for f in frames] == list(range(len(frames)))
    assert np.isnan(frames[0].reflectivity).all()


def test_reframe_out_of_order_late_and_jumps(rng):
    # two sensors interleaved a little out of order, one point far too late, one NaN time, a jump
    t1 = np.arange(0.0, 0.3, 0.001)
    t2 = t1 + 0.0005
    chunks = []
    for i in range(0, 300, 50):
        t = np.r_[t1[i : i + 50], t2[i : i + 50]]  # not sorted within the chunk
        chunks.append(Chunk(points=np.ones((t.size, 3)), reflectivity=np.full(t.size, 9.0), time_s=t))
    chunks.append(Chunk(points=np.ones((2, 3)), reflectivity=np.zeros(2), time_s=np.array([0.01, np.nan])))
    chunks.append(Chunk(points=np.ones((3, 3)), reflectivity=np.zeros(3), time_s=np.array([5e6, 5e6 + 0.01, 1e300])))
    frames = list(reframe(chunks, frame_period_s=0.1, source="x"))
    assert [f.point_count for f in frames] == [200, 200, 200, 2]
    assert frames[-1].time_s == pytest.approx(5e6)
    assert sum(f.dropped_invalid for f in frames) == 3  # the late point, the NaN, the absurd time
    with pytest.raises(InputError):
        list(reframe(chunks, frame_period_s=0.0, source="x"))


def test_split_time_field_units():
    offs, start = split_time_field(np.array([0, 50_000, 100_000], np.uint32))  # ns offsets
    np.testing.assert_allclose(offs, [0, 5e-5, 1e-4]) and start is None
    offs, start = split_time_field(np.array([1.7e9 + 0.5, 1.7e9 + 0.6]))  # absolute seconds
    assert start == pytest.approx(1.7e9 + 0.5) and offs[1] == pytest.approx(0.1, abs=1e-6)
    offs, start = split_time_field(np.array([1.7e18, 1.7e18 + 1e6]))  # absolute ns as float
    assert start == pytest.approx(1.7e9) and offs[1] == pytest.approx(1e-3, abs=1e-6)
    offs, start = split_time_field(np.array([0.0, 0.05]))  # float second offsets
    assert start is None and offs[1] == 0.05


def test_frames_own_writeable_arrays(tmp_path):
    from liswarm.io import read_frames, write_frames

    pts = np.arange(30, dtype=np.float32).reshape(10, 3) + 1
    np.save(tmp_path / "a.npy", pts)  # read through a read-only memmap
    frames = [next(read_frames(tmp_path / "a.npy"))]
    write_frames([Frame.from_arrays(pts)], tmp_path / "pcd")
    frames.append(next(read_frames(tmp_path / "pcd")))  # views into the file's bytes
    for f in frames:
        for a in (f.points, f.reflectivity, f.offset_s):
            assert a.flags.writeable and a.flags.c_contiguous
        f.points[0] = 0.0


def test_frame_of_finite_points_is_the_constructor_without_its_nan_pass(rng):
    pts = rng.uniform(-5, 5, (50, 3)).astype(np.float32)
    refl, offs = rng.uniform(0, 255, 50).astype(np.float32), rng.uniform(0, 0.1, 50).astype(np.float32)
    kw = dict(time_s=3.0, index=7, dropped_invalid=2, dropped_empty=5, source="s")
    a = Frame(points=pts, reflectivity=refl, offset_s=offs, **kw)
    b = Frame._of_finite_points(pts, refl, offs, **kw)
    assert vars(a).keys() == vars(b).keys()
    for name, value in vars(a).items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(getattr(b, name), value)
        else:
            assert getattr(b, name) == value, name
    bad_layouts = [(pts.astype(np.float64), refl, offs), (pts, refl[:-1], offs), (pts[:, :2], refl, offs)]
    for args in bad_layouts:
        with pytest.raises(InputError):
            Frame._of_finite_points(*args, time_s=0.0, index=0)
    with pytest.raises(InputError):
        Frame._of_finite_points(pts, refl, offs, time_s=float("nan"), index=0)


def test_make_frame_finite_offsets_skips_only_a_check(rng):
    pts = rng.uniform(-5, 5, (200, 3)).astype(np.float32)
    pts[[3, 50]] = np.nan
    pts[[7, 8]] = 0.0
    offs = rng.uniform(0, 0.1, 200).astype(np.float32)
    a = make_frame(pts, None, offs, time_s=1.0, index=0, source="s")
    b = make_frame(pts, None, offs, time_s=1.0, index=0, source="s", finite_offsets=True)
    for name in ("points", "reflectivity", "offset_s"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.dropped_invalid, a.dropped_empty) == (b.dropped_invalid, b.dropped_empty) == (2, 2)
