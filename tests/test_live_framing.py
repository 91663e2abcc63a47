"""Packets -> frames: against the file reader's frames of the same points, with loss, reordering,
duplicates, late packets and a sensor stopping mid-frame injected and counted."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io import read_frames, write_lvx2
from liswarm.live.framing import Framer, PacketOrder
from liswarm.live.packets import SLOT, PacketDecoder
from liswarm.live.replay import PacketEncoder

RATE = 240_000  # points/s
T0 = 500.0


def stream(rng, frames=3, n=24_000):
    """Frames of evenly spaced points (a sensor's stream), 0.1 s each from T0."""
    out = []
    for i in range(frames):
        pts = rng.uniform(-60, 60, (n, 3))
        out.append(Frame.from_arrays(pts, reflectivity=rng.integers(0, 256, n), offset_s=np.arange(n) / RATE,
                                     time_s=T0 + 0.1 * i, index=i))
    return out


def packets_of(frames, sdk):
    enc = PacketEncoder(sdk=sdk)
    out = []
    for f in frames:
        pk, _ = enc.encode(f.time_s + f.offset_s.astype(np.float64), f.points, f.reflectivity, frame_cnt=f.index)
        out += pk
    return out


def batches(packets, per=32, idle_after=None):
    """Decoded batches of `per` datagrams; a None (idle mark) after packet `idle_after`."""
    dec = PacketDecoder(point_spacing_s=1 / RATE)
    for a in range(0, len(packets), per):
        chunk = packets[a : a + per]
        buf = np.zeros((len(chunk), SLOT), np.uint8)
        for i, d in enumerate(chunk):
            buf[i, : len(d)] = np.frombuffer(d, np.uint8)
        yield dec.decode(buf, [len(d) for d in chunk])
        if idle_after is not None and a <= idle_after < a + per:
            yield None


@pytest.fixture
def recording(tmp_path, rng):
    frames = stream(rng)
    path = write_lvx2(tmp_path / "s.lvx2", frames)
    return frames, list(read_frames(path))


def assert_same(got, want):
    assert [f.time_s for f in got] == [f.time_s for f in want]
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g.points, w.points)
        np.testing.assert_array_equal(g.reflectivity, w.reflectivity)
        np.testing.assert_allclose(g.offset_s, w.offset_s, atol=1e-6)


@pytest.mark.parametrize("sdk", [1, 2])
def test_clean_stream_gives_the_file_readers_frames(recording, sdk):
    frames, want = recording
    framer = Framer(frame_period_s=0.1)
    got = list(framer.frames(batches(packets_of(frames, sdk))))
    assert_same(got, want)
    assert [f.index for f in got] == [0, 1, 2]
    s = framer.order.stats
    assert (s.packets, s.lost, s.duplicates, s.reordered, s.late) == (750, 0, 0, 0, 0)


@pytest.mark.parametrize("sdk", [1, 2])
def test_loss_counted(recording, sdk):
    frames, want = recording
    pk = packets_of(frames, sdk)
    gone = [10, 11, 12, 300, 700]
    framer = Framer(frame_period_s=0.1)
    got = list(framer.frames(batches([p for i, p in enumerate(pk) if i not in gone])))
    assert framer.order.stats.lost == len(gone)
    assert sum(f.point_count for f in got) == sum(f.point_count for f in want) - 96 * len(gone)


def test_reordering_within_the_window_is_undone(recording):
    frames, want = recording
    pk = packets_of(frames, 2)
    for a, b in [(5, 9), (100, 101), (400, 431), (31, 33)]:  # across batch edges too (32 a batch)
        pk[a], pk[b] = pk[b], pk[a]
    framer = Framer(frame_period_s=0.1, reorder_s=0.02)
    got = list(framer.frames(batches(pk)))
    assert_same(got, want)
    s = framer.order.stats
    # RFC 4737's count: a packet is reordered when a later one arrived before it (5<->9: 6, 7, 8, 5)
    assert s.reordered == 4 + 1 + 31 + 2 and s.lost == 0 and s.late == 0


def test_duplicates_dropped(recording):
    frames, want = recording
    pk = packets_of(frames, 1)
    dup = pk[:40] + pk[20:30] + pk[40:500] + [pk[3]] + pk[500:]  # a burst and a very late copy
    framer = Framer(frame_period_s=0.1)
    got = list(framer.frames(batches(dup)))
    assert_same(got, want)
    assert framer.order.stats.duplicates == 11


def test_packet_beyond_the_window_is_late(recording):
    frames, _ = recording
    pk = packets_of(frames, 2)
    moved = pk[:50] + pk[51:200] + [pk[50]] + pk[200:]  # 150 packets (60 ms) late: past a 10 ms window
    framer = Framer(frame_period_s=0.1, reorder_s=0.01)
    got = list(framer.frames(batches(moved)))
    s = framer.order.stats
    assert s.late == 1 and s.lost == 1  # its place was released as a gap
    assert sum(f.point_count for f in got) == 72_000 - 96


def test_sensor_stopping_mid_frame_flushes_it(recording):
    frames, want = recording
    pk = packets_of(frames, 2)
    cut = 380  # inside frame 1 (packets 250-499)
    framer = Framer(frame_period_s=0.1)
    got = list(framer.frames(batches(pk[:cut], idle_after=cut - 1)))
    assert framer.flushes == 1
    assert [f.time_s for f in got] == [want[0].time_s, want[1].time_s]
    assert got[1].point_count == (cut - 250) * 96
    np.testing.assert_array_equal(got[1].points, want[1].points[: got[1].point_count])
    # the stream resumes: packets of the flushed frame are late, the next frame is whole
    framer2 = Framer(frame_period_s=0.1)
    got2 = list(framer2.frames(itertools.chain(batches(pk[:cut], idle_after=cut - 1), batches(pk[cut + 20 :]))))
    assert [f.time_s for f in got2] == [w.time_s for w in want]
    assert framer2.order.stats.late == 500 - (cut + 20)  # the rest of frame 1
    assert framer2.order.stats.lost == 500 - cut  # the counter gap from packet cut-1 to 500
    np.testing.assert_array_equal(got2[2].points, want[2].points)


def test_bad_options():
    with pytest.raises(InputError):
        Framer(frame_period_s=0.0)
    with pytest.raises(InputError):
        PacketOrder(reorder_s=float("nan"))


def test_clock_stepping_back_starts_afresh(recording, rng):
    frames, want = recording
    before = packets_of(frames, 2)
    again = stream(rng, frames=2)  # the sensor rebooted: its clock restarts 100 s earlier
    for f in again:
        f.time_s -= 100.0
    framer = Framer(frame_period_s=0.1)
    got = list(framer.frames(batches(before + packets_of(again, 2))))
    assert [f.time_s for f in got] == pytest.approx([w.time_s for w in want] + [T0 - 100.0, T0 - 99.9])
    assert framer.order.stats.clock_jumps == 1 and framer.order.stats.late == 0
    assert sum(f.point_count for f in got) == 5 * 24_000
