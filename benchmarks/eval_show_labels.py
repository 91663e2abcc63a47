"""Drone / bird labels as the pipeline gives them on a simulated show, against the simulator's truth.

`liswarm eval-classifier` scores the network on lone targets segmented by their truth ids; this
scores what a user sees: every detection of the whole pipeline (preprocess, downsample, DBSCAN,
accumulate, classify) on a drone show at its real range, matched to the object most of its
points came from (each clustered point takes the truth id of its nearest input point).

    python benchmarks/eval_show_labels.py --drones 60 --birds 6 --seconds 4 [--weights W] --json PATH
"""

from __future__ import annotations

import argparse
import json
import platform
from collections import Counter
from pathlib import Path

import numpy as np


def _truth_of_clusters(frame, det, clusters) -> np.ndarray:
    """Majority truth id of each cluster index in ``clusters`` (-1: no object point)."""
    from scipy.spatial import cKDTree

    from liswarm.recognition.dataset import cluster_owners

    pts = np.asarray(det.points, np.float64).reshape(-1, 3)
    near = cKDTree(frame.points).query(pts)[1] if len(pts) else np.zeros(0, np.int64)
    owners = cluster_owners(np.asarray(det.labels), frame.truth[near], int(det.clusters.cluster_count))
    return owners[np.asarray(clusters, np.int64)]


def evaluate(args) -> dict:
    from liswarm.config import Config
    from liswarm.pipeline import SwarmPipeline
    from liswarm.sim import ScenarioConfig, simulate

    sim = simulate(ScenarioConfig(drones=args.drones, birds=args.birds, seconds=args.seconds, seed=args.seed,
                                  faults={}), device=args.device)
    objects = sim.objects
    kind_of = dict(zip(np.asarray(objects["object_id"]).tolist(), np.asarray(objects["kind"]).tolist()))
    cfg = Config()
    if args.weights:
        cfg.classify.weights = args.weights
    pipeline = SwarmPipeline(cfg, device=args.device)
    counts = Counter()
    ranges = {"drone": [], "bird": []}
    for frame in sim.frames():
        det = pipeline.detector.detect(frame)
        result = pipeline.process(frame, det)
        d = result.detections
        owner = _truth_of_clusters(frame, det, d.cluster)
        for j, o in enumerate(owner):
            kind = kind_of.get(int(o), "other") if o >= 0 else "none"
            counts[(kind, str(d.label[j]))] += 1
            if kind in ranges:
                ranges[kind].append(float(np.linalg.norm(d.position[j])))
    table = {}
    for kind in ("drone", "bird", "debris", "none"):
        row = {label: counts[(kind, label)] for label in ("drone", "bird", "unknown")}
        known = row["drone"] + row["bird"]
        right = row.get(kind, 0) if kind in ("drone", "bird") else None
        table[kind] = dict(row, detections=sum(row.values()),
                           accuracy=(right / known if known and right is not None else None))
    return {
        "machine": platform.processor() or platform.machine(), "device": args.device,
        "scenario": {"drones": args.drones, "birds": args.birds, "seconds": args.seconds, "seed": args.seed},
        "weights": args.weights or "shipped", "by_truth": table,
        "median_range_m": {k: (float(np.median(v)) if v else None) for k, v in ranges.items()},
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--drones", type=int, default=60)
    p.add_argument("--birds", type=int, default=6)
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--device", default="cpu")
    p.add_argument("--weights", default="")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    res = evaluate(args)
    print(f"pipeline labels on a simulated show ({args.drones} drones, {args.birds} birds, {args.seconds} s; "
          f"median range {res['median_range_m']['drone']:.0f} m; weights {res['weights']})")
    print(f"{'truth':<8}{'detections':>11}{'drone':>8}{'bird':>8}{'unknown':>9}{'accuracy':>10}")
    for kind, row in res["by_truth"].items():
        acc = "-" if row["accuracy"] is None else f"{100 * row['accuracy']:.1f} %"
        print(f"{kind:<8}{row['detections']:>11}{row['drone']:>8}{row['bird']:>8}{row['unknown']:>9}{acc:>10}")
    print("accuracy: share of the detections labelled drone or bird that got their object's class; "
          "none = clusters with no object point (ground, noise)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
