"""The UDP receiver on loopback (127.0.0.1 only, bounded time): replay -> receive gives the file
reader's frames; faults injected on the wire are handled and counted; a slow consumer loses
whole oldest frames, counted; bad urls and ports fail with an InputError."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from test_live_framing import assert_same, packets_of, stream

from liswarm.errors import InputError
from liswarm.io import read_frames, write_lvx2
from liswarm.live import open_udp_source, replay
from liswarm.live.replay import parse_udp_url, send_packets


def receive(packets, *, pause_s=0.3, **kwargs):
    """Sends datagrams to a fresh receiver; returns (frames, stats) after the idle flush."""
    src = open_udp_source("udp://127.0.0.1:0", **kwargs)
    with src:
        send_packets(((p, 0.0) for p in packets), f"udp://127.0.0.1:{src.port}", rate=0)
        time.sleep(pause_s)
        src.stop()
        frames = list(src.frames)
    return frames, src.stats


@pytest.fixture
def recording(tmp_path, rng):
    frames = stream(rng)
    path = write_lvx2(tmp_path / "s.lvx2", frames)
    return frames, path, list(read_frames(path))


@pytest.mark.parametrize("sdk", [1, 2])
def test_replay_then_receive_gives_the_files_frames(recording, sdk):
    _, path, want = recording
    src = open_udp_source("udp://127.0.0.1:0", duration_s=5.0)
    with src:
        sent = replay(path, f"udp://127.0.0.1:{src.port}", sdk=sdk, rate=0)
        time.sleep(0.3)
        src.stop()
        got = list(src.frames)
    assert (sent.packets, sent.points, sent.frames) == (750, 72_000, 3)
    assert_same(got, want)
    s = src.stats
    assert (s.datagrams, s.packets, s.points, s.lost, s.frames, s.frames_dropped) == (750, 750, 72_000, 0, 3, 0)
    assert s.crc == ("verified" if sdk == 2 else "not seen")
    assert s.rcvbuf_bytes >= 212_992 and "SO_RCVBUF" in src.description


def test_replay_paces_at_the_recorded_rate(recording):
    _, path, _ = recording
    src = open_udp_source("udp://127.0.0.1:0")
    with src:
        sent = replay(path, f"udp://127.0.0.1:{src.port}", sdk=2, rate=2.0)
    # 0.3 s of points at twice the pace: about 0.15 s (the first packet goes at once)
    assert 0.12 <= sent.seconds < 1.0


def test_faults_on_the_wire_are_counted(recording):
    frames, _, want = recording
    pk = packets_of(frames, 2)
    wire = list(pk)
    wire[10], wire[12] = wire[12], wire[10]  # reordered (RFC 4737: 11 and 10 arrive after 12)
    del wire[100:103]  # lost
    wire.insert(200, wire[199])  # duplicate
    wire.insert(300, wire[300][:500])  # truncated
    wire.insert(301, b"\x07garbage" * 20)  # garbage (unknown version)
    wire.insert(302, b"")  # empty datagram
    got, s = receive(wire)
    assert s.lost == 3 and s.reordered == 2 and s.duplicates == 1
    assert s.malformed == {"length": 1, "version": 1, "short": 1}
    assert [f.time_s for f in got] == [f.time_s for f in want]
    assert sum(f.point_count for f in got) == 72_000 - 3 * 96


def test_sensor_stopping_mid_frame(recording):
    frames, _, want = recording
    pk = packets_of(frames, 1)[:380]  # stops inside frame 1
    got, s = receive(pk, idle_s=0.05)
    assert [f.time_s for f in got] == [want[0].time_s, want[1].time_s]
    assert got[1].point_count == 130 * 96 and s.partial_flushes == 1
    np.testing.assert_array_equal(got[1].points, want[1].points[: 130 * 96])


def test_slow_consumer_loses_whole_oldest_frames(rng):
    frames = stream(rng, frames=8, n=2_400)
    pk = packets_of(frames, 2)
    src = open_udp_source("udp://127.0.0.1:0", queue_frames=2)
    with src:
        send_packets(((p, 0.0) for p in pk), f"udp://127.0.0.1:{src.port}", rate=0)
        time.sleep(0.4)  # nobody reads: the queue keeps the newest 2
        src.stop()
        got = list(src.frames)
    s = src.stats
    assert s.frames == 8 and s.frames_dropped == 6 and s.lost == 0
    assert [f.time_s for f in got] == pytest.approx([frames[6].time_s, frames[7].time_s])
    assert [f.point_count for f in got] == [2_400, 2_400]


def test_duration_ends_the_stream():
    src = open_udp_source("udp://127.0.0.1:0", duration_s=0.2)
    t = time.monotonic()
    assert list(src.frames) == []
    assert time.monotonic() - t < 2.0


def test_bad_urls_and_ports():
    for url in ("tcp://127.0.0.1:1", "udp://127.0.0.1", "udp://127.0.0.1:99999", "udp://:x"):
        with pytest.raises(InputError):
            parse_udp_url(url)
    with pytest.raises(InputError):
        open_udp_source("udp://127.0.0.1:0", sdk=3)
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    try:
        with pytest.raises(InputError, match="cannot bind"):
            open_udp_source(f"udp://192.0.2.1:{taken.getsockname()[1]}")  # an address this host lacks
    finally:
        taken.close()
