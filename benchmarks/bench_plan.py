"""Plan evaluation time per frame vs. number of drones (`Plan.positions` at one time).

Two plans per size, 10 minutes long: keypoints shared by every drone (the simulator's plans, most
exports: one scalar search) and per-drone keypoint times (random, 1-11 s apart: the grid-started
search). Segments mix linear, quadratic and cubic Béziers. Per case: build time, the median and p95
of `positions(t)` over 10 Hz frames in order, the median at random times, and `CPU time` of the
frame loop (what a busy shared host does not inflate).

    python benchmarks/bench_plan.py --sizes 500 2000 15000 --json benchmarks/results/plan_cpu.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time

import numpy as np

from liswarm.plans import Plan, elevate_to_cubic

_SHOW_S = 600.0


def _plan(drones: int, rng, shared: bool) -> Plan:
    times, ctrl = [], []
    common = np.arange(0.0, _SHOW_S + 1e-9, 6.0)
    for _ in range(drones):
        t = common if shared else np.concatenate([[0.0], np.cumsum(rng.uniform(1.0, 11.0, 120))])
        t = t[t <= _SHOW_S]
        pts = rng.uniform(-50, 50, (t.size, 3))
        counts = rng.integers(0, 3, t.size - 1)
        inner = rng.uniform(-50, 50, (t.size - 1, 2, 3))
        times.append(t)
        ctrl.append(elevate_to_cubic(pts[:-1], inner, counts, pts[1:]))
    return Plan([f"drone_{i}" for i in range(drones)], times, ctrl)


def _case(drones: int, shared: bool, frames: int, rng) -> dict:
    t0 = time.perf_counter()
    plan = _plan(drones, rng, shared)
    build_s = time.perf_counter() - t0
    plan.positions(1.0)  # first call: page in the arrays
    seq = []
    c0 = time.process_time()
    for k in range(frames):
        t = 100.0 + 0.1 * k
        a = time.perf_counter()
        plan.positions(t)
        seq.append((time.perf_counter() - a) * 1e3)
    cpu_ms = (time.process_time() - c0) * 1e3 / frames
    rand = []
    for t in rng.uniform(-10.0, _SHOW_S + 10.0, frames):
        a = time.perf_counter()
        plan.positions(t)
        rand.append((time.perf_counter() - a) * 1e3)
    return {"drones": drones, "keypoints": "shared" if shared else "per-drone", "segments": plan.segment_count,
            "build_s": build_s, "frame_ms": float(np.median(seq)), "frame_p95_ms": float(np.percentile(seq, 95)),
            "frame_cpu_ms": cpu_ms, "random_ms": float(np.median(rand))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[500, 2000, 15000])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    rows = [_case(n, shared, args.frames, rng) for n in args.sizes for shared in (True, False)]
    print(f"{'drones':>7} {'keypoints':>10} {'segments':>9} {'build s':>8} {'frame ms':>9} {'p95':>6} "
          f"{'cpu ms':>7} {'random ms':>10}")
    for r in rows:
        print(f"{r['drones']:7d} {r['keypoints']:>10} {r['segments']:9d} {r['build_s']:8.2f} {r['frame_ms']:9.2f} "
              f"{r['frame_p95_ms']:6.2f} {r['frame_cpu_ms']:7.2f} {r['random_ms']:10.2f}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"benchmark": "plan", "host": platform.processor() or platform.machine(),
                       "date": datetime.date.today().isoformat(), "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
