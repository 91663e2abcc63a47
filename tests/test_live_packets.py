"""Livox packet decoder against datagrams packed here with `struct`, field by field from the
SDK headers (livox_def.h LivoxEthPacket, livox_lidar_def.h LivoxLidarEthernetPacket), and the
encoder as its inverse; every malformed kind counted by its reason."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from test_io_livox import SLOT_US, V1_TYPES, random_package_v1

from liswarm.errors import InputError
from liswarm.live.packets import SLOT, PacketDecoder
from liswarm.live.replay import PacketEncoder


def sdk1_packet(dtype: int, ts_ns: int, body: bytes, *, slot=1, lidar=2, ts_type=0) -> bytes:
    return struct.pack("<BBBBIBBQ", 5, slot, lidar, 0, 0, ts_type, dtype, ts_ns) + body


def sdk2_packet(dtype: int, ts_ns: int, body: bytes, dots: int, *, interval=0, udp=0, frame=0, crc=None) -> bytes:
    length = 36 + len(body)
    tail = struct.pack("<Q", ts_ns) + body
    crc = zlib.crc32(tail) if crc is None else crc
    return struct.pack("<BHHHHBBB12sI", 0, length, interval, dots, udp, frame, dtype, 0, b"\0" * 12, crc) + tail


def sdk2_body(rng, dtype: int, dots: int):
    body, xyz, refl = bytearray(), [], []
    for _ in range(dots):
        r = int(rng.integers(0, 256))
        if dtype == 1:
            c = [int(v) for v in rng.integers(-200_000, 200_000, 3)]
            body += struct.pack("<iiiBB", *c, r, 0)
            xyz.append(np.array(c) / 1000.0)
        elif dtype == 2:
            c = [int(v) for v in rng.integers(-30_000, 30_000, 3)]
            body += struct.pack("<hhhBB", *c, r, 0)
            xyz.append(np.array(c) / 100.0)
        else:
            d, th, ph = int(rng.integers(1, 200_000)), int(rng.integers(0, 18001)), int(rng.integers(0, 36001))
            body += struct.pack("<IHHBB", d, th, ph, r, 0)
            t, p, m = np.radians(th / 100.0), np.radians(ph / 100.0), d / 1000.0
            xyz.append((m * np.sin(t) * np.cos(p), m * np.sin(t) * np.sin(p), m * np.cos(t)))
        refl.append(r)
    return bytes(body), np.array(xyz), np.array(refl, float)


def assert_points(got: np.ndarray, want: np.ndarray) -> None:
    """Equal to float32 rounding: 20 um plus 1 ppm of the range (spherical points use float32 trig)."""
    assert got.shape == want.shape
    err = np.abs(got - want).max(axis=1)
    assert (err <= 2e-5 + 1e-6 * np.linalg.norm(want, axis=1)).all(), err.max()


def batch(datagrams: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    buf = np.zeros((max(1, len(datagrams)), SLOT), np.uint8)
    for i, d in enumerate(datagrams):
        d = d[:SLOT]
        buf[i, : len(d)] = np.frombuffer(d, np.uint8)
    return buf, np.array([min(len(d), SLOT) for d in datagrams])


@pytest.mark.parametrize("dtype", sorted(V1_TYPES))
def test_sdk1_every_point_type(rng, dtype):
    slots, returns, _ = V1_TYPES[dtype]
    packets, want_xyz, want_refl, want_t = [], [], [], []
    ts = 3_000_000_000
    for _ in range(12):  # enough intervals for the spacing to be measured after the first batch
        body, xyz, refl, slot_of = random_package_v1(rng, dtype)
        packets.append(sdk1_packet(dtype, ts, body))
        want_xyz.append(xyz)
        want_refl.append(refl)
        want_t.append(ts * 1e-9 + slot_of * SLOT_US * 1e-6)
        ts += int(slots * SLOT_US * 1000)
    dec = PacketDecoder()
    dec.decode(*batch(packets[:10]))  # measures the stream's point spacing
    got = dec.decode(*batch(packets[10:]))
    assert got.packet_count == 2 and got.count.tolist() == [slots * returns] * 2
    assert_points(got.points, np.concatenate(want_xyz[10:]))
    np.testing.assert_array_equal(got.reflectivity, np.concatenate(want_refl[10:]))
    np.testing.assert_allclose(got.times, np.concatenate(want_t[10:]), atol=1e-9)
    assert got.stream[0] == (1 << 8 | 2) and (got.seq == -1).all()
    assert dec.stats.point_packets == 12 and not dec.stats.malformed


@pytest.mark.parametrize("dtype", [1, 2, 3])
def test_sdk2_every_point_type(rng, dtype):
    body, xyz, refl = sdk2_body(rng, dtype, 96)
    body2, xyz2, refl2 = sdk2_body(rng, dtype, 40)  # another dot_num in the same batch
    pk = [sdk2_packet(dtype, 9_000_000_000, body, 96, interval=4000, udp=7, frame=3),
          sdk2_packet(dtype, 9_000_400_000, body2, 40, interval=400, udp=8, frame=3)]
    dec = PacketDecoder()
    got = dec.decode(*batch(pk))
    assert_points(got.points, np.concatenate([xyz, xyz2]))
    np.testing.assert_array_equal(got.reflectivity, np.concatenate([refl, refl2]))
    # point i of a packet: timestamp + i * time_interval [0.1 us] / dot_num
    want_t = np.r_[9.0 + np.arange(96) * 4000e-7 / 96, 9.0004 + np.arange(40) * 400e-7 / 40]
    np.testing.assert_allclose(got.times, want_t, atol=1e-9)
    assert got.seq.tolist() == [3 << 16 | 7, 3 << 16 | 8]
    assert dec.stats.crc == "verified"


def test_mixed_batch_keeps_arrival_order_and_skips_imu(rng):
    b0, x0, _, _ = random_package_v1(rng, 2)
    b1, x1, _, _ = random_package_v1(rng, 0)
    imu = sdk1_packet(6, 1_000, struct.pack("<6f", 0.0, 0.0, 0.0, 0.01, -0.02, 0.98))
    b2, x2, _ = sdk2_body(rng, 1, 96)
    pk = [sdk1_packet(2, 1_000, b0), imu, sdk1_packet(0, 2_000, b1), sdk2_packet(1, 3_000, b2, 96)]
    dec = PacketDecoder()
    got = dec.decode(*batch(pk))
    np.testing.assert_allclose(got.points, np.concatenate([x0, x1, x2]), atol=2e-5)
    assert got.first.tolist() == [0, 96, 196] and dec.stats.imu_packets == 1
    assert dec.stats.last_accel_g == pytest.approx((0.01, -0.02, 0.98))
    imu2 = struct.pack("<BHHHHBBB12sIQ", 0, 60, 0, 1, 0, 0, 0, 0, b"", 0, 0) + struct.pack("<6f", 0, 0, 0, 0, 1, 0)
    assert dec.decode(*batch([imu2])) is None and dec.stats.imu_packets == 2  # SDK2 IMU (data type 0)
    assert dec.stats.last_accel_g == (0.0, 1.0, 0.0)


def test_malformed_datagrams_counted_by_reason(rng):
    body, *_ = random_package_v1(rng, 2)
    good1 = sdk1_packet(2, 1_000, body)
    b2, *_ = sdk2_body(rng, 1, 96)
    good2 = sdk2_packet(1, 2_000, b2, 96)
    bad_crc = bytearray(good2)
    bad_crc[40] ^= 0xFF
    wrong_len = bytearray(good2)
    wrong_len[1:3] = struct.pack("<H", 1000)
    pk = [good1, good2, b"\x05\x01", good1[:-5], bytes([9]) + good1[1:], good1[:9] + bytes([42]) + good1[10:],
          bytes(bad_crc), bytes(wrong_len), good2[:30], good2[:10] + bytes([9]) + good2[11:], b"", bytes(3000)]
    dec = PacketDecoder()
    got = dec.decode(*batch(pk))
    assert got.packet_count == 2
    # 3000 zero bytes: version 0 (SDK2) whose length field 0 is not the (truncated) 2048 read
    assert dict(dec.stats.malformed) == {"short": 3, "length": 3, "version": 1, "type": 2, "crc": 1}
    assert sum(dec.stats.malformed.values()) + 2 == dec.stats.datagrams == len(pk) - 0


def test_crc_auto_gives_up_on_a_foreign_crc_variant(rng):
    b, *_ = sdk2_body(rng, 1, 96)
    pk = [sdk2_packet(1, 1_000 * i, b, 96, udp=i, crc=0x12345678) for i in range(40)]
    dec = PacketDecoder()
    assert dec.decode(*batch(pk)).packet_count == 40  # accepted: the variant could not be verified
    assert dec.stats.crc.startswith("unverified") and not dec.stats.malformed
    strict = PacketDecoder(crc="on")
    assert strict.decode(*batch(pk)) is None and strict.stats.malformed["crc"] == 40


def test_forced_sdk_and_bad_options(rng):
    b, *_ = sdk2_body(rng, 1, 96)
    pk = [sdk2_packet(1, 1_000, b, 96)]
    assert PacketDecoder(sdk=1).decode(*batch(pk)) is None  # read as SDK1: data type byte 0 != 0's size
    assert PacketDecoder(sdk=2).decode(*batch(pk)).packet_count == 1
    for kwargs in ({"sdk": 3}, {"crc": "maybe"}, {"point_spacing_s": -1.0}):
        with pytest.raises(InputError):
            PacketDecoder(**kwargs)


@pytest.mark.parametrize("sdk,data_type", [(1, 0), (1, 2), (2, 1)])
def test_encoder_is_the_decoders_inverse(rng, sdk, data_type):
    n = 1000
    t = 50.0 + np.arange(n) / 240_000
    pts = rng.uniform(-300, 300, (n, 3))
    refl = rng.integers(0, 256, n)
    packets, send = PacketEncoder(sdk=sdk, data_type=data_type).encode(t, pts, refl)
    got = PacketDecoder().decode(*batch(packets))
    real = np.arange(got.points.shape[0]) < n  # the last packet's padding rows follow
    assert (got.points[~real] == 0).all()
    # whole millimetres, scaled as every Livox reader scales them (float32 mm x float32 0.001)
    np.testing.assert_array_equal(got.points[real], np.round(pts * 1000).astype(np.float32) * np.float32(1e-3))
    np.testing.assert_array_equal(got.reflectivity[real], refl)
    np.testing.assert_allclose(got.times[real], t, atol=1e-8)
    assert send.size == len(packets) and send[-1] == t[-1]
