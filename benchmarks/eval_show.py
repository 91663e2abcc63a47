"""Tracking quality on simulated shows (issue 5's table): MOTA / IDF1 / ID switches, position RMSE
by range, fault reporting latency, false faults on a fault-free show, two close drones resolved.

    python benchmarks/eval_show.py --device cpu --drones 500 --seconds 20 --fault-free-seconds 60 --json out.json

Every number is measured against the simulator's ground truth in the same run.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from scipy.optimize import linear_sum_assignment

from liswarm.config import Config
from liswarm.pipeline import SwarmPipeline
from liswarm.sim import ScenarioConfig, TargetSpec, simulate, simulate_targets


def run_sim(sim, *, device, config=None):
    """Runs a simulation through the pipeline; returns (hyp rows, events, per-frame ms, truth)."""
    pipeline = SwarmPipeline(config or Config(), device=device, plan=sim.plan)
    rows, events, ms = [], [], []
    for frame in sim.frames():
        t0 = time.perf_counter()
        result = pipeline.step(frame)
        ms.append((time.perf_counter() - t0) * 1e3)
        for t in result.tracks:
            if t.state in ("confirmed", "lost") and t.label != "bird":
                rows.append((frame.index, t.track_id, *t.position))
        events += result.faults
    return np.array(rows, float).reshape(-1, 5), events, np.array(ms), sim.truth


def truth_drones(truth) -> dict:
    keep = (np.asarray(truth["kind"]).astype(str) == "drone") & np.asarray(truth["in_fov"]).astype(bool)
    out = {"frame": np.asarray(truth["frame"])[keep].astype(int), "id": np.asarray(truth["object_id"])[keep].astype(int)}
    for axis in "xyz":
        out[axis] = np.asarray(truth[axis], float)[keep]
    return out


def hyp_dict(rows) -> dict:
    return {"frame": rows[:, 0].astype(int), "id": rows[:, 1].astype(int), "x": rows[:, 2], "y": rows[:, 3], "z": rows[:, 4]}


def position_rmse(gt: dict, rows: np.ndarray, *, gate_m=1.0) -> float:
    """RMSE of matched track positions (per-frame optimal matching within the gate)."""
    errors = []
    for k in np.unique(gt["frame"]):
        g = np.column_stack([gt[a][gt["frame"] == k] for a in "xyz"])
        h = rows[rows[:, 0] == k, 2:5]
        if not len(g) or not len(h):
            continue
        d = np.linalg.norm(g[:, None] - h[None], axis=2)
        r, c = linear_sum_assignment(np.where(d < gate_m, d, 1e6))
        ok = d[r, c] < gate_m
        errors.append(d[r, c][ok])
    e = np.concatenate(errors) if errors else np.zeros(0)
    return float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")


def show_case(args):
    from liswarm.eval.faults import match_faults
    from liswarm.eval.mot import score_tracks

    sim = simulate(ScenarioConfig(drones=args.drones, birds=args.birds, seconds=args.seconds, seed=args.seed), device=args.device)
    rows, events, ms, truth = run_sim(sim, device=args.device)
    gt = truth_drones(truth)
    metrics = score_tracks(gt, hyp_dict(rows))
    track_frames = max(len(rows), 1)
    faults = match_faults(list(sim.faults), events, window_s=0.5)
    return {
        "drones": args.drones, "seconds": args.seconds, "frames": sim.frame_count,
        "mota": metrics["mota"], "idf1": metrics["idf1"], "hota": metrics.get("hota"), "motp_m": metrics["motp"],
        "id_switches": metrics["id_switches"], "id_switches_per_10k_track_frames": 1e4 * metrics["id_switches"] / track_frames,
        "faults": faults, "frame_ms_median": float(np.median(ms)),
    }


def rmse_case(distance, args):
    sim = simulate(ScenarioConfig(drones=args.rmse_drones, birds=0, seconds=args.rmse_seconds, seed=args.seed + 1,
                                  distance_m=(distance, distance), faults={}), device=args.device)
    rows, _, _, truth = run_sim(sim, device=args.device)
    return position_rmse(truth_drones(truth), rows)


def fault_free_case(args):
    sim = simulate(ScenarioConfig(drones=args.drones, birds=args.birds, seconds=args.fault_free_seconds, seed=args.seed + 2, faults={}),
                   device=args.device)
    _, events, _, _ = run_sim(sim, device=args.device)
    return {"seconds": args.fault_free_seconds, "false_faults": len(events), "kinds": sorted({e.kind for e in events})}


def close_pair_case(args):
    """Two drones 30 cm apart (centre to centre) at 50 m, flying side by side."""
    targets = [TargetSpec(kind="drone", span_m=0.25, position=(50.0, 0.0, 12.0), velocity=(0.0, 1.0, 0.0)),
               TargetSpec(kind="drone", span_m=0.25, position=(50.0, 0.0, 12.3), velocity=(0.0, 1.0, 0.0))]
    sim = simulate_targets(targets, seconds=3.0, seed=args.seed, device=args.device)
    rows, _, _, _ = run_sim(sim, device=args.device)
    last = rows[rows[:, 0] >= rows[:, 0].max() - 5] if len(rows) else rows
    per_frame = [len(last[last[:, 0] == k]) for k in np.unique(last[:, 0])]
    return {"tracks_per_frame_last_0.5s": per_frame, "resolved": bool(per_frame) and min(per_frame) == 2}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--drones", type=int, default=500)
    ap.add_argument("--birds", type=int, default=12)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--rmse-drones", type=int, default=100)
    ap.add_argument("--rmse-seconds", type=float, default=5.0)
    ap.add_argument("--fault-free-seconds", type=float, default=600.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    result = {"machine": platform.node(), "device": args.device, "show": show_case(args)}
    result["rmse_m"] = {"100": rmse_case(100.0, args), "200": rmse_case(200.0, args)}
    result["close_pair_50m"] = close_pair_case(args)
    if args.fault_free_seconds > 0:
        result["fault_free"] = fault_free_case(args)
    s = result["show"]
    print(f"{'metric':36s} value        target")
    print(f"{'MOTA':36s} {s['mota']:.4f}       >= 0.995")
    print(f"{'IDF1':36s} {s['idf1']:.4f}       >= 0.99")
    print(f"{'ID switches / 10k track-frames':36s} {s['id_switches_per_10k_track_frames']:.2f}         <= 1")
    print(f"{'RMSE at 100 m [m]':36s} {result['rmse_m']['100']:.3f}        <= 0.05")
    print(f"{'RMSE at 200 m [m]':36s} {result['rmse_m']['200']:.3f}        <= 0.15")
    f = s["faults"]
    print(f"{'faults matched within 0.5 s':36s} {f['matched']}/{f['injected']}          all")
    if "fault_free" in result:
        print(f"{'false faults, fault-free show':36s} {result['fault_free']['false_faults']} in {args.fault_free_seconds:g} s   0")
    print(f"{'two drones 30 cm apart at 50 m':36s} {result['close_pair_50m']['resolved']}         True")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2, default=str)


if __name__ == "__main__":
    main()
