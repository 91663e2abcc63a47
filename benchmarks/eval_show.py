"""Tracking quality on simulated shows (issue 5's table), measured exactly as `liswarm run` reports
it (summary.json's `metrics`): MOTA / IDF1 / HOTA / ID switches of the exported trajectories and of
the live filter state, position RMSE at 100 m and 200 m, fault reporting within 0.5 s (and how late
the rest came, with the returns the faulty drone gave), false faults per minute on the show and on
a fault-free show, and two drones 30 cm apart at 50 m resolved as two tracks.

    python benchmarks/eval_show.py --device cpu --seconds 20 --fault-free-seconds 60 --json out.json
    python benchmarks/eval_show.py --only faults --seconds 30 --fault-free-seconds 600
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import tempfile
import time

import numpy as np

from liswarm.config import Config, load_config
from liswarm.outputs import run_pipeline
from liswarm.sim import ScenarioConfig, TargetSpec, simulate, simulate_targets
from liswarm.sources import Source

LATE_S = 10.0  # a fault reported later than 0.5 s but within this is "late", not missed


def run_sim(sim, *, device, config=None, truth=True) -> dict:
    """summary.json of `liswarm run` on a simulation (files go to a temporary folder); without
    ``truth`` no MOT metrics are computed (a long fault-free show needs only its fault events)."""
    source = Source(frames=sim.frames(), frame_count=sim.frame_count, description="eval",
                    truth=sim.truth if truth else None, faults=list(sim.faults), plan=sim.plan)
    with tempfile.TemporaryDirectory() as out:
        summary = run_pipeline(source, out, config=config or Config(), device=device, show_progress=False, report=False)
        summary["fault_events"] = _read_faults(f"{out}/faults.csv")
    return summary


def _read_faults(path) -> list[dict]:
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k in ("time_s", "x", "y", "z"):
            r[k] = float(r[k])
        r["track_id"] = int(r["track_id"])
    return rows


def fault_report(sim, events) -> dict:
    """Each injected fault: when it was first reported (strict, late or never), by which event,
    and how many returns the faulty drone (and its debris) gave in the 0.5 s and 2 s after onset."""
    from liswarm.eval.faults import match_faults

    objects = [[f.object_id] + [int(d) for d in re.findall(r"debris object (\d+)", f.detail)] for f in sim.faults]

    def locate(i, t):
        return sim.positions_at(objects[i], t)

    m = match_faults(sim.faults, events, late_s=LATE_S, locate=locate)
    by = {i: (j, lat) for i, j, lat in m["pairs"] + m["late_pairs"]}
    truth = sim.truth
    rows = []
    for i, f in enumerate(sim.faults):
        sel = np.isin(truth["object_id"], objects[i])
        t = np.asarray(truth["time_s"])[sel]
        pts = np.asarray(truth["points"])[sel]
        j, lat = by.get(i, (None, None))
        rows.append({"kind": f.kind, "time_s": f.time_s, "object_id": f.object_id,
                     "returns_0.5s": int(pts[(t >= f.time_s) & (t < f.time_s + 0.5)].sum()),
                     "returns_2s": int(pts[(t >= f.time_s) & (t < f.time_s + 2.0)].sum()),
                     "reported_as": None if j is None else events[j]["kind"], "latency_s": lat,
                     "within_0.5s": lat is not None and lat <= 0.5,
                     "detail": None if j is None else events[j]["detail"]})
    return {"match": {k: v for k, v in m.items() if k not in ("pairs", "late_pairs")}, "faults": rows,
            "false_events": [events[j] for j in m["unmatched_detected"]]}


def show_case(args, config):
    sim = simulate(ScenarioConfig(drones=args.drones, birds=args.birds, seconds=args.seconds, seed=args.seed),
                   device=args.device)
    s = run_sim(sim, device=args.device, config=config, truth=args.only != "faults")
    out = {"drones": args.drones, "seconds": args.seconds, "frames": s["frames"], "faults": s.get("fault_match"),
           "fault_report": fault_report(sim, s["fault_events"]), "frame_ms_median": s["timings"]["total"]["median_ms"],
           "faults_ms_median": s["timings"].get("faults", {}).get("median_ms")}
    if "metrics" in s:
        m = s["metrics"]
        out.update(metrics=m, metrics_live=s["metrics_live"],
                   id_switches_per_10k_track_frames=1e4 * m["id_switches"] / max(m.get("hyp_count", 0), 1))
    return out


def rmse_case(distance, args, config):
    sim = simulate(ScenarioConfig(drones=args.rmse_drones, birds=0, seconds=args.rmse_seconds, seed=args.seed + 1,
                                  distance_m=(distance, distance), faults={}), device=args.device)
    return run_sim(sim, device=args.device, config=config)["metrics"].get("position_rmse_m", float("nan"))


def fault_free_case(args, config):
    sim = simulate(ScenarioConfig(drones=args.drones, birds=args.birds, seconds=args.fault_free_seconds,
                                  seed=args.seed + 2, faults={}), device=args.device)
    t0 = time.perf_counter()
    s = run_sim(sim, device=args.device, config=config, truth=False)
    return {"seconds": args.fault_free_seconds, "false_faults": s["faults"], "kinds": s["fault_kinds"],
            "events": s["fault_events"], "wall_s": time.perf_counter() - t0}


def close_pair_case(args, config):
    """Two 0.25 m drones, a 30 cm gap between their bodies, side by side at 50 m."""
    targets = [TargetSpec(kind="drone", span_m=0.25, position=(50.0, 0.0, 12.0), velocity=(0.0, 1.0, 0.0)),
               TargetSpec(kind="drone", span_m=0.25, position=(50.0, 0.0, 12.55), velocity=(0.0, 1.0, 0.0))]
    sim = simulate_targets(targets, seconds=3.0, seed=args.seed, device=args.device)
    s = run_sim(sim, device=args.device, config=config)
    return {"drone_tracks": s["tracks"], "metrics": s["metrics"],
            "resolved": s["tracks"] == 2 and s["metrics"]["mota"] > 0.9}


def _fault_rows(result, args) -> list:
    s = result["show"]
    rep = s["fault_report"]
    m = rep["match"]
    per_min = 60.0 * m["false_alarms"] / max(args.seconds, 1e-9)
    rows = [("faults injected / reported (0.5 s) / late (<= 10 s)", f"{m['injected']} / {m['matched']} / {m['late']}",
             "all in 0.5 s"),
            ("false fault events on the show [per minute]", f"{m['false_alarms']} [{per_min:.1f}]", "0")]
    if "fault_free" in result:
        ff = result["fault_free"]
        rows.append((f"false faults, {args.fault_free_seconds:g} s fault-free show", str(ff["false_faults"]), "0"))
    return rows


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
    ap.add_argument("--only", choices=("all", "faults"), default="all",
                    help="faults: only the fault cases (the show without MOT metrics, and the fault-free show)")
    ap.add_argument("--config", default="show", help="TOML file or preset name ('' = the defaults)")
    ap.add_argument("--space", default=None, help="override cluster.space (metric | angular)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    config = load_config(args.config or None)
    if args.space:
        config.cluster.space = args.space

    result = {"machine": platform.node(), "device": args.device, "config": config.to_dict(),
              "show": show_case(args, config)}
    if args.only == "all":
        result["rmse_m"] = {"100": rmse_case(100.0, args, config), "200": rmse_case(200.0, args, config)}
        result["close_pair_50m"] = close_pair_case(args, config)
    if args.fault_free_seconds > 0:
        result["fault_free"] = fault_free_case(args, config)
    s = result["show"]
    rows = []
    if args.only == "all":
        m, live = s["metrics"], s["metrics_live"]
        rows += [
            ("MOTA (exported / live)", f"{m['mota']:.4f} / {live['mota']:.4f}", ">= 0.995"),
            ("IDF1 (exported / live)", f"{m['idf1']:.4f} / {live['idf1']:.4f}", ">= 0.99"),
            ("HOTA (exported)", f"{m.get('hota', float('nan')):.4f}", "-"),
            ("ID switches / 10k track-frames", f"{s['id_switches_per_10k_track_frames']:.2f}", "<= 1"),
            ("position RMSE at 100 m [m]", f"{result['rmse_m']['100']:.3f}", "<= 0.05"),
            ("position RMSE at 200 m [m]", f"{result['rmse_m']['200']:.3f}", "<= 0.15"),
            ("two drones 30 cm apart at 50 m", str(result["close_pair_50m"]["resolved"]), "True"),
        ]
    rows += _fault_rows(result, args)
    print(f"{'metric':52s} {'value':22s} target")
    for name, value, target in rows:
        print(f"{name:52s} {value:22s} {target}")
    print(f"\n{'injected fault':24s} {'returns 0.5 s / 2 s':20s} {'reported as':12s} latency")
    for f in s["fault_report"]["faults"]:
        lat = "missed" if f["latency_s"] is None else f"{f['latency_s']:+.2f} s"
        fault = f"{f['kind']} @ {f['time_s']:.2f} s"
        print(f"{fault:24s} {f['returns_0.5s']:>6d} / {f['returns_2s']:<11d} {str(f['reported_as']):12s} {lat}")
    for e in s["fault_report"]["false_events"] + result.get("fault_free", {}).get("events", []):
        print(f"  false: {e['time_s']:.1f} s {e['kind']} track {e['track_id']}: {e['detail']}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=2, default=lambda v: v.item() if hasattr(v, "item") else str(v))


if __name__ == "__main__":
    main()
