"""Calibrated scores: temperature scaling of the network's logits, and the expected calibration error.

Temperature scaling (Guo et al., "On Calibration of Modern Neural Networks", 2017) divides the
logits by one scalar T > 0 fitted to minimise the negative log-likelihood on held-out samples;
the argmax, hence every label, is unchanged, only the scores move so that a score of 0.9 is right
about 90 % of the time. T is fitted on scenes of a seed the weights never trained on (the
`calibrate_weights` records that seed; ``python -m liswarm.recognition.calibration``), stored in the
weights' meta JSON as ``temperature`` and applied by `Classifier`; a meta without it means T = 1 (the raw softmax).

The expected calibration error (ECE) bins the samples by their score into ``bins`` equal-width
bins over [0, 1] and sums, weighted by the bin's share of samples, |accuracy - mean score|.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

__all__ = [
    "CALIBRATION_SEED", "calibrate_weights", "main", "expected_calibration_error", "fit_temperature", "softmax_scores",
]

TEMPERATURE_BOUNDS = (0.05, 20.0)
CALIBRATION_SEED = 16016  # the shipped weights' held-out calibration scenes (never trained or evaluated on)


def softmax_scores(logits, temperature: float = 1.0) -> np.ndarray:
    """Class probabilities [S, K] of logits [S, K] divided by ``temperature``."""
    z = np.asarray(logits, np.float64) / float(temperature)
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


def expected_calibration_error(scores, correct, *, bins: int = 15) -> float:
    """ECE of predictions with confidence ``scores`` [S] (the label's probability, 0-1) and
    ``correct`` [S] bool; 0 for no samples. A score of exactly 1 falls in the last bin."""
    s = np.asarray(scores, np.float64).reshape(-1)
    c = np.asarray(correct, np.float64).reshape(-1)
    if len(s) == 0:
        return 0.0
    idx = np.minimum((s * bins).astype(np.int64), bins - 1)
    count = np.bincount(idx, minlength=bins)
    conf = np.bincount(idx, weights=s, minlength=bins)
    acc = np.bincount(idx, weights=c, minlength=bins)
    used = count > 0
    return float(np.abs(acc[used] - conf[used]).sum() / len(s))


def fit_temperature(logits, labels) -> float:
    """The temperature T minimising the mean negative log-likelihood of ``labels`` [S] (class
    index) under softmax(logits [S, K] / T), searched over `TEMPERATURE_BOUNDS` (log scale)."""
    from scipy.optimize import minimize_scalar

    z = np.asarray(logits, np.float64)
    y = np.asarray(labels, np.int64)
    if len(y) == 0:
        return 1.0

    def nll(log_t):
        p = softmax_scores(z, np.exp(log_t))[np.arange(len(y)), y]
        return -np.log(np.maximum(p, 1e-12)).mean()

    lo, hi = np.log(TEMPERATURE_BOUNDS[0]), np.log(TEMPERATURE_BOUNDS[1])
    res = minimize_scalar(nll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    return float(np.exp(res.x))


def calibrate_weights(weights, *, seed: int, scenes: int, targets: int = 6, wide_every: int = 2, show_every: int = 6,
                      out=None, log=print) -> float:
    """Fits the temperature of ``weights`` on fresh scenes of ``seed`` and writes it to the meta.

    The scenes mix today's world, its shows and the wider world as training does. ``seed`` must
    not be a training seed of the weights (InputError otherwise); it is recorded as
    ``calibration_seed`` so evaluations refuse it too.

    Returns:
        The fitted temperature.
    """
    from liswarm.errors import InputError
    from liswarm.recognition.classifier import Classifier
    from liswarm.recognition.dataset import build_dataset
    from liswarm.recognition.train import training_seeds
    from liswarm.recognition.weights_io import load_weights, save_weights

    state, meta = load_weights(weights)
    if seed in training_seeds(meta):
        raise InputError(f"calibration seed {seed} is a training seed of {weights}; fit on held-out scenes")
    clf = Classifier.load(weights)
    data = build_dataset(seed, scenes, targets_per_scene=targets, show_every=show_every, wide_every=wide_every)
    keep = data.samples.point_total >= clf.unknown_below_points
    logits = clf.logits(data.samples.subset(keep)).cpu().numpy()
    labels = data.label[keep]
    t = fit_temperature(logits, labels)
    before = _ece(logits, labels, 1.0)
    after = _ece(logits, labels, t)
    log(f"temperature {t:.4f} on {int(keep.sum())} held-out samples: ECE {before:.4f} -> {after:.4f}")
    meta = dict(meta, temperature=t, calibration_seed=int(seed), calibration_scenes=int(scenes),
                calibration_ece=round(after, 5), calibration_ece_raw=round(before, 5))
    save_weights(out or weights, state, meta)
    return t


def _ece(logits, labels, t):
    p = softmax_scores(logits, t)
    return expected_calibration_error(p.max(axis=1), p.argmax(axis=1) == labels)


def main(argv=None) -> int:
    """``python -m liswarm.recognition.calibration --weights W``: fit and store the temperature."""
    from liswarm.errors import InputError

    p = argparse.ArgumentParser(prog="python -m liswarm.recognition.calibration", description=main.__doc__)
    p.add_argument("--weights", required=True, help="weights file; its .json meta gains the temperature")
    p.add_argument("--seed", type=int, default=CALIBRATION_SEED, help="seed of the held-out scenes")
    p.add_argument("--scenes", type=int, default=40)
    p.add_argument("--targets", type=int, default=6)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(max(args.threads, 1))
    try:
        calibrate_weights(args.weights, seed=args.seed, scenes=args.scenes, targets=args.targets)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
