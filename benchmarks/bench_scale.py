"""Scalability of the whole pipeline to 15,000 drones (the paper's Figure 18), against peers.

    python benchmarks/bench_scale.py --device cuda:0 --drones 150,500,1000,5000,10000,15000 \
        --json out.json --plot out.png [--frames 20]

Scenes:
- ``replicated`` (every size): the paper's replication — a 500-drone show (a 25 x 20 wall of
  drones 1.85 m apart) copied in depth at 1.85 m until it has N drones, ~100 points on each drone's
  body, 150-210 m from the sensor, plus ground returns near the sensor and sparse false returns.
  The swarm drifts and turns slowly, so the tracker has real work. The cloud is generated directly
  (simulating 1.5M returns per frame would measure the simulator, not the pipeline).
- ``simulated`` (``--sim-drones``, small sizes): the ray-cast simulator's sensor-realistic density.

Per size and scene: latency per frame through `SwarmPipeline.step` (median, p95), sustained
frames/s through `StreamedRunner`, median time per stage, time per drone, whether the streamed
results equal the step-by-step ones, and peers on the same frames in the same run: the
scikit-learn pipeline, a brute-force all-pairs DBSCAN pipeline in torch on the same device, and
the floor of any GPU pipeline, a bare pinned host→device copy of the frame's bytes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from peers import BruteForceDBSCAN, h2d_floor_ms, sklearn_pipeline  # noqa: E402

from liswarm.config import Config  # noqa: E402
from liswarm.frame import Frame  # noqa: E402

STAGES = ("upload", "preprocess", "downsample", "cluster", "reduce", "accumulate", "classify", "track", "faults")
SPACING_M = 1.85
SHOW_COLS, SHOW_ROWS = 25, 20  # the 500-drone show: a wall of 25 x 20 drones


# ---------------------------------------------------------------------------- scenes
def replicated_positions(drones: int) -> np.ndarray:
    """Drone centres [drones, 3] [m]: the 500-drone wall copied in depth (x) every 1.85 m."""
    per_show = SHOW_COLS * SHOW_ROWS
    copies = -(-drones // per_show)
    k, c, r = np.meshgrid(np.arange(copies), np.arange(SHOW_COLS), np.arange(SHOW_ROWS), indexing="ij")
    pos = np.stack([150.0 + SPACING_M * k, SPACING_M * (c - (SHOW_COLS - 1) / 2), 20.0 + SPACING_M * r], axis=-1)
    return pos.reshape(-1, 3)[:drones]


class ReplicatedScene:
    """Frames of the replicated swarm (deterministic per seed; frame i is generated on demand).

    Args:
        drones: drones in the swarm.
        points_per_drone: returns on each drone's body (a 0.2 m sphere, 1 cm noise).
        ground_fraction, noise_fraction: extra ground / false returns as a share of drone points.
    """

    def __init__(self, drones: int, *, points_per_drone: int = 100, ground_fraction: float = 0.10,
                 noise_fraction: float = 0.002, frame_rate_hz: float = 10.0, seed: int = 0):
        self.drones, self.ppd = drones, points_per_drone
        self.base = replicated_positions(drones)
        self.ground = int(ground_fraction * drones * points_per_drone)
        self.noise = int(noise_fraction * drones * points_per_drone)
        self.dt, self.seed = 1.0 / frame_rate_hz, seed
        self.centre = self.base.mean(axis=0)

    def positions(self, t: float) -> np.ndarray:
        # the whole show turns slowly about its vertical axis and bobs: ~0.1 m per frame at the edges
        a = 0.02 * t
        rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
        p = (self.base - self.centre) @ rot.T + self.centre
        p[:, 2] += 0.5 * np.sin(0.5 * t + 0.1 * np.arange(self.drones) % 6.28)
        return p

    def frame(self, index: int) -> Frame:
        rng = np.random.default_rng((self.seed, index))
        t = index * self.dt
        centres = self.positions(t)
        n = self.drones * self.ppd
        d = rng.normal(size=(n, 3)).astype(np.float32)
        d *= 0.2 / np.linalg.norm(d, axis=1, keepdims=True)
        drone_pts = np.repeat(centres.astype(np.float32), self.ppd, axis=0) + d
        drone_pts += rng.normal(0, 0.01, (n, 3)).astype(np.float32)
        ground = np.column_stack([rng.uniform(5, 60, self.ground), rng.uniform(-15, 15, self.ground),
                                  rng.normal(-1.5, 0.02, self.ground)])
        lo, hi = centres.min(0) - 10, centres.max(0) + 10
        noise = rng.uniform(lo, hi, (self.noise, 3))
        pts = np.concatenate([drone_pts, ground.astype(np.float32), noise.astype(np.float32)])
        total = len(pts)
        refl = np.concatenate([rng.uniform(60, 200, n), rng.uniform(5, 40, self.ground),
                               rng.uniform(0, 30, self.noise)])
        return Frame(points=np.ascontiguousarray(pts, np.float32), reflectivity=refl.astype(np.float32),
                     offset_s=rng.uniform(0, self.dt, total).astype(np.float32), time_s=t, index=index)

    def frames(self, count: int) -> list[Frame]:
        return [self.frame(i) for i in range(count)]


def simulated_frames(drones: int, count: int, *, device: str, seed: int = 0) -> list[Frame]:
    """Sensor-realistic frames of an N-drone show from the ray-cast simulator (replicated > 500)."""
    from liswarm.sim import ScenarioConfig, simulate

    base = min(drones, 500)
    cfg = ScenarioConfig(drones=base, birds=10, seconds=count / 10.0, seed=seed,
                         replicate_to=drones if drones > base else None)
    return list(simulate(cfg, device=device).frames())[:count]


# ---------------------------------------------------------------------------- measurements
def _results_equal(a, b, *, atol: float = 0.0) -> bool:
    """Same detections and tracks; float fields within ``atol`` (0: bit-identical).

    On a GPU, float atomics in the reductions add in any order, so two plain runs may already
    differ in the last bits: ``atol`` > 0 separates that from a real difference.
    """
    same = (lambda x, y: np.array_equal(x, y)) if atol == 0 else (
        lambda x, y: x.shape == y.shape and (x.dtype.kind not in "fc" and np.array_equal(x, y)
                                             or np.allclose(x, y, rtol=0, atol=atol)))
    if a.index != b.index or len(a.tracks) != len(b.tracks) or len(a.faults) != len(b.faults):
        return False
    da, db = a.detections, b.detections
    for name in ("position", "time_s", "size", "points", "label", "score", "cluster"):
        if not same(np.asarray(getattr(da, name)), np.asarray(getattr(db, name))):
            return False
    for ta, tb in zip(a.tracks, b.tracks):
        if (ta.track_id, ta.state, ta.label) != (tb.track_id, tb.state, tb.label):
            return False
        if not same(np.asarray(ta.position), np.asarray(tb.position)):
            return False
    return True


def measure_pipeline(frames, *, device: str, config: Config, warmup: int):
    """Plain step-by-step latency and stage times, then the streamed runtime's throughput."""
    from liswarm.pipeline import SwarmPipeline
    from liswarm.runtime import StreamedRunner

    pipeline = SwarmPipeline(config, device=device)
    plain, latency, stages, objects = [], [], {s: [] for s in STAGES}, []
    for i, frame in enumerate(frames):
        t0 = time.perf_counter()
        result = pipeline.step(frame)
        ms = (time.perf_counter() - t0) * 1e3
        plain.append(result)
        # the frame's `Track` objects, which the pipeline builds only when a consumer asks
        t1 = time.perf_counter()
        len(result.tracks)
        objects_ms = (time.perf_counter() - t1) * 1e3
        if i >= warmup:
            latency.append(ms)
            objects.append(objects_ms)
            for name in STAGES:
                stages[name].append(result.timings_ms.get(name, 0.0))

    streamed_pipeline = SwarmPipeline(config, device=device)
    runner = StreamedRunner(streamed_pipeline, ring_size=config.runtime.ring_size,
                            cuda_graph=config.runtime.cuda_graph, capacity=max(f.point_count for f in frames))
    streamed, stamps = [], []
    for result in runner.run(frames):
        streamed.append(result)
        stamps.append(time.perf_counter())
    timed = len(stamps) - 1 - warmup
    fps = timed / (stamps[-1] - stamps[warmup]) if timed > 0 else None
    equal = len(plain) == len(streamed) and all(_results_equal(a, b) for a, b in zip(plain, streamed))
    close = len(plain) == len(streamed) and all(_results_equal(a, b, atol=1e-4) for a, b in zip(plain, streamed))
    last = plain[-1]
    detect = measure_detection(frames, device=device, config=config, warmup=warmup)
    return {
        **detect,
        "latency_ms": {"median": float(np.median(latency)), "p95": float(np.percentile(latency, 95)),
                       "min": float(np.min(latency))},
        "fps": fps,
        "stages_ms": {name: float(np.median(v)) for name, v in stages.items()},
        "track_objects_ms": float(np.median(objects)),  # not in the latency: built on demand
        "streamed_equals_plain": bool(equal),  # bit-identical
        "streamed_matches_plain": bool(close),  # ids, labels, counts equal; floats within 0.1 mm / 1e-4
        "runtime_mode": runner.stats.mode,
        "graph_captures": runner.stats.graph_captures,
        "detections_last_frame": int(len(last.detections.points)),
        "confirmed_tracks_last_frame": int(sum(t.state == "confirmed" for t in last.tracks)),
        "points_clustered_last_frame": int(last.points_clustered),
        # clusters of the last frame that kept a settled label (the network ran on the rest)
        "settled_share_last_frame": pipeline.settled.reused / max(pipeline.settled.clusters, 1),
    }


class DetectionOnly:
    """The device half of the pipeline (upload, preprocess, downsample, cluster, reduce) as a
    pipeline of its own: what the streamed runtime sustains when host stages cost nothing."""

    def __init__(self, config: Config, *, device: str):
        from liswarm.stages.detect import Detector

        self.config, self.device = config, device
        self.detector = Detector.from_config(config, device=device)

    def detect(self, frame):
        return self.detector.detect(frame)

    def process(self, frame, detection):
        return detection.clusters.cluster_count

    def step(self, frame):
        return self.process(frame, self.detect(frame))


def measure_detection(frames, *, device: str, config: Config, warmup: int) -> dict:
    """Latency of detection alone, and its sustained rate through the streamed runtime."""
    from liswarm.runtime import StreamedRunner

    plain = DetectionOnly(config, device=device)
    latency, counts = [], []
    for i, frame in enumerate(frames):
        t0 = time.perf_counter()
        counts.append(plain.step(frame))
        if i >= warmup:
            latency.append((time.perf_counter() - t0) * 1e3)
    runner = StreamedRunner(DetectionOnly(config, device=device), ring_size=config.runtime.ring_size,
                            cuda_graph=config.runtime.cuda_graph, capacity=max(f.point_count for f in frames))
    stamps, streamed = [], []
    for count in runner.run(frames):
        streamed.append(count)
        stamps.append(time.perf_counter())
    timed = len(stamps) - 1 - warmup
    return {
        "detect_latency_ms": {"median": float(np.median(latency)), "p95": float(np.percentile(latency, 95))},
        "detect_fps": timed / (stamps[-1] - stamps[warmup]) if timed > 0 else None,
        "detect_streamed_equals_plain": streamed == counts,
    }


def measure_peers(frames, *, device: str, config: Config, sklearn_budget_s: float, bruteforce_max_s: float, bf):
    """Median total time of each peer on (up to) the timed frames, within time budgets."""
    out, info = {}, {}
    times, spent = [], 0.0
    for frame in frames:
        r, r_frame = sklearn_pipeline(frame.points, frame.reflectivity, frame.offset_s, config), frame
        times.append(r.timings_ms["total"])
        spent += r.timings_ms["total"] / 1e3
        if spent > sklearn_budget_s or len(times) >= 5:
            break
    out["sklearn_pipeline"] = float(np.median(times))
    info["sklearn_frames"] = len(times)
    info["sklearn_clusters"] = r.cluster_count
    info["sklearn_stages_ms"] = {k: float(v) for k, v in r.timings_ms.items()}
    voxels = len(r.points)
    # brute force: each all-pairs pass costs voxels^2 tests; ~8 passes (degree, propagation, border)
    estimate_s = 8.0 * voxels * voxels / bf["rate"]
    info["bruteforce_estimate_s"] = estimate_s
    out["bruteforce_gpu"] = None
    if bf.get("error"):
        info["bruteforce_skipped"] = bf["error"]
    elif estimate_s > bruteforce_max_s:
        info["bruteforce_skipped"] = f"estimated {estimate_s:.0f} s > {bruteforce_max_s:.0f} s"
    else:
        b = bf["peer"].pipeline(r_frame.points, r_frame.reflectivity, r_frame.offset_s, config)
        out["bruteforce_gpu"] = b.timings_ms["total"]
        info["bruteforce_passes"] = bf["peer"].passes
        # same points, same labels: the voxel clouds are sorted alike, so compare them directly
        info["bruteforce_labels_equal_sklearn"] = bool(
            len(b.labels) == len(r.labels) and np.array_equal(b.labels, r.labels))
    out["h2d_floor"] = h2d_floor_ms(frames[0].point_count, device=device)
    return out, info


def machine_info(device: str) -> dict:
    from liswarm.device import init_warp

    wp = init_warp()
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), cpu)
    except OSError:
        pass
    info = {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cpu_count": os.cpu_count(), "device": device, "warp": wp.config.version,
            # other processes' load makes CPU timings noisy: record it with them
            "load_average_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None}
    if device.startswith("cuda"):
        info["gpu"] = wp.get_device(device).name
    try:
        import torch

        info["torch"] = torch.__version__
    except ImportError:
        pass
    return info


# ---------------------------------------------------------------------------- output
def _same_word(r) -> str:
    """streamed vs step-by-step: exact (bit-identical), close (floats within 1e-4) or DIFF."""
    if r["streamed_equals_plain"] and r["detect_streamed_equals_plain"]:
        return "exact"
    return "close" if r.get("streamed_matches_plain") and r["detect_streamed_equals_plain"] else "DIFF"


def print_table(results):
    head = (f"{'scene':<11}{'drones':>6}{'points':>9}{'detect':>8}{'e2e med':>9}{'p95':>8}{'fps':>7}{'det fps':>8}"
            f"{'us/drone':>9}{'sklearn':>9}{'brute':>9}{'h2d':>7}{'x skl':>6}  same")
    print(head)
    print("-" * len(head))
    f = lambda v, w, d=1: f"{v:>{w}.{d}f}" if v is not None else f"{'-':>{w}}"  # noqa: E731
    for r in results:
        p = r["peers_ms"]
        print(f"{r['scene']:<11}{r['drones']:>6}{r['points']:>9}{f(r['detect_latency_ms']['median'], 8, 2)}"
              f"{f(r['latency_ms']['median'], 9, 2)}{f(r['latency_ms']['p95'], 8, 2)}{f(r['fps'], 7)}"
              f"{f(r['detect_fps'], 8)}{f(r['us_per_drone'], 9, 1)}{f(p['sklearn_pipeline'], 9)}"
              f"{f(p['bruteforce_gpu'], 9)}{f(p['h2d_floor'], 7, 3)}{f(r['speedup_vs_sklearn'], 6)}"
              f"  {_same_word(r)}")
    print("detect = preprocess..reduce, the work the scikit-learn and brute-force peers do; "
          "x skl = sklearn / detect; e2e adds accumulate, classify, track, faults")
    print()
    names = list(STAGES)
    print(f"{'scene':<11}{'drones':>6}" + "".join(f"{n[:9]:>10}" for n in names) + "   (median ms per stage)")
    for r in results:
        print(f"{r['scene']:<11}{r['drones']:>6}" + "".join(f"{r['stages_ms'].get(n, 0.0):>10.2f}" for n in names))


def plot(results, path: str, title: str):
    """Figure 18 of the paper: a) time per stage stacked, b) per frame against peers, c) per drone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = sorted((r for r in results if r["scene"] == "replicated"), key=lambda r: r["drones"])
    if not rows:
        return
    x = np.array([r["drones"] for r in rows], float)
    fig, (a, b, c) = plt.subplots(1, 3, figsize=(16, 4.8))
    bottom = np.zeros(len(rows))
    colors = plt.cm.tab10(np.linspace(0, 1, len(STAGES)))
    for name, color in zip(STAGES, colors):
        v = np.array([r["stages_ms"].get(name, 0.0) for r in rows])
        a.bar(x, v, width=x * 0.3, bottom=bottom, color=color, label=name)  # equal widths on a log axis
        bottom += v
    a.plot(x, [r["latency_ms"]["median"] for r in rows], "k.-", label="end to end (median)")
    a.set_xscale("log")
    a.set_xlabel("drones in the swarm")
    a.set_ylabel("time per frame [ms]")
    a.set_title("a) time per frame by stage (step)")
    a.set_ylim(0, 1.7 * max(float(bottom.max()), max(r["latency_ms"]["median"] for r in rows)))  # room for the legend
    a.legend(fontsize=7, loc="upper left", ncol=2)

    def line(ax, values, style, label):
        pts = [(xi, v) for xi, v in zip(x, values) if v]
        if pts:
            ax.plot(*zip(*pts), style, label=label)

    line(b, [r["latency_ms"]["median"] for r in rows], "ko-", "liswarm end to end, latency (median)")
    line(b, [r["detect_latency_ms"]["median"] for r in rows], "co-", "liswarm detection (the peers' work)")
    line(b, [1e3 / r["fps"] if r["fps"] else None for r in rows], "bs-", "liswarm streamed, 1 / throughput")
    line(b, [r["peers_ms"]["sklearn_pipeline"] for r in rows], "r^--", "scikit-learn pipeline")
    line(b, [r["peers_ms"]["bruteforce_gpu"] for r in rows], "mv--", "brute-force DBSCAN (torch)")
    line(b, [r["peers_ms"]["h2d_floor"] for r in rows], "g:", "pinned host-to-device copy (floor)")
    b.set_xscale("log")
    b.set_yscale("log")
    b.set_xlabel("drones in the swarm")
    b.set_ylabel("time per frame [ms]")
    b.set_title("b) against peers, same frames")
    b.legend(fontsize=7)

    line(c, [r["us_per_drone"] for r in rows], "ko-", "liswarm end to end (step)")
    line(c, [r["us_per_drone_detect"] for r in rows], "co-", "liswarm detection")
    line(c, [1e6 / r["fps"] / n if r["fps"] else None for r, n in zip(rows, x)], "bs-", "liswarm streamed")
    line(c, [1e3 * r["peers_ms"]["sklearn_pipeline"] / n for r, n in zip(rows, x)], "r^--", "scikit-learn pipeline")
    c.set_xscale("log")
    c.set_yscale("log")
    c.set_xlabel("drones in the swarm")
    c.set_ylabel("time per drone [µs]")
    c.set_title("c) processing time per drone")
    c.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ---------------------------------------------------------------------------- main
def _parse_args(argv) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--drones", default="150,500,1000,5000,10000,15000")
    ap.add_argument("--sim-drones", default="500", help="sizes also run on simulated frames ('' = none)")
    ap.add_argument("--frames", type=int, default=17, help="frames per size (the first --warmup are not timed)")
    ap.add_argument("--warmup", type=int, default=None,
                    help="untimed frames (default: until labels can settle, classify.settled_frames + 2)")
    ap.add_argument("--size-budget-s", type=float, default=8.0,
                    help="frames per size are cut so that the plain and streamed runs take about this long")
    ap.add_argument("--sklearn-budget-s", type=float, default=6.0, help="frames of the sklearn peer per size")
    ap.add_argument("--bruteforce-max-s", type=float, default=30.0, help="skip the brute-force peer beyond this")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    return ap.parse_args(argv)


def _bruteforce_peer(config: Config, device: str) -> dict:
    """The brute-force DBSCAN peer and its measured pair rate, or why it cannot run here."""
    try:
        peer = BruteForceDBSCAN(config.cluster.eps_m, config.cluster.min_points, device=device)
        return {"peer": peer, "rate": peer.pair_rate(n=16384 if device.startswith("cuda") else 4096)}
    except Exception as exc:  # e.g. a CPU-only torch on a GPU machine: record why, run the rest
        return {"peer": None, "rate": float("nan"), "error": f"{type(exc).__name__}: {exc}"}


def _scene_frames(scene: str, drones: int, args, *, config: Config, device: str) -> list[Frame]:
    """The frames of one size; a replicated scene gets fewer of them when one frame is slow on this device."""
    if scene != "replicated":
        return simulated_frames(drones, args.frames, device=device)
    from liswarm.pipeline import SwarmPipeline

    gen = ReplicatedScene(drones)
    # one frame through a throwaway pipeline sizes the run: big swarms on a slow device get fewer frames
    p = SwarmPipeline(config, device=device)
    p.step(gen.frame(0))
    t1 = time.perf_counter()
    p.step(gen.frame(1))
    one = time.perf_counter() - t1
    frame_count = int(min(args.frames, max(args.warmup + 3, args.size_budget_s / max(2 * one, 1e-6))))
    return gen.frames(frame_count)


def _size_row(scene: str, drones: int, frames, args, *, config: Config, device: str, bf: dict, t0: float) -> dict:
    """liswarm and its peers on one size's frames: one row of the results."""
    timed = frames[args.warmup:] or frames
    m = measure_pipeline(frames, device=device, config=config, warmup=min(args.warmup, len(frames) - 1))
    peers, peer_info = measure_peers(timed, device=device, config=config, sklearn_budget_s=args.sklearn_budget_s,
                                     bruteforce_max_s=args.bruteforce_max_s, bf=bf)
    return {
        "scene": scene,
        "drones": drones,
        "points": int(np.median([f.point_count for f in frames])),
        "device": device,
        "frames": len(frames),
        **m,
        "us_per_drone": 1e3 * m["latency_ms"]["median"] / drones,
        "us_per_drone_detect": 1e3 * m["detect_latency_ms"]["median"] / drones,
        "peers_ms": peers,
        "peer_info": peer_info,
        # like for like: the peer does preprocess..reduce, no classification or tracking
        "speedup_vs_sklearn": peers["sklearn_pipeline"] / m["detect_latency_ms"]["median"],
        "speedup_vs_sklearn_end_to_end": peers["sklearn_pipeline"] / m["latency_ms"]["median"],
        "streamed_ms_over_h2d_floor": (
            (1e3 / m["fps"] / peers["h2d_floor"]) if m["fps"] and peers["h2d_floor"] else None
        ),
        "wall_s": time.perf_counter() - t0,
    }


def main(argv=None):
    args = _parse_args(argv)

    from liswarm.device import resolve_device

    device = resolve_device(args.device)
    config = Config()
    if args.warmup is None:  # time the steady state of a stream: settled labels skip the network
        args.warmup = config.classify.settled_frames + 2 if config.classify.settled_frames > 0 else 2
    sizes = [int(s) for s in args.drones.split(",") if s.strip()]
    sim_sizes = [int(s) for s in args.sim_drones.split(",") if s.strip()]
    bf = _bruteforce_peer(config, device)
    results = []
    out = {"machine": machine_info(device), "config": config.to_dict(), "bruteforce_pair_rate_per_s": bf["rate"],
           "results": results}
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    jobs = [("replicated", n) for n in sizes] + [("simulated", n) for n in sim_sizes]
    for scene, drones in jobs:
        t0 = time.perf_counter()
        frames = _scene_frames(scene, drones, args, config=config, device=device)
        row = _size_row(scene, drones, frames, args, config=config, device=device, bf=bf, t0=t0)
        results.append(row)
        print(f"[{scene} {drones} drones: {row['points']} points, {len(frames)} frames, "
              f"{row['latency_ms']['median']:.2f} ms median, {row['wall_s']:.1f} s]", flush=True)
        out["results"] = results
        if args.json:  # after every size: a run cut short still leaves what it measured
            Path(args.json).write_text(json.dumps(out, indent=2, default=float))
    print()
    print_table(results)
    if args.json:
        print(f"\nwrote {args.json}")
    if args.plot:
        machine = out["machine"].get("gpu", out["machine"]["cpu"])
        plot(results, args.plot, f"liswarm scalability on {machine} ({device})")
        print(f"wrote {args.plot}")
    return out


if __name__ == "__main__":
    main()
