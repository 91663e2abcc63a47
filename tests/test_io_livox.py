"""LVX v1 and LVX2 readers against files packed here with `struct`, field by field from the
spec tables (Livox SDK livox_def.h; "LVX2 Specifications" v1.0), not from the reader's dtypes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from liswarm.errors import InputError
from liswarm.io import read_frames, write_frames
from liswarm.io.livox import read_livox, read_livox_header

# ---------------------------------------------------------------- independent spec writer
# v1 point data types: (slots per package, returns, spherical, struct format of one slot)
V1_TYPES = {
    0: (100, 1, False), 1: (100, 1, True), 2: (96, 1, False), 3: (96, 1, True),
    4: (48, 2, False), 5: (48, 2, True), 7: (30, 3, False), 8: (30, 3, True),
}
SLOT_US = 10.0  # point spacing of the synthetic sensor [µs]


def pack_slot_v1(dtype: int, cart: list, spher: list) -> bytes:
    """One slot of a v1 package. cart: [(x, y, z mm, refl, tag)] per return; spher:
    (theta, phi, [(depth, refl, tag)])."""
    if dtype == 0:
        x, y, z, r, _ = cart[0]
        return struct.pack("<iiiB", x, y, z, r)
    if dtype == 1:
        th, ph, [(d, r, _)] = spher
        return struct.pack("<IHHB", d, th, ph, r)
    if dtype == 2:
        return struct.pack("<iiiBB", *cart[0])
    if dtype == 3:
        th, ph, [(d, r, t)] = spher
        return struct.pack("<IHHBB", d, th, ph, r, t)
    if dtype in (4, 7):
        return b"".join(struct.pack("<iiiBB", *c) for c in cart)
    if dtype in (5, 8):
        th, ph, rets = spher
        return struct.pack("<HH", th, ph) + b"".join(struct.pack("<IBB", *ret) for ret in rets)
    raise AssertionError(dtype)


def random_package_v1(rng, dtype: int):
    """(packed points, expected xyz [m] per point, refl per point, slot index per point)."""
    slots, returns, spherical = V1_TYPES[dtype]
    body, xyz, refl, slot_of = [], [], [], []
    for s in range(slots):
        if spherical:
            th, ph = int(rng.integers(0, 18001)), int(rng.integers(0, 36001))
            rets = [(int(rng.integers(0, 200_000)) if rng.random() > 0.1 else 0, int(rng.integers(0, 256)),
                     int(rng.integers(0, 256))) for _ in range(returns)]
            body.append(pack_slot_v1(dtype, [], (th, ph, rets)))
            t, p = np.radians(th / 100.0), np.radians(ph / 100.0)
            for d, r, _ in rets:
                m = d / 1000.0
                xyz.append((m * np.sin(t) * np.cos(p), m * np.sin(t) * np.sin(p), m * np.cos(t)))
                refl.append(r)
                slot_of.append(s)
        else:
            cart = []
            for _ in range(returns):
                if rng.random() < 0.1:
                    c = (0, 0, 0, 0, 0)  # a beam with no return
                else:
                    c = tuple(int(v) for v in rng.integers(-300_000, 300_000, 3)) + (int(rng.integers(0, 256)), 1)
                cart.append(c)
                xyz.append((c[0] / 1000.0, c[1] / 1000.0, c[2] / 1000.0))
                refl.append(c[3])
                slot_of.append(s)
            body.append(pack_slot_v1(dtype, cart, []))
    return b"".join(body), np.array(xyz), np.array(refl, float), np.array(slot_of)


def public_header(version) -> bytes:
    return b"livox_tech" + b"\0" * 6 + bytes(version) + struct.pack("<I", 0xAC0EA767)


def device_v1(index=0, dev_type=3, ext=None) -> bytes:
    rpy_xyz = ext or (0.0,) * 6
    return struct.pack("<16s16sBBB6f", b"3GGDH1234567890", b"", index, dev_type, 1 if ext else 0, *rpy_xyz)


def device_v2(lidar_id=0xC0A80164, dev_type=9, ext=None) -> bytes:
    rpy_xyz = ext or (0.0,) * 6
    return struct.pack("<16s16sIBBB6f", b"47MDL9T0020193", b"", lidar_id, 247, dev_type, 1 if ext else 0, *rpy_xyz)


def pkg_header_v1(dev, dtype, ts_ns, ts_type=0) -> bytes:
    return struct.pack("<BBBBBIBBQ", dev, 5, 0, 1, 0, 0, ts_type, dtype, ts_ns)


def pkg_header_v2(lidar_id, dtype, ts_ns, length) -> bytes:
    return struct.pack("<BIBBQHBIB4s", 0, lidar_id, 8, 0, ts_ns, 0, dtype, length, 0, b"\0" * 4)


def assemble(head: bytes, frames: list[list[bytes]]) -> bytes:
    """Public/private/device headers, then frames with their 24-byte headers and offsets."""
    out = bytearray(head)
    for i, packages in enumerate(frames):
        body = b"".join(packages)
        here = len(out)
        out += struct.pack("<QQQ", here, here + 24 + len(body), i)
        out += body
    return bytes(out)


def make_v1(rng, dtypes, *, packages_per_frame=6, frames=3, t0_ns=5_000_000_000, ext=None, imu=True,
            ts_type=0):
    """A v1 file cycling through `dtypes`; returns (bytes, expected xyz, refl, times [s])."""
    head = public_header((1, 1, 0, 0)) + struct.pack("<IB", 50, 1) + device_v1(ext=ext)
    frames_out, xyz_all, refl_all, t_all = [], [], [], []
    ts = t0_ns
    k = 0
    for _ in range(frames):
        pkgs = []
        for _ in range(packages_per_frame):
            dtype = dtypes[k % len(dtypes)]
            k += 1
            slots = V1_TYPES[dtype][0]
            body, xyz, refl, slot_of = random_package_v1(rng, dtype)
            pkgs.append(pkg_header_v1(0, dtype, ts, ts_type) + body)
            xyz_all.append(xyz)
            refl_all.append(refl)
            t_all.append(ts * 1e-9 + slot_of * SLOT_US * 1e-6)
            if imu:
                pkgs.append(pkg_header_v1(0, 6, ts + 1000) + struct.pack("<6f", 0.1, 0.2, 0.3, 0.0, 0.0, 1.0))
            ts += int(slots * SLOT_US * 1000)
        frames_out.append(pkgs)
    return assemble(head, frames_out), np.concatenate(xyz_all), np.concatenate(refl_all), np.concatenate(t_all)


def make_v2(rng, dtype=1, *, packages_per_frame=5, frames=3, t0_ns=7_000_000_000, ext=None, slots=96):
    head = public_header((2, 0, 0, 0)) + struct.pack("<IB", 50, 1) + device_v2(ext=ext)
    frames_out, xyz_all, refl_all, t_all = [], [], [], []
    ts = t0_ns
    for _ in range(frames):
        pkgs = []
        for _ in range(packages_per_frame):
            body = bytearray()
            for s in range(slots):
                if dtype == 1:
                    c = [int(v) for v in rng.integers(-100_000, 100_000, 3)] if rng.random() > 0.1 else [0, 0, 0]
                    r = int(rng.integers(0, 256))
                    body += struct.pack("<iiiBB", *c, r, 0)
                    xyz_all.append(np.array(c) / 1000.0)
                else:
                    c = [int(v) for v in rng.integers(-30_000, 30_000, 3)] if rng.random() > 0.1 else [0, 0, 0]
                    r = int(rng.integers(0, 256))
                    body += struct.pack("<hhhBB", *c, r, 0)
                    xyz_all.append(np.array(c) / 100.0)
                refl_all.append(r)
                t_all.append(ts * 1e-9 + s * SLOT_US * 1e-6)
            pkgs.append(pkg_header_v2(0xC0A80164, dtype, ts, len(body)) + bytes(body))
            ts += int(slots * SLOT_US * 1000)
        frames_out.append(pkgs)
    return assemble(head, frames_out), np.array(xyz_all), np.array(refl_all, float), np.array(t_all)


def gather(frames):
    pts = np.concatenate([f.points for f in frames])
    refl = np.concatenate([f.reflectivity for f in frames])
    t = np.concatenate([f.time_s + f.offset_s.astype(np.float64) for f in frames])
    return pts, refl, t


def expected_nonzero(xyz, refl, t):
    keep = ~(xyz == 0).all(axis=1)
    return xyz[keep], refl[keep], t[keep]


def check_same(frames, xyz, refl, t, *, tol_m=2e-5):
    got_p, got_r, got_t = gather(frames)
    xyz, refl, t = expected_nonzero(xyz, refl, t)
    order = np.argsort(t, kind="stable")
    xyz, refl, t = xyz[order], refl[order], t[order]
    assert got_p.shape == xyz.shape
    np.testing.assert_allclose(got_p, xyz, atol=tol_m)
    np.testing.assert_array_equal(got_r, refl)
    np.testing.assert_allclose(got_t, t, atol=2e-8)
    assert sum(f.dropped_empty for f in frames) > 0


# ---------------------------------------------------------------- round trips
@pytest.mark.parametrize("dtype", sorted(V1_TYPES))
def test_lvx_v1_every_point_type(tmp_path, rng, dtype):
    data, xyz, refl, t = make_v1(rng, [dtype])
    path = tmp_path / f"type{dtype}.lvx"
    path.write_bytes(data)
    frames = list(read_frames(path, frame_period_s=0.01))
    tol = 2e-5 if not V1_TYPES[dtype][2] else 2e-5 * 200  # float32 trig at 200 m range
    check_same(frames, xyz, refl, t, tol_m=tol)
    for f in frames:  # frames cover [k·P, (k+1)·P)
        assert f.offset_s.min() >= 0 and f.offset_s.max() < 0.01
        assert abs(f.time_s / 0.01 - round(f.time_s / 0.01)) < 1e-6


def test_lvx_v1_mixed_types_and_imu(tmp_path, rng):
    data, xyz, refl, t = make_v1(rng, [0, 2, 4, 7, 1, 3, 5, 8], packages_per_frame=8)
    path = tmp_path / "mixed.lvx"
    path.write_bytes(data)
    check_same(list(read_frames(path, frame_period_s=0.1)), xyz, refl, t, tol_m=4e-3)


@pytest.mark.parametrize("dtype", [1, 2])
def test_lvx2_point_types(tmp_path, rng, dtype):
    data, xyz, refl, t = make_v2(rng, dtype)
    path = tmp_path / "rec.lvx2"
    path.write_bytes(data)
    check_same(list(read_frames(path, frame_period_s=0.002)), xyz, refl, t)


def test_lvx2_header_fields(tmp_path, rng):
    data, *_ = make_v2(rng, ext=(1.0, 2.0, 3.0, 0.5, -0.5, 2.0))
    path = tmp_path / "rec.lvx2"
    path.write_bytes(data)
    head = read_livox_header(path)
    assert head.version == (2, 0, 0, 0) and head.frame_duration_ms == 50
    (dev,) = head.devices
    assert dev.device_id == 0xC0A80164 and dev.device_type == 9 and dev.extrinsic_enable
    assert dev.rpy_deg == (1.0, 2.0, 3.0) and dev.xyz_m == (0.5, -0.5, 2.0)


@pytest.mark.parametrize("version", [1, 2])
def test_extrinsics_applied(tmp_path, rng, version):
    ext = (10.0, -20.0, 30.0, 1.0, 2.0, -3.0)
    make = (lambda e: make_v1(rng, [2], ext=e, imu=False)) if version == 1 else (lambda e: make_v2(rng, ext=e))
    data, xyz, refl, t = make(ext)
    path = tmp_path / f"ext.lvx{'' if version == 1 else '2'}"
    path.write_bytes(data)
    got_p, _, _ = gather(list(read_frames(path)))
    keep = ~(xyz == 0).all(axis=1)
    rot = Rotation.from_euler("ZYX", [ext[2], ext[1], ext[0]], degrees=True).as_matrix()
    want = xyz[keep] @ rot.T + np.array(ext[3:])
    np.testing.assert_allclose(got_p, want, atol=1e-4)
    raw = list(read_livox(path, extrinsics=False))
    np.testing.assert_allclose(gather(raw)[0], xyz[keep], atol=2e-5)


def test_utc_timestamps(tmp_path, rng):
    # v1 timestamp type 3: year-2000, month, day, hour, then u32 microseconds in the hour
    data, xyz, refl, _ = make_v1(rng, [2], packages_per_frame=2, frames=1, imu=False, ts_type=3)
    buf = bytearray(data)
    head_len = 24 + 5 + 59 + 24
    pkg_len = 19 + 96 * 14
    want = []
    for i in range(2):
        at = head_len + i * pkg_len + 11
        micro = 1_234_567 + i * 960
        buf[at : at + 8] = struct.pack("<BBBBI", 24, 2, 29, 13, micro)
        base = np.datetime64("2024-02-29T13:00:00", "us").astype(np.int64) * 1e-6 + micro * 1e-6
        want.append(base + np.arange(96) * SLOT_US * 1e-6)
    path = tmp_path / "utc.lvx"
    path.write_bytes(bytes(buf))
    _, _, t = gather(list(read_frames(path)))
    want = np.concatenate(want)[~(xyz == 0).all(axis=1)]
    np.testing.assert_allclose(t, want, atol=1e-6)


def test_lvx2_writer_reads_back_and_matches_spec(tmp_path, rng):
    import liswarm

    frames = [liswarm.Frame.from_arrays(rng.uniform(-40, 40, (500, 3)), reflectivity=rng.integers(0, 256, 500),
                                        offset_s=np.sort(rng.uniform(0, 0.1, 500)), time_s=3.0 + 0.1 * i, index=i)
              for i in range(4)]
    path = write_frames(frames, tmp_path / "sim.lvx2", fmt="lvx2")
    raw = path.read_bytes()
    # spec fields, parsed here with struct: header, one device (63 B), first frame + package
    assert raw[:10] == b"livox_tech" and raw[16:20] == bytes([2, 0, 0, 0])
    assert struct.unpack_from("<I", raw, 20)[0] == 0xAC0EA767
    assert struct.unpack_from("<IB", raw, 24) == (50, 1)
    cur, nxt, idx = struct.unpack_from("<QQQ", raw, 29 + 63)
    assert cur == 92 and idx == 0 and nxt <= len(raw)
    version, lidar_id, _, _, ts, _, dtype, length, _ = struct.unpack_from("<BIBBQHBIB", raw, 92 + 24)
    assert version == 0 and dtype == 1 and length == 96 * 14
    assert ts == round((3.0 + float(frames[0].offset_s[0])) * 1e9)
    x, y, z, r, _ = struct.unpack_from("<iiiBB", raw, 92 + 24 + 27)
    np.testing.assert_allclose([x / 1e3, y / 1e3, z / 1e3], frames[0].points[0], atol=6e-4)
    back = list(read_frames(path))
    got_p, got_r, _ = gather(back)
    want_p = np.concatenate([f.points for f in frames])
    assert got_p.shape == want_p.shape
    # point times are rebuilt from package stamps, so compare as sets
    np.testing.assert_allclose(np.sort(got_p, axis=0), np.sort(want_p, axis=0), atol=6e-4)
    assert np.isclose(back[0].time_s, 3.0)


# ---------------------------------------------------------------- bad files
def _read_all(path):
    return list(read_frames(path))


def _expect_error(path, *words):
    with pytest.raises(InputError) as err:
        _read_all(path)
    msg = str(err.value)
    assert str(path) in msg and "\n" not in msg
    for w in words:
        assert w in msg, msg
    return msg


@pytest.mark.parametrize("version", [1, 2])
def test_truncated_at_every_section_boundary(tmp_path, rng, version):
    data, *_ = make_v1(rng, [2, 4], packages_per_frame=3, frames=3) if version == 1 else make_v2(rng, frames=3)
    full = tmp_path / "full.lvx"
    full.write_bytes(data)
    want = _read_all(full)
    dev = 59 if version == 1 else 63
    frame_starts, at = [], 24 + 5 + dev
    while at < len(data):
        frame_starts.append(at)
        at = struct.unpack_from("<QQQ", data, at)[1]
    cuts = {0, 10, 23, 24, 28, 29, 29 + dev - 1}
    for fs in frame_starts:
        cuts |= {fs + 1, fs + 23, fs + 24, fs + 24 + 5, fs + 24 + 200}
    for cut in sorted(c for c in cuts if c < len(data)):
        path = tmp_path / f"cut{cut}.lvx"
        path.write_bytes(data[:cut])
        got = []
        with pytest.raises(InputError) as err:
            for f in read_frames(path):
                got.append(f)
        assert str(path) in str(err.value)
        assert "byte" in str(err.value)
        # frames passed on before the error are whole: identical to the full file's
        for g, w in zip(got, want):
            np.testing.assert_array_equal(g.points, w.points)
    # a cut exactly at a frame boundary is a shorter, valid recording
    path = tmp_path / "short.lvx"
    path.write_bytes(data[: frame_starts[2]])
    got = _read_all(path)
    assert 0 < sum(f.point_count for f in got) < sum(f.point_count for f in want)


def test_wrong_signature_magic_version(tmp_path, rng):
    data, *_ = make_v2(rng, frames=1)
    cases = {
        "sig": (b"livox_tecx" + data[10:], "signature"),
        "magic": (data[:20] + struct.pack("<I", 0xDEADBEEF) + data[24:], "magic"),
        "v3": (data[:16] + bytes([3, 0, 0, 0]) + data[20:], "version"),
        "v10": (data[:16] + bytes([1, 0, 0, 0]) + data[20:], "1.0"),
    }
    for name, (raw, word) in cases.items():
        path = tmp_path / f"{name}.lvx2"
        path.write_bytes(raw)
        _expect_error(path, word, "byte")


def test_offsets_and_lengths_past_end(tmp_path, rng):
    data, *_ = make_v2(rng, frames=2)
    first = 24 + 5 + 63
    # frame next_offset past the end of the file
    raw = bytearray(data)
    raw[first + 8 : first + 16] = struct.pack("<Q", len(data) + 1000)
    path = tmp_path / "next.lvx2"
    path.write_bytes(bytes(raw))
    _expect_error(path, "next_offset", f"byte {first + 8}")
    # package length past the frame end
    raw = bytearray(data)
    raw[first + 24 + 18 : first + 24 + 22] = struct.pack("<I", 10**6 * 14)
    path = tmp_path / "len.lvx2"
    path.write_bytes(bytes(raw))
    _expect_error(path, "length", f"byte {first + 24 + 18}")
    # current_offset that disagrees with the position
    raw = bytearray(data)
    raw[first : first + 8] = struct.pack("<Q", 5)
    path = tmp_path / "cur.lvx2"
    path.write_bytes(bytes(raw))
    _expect_error(path, "current_offset", f"byte {first}")
    # unknown point data type
    raw = bytearray(data)
    raw[first + 24 + 17] = 9
    path = tmp_path / "type.lvx2"
    path.write_bytes(bytes(raw))
    _expect_error(path, "data type 9", f"byte {first + 24 + 17}")
    # v1: unknown data type
    v1, *_ = make_v1(rng, [0], frames=1, imu=False)
    raw = bytearray(v1)
    raw[24 + 5 + 59 + 24 + 10] = 42
    path = tmp_path / "type.lvx"
    path.write_bytes(bytes(raw))
    _expect_error(path, "data type 42")


def test_nan_extrinsics_and_no_data(tmp_path, rng):
    data, *_ = make_v1(rng, [2], frames=1, ext=(float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0))
    path = tmp_path / "nan.lvx"
    path.write_bytes(data)
    _expect_error(path, "extrinsics", f"byte {24 + 5 + 35}")
    head = public_header((2, 0, 0, 0)) + struct.pack("<IB", 50, 1) + device_v2()
    path = tmp_path / "empty.lvx2"
    path.write_bytes(head)
    _expect_error(path, "no point packages")
    path = tmp_path / "zero.lvx2"
    path.write_bytes(b"")
    _expect_error(path, "byte 0")
