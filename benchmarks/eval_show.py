"""Tracking quality on simulated shows (issue 5's table), measured exactly as `liswarm run` reports
it (summary.json's `metrics`): MOTA / IDF1 / HOTA / ID switches of the exported trajectories and of
the live filter state, position RMSE at 100 m and 200 m, fault reporting within 0.5 s, false
faults on a fault-free show, and two drones 30 cm apart at 50 m resolved as two tracks.

    python benchmarks/eval_show.py --device cpu --seconds 20 --fault-free-seconds 60 --json out.json
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile

import numpy as np

from liswarm.config import Config, load_config
from liswarm.runner import run_pipeline
from liswarm.sim import ScenarioConfig, TargetSpec, simulate, simulate_targets
from liswarm.sources import Source


def run_sim(sim, *, device, config=None) -> dict:
    """summary.json of `liswarm run` on a simulation (files go to a temporary folder)."""
    source = Source(frames=sim.frames(), frame_count=sim.frame_count, description="eval", truth=sim.truth,
                    faults=list(sim.faults), plan=sim.plan)
    with tempfile.TemporaryDirectory() as out:
        return run_pipeline(source, out, config=config or Config(), device=device, show_progress=False, report=False)


def show_case(args, config):
    sim = simulate(ScenarioConfig(drones=args.drones, birds=args.birds, seconds=args.seconds, seed=args.seed), device=args.device)
    s = run_sim(sim, device=args.device, config=config)
    m, live = s["metrics"], s["metrics_live"]
    track_frames = max(m.get("hyp_count", 0), 1)
    return {"drones": args.drones, "seconds": args.seconds, "frames": s["frames"], "metrics": m, "metrics_live": live,
            "id_switches_per_10k_track_frames": 1e4 * m["id_switches"] / track_frames,
            "faults": s.get("fault_match"), "frame_ms_median": s["timings"]["total"]["median_ms"]}


def rmse_case(distance, args, config):
    sim = simulate(ScenarioConfig(drones=args.rmse_drones, birds=0, seconds=args.rmse_seconds, seed=args.seed + 1,
                                  distance_m=(distance, distance), faults={}), device=args.device)
    return run_sim(sim, device=args.device, config=config)["metrics"].get("position_rmse_m", float("nan"))


def fault_free_case(args, config):
    sim = simulate(ScenarioConfig(drones=args.drones, birds=args.birds, seconds=args.fault_free_seconds, seed=args.seed + 2,
                                  faults={}), device=args.device)
    s = run_sim(sim, device=args.device, config=config)
    return {"seconds": args.fault_free_seconds, "false_faults": s["faults"], "kinds": s["fault_kinds"]}


def close_pair_case(args, config):
    """Two 0.25 m drones, a 30 cm gap between their bodies, side by side at 50 m."""
    targets = [TargetSpec(kind="drone", span_m=0.25, position=(50.0, 0.0, 12.0), velocity=(0.0, 1.0, 0.0)),
               TargetSpec(kind="drone", span_m=0.25, position=(50.0, 0.0, 12.55), velocity=(0.0, 1.0, 0.0))]
    sim = simulate_targets(targets, seconds=3.0, seed=args.seed, device=args.device)
    s = run_sim(sim, device=args.device, config=config)
    return {"drone_tracks": s["tracks"], "metrics": s["metrics"], "resolved": s["tracks"] == 2 and s["metrics"]["mota"] > 0.9}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--drones", type=int, default=500)
    ap.add_argument("--birds", type=int, default=12)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--rmse-drones", type=int, default=100)
    ap.add_argument("--rmse-seconds", type=float, default=5.0)
    ap.add_argument("--fault-free-seconds", type=float, default=600.0)
    ap.add_argument("--config", default="show", help="TOML file or preset name ('' = the defaults)")
    ap.add_argument("--space", default=None, help="override cluster.space (metric | angular)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    config = load_config(args.config or None)
    if args.space:
        config.cluster.space = args.space

    result = {"machine": platform.node(), "device": args.device, "config": config.to_dict(), "show": show_case(args, config)}
    result["rmse_m"] = {"100": rmse_case(100.0, args, config), "200": rmse_case(200.0, args, config)}
    result["close_pair_50m"] = close_pair_case(args, config)
    if args.fault_free_seconds > 0:
        result["fault_free"] = fault_free_case(args, config)
    s, m, live = result["show"], result["show"]["metrics"], result["show"]["metrics_live"]
    f = s["faults"] or {"matched": 0, "injected": 0}
    rows = [
        ("MOTA (exported / live)", f"{m['mota']:.4f} / {live['mota']:.4f}", ">= 0.995"),
        ("IDF1 (exported / live)", f"{m['idf1']:.4f} / {live['idf1']:.4f}", ">= 0.99"),
        ("HOTA (exported)", f"{m.get('hota', float('nan')):.4f}", "-"),
        ("ID switches / 10k track-frames", f"{s['id_switches_per_10k_track_frames']:.2f}", "<= 1"),
        ("position RMSE at 100 m [m]", f"{result['rmse_m']['100']:.3f}", "<= 0.05"),
        ("position RMSE at 200 m [m]", f"{result['rmse_m']['200']:.3f}", "<= 0.15"),
        ("faults matched within 0.5 s", f"{f['matched']}/{f['injected']}", "all"),
        ("two drones 30 cm apart at 50 m", str(result["close_pair_50m"]["resolved"]), "True"),
    ]
    if "fault_free" in result:
        rows.append((f"false faults, {args.fault_free_seconds:g} s fault-free show", str(result["fault_free"]["false_faults"]), "0"))
    print(f"{'metric':40s} {'value':22s} target")
    for name, value, target in rows:
        print(f"{name:40s} {value:22s} {target}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2, default=lambda v: v.item() if hasattr(v, "item") else str(v))


if __name__ == "__main__":
    main()
