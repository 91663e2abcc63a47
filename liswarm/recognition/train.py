"""Training of the PointNet classifier on a `Dataset` (CPU-sized: a few minutes on 2 cores)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["TrainResult", "batch_inputs", "train_pointnet"]


@dataclass
class TrainResult:
    """A trained model, its meta (written next to the weights) and the loss per epoch."""

    model: object
    meta: dict
    losses: list = field(default_factory=list)
    seconds: float = 0.0


def batch_inputs(samples, index, *, refl_drop=None, alpha=None, device="cpu"):
    """(points [B,4,n], mask [B,n], descriptors [B,D]) for rows ``index`` of ``samples``.

    Args:
        refl_drop: optional bool [B]: drop these rows' reflectivity (as a format without it).
        alpha: optional normalised alpha-shape features [S, F] to append.
    """
    import torch

    from liswarm.recognition.model import global_descriptors, prepare_points

    pts = torch.as_tensor(samples.numpy_points()[index], device=device)
    if refl_drop is not None and refl_drop.any():
        pts = pts.clone()
        pts[torch.as_tensor(refl_drop, device=device), :, 3] = float("nan")
    tab = lambda a: torch.as_tensor(np.ascontiguousarray(np.asarray(a)[index]), device=device)  # noqa: E731
    x, mask, has = prepare_points(pts, tab(samples.centroid), tab(samples.counts))
    speed = np.linalg.norm(samples.velocity, axis=1).astype(np.float32)
    d = global_descriptors(x, mask, has, tab(samples.point_total), tab(samples.range_m), tab(samples.frames), tab(speed))
    if alpha is not None:
        d = torch.cat([d, tab(alpha)], dim=1)
    return x, mask, d


def train_pointnet(
    data,
    *,
    epochs: int = 30,
    batch_size: int = 256,
    lr: float = 2e-3,
    seed: int = 0,
    widths=(32, 64, 128),
    hidden: int = 64,
    refl_drop_fraction: float = 0.2,
    alpha_features: bool = False,
    alpha_radius_m: float = 0.3,
    unknown_below_points: int = 3,
    max_steps: int | None = None,
    init_state: dict | None = None,
    progress=None,
) -> TrainResult:
    """Trains PointNet (no T-Net) on ``data`` (a `Dataset`); reflectivity is dropped on a fraction
    of the samples each epoch so the network also works on formats without intensity.

    Args:
        max_steps: stop after this many optimiser steps (tests).
        init_state: start from these weights (a state_dict of the same architecture).
        progress: optional callable(epoch, epochs, loss).
    """
    import torch

    from liswarm.recognition.classifier import CLASSES
    from liswarm.recognition.model import DESCRIPTOR_NAMES, PointNetClassifier

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    alpha, meta_alpha = None, {}
    if alpha_features:
        from liswarm.recognition.features import FEATURE_NAMES, sample_features

        raw = sample_features(data.samples, radius_m=alpha_radius_m)
        mean, std = raw.mean(axis=0), raw.std(axis=0) + 1e-6
        alpha = (raw - mean) / std
        meta_alpha = {"alpha_mean": mean.tolist(), "alpha_std": std.tolist(), "alpha_names": list(FEATURE_NAMES)}
    keep = data.samples.point_total >= unknown_below_points  # below it the label is "unknown" anyway
    rows = np.flatnonzero(keep)
    descriptor_count = len(DESCRIPTOR_NAMES) + (alpha.shape[1] if alpha is not None else 0)
    model = PointNetClassifier(widths=widths, descriptor_count=descriptor_count, hidden=hidden, class_count=len(CLASSES))
    if init_state is not None:
        model.load_state_dict(init_state)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, math.ceil(len(rows) / batch_size))
    total_steps = epochs * steps_per_epoch if max_steps is None else max_steps
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(total_steps, 1), pct_start=0.15)
    labels = torch.as_tensor(data.label)
    losses, step = [], 0
    model.train()
    for epoch in range(epochs):
        perm = rng.permutation(rows)
        epoch_loss, seen = 0.0, 0
        for a in range(0, len(perm), batch_size):
            idx = np.sort(perm[a : a + batch_size])
            if len(idx) < 2:  # batch norm needs two rows
                continue
            drop = rng.random(len(idx)) < refl_drop_fraction
            x, mask, d = batch_inputs(data.samples, idx, refl_drop=drop, alpha=alpha)
            if rng.random() < 0.5:  # mirror across the line of sight: same object, other side
                x = x.clone()
                x[:, 1] = -x[:, 1]
            loss = torch.nn.functional.cross_entropy(model(x, mask, d), labels[idx], label_smoothing=0.02)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            epoch_loss += float(loss.detach()) * len(idx)
            seen += len(idx)
            step += 1
            if max_steps is not None and step >= max_steps:
                break
        losses.append(epoch_loss / max(seen, 1))
        if progress is not None:
            progress(epoch + 1, epochs, losses[-1])
        if max_steps is not None and step >= max_steps:
            break
    _recalibrate_batchnorm(model, data.samples, rows, alpha, batch_size, refl_drop_fraction, rng)
    model.eval()
    meta = {
        "classes": list(CLASSES),
        "widths": list(widths),
        "hidden": hidden,
        "descriptor_count": descriptor_count,
        "descriptor_names": list(DESCRIPTOR_NAMES),
        "alpha_features": bool(alpha_features),
        "alpha_radius_m": alpha_radius_m,
        "unknown_below_points": unknown_below_points,
        "sample_points": int(data.samples.numpy_points().shape[1]),
        "train_samples": int(len(rows)),
        "epochs": len(losses),
        "final_loss": losses[-1] if losses else None,
        **meta_alpha,
    }
    return TrainResult(model, meta, losses, time.perf_counter() - start)


def _recalibrate_batchnorm(model, samples, rows, alpha, batch_size, refl_drop_fraction, rng, *, max_batches=64):
    """Recomputes the batch-norm statistics of the final weights on the training rows.

    The running averages lag the weights (momentum 0.1); a short run is far off in eval mode.
    """
    import torch

    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the batches below
    model.train()
    perm = rng.permutation(rows)
    with torch.no_grad():
        for b, a in enumerate(range(0, len(perm), batch_size)):
            idx = np.sort(perm[a : a + batch_size])
            if b >= max_batches or len(idx) < 2:
                break
            x, mask, d = batch_inputs(samples, idx, refl_drop=rng.random(len(idx)) < refl_drop_fraction, alpha=alpha)
            model(x, mask, d)
    for m in norms:
        m.momentum = 0.1
