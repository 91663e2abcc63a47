"""ROS1 bags, ROS2 bags (sqlite3 or MCAP storage) and bare .mcap files, via rosbags.

Messages read: ``sensor_msgs/PointCloud2`` (fields x y z, intensity / reflectivity, a time
field t / time / timestamp / offset_time) and Livox ``livox_ros_driver/CustomMsg`` and
``livox_ros_driver2/CustomMsg`` (points at ``timebase + offset_time`` ns). Every point-cloud
topic of the bag is read (`topics=` narrows it). A message is never split between frames:
messages are grouped into frames of ``frame_period_s`` by their header stamp, so a 10 Hz
driver gives one frame per message and 50 ms packs pair up.

CustomMsg points are decoded from the raw serialized bytes with NumPy (rosbags would build
one Python object per point); a message whose size does not match the expected layout is
deserialized by rosbags instead.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from liswarm.errors import InputError
from liswarm.frame import Frame
from liswarm.io._common import bad, make_frame, optional_import, split_time_field

__all__ = ["read_mcap", "read_ros1", "read_ros2", "read_rosbag", "write_ros2_bag"]

_CUSTOM_POINT = """uint32 offset_time
float32 x
float32 y
float32 z
uint8 reflectivity
uint8 tag
uint8 line
"""
_CUSTOM_MSG = """std_msgs/Header header
uint64 timebase
uint32 point_num
uint8 lidar_id
uint8[3] rsvd
{pkg}/CustomPoint[] points
"""
_PC2 = "sensor_msgs/msg/PointCloud2"
_CUSTOM = ("livox_ros_driver/msg/CustomMsg", "livox_ros_driver2/msg/CustomMsg")
# PointField datatypes 1..8
_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_INTENSITY = ("intensity", "reflectivity", "i")
_TIME = ("t", "time", "timestamp", "offset_time", "time_offset")
_GROUP_SLACK = 0.25  # a message up to this fraction of a period early still starts its own frame


def _typestore(ros1: bool):
    stores = optional_import("rosbags.typesys", "ROS bags")
    store = stores.get_typestore(stores.Stores.ROS1_NOETIC if ros1 else stores.Stores.LATEST)
    types = {}
    for pkg in ("livox_ros_driver", "livox_ros_driver2"):
        types.update(stores.get_types_from_msg(_CUSTOM_POINT, f"{pkg}/msg/CustomPoint"))
        types.update(stores.get_types_from_msg(_CUSTOM_MSG.format(pkg=pkg), f"{pkg}/msg/CustomMsg"))
    store.register(types)
    return store


def _pointcloud2(msg, where: str) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Points, reflectivity and raw time field of a PointCloud2 message."""
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    endian = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _PF_TYPES:
            raise InputError(f"{where}: field {f.name!r} has unknown PointField datatype {f.datatype}")
        if f.name in names:
            continue
        code = _PF_TYPES[f.datatype]
        names.append(f.name)
        if int(f.count) <= 1:
            formats.append(code if code[-1] == "1" else endian + code)
        else:
            formats.append((endian + code, (int(f.count),)))
        offsets.append(int(f.offset))
    try:
        dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    except (ValueError, TypeError) as err:
        raise InputError(f"{where}: PointCloud2 fields do not fit point_step {step}: {err}") from None
    data = np.asarray(msg.data, np.uint8)
    row = int(msg.row_step)
    width = int(msg.width)
    if n == 0:
        rec = np.empty(0, dtype)
    elif row == width * step and data.size >= n * step:
        rec = np.frombuffer(data, dtype, count=n)
    elif row >= width * step and data.size >= row * int(msg.height):
        # rows padded to row_step: view each row separately
        rows = data[: row * int(msg.height)].reshape(int(msg.height), row)[:, : width * step]
        rec = np.frombuffer(np.ascontiguousarray(rows), dtype, count=n)
    else:
        raise InputError(f"{where}: PointCloud2 data has {data.size} bytes, {n} points x {step} need {n * step}")
    lower = {k.lower(): k for k in names}
    missing = [a for a in "xyz" if a not in lower]
    if missing:
        raise InputError(f"{where}: PointCloud2 has no {'/'.join(missing)} field (fields: {' '.join(names)})")
    xyz = np.stack([rec[lower[a]].astype(np.float32) for a in "xyz"], axis=1)
    refl = next((rec[lower[k]].astype(np.float32) for k in _INTENSITY if k in lower), None)
    t = next((rec[lower[k]] for k in _TIME if k in lower), None)
    return xyz, refl, t


def _custom_raw(raw: bytes, ros1: bool) -> tuple[int, np.ndarray] | None:
    """(timebase ns, points record) of a serialized CustomMsg, or None if the layout differs."""
    buf = memoryview(raw)
    if ros1:
        pos = 12  # seq, stamp.sec, stamp.nsec
        (flen,) = np.frombuffer(buf, "<u4", 1, pos)
        pos += 4 + int(flen)
        if pos + 20 > len(buf):
            return None
        timebase = int(np.frombuffer(buf, "<u8", 1, pos)[0])
        pos += 8 + 4 + 1 + 3
        (count,) = np.frombuffer(buf, "<u4", 1, pos)
        pos += 4
        point = np.dtype([("offset_time", "<u4"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                          ("reflectivity", "u1"), ("tag", "u1"), ("line", "u1")])
        need = pos + int(count) * point.itemsize
        if need != len(buf):
            return None
        return timebase, np.frombuffer(buf, point, int(count), pos)
    if len(buf) < 4 or bytes(buf[:2]) != b"\x00\x01":  # CDR little-endian encapsulation only
        return None
    body = buf[4:]

    def align(p, a):
        return (p + a - 1) // a * a

    pos = 8  # stamp.sec, stamp.nanosec
    (flen,) = np.frombuffer(body, "<u4", 1, pos)
    pos = align(pos + 4 + int(flen), 8)
    if pos + 20 > len(body):  # timebase, point_num, lidar_id, rsvd, sequence length
        return None
    timebase = int(np.frombuffer(body, "<u8", 1, pos)[0])
    pos = align(pos + 8, 4) + 4 + 1 + 3  # point_num, lidar_id, rsvd[3]
    pos = align(pos, 4)
    (count,) = np.frombuffer(body, "<u4", 1, pos)
    pos += 4
    count = int(count)
    # each element starts 4-aligned: 19 bytes + 1 pad
    point = np.dtype({"names": ["offset_time", "x", "y", "z", "reflectivity", "tag", "line"],
                      "formats": ["<u4", "<f4", "<f4", "<f4", "u1", "u1", "u1"],
                      "offsets": [0, 4, 8, 12, 16, 17, 18], "itemsize": 20})
    need = pos + count * 20 - (1 if count else 0)
    if not need <= len(body) <= pos + count * 20:
        return None
    if count == 0:
        return timebase, np.empty(0, point)
    padded = bytes(body[pos:]) + b"\0" * (pos + count * 20 - len(body))
    return timebase, np.frombuffer(padded, point, count)


def _stamp(msg, fallback_ns: int) -> float:
    stamp = msg.header.stamp
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return (ns if ns > 0 else fallback_ns) * 1e-9


def _decode(reader, conn, ts_ns: int, raw, ros1: bool, where: str):
    """(frame stamp [s], points, reflectivity, absolute point times [s]) of one message."""
    if conn.msgtype in _CUSTOM:
        parsed = _custom_raw(raw, ros1)
        msg = None
        if parsed is None:
            msg = reader.deserialize(raw, conn.msgtype)
            timebase = int(msg.timebase)
            pts = msg.points
            rec = {k: np.array([getattr(p, k) for p in pts]) for k in ("offset_time", "x", "y", "z", "reflectivity")}
            rec["offset_time"] = rec["offset_time"].astype(np.uint32) if len(pts) else np.zeros(0, np.uint32)
        else:
            timebase, rec = parsed
        if len(rec["x"]):
            xyz = np.stack([np.asarray(rec[a], np.float32) for a in "xyz"], axis=1)
        else:
            xyz = np.zeros((0, 3), np.float32)
        refl = np.asarray(rec["reflectivity"], np.float32)
        times = (timebase + np.asarray(rec["offset_time"], np.float64)) * 1e-9
        start = timebase * 1e-9 if timebase else ts_ns * 1e-9
        return start, xyz, refl, times
    msg = reader.deserialize(raw, conn.msgtype)
    stamp = _stamp(msg, ts_ns)
    xyz, refl, t = _pointcloud2(msg, where)
    if t is None:
        times = np.full(xyz.shape[0], stamp)
    else:
        offs, start = split_time_field(t)
        times = offs + (stamp if start is None else start)
    return stamp, xyz, refl, times


def read_rosbag(path, *, frame_period_s: float = 0.1, topics: Iterable[str] | None = None) -> Iterator[Frame]:
    """Reads the point-cloud messages of a ROS1 bag, a ROS2 bag folder, a .db3 or an .mcap file.

    Args:
        path: the bag (file or ROS2 folder).
        frame_period_s: frame length [s]; messages are grouped by their header stamps.
        topics: topics to read; default: every PointCloud2 / Livox CustomMsg topic.

    Raises:
        InputError: no point-cloud topic, a corrupt bag or message (naming the message index),
            or rosbags missing (``pip install liswarm[io]``).
    """
    path = Path(path)
    highlevel = optional_import("rosbags.highlevel", "ROS bags")
    ros1 = path.suffix.lower() == ".bag"
    wanted = None if topics is None else set(topics)
    try:
        reader = highlevel.AnyReader([path], default_typestore=_typestore(ros1))
        reader.open()
    except Exception as err:  # rosbags raises several error types for unreadable bags
        raise bad(path, "opening", f"not a readable bag: {type(err).__name__}: {err}") from None
    try:
        conns = [c for c in reader.connections if (c.msgtype == _PC2 or c.msgtype in _CUSTOM)
                 and (wanted is None or c.topic in wanted)]
        if not conns:
            found = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
            of = f" of {sorted(wanted)}" if wanted else ""
            raise bad(path, "", f"no PointCloud2 or Livox CustomMsg topic{of} (topics: {', '.join(found) or 'none'})")
        yield from _group(_messages(reader, conns, path, ros1), frame_period_s, str(path))
    finally:
        try:
            reader.close()
        except Exception:  # closing a half-broken bag must not hide the error raised above
            pass


def _messages(reader, conns, path, ros1):
    index = -1
    it = reader.messages(connections=conns)
    while True:
        index += 1
        where = f"message {index}"
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as err:
            raise bad(path, where, f"corrupt bag: {type(err).__name__}: {err}") from None
        conn, ts_ns, raw = item
        try:
            yield _decode(reader, conn, ts_ns, raw, ros1, f"{path}: {where} on {conn.topic}")
        except InputError:
            raise
        except Exception as err:
            raise bad(path, f"{where} on {conn.topic}",
                      f"cannot decode {conn.msgtype}: {type(err).__name__}: {err}") from None


def _group(messages, period: float, source: str) -> Iterator[Frame]:
    """Messages into frames of `period` by stamp (never splitting a message)."""
    t0 = None
    current, parts = None, []
    index = 0

    def emit():
        nonlocal index
        start = min(p[0] for p in parts)
        times = np.concatenate([p[3] for p in parts])
        if times.size:
            start = min(start, float(np.nanmin(times))) if np.isfinite(times).any() else start
        refl = [p[2] for p in parts]
        frame = make_frame(
            np.concatenate([p[1] for p in parts]),
            None if all(r is None for r in refl) else np.concatenate(
                [r if r is not None else np.full(p[1].shape[0], np.nan, np.float32) for r, p in zip(refl, parts)]),
            times - start,
            time_s=start,
            index=index,
            source=source,
        )
        index += 1
        return frame

    for stamp, xyz, refl, times in messages:
        if t0 is None:
            t0 = stamp
        k = int(np.floor((stamp - t0) / period + _GROUP_SLACK))
        if current is not None and k > current and parts:
            yield emit()
            parts = []
        if current is None or k > current:
            current = k
        parts.append((stamp, xyz, refl, times))
    if parts:
        yield emit()


def read_ros1(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """Registry entry for ROS1 ``.bag`` files."""
    return read_rosbag(path, frame_period_s=frame_period_s)


def read_ros2(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """Registry entry for ROS2 bags: a folder with metadata.yaml, its .db3, or metadata.yaml itself."""
    path = Path(path)
    if path.name == "metadata.yaml":
        path = path.parent
    return read_rosbag(path, frame_period_s=frame_period_s)


def read_mcap(path, *, frame_period_s: float = 0.1) -> Iterator[Frame]:
    """Registry entry for bare ``.mcap`` files (ROS2 messages)."""
    return read_rosbag(path, frame_period_s=frame_period_s)


def write_ros2_bag(path, frames: Iterable[Frame], *, topic: str = "/livox/points", frame_id: str = "livox_frame",
                   storage: str = "sqlite3") -> Path:
    """Writes frames as a ROS2 bag of ``sensor_msgs/msg/PointCloud2``, one message per frame.

    Fields: x y z intensity (float32) and t (float32, offset from the stamp [s]); the stamp is
    the frame's ``time_s``.

    Args:
        path: bag folder to create (must not exist).
        frames: the frames.
        topic: topic name.
        frame_id: header frame id.
        storage: "sqlite3" or "mcap".

    Returns:
        The bag folder.
    """
    path = Path(path)
    rosbag2 = optional_import("rosbags.rosbag2", "ROS bags")
    store = _typestore(False)
    PointCloud2 = store.types[_PC2]
    PointField = store.types["sensor_msgs/msg/PointField"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    names = ("x", "y", "z", "intensity", "t")
    fields = [PointField(name=n, offset=4 * i, datatype=7, count=1) for i, n in enumerate(names)]
    plugin = {"sqlite3": rosbag2.StoragePlugin.SQLITE3, "mcap": rosbag2.StoragePlugin.MCAP}.get(storage)
    if plugin is None:
        raise InputError(f"storage: unknown ROS2 storage {storage!r} (valid: sqlite3, mcap)")
    if path.exists():
        raise InputError(f"{path}: already exists; a ROS2 bag is written to a new folder")
    with rosbag2.Writer(path, version=9, storage_plugin=plugin) as writer:
        conn = writer.add_connection(topic, _PC2, typestore=store)
        for frame in frames:
            rec = np.empty(frame.point_count, [(n, "<f4") for n in ("x", "y", "z", "intensity", "t")])
            rec["x"], rec["y"], rec["z"] = frame.points.T
            rec["intensity"], rec["t"] = frame.reflectivity, frame.offset_s
            ns = int(round(frame.time_s * 1e9))
            if ns < 0:
                raise InputError(f"write_ros2_bag: frame {frame.index} has a negative time {frame.time_s}")
            msg = PointCloud2(
                header=Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id),
                height=1, width=frame.point_count, fields=fields, is_bigendian=False, point_step=20,
                row_step=20 * frame.point_count, data=np.frombuffer(rec.tobytes(), np.uint8), is_dense=True,
            )
            writer.write(conn, ns, store.serialize_cdr(msg, _PC2))
    return path
