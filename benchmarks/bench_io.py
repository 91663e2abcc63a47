"""Read speed of each liswarm.io reader [points/s], with baselines measured in the same run.

Writes synthetic recordings of `--points` points (10 Hz sweeps of a Mid-360-like sensor) in
every format, then times `read_frames` over the whole file (best of `--repeat`). Baselines:
``memcpy`` (np.frombuffer + copy of the same bytes: the ceiling), pypcd4 for PCD, laspy for
LAS, rosbags' own deserializer for the ROS2 bag. Readers run on the host whatever `--device`
says (file parsing is CPU work); the flag is recorded for the table.

    python benchmarks/bench_io.py --points 4000000 --json out/bench_io.json
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np

import liswarm
from liswarm.io import read_frames, write_frames


def sweeps(total: int, per_frame: int, rng) -> list:
    frames = []
    for i in range(max(1, total // per_frame)):
        pts = rng.uniform(-80, 80, (per_frame, 3)).astype(np.float32)
        frames.append(liswarm.Frame.from_arrays(pts, reflectivity=rng.integers(0, 256, per_frame),
                                                offset_s=np.linspace(0, 0.0999, per_frame), time_s=100.0 + 0.1 * i,
                                                index=i))
    return frames


def best(fn, repeat: int) -> tuple[float, float]:
    """Best wall time and best CPU time of this process [s] (CPU time stays meaningful on a busy host)."""
    wall, cpu = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return min(wall), min(cpu)


def count_points(path, **kw) -> int:
    return sum(f.point_count for f in read_frames(path, **kw))


def _parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=4_000_000)
    ap.add_argument("--per-frame", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--device", default="cpu", help="recorded only: readers parse files on the host")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--formats", default="lvx2,pcd,pcd_compressed,las,laz,ros2,npy")
    return ap.parse_args()


class _Rows(list):
    """The table's rows, one per (format, reader) timing."""

    def add(self, fmt, what, timing, points, path=None):
        seconds, cpu = timing
        size = (sum(p.stat().st_size for p in Path(path).rglob("*") if p.is_file()) if Path(path).is_dir()
                else Path(path).stat().st_size) if path else 0
        self.append({"format": fmt, "reader": what, "points": points, "seconds": seconds, "cpu_seconds": cpu,
                     "points_per_s": points / seconds, "points_per_cpu_s": points / max(cpu, 1e-9),
                     "MB_per_s": size / seconds / 1e6 if size else None})


def _bench_lvx2(rows: _Rows, frames, tmp: Path, n: int, repeat: int) -> None:
    path = write_frames(frames, tmp / "rec.lvx2", fmt="lvx2")
    raw = path.read_bytes()
    rows.add("lvx2", "memcpy baseline", best(lambda: np.frombuffer(raw, np.uint8).copy(), repeat), n, path)
    got = count_points(path)
    rows.add("lvx2", "liswarm.io", best(lambda: count_points(path), repeat), got, path)


def _bench_pcd(rows: _Rows, frames, tmp: Path, n: int, repeat: int) -> None:
    folder = write_frames(frames, tmp / "pcd", fmt="pcd")
    rows.add("pcd binary", "liswarm.io", best(lambda: count_points(folder), repeat), n, folder)
    try:
        import pypcd4

        files = sorted(folder.iterdir())
        rows.add("pcd binary", "pypcd4 baseline",
                 best(lambda: [pypcd4.PointCloud.from_path(str(p)).numpy() for p in files], repeat), n, folder)
    except ImportError:
        pass


def _bench_pcd_compressed(rows: _Rows, frames, tmp: Path, n: int, repeat: int) -> None:
    try:
        import pypcd4

        folder = tmp / "pcdc"
        folder.mkdir()
        for i, f in enumerate(frames):
            arr = np.column_stack([f.points, f.reflectivity, f.offset_s])
            pypcd4.PointCloud.from_points(arr, ("x", "y", "z", "intensity", "t"), (np.float32,) * 5).save(
                str(folder / f"frame_{i:06d}.pcd"), encoding=pypcd4.Encoding.BINARY_COMPRESSED)
        rows.add("pcd binary_compressed", "liswarm.io", best(lambda: count_points(folder), repeat), n, folder)
        files = sorted(folder.iterdir())
        rows.add("pcd binary_compressed", "pypcd4 baseline",
                 best(lambda: [pypcd4.PointCloud.from_path(str(p)).numpy() for p in files], repeat), n, folder)
    except ImportError:
        pass


def _bench_las(rows: _Rows, frames, tmp: Path, n: int, repeat: int, fmt: str) -> None:
    import laspy

    path = write_frames(frames, tmp / f"rec.{fmt}", fmt=fmt)
    rows.add(fmt, "liswarm.io", best(lambda: count_points(path), repeat), n, path)
    rows.add(fmt, "laspy.read baseline", best(lambda: laspy.read(str(path)).xyz, repeat), n, path)


def _bench_ros2(rows: _Rows, frames, tmp: Path, repeat: int) -> None:
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    sub = frames[: max(1, len(frames) // 4)]
    path = write_frames(sub, tmp / "bag", fmt="ros2")
    m = sum(f.point_count for f in sub)
    rows.add("ros2 bag (PointCloud2)", "liswarm.io", best(lambda: count_points(path), repeat), m, path)

    def rosbags_only():
        with AnyReader([path], default_typestore=get_typestore(Stores.LATEST)) as r:
            for c, _, raw in r.messages():
                r.deserialize(raw, c.msgtype)

    rows.add("ros2 bag (PointCloud2)", "rosbags deserialize baseline", best(rosbags_only, repeat), m, path)


def _bench_npy(rows: _Rows, frames, tmp: Path, n: int, repeat: int) -> None:
    path = tmp / "stack.npy"
    np.save(path, np.stack([f.points for f in frames]))
    rows.add("npy stack", "liswarm.io", best(lambda: count_points(path), repeat), n, path)
    rows.add("npy stack", "np.load baseline", best(lambda: np.load(path), repeat), n, path)


def _print_table(rows: _Rows) -> None:
    print(f"{'format':<24} {'reader':<30} {'points':>10} {'wall s':>8} {'Mpts/s':>8} {'Mpts/cpu-s':>10} {'MB/s':>8}")
    for r in rows:
        mb = f"{r['MB_per_s']:8.0f}" if r["MB_per_s"] else "       -"
        print(f"{r['format']:<24} {r['reader']:<30} {r['points']:>10} {r['seconds']:8.3f} "
              f"{r['points_per_s'] / 1e6:8.1f} {r['points_per_cpu_s'] / 1e6:10.1f} {mb}")


def main() -> None:
    args = _parse_args()
    rng = np.random.default_rng(0)
    frames = sweeps(args.points, args.per_frame, rng)
    n = sum(f.point_count for f in frames)
    wanted = args.formats.split(",")
    rows = _Rows()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if "lvx2" in wanted:
            _bench_lvx2(rows, frames, tmp, n, args.repeat)
        if "pcd" in wanted:
            _bench_pcd(rows, frames, tmp, n, args.repeat)
        if "pcd_compressed" in wanted:
            _bench_pcd_compressed(rows, frames, tmp, n, args.repeat)
        for fmt in ("las", "laz"):
            if fmt in wanted:
                _bench_las(rows, frames, tmp, n, args.repeat, fmt)
        if "ros2" in wanted:
            _bench_ros2(rows, frames, tmp, args.repeat)
        if "npy" in wanted:
            _bench_npy(rows, frames, tmp, n, args.repeat)
    _print_table(rows)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"device": args.device, "host": platform.processor() or platform.machine(),
                                         "points": n, "per_frame": args.per_frame, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
