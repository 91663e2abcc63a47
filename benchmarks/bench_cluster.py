"""Benchmark: exact hash-grid DBSCAN vs scikit-learn (and Open3D when importable) on drone swarms.

Swarms are lattices of drones ``--spacing`` m apart (a near-cubic block 60 m from the sensor),
``--points-per-drone`` points per drone uniform in a ball of diameter ``--spread``; every method
clusters the same float32 points in the same run. Agreement = exact equality with scikit-learn's
labels. Ours is timed warm (compiled, buffers allocated): the median of ``--repeats`` runs of
`DBSCAN.run` (including its final host read of the cluster count); on CUDA also as a replayed
CUDA graph of `DBSCAN.enqueue` with the count on the device (``--graph``).

    python benchmarks/bench_cluster.py --device cpu --drones 150,500,2000 --json out.json
    python benchmarks/bench_cluster.py --device cuda:0 --drones 150,500,10000,15000 --graph --json out.json

``--detector-graph`` times a whole `Detector` frame instead (preprocess, downsample, cluster,
reduce) on a simulated-like cloud (ground disc below the sensor, clutter, the drone lattice):
the plain path `Detector.detect` (host counts after each stage) against the capturable path run
directly (`detect_enqueued`) and as a captured graph replayed (`wp.ScopedCapture`; on the CPU Warp
replays its recorded launches in C++). Every path includes the upload of the frame (from pinned
host memory on CUDA) and the read-back of the cluster rows; labels and tables are compared.

    python benchmarks/bench_cluster.py --device cuda:0 --detector-graph --drones 150,500,5000,15000 --json det.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np


def make_swarm(drones: int, per_drone: int, spacing: float, spread: float, seed: int = 0) -> np.ndarray:
    """float32 [drones * per_drone, 3] points of a drone lattice, shuffled (sensor order is not spatial)."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(drones ** (1 / 3)))
    lattice = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)[:drones]
    centres = lattice * spacing + np.array([60.0, -side * spacing / 2, 20.0])
    d = rng.normal(size=(drones, per_drone, 3))
    d *= (spread / 2) * rng.random((drones, per_drone, 1)) ** (1 / 3) / np.linalg.norm(d, axis=2, keepdims=True)
    pts = (centres[:, None, :] + d).reshape(-1, 3).astype(np.float32)
    return pts[rng.permutation(len(pts))]


def time_ours(points, eps, min_points, device, repeats, graph, kernel_timing=False, search="cells"):
    import warp as wp

    from liswarm.device import init_warp
    from liswarm.stages.cluster import DBSCAN

    init_warp()
    n = len(points)
    stage = DBSCAN(eps, min_points, capacity=n, device=device, neighbor_search=search)
    arr = wp.array(points, dtype=wp.vec3, device=device)
    bound = float(np.abs(points).max())
    labels, count = stage.run(arr, n, coordinate_bound=bound)  # warm-up: compile, first build
    times = []
    for _ in range(repeats):
        wp.synchronize_device(device)
        t = time.perf_counter()
        labels, count = stage.run(arr, n, coordinate_bound=bound)
        times.append((time.perf_counter() - t) * 1e3)
    result = {"ours_ms": statistics.median(times), "ours_min_ms": min(times), "clusters": count}
    result_labels = labels.numpy().copy()
    if kernel_timing and device.startswith("cuda"):
        # per-kernel GPU times of one run (CUDA events), to see where the time goes
        wp.timing_begin(cuda_filter=wp.TIMING_ALL)
        stage.run(arr, n, coordinate_bound=bound)
        wp.timing_print(wp.timing_end())
    if graph and device.startswith("cuda"):
        # the count on the device: one graph serves every frame size up to the capacity
        count_dev = wp.array([n], dtype=wp.int32, device=device)
        with wp.ScopedCapture(device=device) as capture:
            stage.enqueue(arr, count_dev, coordinate_bound=bound)
        gtimes = []
        for _ in range(repeats):
            wp.synchronize_device(device)
            t = time.perf_counter()
            wp.capture_launch(capture.graph)
            wp.synchronize_device(device)
            gtimes.append((time.perf_counter() - t) * 1e3)
        result["ours_graph_ms"] = statistics.median(gtimes)
        result["graph_labels_equal"] = bool((stage.labels.numpy()[:n] == result_labels).all())
    return result, result_labels


def make_frame(drones: int, per_drone: int, spacing: float, spread: float, ground_points: int, seed: int = 0):
    """A simulated-like `Frame`: the drone lattice, a noisy ground disc 1.8 m below the sensor and
    some clutter (trees, poles) standing on it, shuffled, with reflectivity and point times."""
    from liswarm.frame import Frame

    rng = np.random.default_rng(seed + 1)
    drones_xyz = make_swarm(drones, per_drone, spacing, spread, seed)
    r = 80.0 * np.sqrt(rng.random(ground_points))
    a = rng.uniform(0, 2 * np.pi, ground_points)
    ground = np.column_stack([r * np.cos(a), r * np.sin(a), rng.normal(-1.8, 0.02, ground_points)])
    clutter = rng.uniform([-60, -60, -1.8], [60, 60, 3.0], (ground_points // 20, 3))
    pts = np.concatenate([drones_xyz, ground, clutter]).astype(np.float32)
    pts = pts[rng.permutation(len(pts))]
    n = len(pts)
    return Frame.from_arrays(pts, reflectivity=rng.uniform(5, 200, n), offset_s=rng.uniform(0, 0.1, n))


def time_detector(frame, eps, min_points, device, repeats):
    """Plain `Detector.detect` vs the capturable path (direct and as a replayed graph), one frame."""
    import warp as wp

    from liswarm.config import Config
    from liswarm.device import init_warp
    from liswarm.stages.detect import Detector

    init_warp()
    cfg = Config()
    cfg.cluster.eps_m, cfg.cluster.min_points = eps, min_points
    n = frame.point_count
    # default capacities: the warm-up frame grows each stage to what it needs (the later stages
    # to the kept / voxel / cluster counts, smaller than the input's)
    plain = Detector.from_config(cfg, device=device)
    capt = Detector.from_config(cfg, device=device)

    def timed(fn):
        fn()  # warm-up: compile, grow
        times = []
        for _ in range(repeats):
            wp.synchronize_device(device)
            t = time.perf_counter()
            out = fn()
            times.append((time.perf_counter() - t) * 1e3)
        return statistics.median(times), out

    plain_ms, ref = timed(lambda: plain.detect(frame))
    direct_ms, direct = timed(lambda: capt.detect_enqueued(frame))
    # the frame in (pinned, on CUDA) host memory, as the runtime's ring slot holds it
    pinned = device.startswith("cuda")
    host = dict(device="cpu", pinned=pinned)
    h_pts = wp.array(frame.points, dtype=wp.vec3, **host)
    h_refl = wp.array(frame.reflectivity, dtype=wp.float32, **host)
    h_offs = wp.array(frame.offset_s, dtype=wp.float32, **host)
    h_count = wp.array([n], dtype=wp.int32, **host)
    capt.reserve(n)
    with wp.ScopedCapture(device=device) as capture:
        capt.enqueue(capt.points_in, capt.refl_in, capt.offset_in, capt.count_in)

    def replay():
        wp.copy(capt.points_in, h_pts, count=n)
        wp.copy(capt.refl_in, h_refl, count=n)
        wp.copy(capt.offset_in, h_offs, count=n)
        wp.copy(capt.count_in, h_count)
        wp.capture_launch(capture.graph)
        return capt.collect(frame)

    graph_ms, _ = timed(replay)
    # compare the paths on the same RANSAC seed (the per-frame seed follows a device frame counter)
    for det in (plain, capt):
        det.preprocess.frame.zero_()
    ref = plain.detect(frame)
    graphed = replay()
    capt.preprocess.frame.zero_()
    direct = capt.detect_enqueued(frame)
    equal = all(
        np.array_equal(ref.labels, other.labels)
        and np.array_equal(ref.clusters.count, other.clusters.count)
        and np.allclose(ref.clusters.centroid, other.clusters.centroid, rtol=1e-6, atol=1e-6)
        for other in (direct, graphed)
    )
    return {
        "clusters": ref.clusters.cluster_count,
        "clustered_points": ref.report.downsampled_points,
        "plain_ms": plain_ms,
        "enqueue_ms": direct_ms,
        "graph_ms": graph_ms,
        "speedup_graph_vs_plain": plain_ms / graph_ms,
        "paths_equal": bool(equal),
    }


def time_sklearn(points, eps, min_points):
    from sklearn.cluster import DBSCAN

    t = time.perf_counter()
    labels = DBSCAN(eps=eps, min_samples=min_points, n_jobs=-1).fit(points).labels_
    return (time.perf_counter() - t) * 1e3, labels.astype(np.int32)


def time_open3d(points, eps, min_points):
    try:
        import open3d as o3d
    except Exception:  # not installed, or its shared libraries missing: skip the column
        return None, None
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    t = time.perf_counter()
    labels = np.asarray(pcd.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False))
    return (time.perf_counter() - t) * 1e3, labels.astype(np.int32)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--drones", default="150,500,10000,15000", help="comma-separated swarm sizes")
    ap.add_argument("--points-per-drone", type=int, default=100)
    ap.add_argument("--spacing", type=float, default=1.85, help="drone spacing [m]")
    ap.add_argument("--spread", type=float, default=0.3, help="diameter of a drone's points [m]")
    ap.add_argument("--eps", type=float, default=0.3)
    ap.add_argument("--min-points", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--graph", action="store_true", help="also time a CUDA-graph replay (CUDA only)")
    ap.add_argument("--neighbor-search", default="cells", choices=["cells", "hashgrid"])
    ap.add_argument("--kernel-timing", action="store_true", help="print per-kernel GPU times (CUDA only)")
    ap.add_argument("--baseline-max-points", type=int, default=2_000_000,
                    help="skip scikit-learn / Open3D above this many points")
    ap.add_argument("--json", default="", help="write the rows here")
    ap.add_argument("--detector-graph", action="store_true",
                    help="time a whole Detector frame: plain path vs the captured graph replayed")
    ap.add_argument("--ground-points", type=int, default=-1,
                    help="ground points of a --detector-graph frame (default: as many as drone points)")
    args = ap.parse_args(argv)

    rows = []
    if args.detector_graph:
        for drones in [int(x) for x in args.drones.split(",") if x]:
            ground = args.ground_points if args.ground_points >= 0 else drones * args.points_per_drone
            frame = make_frame(drones, args.points_per_drone, args.spacing, args.spread, ground)
            row = {"drones": drones, "points": frame.point_count,
                   **time_detector(frame, args.eps, args.min_points, args.device, args.repeats)}
            rows.append(row)
            _print_row(row, header=len(rows) == 1, cols=_DETECTOR_COLS)
        _write_json(args, rows)
        return

    for drones in [int(x) for x in args.drones.split(",") if x]:
        points = make_swarm(drones, args.points_per_drone, args.spacing, args.spread)
        n = len(points)
        ours, labels = time_ours(points, args.eps, args.min_points, args.device, args.repeats, args.graph,
                                  args.kernel_timing, args.neighbor_search)
        row = {"drones": drones, "points": n, **ours}
        if n <= args.baseline_max_points:
            row["sklearn_ms"], sk = time_sklearn(points, args.eps, args.min_points)
            row["equal_sklearn"] = bool((labels == sk).all())
            row["speedup_vs_sklearn"] = row["sklearn_ms"] / row["ours_ms"]
            o3d_ms, o3d = time_open3d(points, args.eps, args.min_points)
            if o3d_ms is not None:
                row["open3d_ms"], row["equal_open3d"] = o3d_ms, bool((labels == o3d).all())
        rows.append(row)
        _print_row(row, header=len(rows) == 1)
    _write_json(args, rows)


def _write_json(args, rows):
    if args.json:
        import warp as wp

        meta = {
            "device": args.device,
            "device_name": str(wp.get_device(args.device).name),
            "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "warp": wp.__version__,
            "args": vars(args),
        }
        with open(args.json, "w") as f:
            json.dump({"meta": meta, "rows": rows}, f, indent=2)


_DETECTOR_COLS = ["drones", "points", "clustered_points", "clusters", "plain_ms", "enqueue_ms", "graph_ms",
                  "speedup_graph_vs_plain", "paths_equal"]


def _print_row(row, header, cols=None):
    cols = cols or ["drones", "points", "clusters", "ours_ms", "ours_graph_ms", "sklearn_ms", "open3d_ms",
                    "speedup_vs_sklearn", "equal_sklearn", "equal_open3d"]
    if header:
        print(" ".join(f"{c:>18}" for c in cols))

    def fmt(v):
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.3f}"
        return str(v)

    print(" ".join(f"{fmt(row.get(c)):>18}" for c in cols), flush=True)


if __name__ == "__main__":
    main()
