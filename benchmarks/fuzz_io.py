"""Property-based fuzzing of every binary reader of liswarm.io and the live packet decoder (hypothesis).

For each format a small valid file is made (LVX v1 by the spec writer of tests/test_io_livox.py,
the rest by liswarm's writers, laspy, plyfile or rosbags), then hypothesis mutates it: random
truncation, byte flips, and length/offset/count fields overwritten with extreme values. Each
case must end in success (all frames read) or `liswarm.InputError`; anything else (another
exception, a hang past --timeout seconds) is a failure. Prints one row per reader and writes JSON.
The Livox UDP packet decoder (`liswarm.live`, formats sdk1_packets and sdk2_packets) gets a
stream of valid datagrams of every data type, mutated the same way as one blob and then also
cut, lengthened, duplicated and swapped datagram by datagram; decoding and framing it must never
raise at all (a bad datagram is counted and skipped).

    python benchmarks/fuzz_io.py --cases 10000 --json out/fuzz_io.json
"""

from __future__ import annotations

import argparse
import json
import signal
import struct
import sys
import tempfile
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import liswarm
from liswarm.errors import InputError
from liswarm.io import read_frames, write_frames

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang()


def seed_files(tmp: Path) -> dict[str, tuple[Path, list[int]]]:
    """format -> (valid file, byte offsets of its length/offset/count fields)."""
    rng = np.random.default_rng(7)
    frames = [liswarm.Frame.from_arrays(rng.uniform(-20, 20, (150, 3)), reflectivity=rng.integers(0, 256, 150),
                                        offset_s=np.sort(rng.uniform(0, 0.099, 150)), time_s=1.0 + 0.1 * i, index=i)
              for i in range(3)]
    out = {}
    from test_io_livox import make_v1  # the independent struct-packed spec writer

    data, *_ = make_v1(rng, [0, 2, 4, 5, 7], packages_per_frame=3, frames=3)
    p = tmp / "seed.lvx"
    p.write_bytes(data)
    out["lvx"] = (p, _livox_fields(data, 59))
    p = write_frames(frames, tmp / "seed.lvx2", fmt="lvx2")
    out["lvx2"] = (p, _livox_fields(p.read_bytes(), 63))
    folder = write_frames(frames[:1], tmp / "pcd", fmt="pcd")
    p = folder / "frame_000000.pcd"
    out["pcd_binary"] = (p, _pcd_fields(p.read_bytes()))
    try:
        import pypcd4

        arr = np.column_stack([frames[0].points, frames[0].reflectivity, frames[0].offset_s])
        p = tmp / "seed_c.pcd"
        pypcd4.PointCloud.from_points(arr, ("x", "y", "z", "intensity", "t"), (np.float32,) * 5).save(
            str(p), encoding=pypcd4.Encoding.BINARY_COMPRESSED)
        raw = p.read_bytes()
        body = raw.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
        out["pcd_compressed"] = (p, _pcd_fields(raw) + [body, body + 4])
    except ImportError:
        pass
    p = write_frames(frames, tmp / "seed.las", fmt="las")
    out["las"] = (p, [94, 96, 104, 107, 247, 255])  # header size, offset to points, point count fields
    p = write_frames(frames, tmp / "seed.laz", fmt="laz")
    out["laz"] = (p, [94, 96, 104, 107, 247, 255])
    import plyfile

    vert = np.zeros(150, [("x", "f4"), ("y", "f4"), ("z", "f4"), ("intensity", "u1")])
    vert["x"], vert["y"], vert["z"] = frames[0].points.T
    p = tmp / "seed.ply"
    plyfile.PlyData([plyfile.PlyElement.describe(vert, "vertex")]).write(str(p))
    out["ply_binary"] = (p, [])
    p = write_frames(frames, tmp / "bag2", fmt="ros2")
    out["ros2_db3"] = (next(p.glob("*.db3")), [])
    from liswarm.io.ros import write_ros2_bag

    p = write_ros2_bag(tmp / "bagm", frames, storage="mcap")
    out["mcap"] = (next(p.glob("*.mcap")), [])
    out["ros1_bag"] = (_ros1_seed(tmp, frames), [])
    p = tmp / "seed.npy"
    np.save(p, np.stack([f.points for f in frames]))
    out["npy"] = (p, [8, 9])
    p = tmp / "seed.npz"
    np.savez_compressed(p, points=np.stack([f.points for f in frames]), time_s=np.array([f.time_s for f in frames]))
    out["npz"] = (p, [])
    return out


def _livox_fields(data: bytes, dev: int) -> list[int]:
    fields = [16, 20, 24, 28, 29 + 32]
    at = 29 + dev
    while at + 24 <= len(data):
        fields += [at, at + 8, at + 16, at + 24 + 10, at + 24 + 17, at + 24 + 18]
        nxt = struct.unpack_from("<Q", data, at + 8)[0]
        if nxt <= at:
            break
        at = nxt
    return fields


def _pcd_fields(raw: bytes) -> list[int]:
    return [raw.index(k) + len(k) + 1 for k in (b"WIDTH", b"POINTS", b"SIZE", b"COUNT") if k in raw]


def _ros1_seed(tmp: Path, frames) -> Path:
    from rosbags.rosbag1 import Writer
    from test_io_ros import pc2_msg, store_for

    store = store_for(True, "livox_ros_driver")
    p = tmp / "seed.bag"
    with Writer(p) as w:
        conn = w.add_connection("/p", "sensor_msgs/msg/PointCloud2", typestore=store)
        for f in frames:
            msg = pc2_msg(store, f.time_s, f.points, f.reflectivity.astype(np.uint8),
                          (f.offset_s * 1e9).astype(np.uint32), True)
            w.write(conn, int(f.time_s * 1e9), store.serialize_ros1(msg, "sensor_msgs/msg/PointCloud2"))
    return p


def mutations(size: int, fields: list[int]):
    flip = st.tuples(st.integers(0, max(0, size - 1)), st.integers(0, 255))
    edges = [0, 1, 0x7F, 0xFF, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF, 2**63, 2**64 - 1]
    value = st.sampled_from(edges) | st.integers(0, 2**64 - 1)
    field = st.tuples(st.sampled_from(fields or [0]), value, st.sampled_from([1, 2, 4, 8]))
    return st.tuples(
        st.one_of(st.none(), st.integers(0, size)),  # truncate at
        st.lists(flip, max_size=6),
        st.lists(field, max_size=3) if fields else st.just([]),
    )


def mutate(raw: bytes, mut) -> bytes:
    cut, flips, fields = mut
    b = bytearray(raw)
    for pos, val in flips:
        if pos < len(b):
            b[pos] = val
    for pos, val, width in fields:
        chunk = (val % (1 << (8 * width))).to_bytes(width, "little")
        b[pos : pos + width] = chunk[: max(0, len(b) - pos)]
    return bytes(b[:cut] if cut is not None else b)


def fuzz_one(name: str, seed: Path, fields: list[int], cases: int, timeout: float, work: Path,
             budget_s: float = float("inf")) -> dict:
    raw = seed.read_bytes()
    outcome: Counter = Counter()
    failures: list[str] = []
    target = work / name
    target.mkdir()
    if seed.suffix in (".db3", ".mcap") and (seed.parent / "metadata.yaml").exists():
        pass  # read the storage file alone: the mutated bytes are all there is
    path = target / seed.name

    @settings(max_examples=cases, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(mutations(len(raw), fields))
    def case(mut):
        if time.perf_counter() > stop_at:  # over budget: the rest are generated but not run
            outcome["skipped"] += 1
            return
        done = outcome["ok"] + outcome["InputError"] + outcome["hang"] + outcome["crash"]
        if done and done % 1000 == 0:
            print(f"  {name}: {done} cases, {dict(outcome)}", flush=True)
        path.write_bytes(mutate(raw, mut))
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            points = sum(f.point_count for f in read_frames(path))
            outcome["ok"] += 1
            outcome["points"] += points
        except InputError as err:
            assert "\n" not in str(err)
            outcome["InputError"] += 1
        except Hang:
            outcome["hang"] += 1
            failures.append(f"hang > {timeout}s: {mut!r:.200}")
        except Exception as err:  # any other exception is a reader bug
            outcome["crash"] += 1
            if len(failures) < 5:
                failures.append(f"{type(err).__name__}: {err!s:.200} | {mut!r:.200} | "
                                f"{traceback.format_exc().splitlines()[-3].strip()}")
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)

    t = time.perf_counter()
    stop_at = t + budget_s
    case()
    return {"format": name, "cases": outcome["ok"] + outcome["InputError"] + outcome["hang"] + outcome["crash"],
            "ok": outcome["ok"], "input_error": outcome["InputError"], "crash": outcome["crash"],
            "hang": outcome["hang"], "not_run_over_budget": outcome["skipped"],
            "seconds": time.perf_counter() - t, "failures": failures}


def seed_packets(rng) -> dict[str, tuple[list[bytes], list[int]]]:
    """format -> (valid datagrams of every data type, blob offsets of their header fields)."""
    from test_io_livox import random_package_v1
    from test_live_packets import sdk1_packet, sdk2_body, sdk2_packet

    one, ts = [], 4_000_000_000
    for dtype in (0, 1, 2, 3, 4, 5, 6, 7, 8, 2, 2):
        body = struct.pack("<6f", 0, 0, 0, 0, 0, 1) if dtype == 6 else random_package_v1(rng, dtype)[0]
        one.append(sdk1_packet(dtype, ts, body, ts_type=3 if dtype == 3 else 0))
        ts += 400_000
    two = []
    for i, (dtype, dots) in enumerate([(1, 96), (2, 96), (3, 96), (1, 40), (1, 96), (2, 10)]):
        two.append(sdk2_packet(dtype, 8_000_000_000 + 400_000 * i, sdk2_body(rng, dtype, dots)[0], dots,
                               interval=4000, udp=i, frame=1))
    two.append(struct.pack("<BHHHHBBB12sIQ", 0, 60, 0, 1, 6, 1, 0, 0, b"", 0, 0) + bytes(24))  # IMU
    out = {}
    for name, grams, heads in (("sdk1_packets", one, [0, 4, 8, 9, 10, 14]),  # header field offsets
                               ("sdk2_packets", two, [0, 1, 3, 5, 7, 9, 10, 24, 28])):
        at = np.cumsum([0] + [len(g) for g in grams[:-1]])
        out[name] = (grams, [int(a) + h for a in at for h in heads])
    return out


def packet_mutations(count: int, size: int, fields: list[int]):
    per = st.tuples(st.integers(0, count - 1), st.integers(0, 2100))  # datagram, new length
    pair = st.tuples(st.integers(0, count - 1), st.integers(0, count - 1))
    return st.tuples(mutations(size, fields), st.lists(per, max_size=3), st.lists(pair, max_size=3),
                     st.lists(pair, max_size=2), st.integers(1, 8))


def mutate_packets(grams: list[bytes], mut) -> tuple[list[bytes], int]:
    blob_mut, resize, swaps, dups, per_batch = mut
    cuts = np.cumsum([len(g) for g in grams])[:-1].tolist()
    blob = mutate(b"".join(grams), blob_mut)
    out = [blob[a:b] for a, b in zip([0] + cuts, cuts + [len(blob)])]
    for i, n in resize:  # cut short, or lengthened with the bytes of the next datagram / zeros
        out[i] = (out[i] + (out[(i + 1) % len(out)] * 2) + bytes(n))[:n]
    for i, j in swaps:
        out[i], out[j] = out[j], out[i]
    for i, j in dups:
        out.insert(j, out[i])
    return out, per_batch


def fuzz_packets(name: str, grams: list[bytes], fields: list[int], cases: int, timeout: float,
                 budget_s: float = float("inf")) -> dict:
    from liswarm.live.framing import Framer
    from liswarm.live.packets import SLOT, PacketDecoder

    outcome: Counter = Counter()
    failures: list[str] = []
    size = sum(len(g) for g in grams)

    def run(datagrams, per_batch) -> int:
        dec = PacketDecoder(sdk=None)
        framer = Framer(frame_period_s=0.001, reorder_s=0.0005)
        buf = np.zeros((per_batch, SLOT), np.uint8)

        def batches():
            for a in range(0, len(datagrams), per_batch):
                part = datagrams[a : a + per_batch]
                buf[:] = 0xEE  # stale bytes of earlier datagrams must not leak into a short one
                for i, d in enumerate(part):
                    d = d[:SLOT]
                    buf[i, : len(d)] = np.frombuffer(d, np.uint8)
                yield dec.decode(buf, [min(len(d), SLOT) for d in part])
                if a == 0:
                    yield None  # an idle flush between batches

        return sum(f.point_count for f in framer.frames(batches()))

    @settings(max_examples=cases, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck))
    @given(packet_mutations(len(grams), size, fields))
    def case(mut):
        if time.perf_counter() > stop_at:
            outcome["skipped"] += 1
            return
        datagrams, per_batch = mutate_packets(grams, mut)
        signal.setitimer(signal.ITIMER_REAL, timeout)
        try:
            outcome["points"] += run(datagrams, per_batch)
            outcome["ok"] += 1
        except Hang:
            outcome["hang"] += 1
            failures.append(f"hang > {timeout}s: {mut!r:.200}")
        except Exception as err:  # noqa: BLE001 - a packet decoder never raises: bad datagrams are counted
            outcome["crash"] += 1
            if len(failures) < 5:
                failures.append(f"{type(err).__name__}: {err!s:.200} | {mut!r:.200} | "
                                f"{traceback.format_exc().splitlines()[-3].strip()}")
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)

    t = time.perf_counter()
    stop_at = t + budget_s
    case()
    return {"format": name, "cases": outcome["ok"] + outcome["hang"] + outcome["crash"], "ok": outcome["ok"],
            "input_error": 0, "crash": outcome["crash"], "hang": outcome["hang"], "points": outcome["points"],
            "not_run_over_budget": outcome["skipped"], "seconds": time.perf_counter() - t, "failures": failures}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds before a case counts as a hang")
    ap.add_argument("--formats", default="", help="comma list (default: all)")
    ap.add_argument("--budget-s", type=float, default=float("inf"), help="wall seconds per format, then stop")
    ap.add_argument("--device", default="cpu", help="recorded only: readers run on the host")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    signal.signal(signal.SIGALRM, _alarm)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        packet_seeds = seed_packets(np.random.default_rng(11))
        asked = args.formats.split(",") if args.formats else None
        seeds = seed_files(tmp) if asked is None or set(asked) - set(packet_seeds) else {}
        names = asked or list(seeds) + list(packet_seeds)
        work = tmp / "work"
        work.mkdir()
        for name in names:
            if name in packet_seeds:
                grams, fields = packet_seeds[name]
                row = fuzz_packets(name, grams, fields, args.cases, args.timeout, args.budget_s)
            else:
                seed, fields = seeds[name]
                row = fuzz_one(name, seed, fields, args.cases, args.timeout, work, args.budget_s)
            rows.append(row)
            print(f"{row['format']:<16} cases {row['cases']:>6}  ok {row['ok']:>6}  "
                  f"InputError {row['input_error']:>6}  "
                  f"crash {row['crash']:>4}  hang {row['hang']:>3}  not run {row['not_run_over_budget']:>5}  "
                  f"{row['seconds']:7.1f} s", flush=True)
            for f in row["failures"]:
                print("    ", f)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"cases_per_format": args.cases, "rows": rows}, indent=2))
    sys.exit(1 if any(r["crash"] or r["hang"] for r in rows) else 0)


if __name__ == "__main__":
    main()
