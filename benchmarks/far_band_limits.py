"""What a far sample (100-200 m) carries: the network against observers that know more than the points.

`liswarm eval-classifier` scores the network by band; this asks why the far band stays below the
issue's targets. On fresh lone targets it prints, by points accumulated (1 and 10 frames):
- each points band's share of the band's scored samples and the network's accuracy there;
- the accuracy of an observer that knows each object's exact size and reflectivity (and nothing of
  its shape), deciding by the simulator's own class priors; and of one that knows the
  reflectivity only;
- what the points show of the size: the median lateral extent of drones, of birds up to 0.6 m
  (drone-sized) and of birds above 0.6 m (which no drone reaches).

    python benchmarks/far_band_limits.py --seed 777 --scenes 40 --json PATH
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import numpy as np

POINT_BANDS = ((3, 6), (6, 10), (10, 20), (20, None))


def _clipped_normal_density(x, params):
    """Density of the simulator's reflectivity draw, a normal clipped to [lo, hi]
    (`liswarm.sim.scene`): the normal's inside, a point mass (inf) at either bound, 0 outside."""
    from scipy.stats import norm

    mean, sd, lo, hi = params
    inside = np.where((x > lo) & (x < hi), norm.pdf(x, mean, sd), 0.0)
    return np.where((x == lo) | (x == hi), np.inf, inside)


def oracle_labels(span, reflectivity, *, use_span=True):
    """Bayes decision (0 drone, 1 bird) from the exact size and reflectivity under the simulator's
    priors: uniform spans per class, clipped-normal reflectivities, equal class odds."""
    from liswarm.recognition.dataset import BIRD_SPAN_M, DRONE_SPAN_M
    from liswarm.sim.scene import BIRD_REFLECTIVITY, DRONE_REFLECTIVITY

    def span_density(r):
        return np.where((span >= r[0]) & (span <= r[1]), 1.0 / (r[1] - r[0]), 0.0) if use_span else 1.0

    reflectivity = np.asarray(reflectivity, np.float64)
    drone = _clipped_normal_density(reflectivity, DRONE_REFLECTIVITY) * span_density(DRONE_SPAN_M)
    bird = _clipped_normal_density(reflectivity, BIRD_REFLECTIVITY) * span_density(BIRD_SPAN_M)
    return (bird > drone).astype(np.int64)


def lateral_extent(samples) -> np.ndarray:
    """Extent [m] of each sample's points across the line of sight, horizontally (the model's
    ``extent_lateral`` descriptor)."""
    from liswarm.recognition.train import batch_inputs

    return batch_inputs(samples, np.arange(len(samples)), names=("extent_lateral",))[2][:, 0].numpy()


def evaluate(args) -> dict:
    from liswarm.recognition.classifier import CLASSES, Classifier
    from liswarm.recognition.dataset import build_dataset

    clf = Classifier.load(args.weights, device="cpu")
    data = build_dataset(args.seed, args.scenes, targets_per_scene=args.targets, ranges=(args.near, args.far),
                         frame_counts=(1, 10))
    index = {c: i for i, c in enumerate(CLASSES)}
    pred = np.array([index.get(s, -1) for s in clf.predict(data.samples)[0]])
    exact = oracle_labels(data.span, data.reflectivity)
    refl_only = oracle_labels(data.span, data.reflectivity, use_span=False)
    extent = lateral_extent(data.samples)
    total = np.asarray(data.samples.point_total)
    rng_m = np.asarray(data.samples.range_m)
    scored = (total >= clf.unknown_below_points) & (rng_m >= args.near) & (rng_m < args.far)
    acc = lambda p, m: float(np.mean(p[m] == data.label[m])) if m.any() else None  # noqa: E731
    out = {}
    for k in (1, 10):
        sel = scored & (data.frames_wanted == k)
        row = {"samples": int(sel.sum()), "nn": acc(pred, sel), "size_and_reflectivity": acc(exact, sel),
               "reflectivity_only": acc(refl_only, sel), "points": {}}
        for lo, hi in POINT_BANDS:
            m = sel & (total >= lo) & (total < (hi or np.inf))
            groups = {"drone": m & (data.label == 0), "bird_upto_0.6m": m & (data.label == 1) & (data.span <= 0.6),
                      "bird_over_0.6m": m & (data.label == 1) & (data.span > 0.6)}
            row["points"][f"{lo}-{hi - 1}" if hi else f"{lo}+"] = {
                "share": float(m.sum() / max(sel.sum(), 1)), "nn": acc(pred, m), "size_and_reflectivity": acc(exact, m),
                "reflectivity_only": acc(refl_only, m),
                "lateral_extent_m": {
                    g: (round(float(np.median(extent[s])), 3) if s.any() else None) for g, s in groups.items()
                },
            }
        out[str(k)] = row
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=777, help="scenes' seed (never the training seed 0)")
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--targets", type=int, default=6, help="targets per scene")
    p.add_argument("--near", type=float, default=100.0, help="band start [m]")
    p.add_argument("--far", type=float, default=200.0, help="band end [m]")
    p.add_argument("--weights", default=None, help="weights file (default: the shipped weights)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    res = evaluate(args)
    pct = lambda v: "    -" if v is None else f"{100 * v:5.1f}"  # noqa: E731
    cpu = platform.processor() or platform.machine()
    print(f"far band {args.near:.0f}-{args.far:.0f} m, seed {args.seed}, {args.scenes} scenes ({cpu})")
    print("frames points   share    NN  size+refl  refl   lateral extent [m]: drone / bird<=0.6 / bird>0.6")
    for k, row in res.items():
        print(f"{k:>6} all     {row['samples']:5d} {pct(row['nn'])}  {pct(row['size_and_reflectivity'])}    "
              f"{pct(row['reflectivity_only'])}")
        for band, b in row["points"].items():
            e = b["lateral_extent_m"]
            print(f"{'':>6} {band:7s} {pct(b['share'])} {pct(b['nn'])}  {pct(b['size_and_reflectivity'])}    "
                  f"{pct(b['reflectivity_only'])}   {e['drone']} / {e['bird_upto_0.6m']} / {e['bird_over_0.6m']}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()}, "results": res}, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
