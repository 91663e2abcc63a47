"""The optional SDK1 control link: broadcast discovery, handshake, heartbeat, start/stop sampling.

Passive reception needs none of this (a sensor configured to send to this host just sends).
A Livox SDK1 sensor (Tele-15, Avia, Horizon, Mid-40/70) that waits for a host broadcasts on
UDP 55000; the host answers to the sensor's command port 65000 with a handshake naming its IP
and its data / command / IMU ports, starts sampling, and then sends a heartbeat every ~0.8 s,
without which the sensor stops streaming.

Command frame (little-endian, packed): sof 0xAA, version 1, length u16 (whole frame),
cmd_type u8 (0 command, 1 ack, 2 message), seq u16, crc16 u16 over the 7 bytes before it,
cmd_set u8, cmd_id u8, payload, crc32 u32 over everything before it. CRC-16 is MCRF4XX
(reflected 0x1021) with its register seeded 0x4C49; CRC-32 is zlib's with a seed (Livox's
0x564F580A as FastCRC applies it, which is zlib's running value 0x501AF26A); both checked in the
tests against a frame another implementation serialised. Commands (cmd_set 0): 0 broadcast
message, 1 handshake, 3 heartbeat, 4 start/stop sampling (1 / 0), 6 disconnect.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
import zlib
from dataclasses import dataclass

from liswarm.errors import InputError

__all__ = ["SensorLink", "command_frame", "crc16_livox", "crc32_livox", "parse_command_frame"]

SOF, VERSION = 0xAA, 1
CMD, ACK, MSG = 0, 1, 2
BROADCAST, HANDSHAKE, HEARTBEAT, SAMPLE, DISCONNECT = 0, 1, 3, 4, 6
_CRC32_RUNNING = 0x501AF26A  # zlib running value equal to FastCRC's seed 0x564F580A (bit-reversed)
_CRC16_SEED = 0x4C49
_PREAMBLE = struct.Struct("<BBHBH")


def _crc16_table() -> list[int]:
    table = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = (c >> 1) ^ 0x8408 if c & 1 else c >> 1
        table.append(c)
    return table


_CRC16 = _crc16_table()


def crc16_livox(data: bytes) -> int:
    """CRC-16/MCRF4XX with the register seeded 0x4C49 (the preamble check of a command frame)."""
    crc = _CRC16_SEED
    for b in data:
        crc = (crc >> 8) ^ _CRC16[(crc ^ b) & 0xFF]
    return crc


def crc32_livox(data: bytes) -> int:
    """The frame check of a command frame: zlib's CRC-32 from Livox's seed."""
    return zlib.crc32(data, _CRC32_RUNNING)


def command_frame(cmd_set: int, cmd_id: int, payload: bytes = b"", *, seq: int = 0, cmd_type: int = CMD) -> bytes:
    """One SDK1 command frame."""
    length = _PREAMBLE.size + 2 + 2 + len(payload) + 4
    head = _PREAMBLE.pack(SOF, VERSION, length, cmd_type, seq & 0xFFFF)
    body = head + struct.pack("<H", crc16_livox(head)) + bytes([cmd_set, cmd_id]) + payload
    return body + struct.pack("<I", crc32_livox(body))


@dataclass(frozen=True)
class Command:
    cmd_type: int
    seq: int
    cmd_set: int
    cmd_id: int
    payload: bytes


def parse_command_frame(data: bytes) -> Command:
    """The fields of a command frame; InputError naming the fault (sof, length, crc16, crc32)."""
    if len(data) < 15:
        raise InputError(f"command frame: {len(data)} bytes, a frame has at least 15")
    sof, _, length, cmd_type, seq = _PREAMBLE.unpack_from(data)
    if sof != SOF:
        raise InputError(f"command frame: sof 0x{sof:02X}, expected 0xAA")
    if length != len(data):
        raise InputError(f"command frame: length field {length}, datagram has {len(data)} bytes")
    if struct.unpack_from("<H", data, 7)[0] != crc16_livox(data[:7]):
        raise InputError("command frame: preamble crc16 mismatch")
    if struct.unpack_from("<I", data, length - 4)[0] != crc32_livox(data[: length - 4]):
        raise InputError("command frame: crc32 mismatch")
    return Command(cmd_type, seq, data[9], data[10], bytes(data[11 : length - 4]))


class SensorLink:
    """Connects to one SDK1 sensor and keeps it streaming to `data_port` (heartbeats in a thread).

    Args:
        sensor_ip: the sensor's address.
        data_port: the host port the receiver is bound to (points go there).
        host_ip: this host's address as the sensor should see it (default: the local address
            of a route to the sensor).
        cmd_port, imu_port: host ports named in the handshake (the SDK's 55501, 56401).
        sensor_cmd_port: the sensor's command port (65000).
        broadcast_port: where the sensor's broadcasts arrive (55000); None skips discovery.
        timeout_s: how long to wait for the broadcast and each acknowledgement.
        heartbeat_s: heartbeat period [s].
    """

    def __init__(self, sensor_ip: str, data_port: int, *, host_ip: str | None = None, cmd_port: int = 55501,
                 imu_port: int = 56401, sensor_cmd_port: int = 65000, broadcast_port: int | None = 55000,
                 timeout_s: float = 3.0, heartbeat_s: float = 0.8):
        self.sensor = (sensor_ip, int(sensor_cmd_port))
        self.data_port, self.imu_port = int(data_port), int(imu_port)
        self.broadcast_port, self.timeout_s, self.heartbeat_s = broadcast_port, float(timeout_s), float(heartbeat_s)
        self.host_ip = host_ip or _route_address(sensor_ip)
        self.broadcast_code = ""
        self.heartbeats = 0
        self._seq = 0
        try:
            self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._sock.bind(("0.0.0.0", int(cmd_port)))
        except OSError as err:
            raise InputError(f"handshake: cannot bind command port {cmd_port}: {err.strerror or err}") from None
        self.cmd_port = self._sock.getsockname()[1]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Discovery (if a broadcast port is set), handshake, start sampling, heartbeat thread."""
        try:
            if self.broadcast_port is not None:
                self.broadcast_code = self._discover()
            ip = socket.inet_aton(self.host_ip)
            self._request(HANDSHAKE, ip + struct.pack("<HHH", self.data_port, self.cmd_port, self.imu_port))
            self._request(SAMPLE, b"\x01")
        except BaseException:
            self._sock.close()
            raise
        self._thread = threading.Thread(target=self._beat, name="liswarm-livox-heartbeat", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stops sampling and disconnects (best effort: the sensor may be gone)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for cmd, payload in ((SAMPLE, b"\x00"), (DISCONNECT, b"")):
            try:
                self._send(cmd, payload)
            except OSError:
                break
        self._sock.close()

    def _discover(self) -> str:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(("0.0.0.0", int(self.broadcast_port)))
            except OSError as err:
                raise InputError(f"handshake: cannot bind broadcast port {self.broadcast_port}: "
                                 f"{err.strerror or err}") from None
            deadline = time.monotonic() + self.timeout_s
            while (left := deadline - time.monotonic()) > 0:
                sock.settimeout(left)
                try:
                    data, addr = sock.recvfrom(2048)
                except TimeoutError:
                    break
                try:
                    msg = parse_command_frame(data)
                except InputError:
                    continue
                if addr[0] == self.sensor[0] and (msg.cmd_set, msg.cmd_id) == (0, BROADCAST):
                    return msg.payload[:16].rstrip(b"\0").decode("latin-1")
        raise InputError(f"handshake: no broadcast from {self.sensor[0]} on UDP {self.broadcast_port} within "
                         f"{self.timeout_s:g} s (is it powered and on this subnet?)")

    def _send(self, cmd_id: int, payload: bytes) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        self._sock.sendto(command_frame(0, cmd_id, payload, seq=self._seq), self.sensor)
        return self._seq

    def _request(self, cmd_id: int, payload: bytes) -> Command:
        seq = self._send(cmd_id, payload)
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            self._sock.settimeout(left)
            try:
                data, _ = self._sock.recvfrom(2048)
            except TimeoutError:
                break
            try:
                ack = parse_command_frame(data)
            except InputError:
                continue
            if ack.cmd_type == ACK and ack.seq == seq and ack.cmd_id == cmd_id:
                if ack.payload[:1] != b"\x00":
                    raise InputError(f"handshake: {self.sensor[0]} refused command 0/{cmd_id} "
                                     f"(ret_code {ack.payload[:1].hex() or 'none'})")
                return ack
        raise InputError(f"handshake: no answer from {self.sensor[0]}:{self.sensor[1]} to command 0/{cmd_id} "
                         f"within {self.timeout_s:g} s")

    def _beat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            try:
                self._send(HEARTBEAT, b"")
                self.heartbeats += 1
            except OSError:
                return


def _route_address(ip: str) -> str:
    """The local address the kernel would use to reach `ip` (no packet is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect((ip, 65000))
            return s.getsockname()[0]
        except OSError as err:
            raise InputError(f"handshake: no route to {ip}: {err.strerror or err}") from None
