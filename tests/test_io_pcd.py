"""PCD reader/writer against PCD files written by hand here (ascii, binary, binary_compressed
with a small LZF compressor of this file) and, where installed, by pypcd4."""

from __future__ import annotations

import numpy as np
import pytest

import liswarm
from liswarm.errors import InputError
from liswarm.io import read_frames, write_frames, write_pcd
from liswarm.io.lzf import lzf_decompress
from liswarm.io.pcd import load_pcd


def lzf_compress(data: bytes) -> bytes:
    """Greedy LZF compressor (liblzf format): literal runs of <= 32 bytes, back-references of
    3-264 bytes within 8 KiB, overlapping references included."""
    out, lit, table, i, n = bytearray(), bytearray(), {}, 0, len(data)

    def flush():
        while lit:
            chunk = lit[:32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
            del lit[:32]

    while i < n:
        key = data[i : i + 3]
        j = table.get(key) if len(key) == 3 else None
        table[key] = i
        if j is not None and i - j - 1 < 8192:
            length = 3
            while i + length < n and length < 264 and data[j + length] == data[i + length]:
                length += 1
            flush()
            off, code = i - j - 1, length - 2
            if code < 7:
                out.append((code << 5) | (off >> 8))
            else:
                out.append((7 << 5) | (off >> 8))
                out.append(code - 7)
            out.append(off & 0xFF)
            i += length
        else:
            lit.append(data[i])
            i += 1
    flush()
    return bytes(out)


def header(fields, sizes, types, counts, n, data, extra=""):
    return (f"# .PCD v0.7\n{extra}VERSION 0.7\nFIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\n"
            f"TYPE {' '.join(types)}\nCOUNT {' '.join(map(str, counts))}\nWIDTH {n}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n").encode()


def cloud(rng, n=300):
    xyz = rng.uniform(-100, 100, (n, 3)).astype(np.float32)
    xyz[::17] = 0.0  # padding rows
    inten = rng.integers(0, 256, n).astype(np.uint8)
    t = np.sort(rng.uniform(0, 0.1, n)).astype(np.float32)
    return xyz, inten, t


def records(xyz, inten, t):
    rec = np.zeros(len(xyz), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1", (3,)), ("intensity", "u1"),
                              ("t", "<f4")])
    rec["x"], rec["y"], rec["z"], rec["intensity"], rec["t"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], inten, t
    return rec


FIELDS = (["x", "y", "z", "_", "intensity", "t"], [4, 4, 4, 1, 1, 4], ["F", "F", "F", "U", "U", "F"],
          [1, 1, 1, 3, 1, 1])


def check(frame, xyz, inten, t):
    keep = ~(xyz == 0).all(axis=1)
    np.testing.assert_array_equal(frame.points, xyz[keep])
    np.testing.assert_array_equal(frame.reflectivity, inten[keep].astype(np.float32))
    np.testing.assert_allclose(frame.offset_s, t[keep], atol=1e-6)
    assert frame.dropped_empty == int((~keep).sum())


def test_binary(tmp_path, rng):
    xyz, inten, t = cloud(rng)
    path = tmp_path / "a.pcd"
    path.write_bytes(header(*FIELDS, len(xyz), "binary") + records(xyz, inten, t).tobytes())
    check(next(read_frames(path)), xyz, inten, t)


def test_ascii(tmp_path, rng):
    xyz, inten, t = cloud(rng)
    lines = [f"{a!r} {b!r} {c!r} 1 2 3 {i} {s!r}" for (a, b, c), i, s in
             zip(xyz.tolist(), inten.tolist(), t.astype(float).tolist())]
    path = tmp_path / "a.pcd"
    path.write_bytes(header(*FIELDS, len(xyz), "ascii") + "\n".join(lines).encode() + b"\n")
    check(next(read_frames(path)), xyz, inten, t)


@pytest.mark.parametrize("native", [True, False])
def test_binary_compressed_hand_lzf(tmp_path, rng, native, monkeypatch):
    xyz, inten, t = cloud(rng)
    xyz[50:120] = xyz[50]  # repeats exercise back-references
    rec = records(xyz, inten, t)
    columns = b"".join(np.ascontiguousarray(rec[name]).tobytes() for name in rec.dtype.names)
    comp = lzf_compress(columns)
    assert len(comp) < len(columns)
    path = tmp_path / "c.pcd"
    path.write_bytes(header(*FIELDS, len(xyz), "binary_compressed")
                     + np.array([len(comp), len(columns)], "<u4").tobytes() + comp)
    if not native:
        import liswarm.io.pcd as pcd_mod

        monkeypatch.setattr(pcd_mod, "lzf_decompress", lambda d, s: lzf_decompress(d, s, native=False))
    check(next(read_frames(path)), xyz, inten, t)


def test_pure_lzf_matches_reference_codec(rng):
    lzf = pytest.importorskip("lzf")
    for n in (0, 1, 31, 33, 5000):
        data = bytes(rng.integers(0, 4, n).astype(np.uint8)) + b"abcabcabc" * (n // 9)
        comp = lzf.compress(data) if data else b""
        if comp is None:  # incompressible: python-lzf returns None
            continue
        assert lzf_decompress(comp, len(data), native=False) == data
        assert lzf_decompress(lzf_compress(data), len(data), native=False) == data


def test_binary_compressed_by_pypcd4(tmp_path, rng):
    pypcd4 = pytest.importorskip("pypcd4")
    xyz, inten, t = cloud(rng)
    arr = np.column_stack([xyz, inten.astype(np.float32), t])
    pc = pypcd4.PointCloud.from_points(arr, ("x", "y", "z", "intensity", "t"), (np.float32,) * 5)
    path = tmp_path / "p.pcd"
    pc.save(str(path), encoding=pypcd4.Encoding.BINARY_COMPRESSED)
    assert b"binary_compressed" in path.read_bytes()[:400]
    check(next(read_frames(path)), xyz, inten, t)


def test_writer_read_by_pypcd4_and_back(tmp_path, rng):
    xyz, inten, t = cloud(rng)
    frames = [liswarm.Frame.from_arrays(xyz + i, reflectivity=inten, offset_s=t, time_s=2.5 + 0.1 * i, index=i,
                                        drop_zero_rows=True) for i in range(3)]
    out = write_frames(frames, tmp_path / "frames")
    files = sorted(out.iterdir())
    assert [f.name for f in files] == ["frame_000000.pcd", "frame_000001.pcd", "frame_000002.pcd"]
    back = list(read_frames(out))
    for a, b in zip(frames, back):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.reflectivity, b.reflectivity)
        np.testing.assert_array_equal(a.offset_s, b.offset_s)
        assert b.time_s == a.time_s and b.index == a.index
    pypcd4 = pytest.importorskip("pypcd4")
    pc = pypcd4.PointCloud.from_path(str(files[1]))
    assert tuple(pc.fields) == ("x", "y", "z", "intensity", "t")
    np.testing.assert_array_equal(pc.numpy()[:, :3], frames[1].points)


def test_ascii_writer_and_nan_reflectivity(tmp_path, rng):
    xyz, _, t = cloud(rng)
    frame = liswarm.Frame.from_arrays(xyz, offset_s=t, drop_zero_rows=True)
    write_pcd(tmp_path / "a.pcd", frame, binary=False)
    back = next(read_frames(tmp_path / "a.pcd"))
    np.testing.assert_allclose(back.points, frame.points, rtol=1e-7)
    assert np.isnan(back.reflectivity).all()


def test_field_variants(tmp_path, rng):
    n = 200
    xyz = rng.uniform(-10, 10, (n, 3))
    # reflectivity as float64, absolute timestamps as f64 seconds, organised cloud with NaN rows
    rec = np.zeros(n, [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("reflectivity", "<f4"), ("timestamp", "<f8")])
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["x"][:10] = np.nan
    rec["reflectivity"] = np.arange(n)
    rec["timestamp"] = 1.7e9 + np.arange(n) * 1e-4
    path = tmp_path / "v.pcd"
    path.write_bytes(header(["x", "y", "z", "reflectivity", "timestamp"], [8, 8, 8, 4, 8], list("FFFFF"),
                            [1] * 5, n, "binary") + rec.tobytes())
    fr = next(read_frames(path))
    assert fr.dropped_invalid == 10 and fr.point_count == n - 10
    # the sweep starts at its first beam, even one without a return
    assert fr.time_s == pytest.approx(1.7e9, abs=1e-6)
    np.testing.assert_allclose(fr.offset_s, np.arange(10, n) * 1e-4, atol=1e-6)
    np.testing.assert_array_equal(fr.reflectivity, np.arange(10, n))
    # Ouster-style u32 nanosecond `t`, u16 intensity, no time → zeros
    rec = np.zeros(n, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<u4"), ("intensity", "<u2")])
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["t"] = np.arange(n) * 50_000
    rec["intensity"] = 7
    path.write_bytes(header(["x", "y", "z", "t", "intensity"], [4, 4, 4, 4, 2], list("FFFUU"), [1] * 5, n, "binary")
                     + rec.tobytes())
    fr = next(read_frames(path))
    np.testing.assert_allclose(fr.offset_s, np.arange(n) * 50e-6, rtol=1e-6)
    assert (fr.reflectivity == 7).all()


def test_nan_offsets_drop_their_rows(tmp_path, rng):
    # float offsets: the reader skips the frame's NaN/inf pass over them only when all are finite
    n = 100
    rec = np.zeros(n, [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("t", "<f4")])
    rec["x"], rec["y"], rec["z"] = rng.uniform(1, 10, (n, 3)).T
    rec["t"] = np.linspace(0, 0.09, n)
    for bad_t, dropped in ((None, 0), (np.nan, 1), (np.inf, 1)):
        if bad_t is not None:
            rec["t"][17] = bad_t
        path = tmp_path / "t.pcd"
        path.write_bytes(header(["x", "y", "z", "t"], [4] * 4, list("FFFF"), [1] * 4, n, "binary") + rec.tobytes())
        fr = next(read_frames(path))
        assert (fr.dropped_invalid, fr.point_count) == (dropped, n - dropped)
        assert np.isfinite(fr.offset_s).all()


def test_bad_pcd_files(tmp_path, rng):
    xyz, inten, t = cloud(rng, 50)
    good = header(*FIELDS, 50, "binary") + records(xyz, inten, t).tobytes()
    cases = {
        "nodata": (good.replace(b"DATA binary", b"DATX binary"), "DATA"),
        "trunc": (good[:-5], "truncated"),
        "noxyz": (good.replace(b"FIELDS x y", b"FIELDS q y"), "no x"),
        "type": (good.replace(b"TYPE F F F U", b"TYPE F F F Q"), "TYPE"),
        "kind": (good.replace(b"DATA binary", b"DATA zip"), "unsupported DATA"),
        "count": (good.replace(b"COUNT 1 1 1 3 1 1", b"COUNT 1 1 1 3 1"), "lengths differ"),
        "points": (good.replace(b"POINTS 50", b"POINTS x"), "integers"),
        "ascii": (header(*FIELDS, 2, "ascii") + b"1 2 3 0 0 0 4 five\n", "non-numeric"),
        "ascii_short": (header(*FIELDS, 3, "ascii") + b"1 2 3 0 0 0 4 5\n", "truncated"),
        "nonascii": (b"\xff\xfe" + good, "non-ASCII"),
    }
    rec = records(xyz, inten, t)
    cols = b"".join(np.ascontiguousarray(rec[k]).tobytes() for k in rec.dtype.names)
    comp = lzf_compress(cols)
    hdr = header(*FIELDS, 50, "binary_compressed")
    cases["csize"] = (hdr + np.array([len(comp) + 99, len(cols)], "<u4").tobytes() + comp, "past the end")
    cases["usize"] = (hdr + np.array([len(comp), len(cols) + 4], "<u4").tobytes() + comp, "uncompressed size")
    cases["corrupt"] = (hdr + np.array([len(comp), len(cols)], "<u4").tobytes() + b"\xff" + comp[1:], "LZF")
    cases["short8"] = (hdr + b"\x01\x02", "size header")
    for name, (raw, word) in cases.items():
        path = tmp_path / f"{name}.pcd"
        path.write_bytes(raw)
        with pytest.raises(InputError) as err:
            load_pcd(path)
        assert str(path) in str(err.value) and word in str(err.value), (name, str(err.value))


def test_lzf_decoder_rejects_bad_streams():
    for native in (True, False):
        if native:
            pytest.importorskip("lzf")
        with pytest.raises(ValueError):
            lzf_decompress(b"\x05ab", 6, native=native)  # literal run past the input end
        with pytest.raises(ValueError):
            lzf_decompress(b"\x00a\x20\x05", 10, native=native)  # reference before the start
        with pytest.raises(ValueError):
            lzf_decompress(b"\x02abc", 2, native=native)  # output overrun
