"""ROS1 / ROS2 / MCAP bags written by rosbags' own writers, read back by liswarm.io."""

from __future__ import annotations

import numpy as np
import pytest

import liswarm
from liswarm.errors import InputError
from liswarm.io import read_frames, write_frames

rosbags = pytest.importorskip("rosbags")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

# livox_ros_driver(2) msg/CustomPoint.msg and msg/CustomMsg.msg
POINT_DEF = "uint32 offset_time\nfloat32 x\nfloat32 y\nfloat32 z\nuint8 reflectivity\nuint8 tag\nuint8 line\n"
MSG_DEF = ("std_msgs/Header header\nuint64 timebase\nuint32 point_num\nuint8 lidar_id\nuint8[3] rsvd\n"
           "{pkg}/CustomPoint[] points\n")


def store_for(ros1: bool, pkg: str):
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.LATEST)
    types = get_types_from_msg(POINT_DEF, f"{pkg}/msg/CustomPoint")
    types.update(get_types_from_msg(MSG_DEF.format(pkg=pkg), f"{pkg}/msg/CustomMsg"))
    store.register(types)
    return store


def sweeps(rng, count=4, n=400, t0=1_700_000_000.0, period=0.1):
    out = []
    for i in range(count):
        xyz = rng.uniform(-60, 60, (n, 3)).astype(np.float32)
        xyz[::25] = 0.0
        out.append((t0 + i * period, xyz, rng.integers(0, 256, n).astype(np.uint8),
                    np.sort(rng.integers(0, int(period * 1e9 * 0.99), n)).astype(np.uint32)))
    return out


def header(store, stamp, ros1):
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    ns = int(round(stamp * 1e9))
    t = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    return Header(seq=0, stamp=t, frame_id="livox") if ros1 else Header(stamp=t, frame_id="livox")


def custom_msg(store, pkg, stamp, xyz, refl, offs, ros1):
    Point = store.types[f"{pkg}/msg/CustomPoint"]
    Msg = store.types[f"{pkg}/msg/CustomMsg"]
    pts = [Point(offset_time=int(o), x=float(p[0]), y=float(p[1]), z=float(p[2]), reflectivity=int(r), tag=0, line=1)
           for p, r, o in zip(xyz, refl, offs)]
    return Msg(header=header(store, stamp, ros1), timebase=int(round(stamp * 1e9)), point_num=len(pts), lidar_id=0,
               rsvd=np.zeros(3, np.uint8), points=pts)


def pc2_msg(store, stamp, xyz, refl, offs, ros1, *, time_field=True):
    Field = store.types["sensor_msgs/msg/PointField"]
    Cloud = store.types["sensor_msgs/msg/PointCloud2"]
    names = [("x", 7, "<f4"), ("y", 7, "<f4"), ("z", 7, "<f4"), ("intensity", 7, "<f4")]
    if time_field:
        names.append(("t", 6, "<u4"))  # Ouster-style u32 ns offset
    rec = np.zeros(len(xyz), [(n, d) for n, _, d in names] + [("pad", "u1", (4,))])
    rec["x"], rec["y"], rec["z"], rec["intensity"] = xyz[:, 0], xyz[:, 1], xyz[:, 2], refl
    if time_field:
        rec["t"] = offs
    fields, off = [], 0
    for n, dt, d in names:
        fields.append(Field(name=n, offset=off, datatype=dt, count=1))
        off += 4
    step = rec.dtype.itemsize
    return Cloud(header=header(store, stamp, ros1), height=1, width=len(xyz), fields=fields, is_bigendian=False,
                 point_step=step, row_step=step * len(xyz), data=np.frombuffer(rec.tobytes(), np.uint8), is_dense=False)


def check(frames, data, *, time_field=True):
    assert len(frames) == len(data)
    for f, (stamp, xyz, refl, offs) in zip(frames, data):
        keep = ~(xyz == 0).all(axis=1)
        np.testing.assert_array_equal(f.points, xyz[keep])
        np.testing.assert_array_equal(f.reflectivity, refl[keep].astype(np.float32))
        assert f.time_s == pytest.approx(stamp, abs=1e-6)
        want = offs[keep] * 1e-9 if time_field else np.zeros(keep.sum())
        np.testing.assert_allclose(f.offset_s, want, atol=1e-6)
        assert f.dropped_empty == int((~keep).sum())


@pytest.mark.parametrize("kind", ["custom", "pc2", "pc2_notime"])
def test_ros1_bag(tmp_path, rng, kind):
    pkg = "livox_ros_driver"
    store = store_for(True, pkg)
    data = sweeps(rng)
    path = tmp_path / "rec.bag"
    msgtype = f"{pkg}/msg/CustomMsg" if kind == "custom" else "sensor_msgs/msg/PointCloud2"
    with Writer1(path) as w:
        conn = w.add_connection("/livox/lidar", msgtype, typestore=store)
        other = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for stamp, xyz, refl, offs in data:
            msg = (custom_msg(store, pkg, stamp, xyz, refl, offs, True) if kind == "custom"
                   else pc2_msg(store, stamp, xyz, refl, offs, True, time_field=kind == "pc2"))
            w.write(conn, int(stamp * 1e9), store.serialize_ros1(msg, msgtype))
            w.write(other, int(stamp * 1e9), store.serialize_ros1(store.types["std_msgs/msg/String"](data="x"),
                                                                 "std_msgs/msg/String"))
    check(list(read_frames(path)), data, time_field=kind != "pc2_notime")


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("kind", ["custom", "pc2"])
def test_ros2_bag(tmp_path, rng, storage, kind):
    pkg = "livox_ros_driver2"
    store = store_for(False, pkg)
    data = sweeps(rng)
    path = tmp_path / "bag"
    msgtype = f"{pkg}/msg/CustomMsg" if kind == "custom" else "sensor_msgs/msg/PointCloud2"
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with Writer2(path, version=9, storage_plugin=plugin) as w:
        conn = w.add_connection("/livox/lidar", msgtype, typestore=store)
        for stamp, xyz, refl, offs in data:
            msg = (custom_msg(store, pkg, stamp, xyz, refl, offs, False) if kind == "custom"
                   else pc2_msg(store, stamp, xyz, refl, offs, False))
            w.write(conn, int(stamp * 1e9), store.serialize_cdr(msg, msgtype))
    check(list(read_frames(path)), data)  # the bag folder
    storage_file = next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    check(list(read_frames(storage_file)), data)  # the storage file alone


def test_50ms_packs_pair_into_100ms_frames(tmp_path, rng):
    pkg = "livox_ros_driver2"
    store = store_for(False, pkg)
    data = sweeps(rng, count=6, n=100, period=0.05)
    path = tmp_path / "bag"
    with Writer2(path, version=9) as w:
        conn = w.add_connection("/l", f"{pkg}/msg/CustomMsg", typestore=store)
        for stamp, xyz, refl, offs in data:
            w.write(conn, int(stamp * 1e9), store.serialize_cdr(custom_msg(store, pkg, stamp, xyz, refl, offs, False),
                                                                f"{pkg}/msg/CustomMsg"))
    frames = list(read_frames(path, frame_period_s=0.1))
    assert len(frames) == 3
    for k, f in enumerate(frames):
        n = sum(int((~(d[1] == 0).all(axis=1)).sum()) for d in data[2 * k : 2 * k + 2])
        assert f.point_count == n
        assert f.time_s == pytest.approx(data[2 * k][0], abs=1e-6)


def test_ros2_writer_roundtrip(tmp_path, rng):
    frames = [liswarm.Frame.from_arrays(rng.uniform(-5, 5, (300, 3)), reflectivity=rng.uniform(0, 255, 300),
                                        offset_s=np.sort(rng.uniform(0, 0.099, 300)), time_s=10.0 + 0.1 * i, index=i)
              for i in range(3)]
    path = write_frames(frames, tmp_path / "out_bag", fmt="ros2")
    # read with rosbags directly: the writer's messages are plain PointCloud2
    from rosbags.highlevel import AnyReader

    with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as r:
        msgs = [r.deserialize(raw, c.msgtype) for c, _, raw in r.messages()]
    assert [m.width for m in msgs] == [300] * 3 and msgs[0].fields[4].name == "t"
    back = list(read_frames(path))
    for a, b in zip(frames, back):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.reflectivity, b.reflectivity)
        np.testing.assert_allclose(a.time_s + a.offset_s.astype(float), b.time_s + b.offset_s.astype(float), atol=1e-6)
    with pytest.raises(InputError, match="already exists"):
        write_frames(frames, path, fmt="ros2")


def test_bad_bags(tmp_path, rng):
    path = tmp_path / "junk.bag"
    path.write_bytes(b"#ROSBAG V2.0\n" + bytes(rng.integers(0, 256, 300).astype(np.uint8)))
    with pytest.raises(InputError) as err:
        list(read_frames(path))
    assert str(path) in str(err.value)
    # a bag without point-cloud topics
    store = get_typestore(Stores.ROS1_NOETIC)
    path = tmp_path / "strings.bag"
    with Writer1(path) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        w.write(conn, 1, store.serialize_ros1(store.types["std_msgs/msg/String"](data="x"), "std_msgs/msg/String"))
    with pytest.raises(InputError, match="no PointCloud2"):
        list(read_frames(path))
    # a PointCloud2 whose data is shorter than width x point_step: names the message index
    store = store_for(True, "livox_ros_driver")
    path = tmp_path / "short.bag"
    data = sweeps(rng, count=2, n=50)
    with Writer1(path) as w:
        conn = w.add_connection("/p", "sensor_msgs/msg/PointCloud2", typestore=store)
        for i, (stamp, xyz, refl, offs) in enumerate(data):
            msg = pc2_msg(store, stamp, xyz, refl, offs, True)
            if i == 1:
                msg.data = msg.data[:-7]
            w.write(conn, int(stamp * 1e9), store.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2"))
    got = []
    with pytest.raises(InputError, match="message 1"):
        for f in read_frames(path, frame_period_s=0.05):
            got.append(f)
    assert len(got) <= 1


@pytest.mark.parametrize("ros1", [True, False])
def test_custom_msg_raw_decoder_matches_rosbags(rng, ros1):
    from liswarm.io.ros import _custom_raw

    pkg = "livox_ros_driver" if ros1 else "livox_ros_driver2"
    store = store_for(ros1, pkg)
    for n in (0, 1, 7, 96):
        stamp, xyz, refl, offs = sweeps(rng, count=1, n=n)[0]
        msg = custom_msg(store, pkg, stamp, xyz, refl, offs, ros1)
        raw = (store.serialize_ros1 if ros1 else store.serialize_cdr)(msg, f"{pkg}/msg/CustomMsg")
        parsed = _custom_raw(bytes(raw), ros1)
        assert parsed is not None  # the NumPy path, not the per-point fallback
        timebase, rec = parsed
        assert timebase == msg.timebase
        np.testing.assert_array_equal(rec["offset_time"], offs)
        np.testing.assert_array_equal(np.stack([rec["x"], rec["y"], rec["z"]], 1), xyz)
        np.testing.assert_array_equal(rec["reflectivity"], refl)
        assert (rec["line"] == 1).all()
