"""The SDK1 control link against a fake sensor on loopback: broadcast, handshake, start, heartbeat,
points to the handshake's data port, stop and disconnect; the CRCs against a frame serialised
by another implementation (shiori-unconscious/lidars, control_frame.rs test_serialize)."""

from __future__ import annotations

import socket
import struct
import threading
import time

import numpy as np
import pytest
from test_live_framing import packets_of, stream

from liswarm.errors import InputError
from liswarm.live import open_udp_source
from liswarm.live.handshake import (
    ACK,
    BROADCAST,
    DISCONNECT,
    HANDSHAKE,
    HEARTBEAT,
    MSG,
    SAMPLE,
    SensorLink,
    command_frame,
    crc16_livox,
    crc32_livox,
    parse_command_frame,
)

# a handshake frame (seq 17, host 192.168.1.50 stored byte-reversed there, ports 50000-50002)
OTHER = bytes([170, 1, 27, 0, 0, 17, 0, 29, 194, 0, 1, 50, 1, 168, 192, 80, 195, 81, 195, 82, 195,
               34, 129, 121, 236])


def test_crcs_match_another_implementation():
    assert crc16_livox(OTHER[:7]) == struct.unpack_from("<H", OTHER, 7)[0]
    assert crc32_livox(OTHER[:-4]) == struct.unpack_from("<I", OTHER, len(OTHER) - 4)[0]


def test_command_frames_round_trip_and_faults():
    frame = command_frame(0, HANDSHAKE, b"\x7f\x00\x00\x01" + struct.pack("<HHH", 1, 2, 3), seq=9)
    cmd = parse_command_frame(frame)
    assert (cmd.cmd_type, cmd.seq, cmd.cmd_set, cmd.cmd_id) == (0, 9, 0, HANDSHAKE)
    assert cmd.payload[4:] == struct.pack("<HHH", 1, 2, 3) and len(frame) == 25
    for bad in (frame[:10], b"\x55" + frame[1:], frame[:-1], frame[:8] + b"\x00" + frame[9:], frame[:-1] + b"\x00"):
        with pytest.raises(InputError):
            parse_command_frame(bad)


class FakeSensor:
    """Broadcasts until a handshake, acks commands, streams points while sampling, counts heartbeats."""

    def __init__(self, broadcast_port: int, packets: list[bytes], *, refuse: bool = False):
        self.cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.cmd.bind(("127.0.0.1", 0))
        self.cmd.settimeout(0.05)
        self.port = self.cmd.getsockname()[1]
        self.broadcast_port, self.packets, self.refuse = broadcast_port, packets, refuse
        self.log: list[tuple[int, bytes]] = []
        self.handshake = None
        self.heartbeats = 0
        self.done = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        sampling = False
        sent = 0
        t_end = time.monotonic() + 5.0
        while not self.done.is_set() and time.monotonic() < t_end:
            if self.handshake is None:
                code = b"0TFDFCE00502151".ljust(16, b"\0") + bytes([2]) + b"\0\0"  # Tele-15
                self.cmd.sendto(command_frame(0, BROADCAST, code, cmd_type=MSG), ("127.0.0.1", self.broadcast_port))
            if sampling and sent < len(self.packets):
                host, data_port = self.handshake
                for p in self.packets[sent : sent + 50]:
                    self.cmd.sendto(p, (host, data_port))
                sent += 50
            try:
                data, addr = self.cmd.recvfrom(2048)
            except TimeoutError:
                continue
            cmd = parse_command_frame(data)
            self.log.append((cmd.cmd_id, cmd.payload))
            if cmd.cmd_id == HANDSHAKE:
                ip, data_port, _, _ = struct.unpack("<4sHHH", cmd.payload)
                self.handshake = (socket.inet_ntoa(ip), data_port)
            elif cmd.cmd_id == SAMPLE:
                sampling = cmd.payload == b"\x01"
            elif cmd.cmd_id == HEARTBEAT:
                self.heartbeats += 1
            elif cmd.cmd_id == DISCONNECT:
                self.done.set()
            ret = b"\x01" if self.refuse else b"\x00"
            self.cmd.sendto(command_frame(0, cmd.cmd_id, ret, seq=cmd.seq, cmd_type=ACK), addr)

    def close(self):
        self.done.set()
        self.thread.join(2.0)
        self.cmd.close()


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_handshake_then_points_then_disconnect(rng):
    frames = stream(rng, frames=3, n=2_400)
    bport = free_port()
    sensor = FakeSensor(bport, packets_of(frames, 1))
    try:
        src = open_udp_source("udp://127.0.0.1:0", handshake="127.0.0.1", handshake_options={
            "broadcast_port": bport, "sensor_cmd_port": sensor.port, "cmd_port": 0, "heartbeat_s": 0.05,
            "timeout_s": 2.0})
        assert src.link.broadcast_code == "0TFDFCE00502151" and "handshake with 127.0.0.1" in src.description
        got = []
        deadline = time.monotonic() + 5.0
        for frame in src.frames:
            got.append(frame)
            if sum(f.point_count for f in got) >= 7_200 - 2_400 or time.monotonic() > deadline:
                time.sleep(0.3)  # some heartbeats, the last frame
                src.stop()
        assert sensor.done.wait(2.0)  # the disconnect arrived
    finally:
        sensor.close()
    assert sensor.handshake == ("127.0.0.1", src.port)
    ids = [c for c, _ in sensor.log]
    assert ids[:2] == [HANDSHAKE, SAMPLE] and ids[-2:] == [SAMPLE, DISCONNECT]
    assert sensor.log[1][1] == b"\x01" and sensor.log[-2][1] == b"\x00"
    assert sensor.heartbeats >= 2
    assert sum(f.point_count for f in got) == 7_200
    mm = np.round(frames[0].points.astype(np.float64) * 1000).astype(np.float32)
    np.testing.assert_array_equal(got[0].points, mm * np.float32(1e-3))


def test_refusal_and_silence_are_input_errors(rng):
    bport = free_port()
    sensor = FakeSensor(bport, [], refuse=True)
    try:
        with pytest.raises(InputError, match="refused"):
            SensorLink("127.0.0.1", 5, broadcast_port=bport, sensor_cmd_port=sensor.port, cmd_port=0,
                       timeout_s=1.0).start()
    finally:
        sensor.close()
    with pytest.raises(InputError, match="no broadcast"):
        SensorLink("127.0.0.1", 5, broadcast_port=free_port(), cmd_port=0, timeout_s=0.2).start()
    with pytest.raises(InputError, match="no answer"):
        SensorLink("127.0.0.1", 5, broadcast_port=None, sensor_cmd_port=free_port(), cmd_port=0,
                   timeout_s=0.2).start()
