"""Fault benchmark: recall of the plan-based fault tests against the OBSERVABLE onset, per kind.

Several small simulated shows (fresh seeds, the shipped show preset, the plan as `liswarm run`
reads it: `liswarm.sources.simulation_source`). Injected per show: the simulator's faults (fall,
drift, freeze, propeller; liswarm/sim/faults.py) and vanishes, made here by removing every return
of a healthy drone from its vanish time on (the simulator has no vanish kind; the drone flies on,
unseen).

Observable onset (issue 15): for fall, drift, freeze and propeller the first frame in which the
faulty drone returns points while its true position is >= 0.5 m from its planned one; for a
vanish the first frame from which the drone returns nothing (its vanish time; its neighbours are
seen, the show being unchanged). A fault without an observable onset (the drone never returned
points that far off) is counted as unobservable, outside the recall.

A fault is reported by the first event of a compatible kind (`liswarm.eval.faults.COMPATIBLE`)
raised from 0.2 s before the fault's start on, within `NEAR_M` of the faulty drone's true
position at the event time (for a vanish: of its planned position, where it still flies).
Latency = event time - onset. Every other event on a faulty show counts as false unless it lies
within `NEAR_M` of a faulty drone after its start (follow-ups: a fall then a vanish); events on
the fault-free shows are all false. False events per drone-hour = false events / (drones x hours).

    python benchmarks/bench_faults.py --json benchmarks/results/faults_cpu.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time

import numpy as np

NEAR_M = 3.0
ONSET_M = 0.5
KINDS = ("fall", "drift", "freeze", "propeller", "vanish")


def _vanish_frames(frames, vanish: dict):
    """Frames with every return of the drones in ``vanish`` (id -> time [s]) removed from that time on."""
    import dataclasses

    for f in frames:
        gone = [i for i, t in vanish.items() if f.time_s + 1e-9 >= t]
        if gone and f.truth is not None:
            keep = ~np.isin(f.truth, gone)
            f = dataclasses.replace(f, points=f.points[keep], reflectivity=f.reflectivity[keep],
                                    offset_s=f.offset_s[keep], truth=f.truth[keep])
        yield f


def _show(seed: int, drones: int, seconds: float, faults: dict, vanishes: int, device):
    """Runs one show; returns its injected faults (with onsets and reports) and its false events."""
    from liswarm.config import load_config
    from liswarm.eval.faults import COMPATIBLE
    from liswarm.pipeline import SwarmPipeline
    from liswarm.sim import simulate
    from liswarm.sources import scenario_config, simulation_source

    sim = simulate(scenario_config(drones=drones, birds=4, seconds=seconds, seed=seed, faults=faults), device=device)
    source = simulation_source(sim, f"seed {seed}")
    injected = [{"kind": f.kind, "id": int(f.object_id), "start_s": float(f.time_s)} for f in sim.faults]
    rng = np.random.default_rng(seed + 99)
    healthy = sorted(set(range(drones)) - {f["id"] for f in injected})
    vanish = {int(i): float(round(rng.uniform(0.3, 0.7) * seconds, 1)) for i in rng.choice(healthy, vanishes,
                                                                                             replace=False)}
    injected += [{"kind": "vanish", "id": i, "start_s": t} for i, t in vanish.items()]
    config = load_config("show").with_sensor(source.sensor)
    pipeline = SwarmPipeline(config, device=device, plan=source.plan, level_points=False)
    ids = np.array([f["id"] for f in injected], np.int64)
    onset = np.full(len(injected), np.nan)
    events, where = [], []  # (event, true positions of the faulty drones at its time)
    for result in pipeline.run(_vanish_frames(sim.frames(), vanish), streamed=False):
        t = result.time_s
        if len(ids):
            true = sim.positions_at(ids, t)
            planned = sim.plan.positions(t)[ids]
            hits = np.bincount(result.frame.truth[result.frame.truth >= 0], minlength=sim.objects["kind"].size)[ids]
            for k, f in enumerate(injected):
                if np.isfinite(onset[k]) or t + 1e-9 < f["start_s"]:
                    continue
                if f["kind"] == "vanish" or (hits[k] > 0 and np.linalg.norm(true[k] - planned[k]) >= ONSET_M):
                    onset[k] = t
        for ev in result.faults:
            events.append(ev)
            where.append((sim.positions_at(ids, ev.time_s), sim.plan.positions(ev.time_s)[ids]) if len(ids) else None)
    used = np.zeros(len(events), bool)
    for k, f in enumerate(injected):
        f["onset_s"] = None if np.isnan(onset[k]) else float(onset[k])
        f["report_s"] = f["latency_s"] = None
        for j, ev in enumerate(events):
            if used[j] or ev.kind not in COMPATIBLE[f["kind"]] or ev.time_s < f["start_s"] - 0.2:
                continue
            true, planned = where[j]
            near = planned[k] if f["kind"] == "vanish" else true[k]
            if np.linalg.norm(near - (ev.x, ev.y, ev.z)) <= NEAR_M:
                used[j] = True
                f["report_s"] = float(ev.time_s)
                if f["onset_s"] is not None:
                    f["latency_s"] = float(ev.time_s - f["onset_s"])
                break
    false = 0
    for j, ev in enumerate(events):
        if used[j]:
            continue
        true, planned = where[j] if where[j] is not None else (np.zeros((0, 3)), np.zeros((0, 3)))
        after = np.array([ev.time_s >= f["start_s"] - 0.2 for f in injected], bool)
        d = np.minimum(np.linalg.norm(true - (ev.x, ev.y, ev.z), axis=1),
                       np.linalg.norm(planned - (ev.x, ev.y, ev.z), axis=1)) if len(injected) else np.zeros(0)
        if not (after & (d <= NEAR_M)).any():
            false += 1
    return injected, false, len(events)


def _table(faults: list) -> dict:
    out = {}
    for kind in (*KINDS, "all"):
        rows = [f for f in faults if kind in ("all", f["kind"])]
        obs = [f for f in rows if f["onset_s"] is not None]
        lat = np.array([f["latency_s"] for f in obs if f["latency_s"] is not None])
        n = max(len(obs), 1)
        out[kind] = {
            "injected": len(rows), "observable": len(obs),
            "reported": int(sum(f["report_s"] is not None for f in rows)),
            "recall_1s": float(np.sum(lat <= 1.0) / n) if obs else None,
            "recall_3s": float(np.sum(lat <= 3.0) / n) if obs else None,
            "recall_10s": float(np.sum(lat <= 10.0) / n) if obs else None,
            "latency_s": {q: (float(np.percentile(lat, p)) if len(lat) else None)
                          for q, p in (("p10", 10), ("median", 50), ("p90", 90), ("max", 100))},
        }
    return out


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shows", type=int, default=8, help="shows with faults")
    parser.add_argument("--clean-shows", type=int, default=2, help="fault-free shows")
    parser.add_argument("--drones", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--seed", type=int, default=5000, help="first seed (fresh: not the demo's)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    per_show = {"fall": 3, "drift": 3, "freeze": 2, "propeller": 3}  # + 2 vanishes: 13 a show
    t0 = time.perf_counter()
    faults, false_faulty, events_faulty = [], 0, 0
    for s in range(args.shows):
        rows, false, n = _show(args.seed + s, args.drones, args.seconds, per_show, 2, args.device)
        for f in rows:
            f["seed"] = args.seed + s
        faults += rows
        false_faulty += false
        events_faulty += n
        print(f"show {s + 1}/{args.shows}: {len(rows)} faults, {n} events, {false} false "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    false_clean, events_clean = 0, 0
    for s in range(args.clean_shows):
        _, false, n = _show(args.seed + 1000 + s, args.drones, args.seconds, {}, 0, args.device)
        false_clean += false
        events_clean += n
        print(f"fault-free show {s + 1}/{args.clean_shows}: {n} events ({time.perf_counter() - t0:.0f} s)", flush=True)
    hours_clean = args.clean_shows * args.drones * args.seconds / 3600.0
    hours_faulty = args.shows * args.drones * args.seconds / 3600.0
    result = {
        "benchmark": "faults", "date": datetime.date.today().isoformat(), "host": platform.node(),
        "device": args.device, "config": "show preset", "shows": args.shows, "clean_shows": args.clean_shows,
        "drones": args.drones, "seconds": args.seconds, "first_seed": args.seed,
        "by_kind": _table(faults),
        "false_events_per_drone_hour_fault_free": false_clean / hours_clean if hours_clean else None,
        "false_events_fault_free": false_clean,
        "false_events_per_drone_hour_faulty_shows": false_faulty / hours_faulty if hours_faulty else None,
        "false_events_faulty_shows": false_faulty,
        "wall_s": time.perf_counter() - t0,
        "faults": faults,
    }
    print(f"{'kind':10s} {'inj':>4s} {'obs':>4s} {'rep':>4s} {'<=1s':>6s} {'<=3s':>6s} {'<=10s':>6s} {'median':>7s} "
          f"{'p90':>6s}")
    for kind, r in result["by_kind"].items():
        f = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        print(f"{kind:10s} {r['injected']:4d} {r['observable']:4d} {r['reported']:4d} {f(r['recall_1s']):>6s} "
              f"{f(r['recall_3s']):>6s} {f(r['recall_10s']):>6s} {f(r['latency_s']['median']):>7s} "
              f"{f(r['latency_s']['p90']):>6s}")
    g = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    print(f"false events per drone-hour: fault-free {g(result['false_events_per_drone_hour_fault_free'])}, "
          f"faulty shows {g(result['false_events_per_drone_hour_faulty_shows'])}; {result['wall_s']:.0f} s")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(result, fh, indent=1)
    return result


if __name__ == "__main__":
    main()
