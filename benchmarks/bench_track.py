"""Tracker update time vs. number of drones, against one global dense linear_sum_assignment.

The swarm is a 3-D grid (1.8 m spacing) that turns, travels and breathes (0.15 m noise, 5 %
missed detections). Per size: median time of `Tracker.step` (arrays only) and `Tracker.update`
(also builds the `Track` objects), the CPU time of `step`, `FaultDetector.update` (no plan), the
association part alone, and the baseline: scipy's
linear_sum_assignment on the dense track × detection distance matrix (gate applied after), at
sizes where that matrix fits (``--dense-max``).

    python benchmarks/bench_track.py --sizes 500 2000 5000 15000 --json out.json

Tracking runs on the host (NumPy/SciPy); ``--device`` is accepted for a uniform benchmark CLI and
recorded, nothing runs on the GPU.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from liswarm.tracking import Detections, MotionFaultDetector, Tracker
from liswarm.tracking.assign import assign_components


def _frames(count: int, frames: int, rng, noise=0.15, miss=0.05):
    """A cubic formation (1.8 m spacing) that turns, travels and breathes: neighbours keep apart,
    as in a show, while every drone moves at up to a few m/s."""
    side = int(np.ceil(count ** (1 / 3)))
    grid = np.stack(np.meshgrid(*(np.arange(side),) * 3, indexing="ij"), -1).reshape(-1, 3)[:count] * 1.8
    local = grid - grid.mean(axis=0)
    out = []
    for k in range(frames):
        t = 0.1 * k
        tm = t + 0.05  # mean measurement time of the frame
        ang = 0.05 * tm
        c, s = np.cos(ang), np.sin(ang)
        rot = local @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
        pos = rot * (1.0 + 0.05 * np.sin(0.3 * tm)) + [2.0 * tm, 180.0, 40.0 + 0.5 * np.sin(0.5 * tm)]
        seen = rng.random(count) >= miss
        det = Detections.from_arrays(pos[seen] + rng.normal(0, noise, (int(seen.sum()), 3)), time_s=tm)
        out.append((t, det))
    return out


def bench_size(count: int, *, frames: int, dense_max: int, rng, warmup: int = 20) -> dict:
    data = _frames(count, warmup + frames, rng)
    tracker = Tracker(measurement_noise_m=0.15, keep_history=False)
    detector = MotionFaultDetector()
    step_ms, step_cpu_ms, update_ms, fault_ms = [], [], [], []
    for k, (t, det) in enumerate(data):
        use_update = k % 2 == 1
        c0, t0 = time.process_time(), time.perf_counter()
        out = tracker.update(det, t) if use_update else tracker.step(det, t)
        t1, c1 = time.perf_counter(), time.process_time()
        detector.update(out.track_frame if use_update else out)
        t2 = time.perf_counter()
        if k >= warmup:  # after the filters settled (a new track's gate is wide)
            (update_ms if use_update else step_ms).append((t1 - t0) * 1e3)
            if not use_update:  # CPU time: what a busy shared host does not inflate
                step_cpu_ms.append((c1 - c0) * 1e3)
            fault_ms.append((t2 - t1) * 1e3)
    # association alone, ours vs. the dense global baseline, on the same frame
    t, det = data[-1]
    t0 = time.perf_counter()
    rows, cols, *_, cost = tracker._gate(det)
    gate_ms = (time.perf_counter() - t0) * 1e3
    t0 = time.perf_counter()
    mr, mc = assign_components(rows, cols, cost, len(tracker._ids), len(det))
    assign_ms = (time.perf_counter() - t0) * 1e3
    result = {
        "drones": count, "tracks": int(len(tracker._ids)), "detections": len(det),
        "step_ms": float(np.median(step_ms)), "step_p95_ms": float(np.percentile(step_ms, 95)),
        "step_cpu_ms": float(np.median(step_cpu_ms)),
        "update_ms": float(np.median(update_ms)), "faults_ms": float(np.median(fault_ms)),
        "gate_ms": gate_ms, "assign_ms": assign_ms,
        "matched": int(len(mr)), "dense_ms": None, "dense_matched": None, "same_matching": None,
    }
    if count <= dense_max:
        pos = np.einsum("nk,nkd->nd", tracker.model.transition(np.full(len(tracker._ids), 0.05) + t - tracker._t)[:, 0],
                        tracker._x)
        t0 = time.perf_counter()
        d = cdist(pos, det.position)
        r, c = linear_sum_assignment(np.where(d <= tracker.config.gate_m, d, 1e6))
        keep = d[r, c] <= tracker.config.gate_m
        result["dense_ms"] = (time.perf_counter() - t0) * 1e3
        result["dense_matched"] = int(keep.sum())
        dense_pairs = set(zip(r[keep].tolist(), c[keep].tolist()))
        result["same_matching"] = bool(dense_pairs == set(zip(mr.tolist(), mc.tolist())))
    return result


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[500, 2000, 5000, 15000])
    parser.add_argument("--frames", type=int, default=20, help="timed frames (after 20 warm-up frames)")
    parser.add_argument("--dense-max", type=int, default=5000, help="largest size for the dense baseline")
    parser.add_argument("--device", default="cpu", help="recorded only: tracking runs on the host")
    parser.add_argument("--json", default=None)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    rows = [bench_size(n, frames=args.frames, dense_max=args.dense_max, rng=rng) for n in args.sizes]
    head = (f"{'drones':>7} {'tracks':>7} {'step ms':>8} {'p95':>7} {'cpu ms':>7} {'update ms':>9} {'faults':>6} "
            f"{'gate':>6} {'assign':>7} {'dense LSA ms':>12} {'same':>5}")
    print(head)
    for r in rows:
        dense = f"{r['dense_ms']:12.1f}" if r["dense_ms"] is not None else f"{'-':>12}"
        same = "-" if r["same_matching"] is None else ("yes" if r["same_matching"] else "no")
        print(f"{r['drones']:7d} {r['tracks']:7d} {r['step_ms']:8.1f} {r['step_p95_ms']:7.1f} {r['step_cpu_ms']:7.1f} "
              f"{r['update_ms']:9.1f} {r['faults_ms']:6.1f} "
              f"{r['gate_ms']:6.1f} {r['assign_ms']:7.1f} {dense} {same:>5}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"benchmark": "track", "device": args.device, "host": platform.processor() or platform.machine(),
                       "frames": args.frames, "rows": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
