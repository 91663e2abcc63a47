"""LAS/LAZ (laspy's writer), PLY (plyfile's writer), NumPy, CSV, folders, the reader registry and
result tables."""

from __future__ import annotations

import struct

import numpy as np
import pytest

import liswarm
from liswarm.errors import InputError
from liswarm.io import read_frames, reader_for, reader_names, write_frames, write_table

laspy = pytest.importorskip("laspy")
plyfile = pytest.importorskip("plyfile")


def las_file(path, rng, *, point_format, n=500, t0=1000.0, intensity_max=255, compress=False):
    header = laspy.LasHeader(point_format=point_format, version="1.4" if point_format >= 6 else "1.2")
    header.scales = np.array([0.001] * 3)
    header.offsets = np.array([0.0, 0.0, 0.0])
    las = laspy.LasData(header)
    xyz = np.round(rng.uniform(-100, 100, (n, 3)), 3)
    las.x, las.y, las.z = xyz.T
    inten = rng.integers(0, intensity_max + 1, n).astype(np.uint16)
    las.intensity = inten
    t = None
    if "gps_time" in header.point_format.dimension_names:
        t = t0 + np.sort(rng.uniform(0, 0.35, n))
        las.gps_time = t
    las.write(str(path), do_compress=compress)
    return xyz, inten, t


@pytest.mark.parametrize("point_format,compress", [(1, False), (3, False), (6, False), (6, True), (0, False)])
def test_las_by_laspy(tmp_path, rng, point_format, compress):
    if compress:
        pytest.importorskip("lazrs")
    path = tmp_path / ("a.laz" if compress else "a.las")
    xyz, inten, t = las_file(path, rng, point_format=point_format, compress=compress)
    frames = list(read_frames(path, frame_period_s=0.1))
    pts = np.concatenate([f.points for f in frames])
    refl = np.concatenate([f.reflectivity for f in frames])
    np.testing.assert_allclose(pts, xyz, atol=1e-4)
    np.testing.assert_array_equal(refl, inten.astype(np.float32))
    if t is None:
        assert len(frames) == 1
        return
    # frames are the 100 ms bins of gps_time
    assert [f.time_s for f in frames] == pytest.approx([1000.0, 1000.1, 1000.2, 1000.3])
    got_t = np.concatenate([f.time_s + f.offset_s.astype(float) for f in frames])
    np.testing.assert_allclose(got_t, t, atol=1e-6)


def test_las_16bit_intensity_scaled(tmp_path, rng):
    path = tmp_path / "wide.las"
    _, inten, _ = las_file(path, rng, point_format=6, intensity_max=65535)
    refl = np.concatenate([f.reflectivity for f in read_frames(path)])
    np.testing.assert_allclose(refl, inten * (255.0 / 65535.0), rtol=1e-6)


def test_las_writer_roundtrip(tmp_path, rng):
    frames = [liswarm.Frame.from_arrays(rng.uniform(-50, 50, (400, 3)), reflectivity=rng.integers(0, 256, 400),
                                        offset_s=np.sort(rng.uniform(0, 0.0999, 400)), time_s=20.0 + 0.1 * i, index=i)
              for i in range(3)]
    path = write_frames(frames, tmp_path / "out.las", fmt="las")
    las = laspy.read(str(path))  # independent reader
    np.testing.assert_allclose(np.stack([las.x, las.y, las.z], 1), np.concatenate([f.points for f in frames]),
                               atol=1e-4)
    back = list(read_frames(path))
    assert len(back) == 3
    for a, b in zip(frames, back):
        np.testing.assert_allclose(b.points, a.points, atol=1e-4)
        np.testing.assert_array_equal(b.reflectivity, a.reflectivity)
        assert b.time_s == pytest.approx(a.time_s)
        np.testing.assert_allclose(b.offset_s, a.offset_s, atol=1e-6)


def test_las_truncated_and_junk(tmp_path, rng):
    path = tmp_path / "a.las"
    las_file(path, rng, point_format=6, n=2000)
    raw = path.read_bytes()
    for cut in (10, 200, len(raw) - 1000):
        bad = tmp_path / f"cut{cut}.las"
        bad.write_bytes(raw[:cut])
        with pytest.raises(InputError) as err:
            list(read_frames(bad))
        assert str(bad) in str(err.value)
    junk = tmp_path / "junk.las"
    junk.write_bytes(b"LASF" + bytes(500))
    with pytest.raises(InputError):
        list(read_frames(junk))
    # header counts that would make laspy read far past the end: refused before laspy sees them
    for at, value, fmt, word in [(100, 0xFFFFFFFF, "<I", "VLRs"), (96, 10**9, "<I", "past the end"),
                                 (94, 0xFFFF, "<H", "header size"), (24, 7, "<B", "version")]:
        bad = tmp_path / f"h{at}.las"
        bad.write_bytes(raw[:at] + struct.pack(fmt, value) + raw[at + struct.calcsize(fmt):])
        with pytest.raises(InputError, match=word):
            list(read_frames(bad))


@pytest.mark.parametrize("text", [False, True])
def test_ply_by_plyfile(tmp_path, rng, text):
    n = 300
    vert = np.zeros(n, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "u1"), ("t", "f4")])
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    xyz[::10] = 0
    vert["x"], vert["y"], vert["z"] = xyz.T
    vert["intensity"] = rng.integers(0, 256, n)
    vert["t"] = np.sort(rng.uniform(0, 0.1, n))
    path = tmp_path / "a.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(vert, "vertex")], text=text).write(str(path))
    (f,) = read_frames(path)
    keep = ~(xyz == 0).all(axis=1)
    np.testing.assert_allclose(f.points, xyz[keep], rtol=1e-6)
    np.testing.assert_array_equal(f.reflectivity, vert["intensity"][keep])
    np.testing.assert_allclose(f.offset_s, vert["t"][keep], atol=1e-6)
    assert f.dropped_empty == int((~keep).sum())


def test_ply_without_intensity_and_bad(tmp_path, rng):
    vert = np.zeros(10, [("x", "f8"), ("y", "f8"), ("z", "f8")])
    vert["x"] = np.arange(1, 11)
    path = tmp_path / "a.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(vert, "vertex")]).write(str(path))
    (f,) = read_frames(path)
    assert f.point_count == 10 and np.isnan(f.reflectivity).all()
    raw = path.read_bytes()
    (tmp_path / "cut.ply").write_bytes(raw[:-20])
    (tmp_path / "junk.ply").write_bytes(b"ply\nformat nonsense\n")
    for name in ("cut.ply", "junk.ply"):
        with pytest.raises(InputError, match=name):
            list(read_frames(tmp_path / name))


def test_npy_npz_csv(tmp_path, rng):
    xyz = rng.uniform(-5, 5, (100, 3))
    xyz[:7] = 0
    np.save(tmp_path / "a.npy", xyz)
    (f,) = read_frames(tmp_path / "a.npy")
    np.testing.assert_array_equal(f.points, xyz[7:].astype(np.float32))
    assert f.dropped_empty == 7 and np.isnan(f.reflectivity).all()
    # a zero-padded stack [F, N, 3] like the MMAUD Avia dumps
    stack = np.zeros((4, 50, 3))
    stack[1, :5] = 1.0
    np.save(tmp_path / "s.npy", stack)
    frames = list(read_frames(tmp_path / "s.npy", frame_period_s=0.1))
    assert [f.point_count for f in frames] == [0, 5, 0, 0] and frames[2].time_s == pytest.approx(0.2)
    refl = rng.uniform(0, 255, (2, 100))
    np.savez(tmp_path / "a.npz", points=np.stack([xyz, xyz + 1]), reflectivity=refl, time_s=np.array([5.0, 5.1]))
    frames = list(read_frames(tmp_path / "a.npz"))
    assert [f.time_s for f in frames] == [5.0, 5.1]
    np.testing.assert_allclose(frames[1].reflectivity, refl[1], rtol=1e-6)
    columns = zip(xyz[7:].tolist(), range(93), np.linspace(0, 0.09, 93), [0] * 50 + [1] * 43)
    rows = ["x,y,z,intensity,t,frame"] + [f"{a},{b},{c},{i},{t},{k}" for (a, b, c), i, t, k in columns]
    (tmp_path / "a.csv").write_text("\n".join(rows) + "\n")
    frames = list(read_frames(tmp_path / "a.csv"))
    assert [f.point_count for f in frames] == [50, 43]
    np.testing.assert_allclose(frames[1].points, xyz[57:], rtol=1e-6)
    np.testing.assert_allclose(frames[0].reflectivity, np.arange(50))


def test_bad_arrays_and_csv(tmp_path):
    np.save(tmp_path / "a.npy", np.zeros((5, 2)))
    (tmp_path / "b.npy").write_bytes(b"\x93NUMPY garbage")
    np.savez(tmp_path / "c.npz", pts=np.zeros((3, 3)))
    (tmp_path / "d.csv").write_text("x,y,z\n1,2,three\n")
    (tmp_path / "e.csv").write_text("a,b,c\n1,2,3\n")
    (tmp_path / "f.csv").write_text("x,y,z\n1,2\n")
    for name, word in [("a.npy", "[N, >=3]"), ("b.npy", "NumPy"), ("c.npz", "points"), ("d.csv", "non-numeric"),
                       ("e.csv", "no x"), ("f.csv", "2 values")]:
        with pytest.raises(InputError) as err:
            list(read_frames(tmp_path / name))
        assert name in str(err.value) and word in str(err.value), str(err.value)


def test_folder_of_frames_and_registry(tmp_path, rng):
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(3):
        np.save(folder / f"{i:03d}.npy", rng.uniform(1, 2, (10 + i, 3)))
    (folder / "notes.txt").write_text("ignored")
    (folder / "truth.csv").write_text("a,b\n1,2\n")  # a side file of another frame type: ignored too
    frames = list(read_frames(folder, frame_period_s=0.05))
    assert [f.point_count for f in frames] == [10, 11, 12]
    assert [f.time_s for f in frames] == pytest.approx([0.0, 0.05, 0.1])
    assert [f.index for f in frames] == [0, 1, 2]
    assert "lvx2" in reader_names() and "pcd" in reader_names() and "rosbag1" in reader_names()
    assert reader_for(tmp_path / "a.LVX2") == "lvx2" and reader_for(folder) == "folder"
    with pytest.raises(InputError, match="valid: lvx, lvx2"):
        list(read_frames(folder / "000.npy", reader="nope"))
    with pytest.raises(InputError, match="unknown file type"):
        list(read_frames(folder / "notes.txt"))
    # --reader overrides the suffix
    np.save(tmp_path / "x.npy", np.ones((4, 3)))
    (tmp_path / "x.npy").rename(tmp_path / "x.dat")
    (f,) = read_frames(tmp_path / "x.dat", reader="npy")
    assert f.point_count == 4
    with pytest.raises(InputError, match="no such file"):
        list(read_frames(tmp_path / "missing.pcd"))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no frame files"):
        list(read_frames(empty))


def test_missing_library_names_extra(tmp_path, rng, monkeypatch):
    path = tmp_path / "a.las"
    las_file(path, rng, point_format=6, n=10)
    import sys

    monkeypatch.setitem(sys.modules, "laspy", None)  # makes `import laspy` raise ImportError
    with pytest.raises(InputError, match=r"pip install liswarm\[io\]"):
        list(read_frames(path))


def test_write_table_csv_and_parquet(tmp_path):
    rows = {"time_s": np.array([0.0, 0.1]), "track_id": np.array([3, 4]), "label": np.array(["drone", "bird"])}
    write_table(rows, tmp_path / "t.csv")
    write_table(rows, tmp_path / "t.parquet")
    import pandas as pd

    for df in (pd.read_csv(tmp_path / "t.csv"), pd.read_parquet(tmp_path / "t.parquet")):
        assert list(df.columns) == ["time_s", "track_id", "label"]
        assert df["track_id"].tolist() == [3, 4] and df["label"].tolist() == ["drone", "bird"]
        assert df["time_s"].tolist() == [0.0, 0.1]
    with pytest.raises(InputError, match="one length"):
        write_table({"a": [1, 2], "b": [1]}, tmp_path / "x.csv")
    with pytest.raises(InputError, match="valid: .csv, .parquet"):
        write_table({"a": [1]}, tmp_path / "x.json")
