"""Recognition time per frame: accumulation (gather kernel) + PointNet, with and without the
alpha-shape features, for 500 and 15,000 clusters; the Random Forest baseline on the same
features is measured in the same run.

    python benchmarks/bench_classify.py --device cpu --clusters 500,15000 --json out/bench_classify.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np


def _frames(count: int, frames: int, rng):
    """``frames`` frames of ``count`` moving clusters (3-40 points each, 50-250 m away)."""
    rng_m = rng.uniform(50, 250, count)
    az = rng.uniform(-0.15, 0.15, count)
    el = rng.uniform(0.05, 0.3, count)
    centre = np.c_[rng_m * np.cos(az) * np.cos(el), rng_m * np.sin(az) * np.cos(el), rng_m * np.sin(el)]
    vel = rng.normal(0, 5, (count, 3))
    pts_per = rng.integers(3, 40, count)
    out = []
    for f in range(frames):
        c = centre + vel * 0.1 * f
        labels = np.repeat(np.arange(count), pts_per).astype(np.int32)
        pts = (c[labels] + rng.normal(0, 0.12, (len(labels), 3))).astype(np.float32)
        refl = rng.uniform(5, 60, len(labels)).astype(np.float32)
        out.append((pts, refl, labels))
    return out


def _timed(fn, sync, reps):
    times = []
    for _ in range(reps):
        sync()
        t = time.perf_counter()
        result = fn()
        sync()
        times.append(1e3 * (time.perf_counter() - t))
    return statistics.median(times), result


def run(device: str, counts: list[int], reps: int, feature_limit: int, weights=None) -> list[dict]:
    import torch

    from liswarm.config import AccumulateConfig
    from liswarm.recognition.baselines import fit_baselines, predict_baseline
    from liswarm.recognition.classifier import Classifier
    from liswarm.recognition.features import sample_features
    from liswarm.stages.accumulate import Accumulator
    from liswarm.stages.detect import DetectionResult

    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    clf = Classifier.load(weights, device=device)
    rng = np.random.default_rng(0)
    rows = []
    for count in counts:
        frames = [DetectionResult.from_arrays(pts, labels, reflectivity=refl, device=device)
                  for pts, refl, labels in _frames(count, 12, rng)]
        acc = Accumulator.from_config(AccumulateConfig(), device=device)
        for f, fr in enumerate(frames[:10]):  # fill the history (and compile the gather)
            acc.update(fr, 0.1 * f)
        t_acc = []
        for f in (10, 11):
            t, samples = _timed(lambda: acc.update(frames[f], 0.1 * f), sync, 1)
            t_acc.append(t)
        t_acc = min(t_acc)
        clf.predict(samples)  # warm-up (allocator, kernels)
        t_nn, _ = _timed(lambda: clf.predict(samples), sync, reps)
        # features on: the alpha shapes run on the host per cluster; time a subset and scale
        k = min(count, feature_limit)
        sub = samples.subset(np.arange(k))
        t_feat_sub, feats = _timed(lambda: sample_features(sub), lambda: None, 1)
        t_feat = t_feat_sub * count / k
        models = fit_baselines(feats, rng.integers(0, 2, k), names=("random_forest",))
        full = np.resize(feats, (count, feats.shape[1]))
        t_rf, _ = _timed(lambda: predict_baseline(models["random_forest"], full), lambda: None, reps)
        row = {
            "device": device, "clusters": count, "accumulate_ms": t_acc, "nn_ms": t_nn,
            "features_ms": t_feat, "features_measured_on": k, "rf_ms": t_rf,
            "frame_features_off_ms": t_acc + t_nn, "frame_features_on_ms": t_acc + t_feat + t_nn,
            "frame_rf_baseline_ms": t_acc + t_feat + t_rf,
        }
        rows.append(row)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--clusters", default="500,15000")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--feature-limit", type=int, default=2000,
                    help="clusters whose alpha shapes are timed (then scaled)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--weights", type=Path, default=None, help="weights file (default: the shipped weights)")
    args = ap.parse_args(argv)
    rows = run(args.device, [int(c) for c in args.clusters.split(",")], args.reps, args.feature_limit, args.weights)
    head = ("clusters", "accumulate", "NN", "alpha feat.", "RF", "frame: feat. off", "frame: feat. on", "frame: RF")
    print(f"recognition per frame on {args.device} [ms]")
    print(" | ".join(f"{h:>16}" for h in head))
    for r in rows:
        vals = (r["clusters"], r["accumulate_ms"], r["nn_ms"], r["features_ms"], r["rf_ms"],
                r["frame_features_off_ms"], r["frame_features_on_ms"], r["frame_rf_baseline_ms"])
        print(" | ".join(f"{v:>16.2f}" if isinstance(v, float) else f"{v:>16}" for v in vals))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": rows}, indent=1))


if __name__ == "__main__":
    main()
