"""Training of the PointNet classifier on a `Dataset`, on the CPU or a GPU.

The whole set is prepared once on the training device (view rotation, masks, descriptors with and
without reflectivity); an epoch then only indexes it (~130k samples an epoch in about 45 s on one
busy CPU core with the default widths), so a GPU is bound by the simulation.

Headless (numpy, scipy, torch, warp, trimesh, scikit-learn; no typer / rich)::

    python -m liswarm.recognition.train --out DIR --device cuda:0 --scenes 600 --epochs 40
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["TrainResult", "batch_inputs", "main", "train_pointnet", "train_to_folder", "training_seeds"]

TRAIN_SEED = 0
# CPU-sized defaults (the shipped weights: one core of this 2-core machine, 5.5 min of simulation
# and 16 min of training beside a second run); on a GPU more scenes and the paper-sized widths
# 64,128,256 fit the same time
DEFAULT_SCENES = 480
DEFAULT_TARGETS = 24
DEFAULT_EPOCHS = 10
DEFAULT_WIDTHS = (32, 64, 128)
DEFAULT_HIDDEN = 64
DEFAULT_SHOW_EVERY = 6  # every k-th training scene a small drone show (see liswarm.recognition.dataset); 0 = none


def training_seeds(meta: dict) -> list[int]:
    """Every seed whose scenes weights with this meta saw (an evaluation must use none of them);
    a meta from before fine-tuning kept them names its one ``train_seed``."""
    return [int(x) for x in meta.get("train_seeds", [meta.get("train_seed", TRAIN_SEED)])]


@dataclass
class TrainResult:
    """A trained model, its meta (written next to the weights) and the loss per epoch."""

    model: object
    meta: dict
    losses: list = field(default_factory=list)
    seconds: float = 0.0


def batch_inputs(samples, index, *, refl_drop=None, alpha=None, device="cpu", names=None):
    """(points [B,4,n], mask [B,n], descriptors [B,D]) for rows ``index`` of ``samples``.

    Args:
        refl_drop: optional bool [B]: drop these rows' reflectivity (as a format without it).
        alpha: optional normalised alpha-shape features [S, F] to append.
        names: descriptor names (default `DESCRIPTOR_NAMES`).
    """
    import torch

    from liswarm.recognition.model import DESCRIPTOR_NAMES, global_descriptors, prepare_points

    pts = torch.as_tensor(samples.numpy_points()[index], device=device)
    if refl_drop is not None and refl_drop.any():
        pts = pts.clone()
        pts[torch.as_tensor(refl_drop, device=device), :, 3] = float("nan")
    tab = lambda a: torch.as_tensor(np.ascontiguousarray(np.asarray(a)[index]), device=device)  # noqa: E731
    x, mask, has = prepare_points(pts, tab(samples.centroid), tab(samples.counts))
    d = global_descriptors(x, mask, has, tab(samples.point_total), tab(samples.range_m), tab(samples.frames),
                           tab(samples.velocity), tab(samples.centroid), names=names or DESCRIPTOR_NAMES)
    if alpha is not None:
        d = torch.cat([d, tab(alpha)], dim=1)
    return x, mask, d


class _Prepared:
    """Network inputs of the training rows, on the training device, with and without reflectivity."""

    def __init__(self, samples, rows, alpha, device, names, chunk=8192):
        import torch

        xs, masks, with_refl, without = [], [], [], []
        for a in range(0, len(rows), chunk):
            idx = rows[a : a + chunk]
            x, mask, d = batch_inputs(samples, idx, alpha=alpha, device=device, names=names)
            _, _, d0 = batch_inputs(samples, idx, refl_drop=np.ones(len(idx), bool), alpha=alpha, device=device,
                                    names=names)
            xs.append(x)
            masks.append(mask)
            with_refl.append(d)
            without.append(d0)
        self.x, self.mask = torch.cat(xs), torch.cat(masks)
        self.desc, self.desc_no_refl = torch.cat(with_refl), torch.cat(without)

    def batch(self, pos, drop, mirror):
        """Inputs of positions ``pos`` (torch long, into the training rows); ``drop`` / ``mirror``
        bool [B]: no reflectivity / mirrored across the line of sight (descriptors do not change)."""
        import torch

        x = self.x[pos].clone()
        x[:, 3] = torch.where(drop[:, None], torch.zeros_like(x[:, 3]), x[:, 3])
        x[:, 1] = torch.where(mirror[:, None], -x[:, 1], x[:, 1])
        d = torch.where(drop[:, None], self.desc_no_refl[pos], self.desc[pos])
        return x, self.mask[pos], d


def train_pointnet(
    data,
    *,
    epochs: int = DEFAULT_EPOCHS,
    batch_size: int = 256,
    lr: float = 2e-3,
    seed: int = 0,
    widths=DEFAULT_WIDTHS,
    hidden: int = DEFAULT_HIDDEN,
    mean_pool: bool = True,
    descriptor_names=None,
    refl_drop_fraction: float = 0.2,
    alpha_features: bool = False,
    alpha_radius_m: float = 0.3,
    unknown_below_points: int = 3,
    max_steps: int | None = None,
    init_state: dict | None = None,
    device="cpu",
    progress=None,
) -> TrainResult:
    """Trains PointNet (no T-Net) on ``data`` (a `Dataset`); reflectivity is dropped on a fraction
    of the samples each epoch so the network also works on formats without intensity.

    Args:
        descriptor_names: fused descriptors (default `DESCRIPTOR_NAMES`).
        max_steps: stop after this many optimiser steps (tests).
        init_state: start from these weights (a state_dict of the same architecture).
        device: torch device of the training ("cpu", "cuda:0").
        progress: optional callable(epoch, epochs, loss).
    """
    import torch

    from liswarm.recognition.classifier import CLASSES
    from liswarm.recognition.model import DESCRIPTOR_NAMES, PointNetClassifier

    device = torch.device(device)
    names = tuple(descriptor_names or DESCRIPTOR_NAMES)
    torch.manual_seed(seed)
    gen = torch.Generator(device=device).manual_seed(seed)
    start = time.perf_counter()
    alpha, meta_alpha = _alpha_inputs(data.samples, alpha_radius_m) if alpha_features else (None, {})
    keep = data.samples.point_total >= unknown_below_points  # below it the label is "unknown" anyway
    rows = np.flatnonzero(keep)
    prepared = _Prepared(data.samples, rows, alpha, device, names)
    labels = torch.as_tensor(data.label[rows], device=device)
    descriptor_count = len(names) + (alpha.shape[1] if alpha is not None else 0)
    model = PointNetClassifier(widths=widths, descriptor_count=descriptor_count, hidden=hidden,
                               class_count=len(CLASSES), mean_pool=mean_pool).to(device)
    if init_state is not None:
        model.load_state_dict(init_state)
    losses = _run_epochs(model, prepared, labels, epochs=epochs, batch_size=batch_size, lr=lr, max_steps=max_steps,
                         refl_drop_fraction=refl_drop_fraction, gen=gen, device=device, progress=progress)
    _recalibrate_batchnorm(model, prepared, batch_size, refl_drop_fraction, gen)
    model.eval().cpu()
    meta = {
        "classes": list(CLASSES),
        "widths": list(widths),
        "hidden": hidden,
        "mean_pool": bool(mean_pool),
        "descriptor_count": descriptor_count,
        "descriptor_names": list(names),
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


def _alpha_inputs(samples, radius_m: float):
    """Alpha-shape features of ``samples`` normalised to zero mean, unit spread [S, F], and the meta
    entries (mean, std, names) `Classifier` needs to normalise them the same way."""
    from liswarm.recognition.features import FEATURE_NAMES, sample_features

    raw = sample_features(samples, radius_m=radius_m)
    mean, std = raw.mean(axis=0), raw.std(axis=0) + 1e-6
    return (raw - mean) / std, {"alpha_mean": mean.tolist(), "alpha_std": std.tolist(),
                                "alpha_names": list(FEATURE_NAMES)}


def _run_epochs(model, prepared, labels, *, epochs, batch_size, lr, max_steps, refl_drop_fraction, gen, device,
                progress) -> list[float]:
    """The optimiser loop of `train_pointnet` (AdamW, one-cycle learning rate, class-balanced loss)
    over ``prepared``'s rows with targets ``labels``; returns the mean loss of each epoch run."""
    import torch

    from liswarm.recognition.classifier import CLASSES

    # balanced classes: show scenes add many more drones than birds
    counts = torch.bincount(labels, minlength=len(CLASSES)).clamp(min=1).float()
    class_weight = counts.sum() / (len(CLASSES) * counts)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, math.ceil(len(labels) / batch_size))
    total_steps = epochs * steps_per_epoch if max_steps is None else max_steps
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=max(total_steps, 1), pct_start=0.15)
    losses, step = [], 0
    model.train()
    for epoch in range(epochs):
        perm = torch.randperm(len(labels), generator=gen, device=device)
        epoch_loss = torch.zeros((), device=device)
        seen = 0
        for a in range(0, len(perm), batch_size):
            pos = perm[a : a + batch_size]
            if len(pos) < 2:  # batch norm needs two rows
                continue
            drop = torch.rand(len(pos), generator=gen, device=device) < refl_drop_fraction
            mirror = torch.rand(len(pos), generator=gen, device=device) < 0.5  # same object, other side
            x, mask, d = prepared.batch(pos, drop, mirror)
            loss = torch.nn.functional.cross_entropy(model(x, mask, d), labels[pos], weight=class_weight,
                                                     label_smoothing=0.02)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            epoch_loss += loss.detach() * len(pos)
            seen += len(pos)
            step += 1
            if max_steps is not None and step >= max_steps:
                break
        losses.append(float(epoch_loss) / max(seen, 1))
        if progress is not None:
            progress(epoch + 1, epochs, losses[-1])
        if max_steps is not None and step >= max_steps:
            break
    return losses


def _recalibrate_batchnorm(model, prepared, batch_size, refl_drop_fraction, gen, *, max_batches=64):
    """Recomputes the batch-norm statistics of the final weights on the training rows.

    The running averages lag the weights (momentum 0.1); a short run is far off in eval mode.
    """
    import torch

    norms = [m for m in model.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average over the batches below
    model.train()
    dev = prepared.x.device
    perm = torch.randperm(len(prepared.x), generator=gen, device=dev)
    with torch.no_grad():
        for b, a in enumerate(range(0, len(perm), batch_size)):
            pos = perm[a : a + batch_size]
            if b >= max_batches or len(pos) < 2:
                break
            drop = torch.rand(len(pos), generator=gen, device=dev) < refl_drop_fraction
            model(*prepared.batch(pos, drop, torch.zeros_like(drop)))
    for m in norms:
        m.momentum = 0.1


def train_to_folder(
    out,
    *,
    scenes: int = DEFAULT_SCENES,
    targets: int = DEFAULT_TARGETS,
    epochs: int = DEFAULT_EPOCHS,
    seed: int = TRAIN_SEED,
    device: str = "cpu",
    show_every: int = DEFAULT_SHOW_EVERY,
    wide_every: int = 0,
    lr: float = 2e-3,
    motion_compensation: bool = True,
    widths=DEFAULT_WIDTHS,
    hidden: int = DEFAULT_HIDDEN,
    alpha_features: bool = False,
    init=None,
    log=print,
    progress=None,
) -> Path:
    """Simulates the training scenes, trains and writes ``out/pointnet.safetensors`` + ``.json``.

    The simulation (Warp) runs on ``device`` too. Needs no CLI libraries: `main` and
    `liswarm train` both call this.

    Args:
        out: folder of the weights.
        scenes, targets: simulated scenes and targets per scene (see `build_dataset`).
        show_every: every this many scenes one is a small drone show (0 = lone targets only).
        wide_every: every this many scenes one is of the wider world (every scan pattern and
            airframe family, reflectivity kept, removed or rescaled; 0 = none).
        lr: peak learning rate (one-cycle); fine-tuning wants less than a fresh start.
        motion_compensation: accumulate the samples motion-compensated (as the pipeline does by
            default); False trains the plain-accumulation model `liswarm eval-classifier` compares.
        epochs: training epochs.
        seed: seed of the scenes and of the network (never the evaluation seed).
        device: "cpu" or "cuda:0".
        init: start from this weights file (fine-tuning; same architecture).
        log: callable(str) for the progress lines.
        progress: optional wrapper of the scene loop (a progress bar).

    Returns:
        The path of the weights file.
    """
    from liswarm.errors import InputError
    from liswarm.recognition.dataset import build_dataset
    from liswarm.recognition.weights_io import load_weights, save_weights

    if scenes < 1 or epochs < 1 or targets < 1:
        raise InputError(f"train: scenes, targets and epochs must be >= 1, got {scenes}, {targets}, {epochs}")
    if show_every < 0:
        raise InputError(f"train: show_every must be >= 0, got {show_every}")
    init_state, init_meta = load_weights(init) if init is not None else (None, {})
    seeds = training_seeds(init_meta) if init is not None else []
    t0 = time.perf_counter()
    data = build_dataset(seed, scenes, targets_per_scene=targets, show_every=show_every, wide_every=wide_every,
                         device=device, progress=progress, motion_compensation=motion_compensation)
    sim_s = time.perf_counter() - t0
    log(f"{len(data)} samples ({int((data.label == 0).sum())} drone, {int((data.label == 1).sum())} bird) "
        f"from {scenes} scenes in {sim_s:.0f} s")
    result = train_pointnet(
        data, epochs=epochs, lr=lr, seed=seed, widths=tuple(widths), hidden=hidden, alpha_features=alpha_features,
        init_state=init_state, device=device, progress=lambda e, n, loss: log(f"epoch {e}/{n}: loss {loss:.4f}"),
    )
    meta = dict(result.meta, train_seed=seed, train_scenes=scenes, train_targets_per_scene=targets,
                train_show_every=show_every, train_wide_every=wide_every, train_lr=lr,
                train_motion_compensation=bool(motion_compensation), train_seeds=sorted(set(seeds + [int(seed)])),
                train_scenes_total=int(init_meta.get("train_scenes_total", init_meta.get("train_scenes", 0))) + scenes,
                train_seconds=round(result.seconds, 1), simulate_seconds=round(sim_s, 1), train_device=str(device))
    path = save_weights(Path(out) / "pointnet.safetensors", result.model.state_dict(), meta)
    log(f"wrote {path} (simulated in {sim_s:.0f} s, trained in {result.seconds:.0f} s)")
    return path


def main(argv=None) -> int:
    """``python -m liswarm.recognition.train``: `train_to_folder` from the command line."""
    p = argparse.ArgumentParser(prog="python -m liswarm.recognition.train",
                                description=train_to_folder.__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path, help="folder for pointnet.safetensors + pointnet.json")
    p.add_argument("--scenes", type=int, default=DEFAULT_SCENES, help="simulated scenes (1.5 s each)")
    p.add_argument("--targets", type=int, default=DEFAULT_TARGETS, help="targets per scene")
    p.add_argument("--epochs", type=int, default=DEFAULT_EPOCHS)
    p.add_argument("--seed", type=int, default=TRAIN_SEED, help="seed of the scenes and the network")
    p.add_argument("--device", default="cpu", help="cpu or cuda:0 (simulation and training)")
    p.add_argument("--widths", default=",".join(map(str, DEFAULT_WIDTHS)), help="Conv1D widths, e.g. 64,128,256")
    p.add_argument("--hidden", type=int, default=DEFAULT_HIDDEN, help="width of the MLP head")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (0 = torch's default; 1 is fastest on a busy CPU)")
    p.add_argument("--init", type=Path, default=None, help="start from these weights")
    p.add_argument("--show-every", type=int, default=DEFAULT_SHOW_EVERY,
                   help="every this many scenes a drone show (0 = none)")
    p.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (one-cycle)")
    p.add_argument("--wide-every", type=int, default=0,
                   help="every this many scenes one of the wider world (0 = none)")
    p.add_argument("--no-motion-compensation", action="store_true",
                   help="train on plain (not motion-compensated) accumulation")
    args = p.parse_args(argv)
    from liswarm.errors import InputError

    if args.threads > 0:
        import torch

        torch.set_num_threads(args.threads)
    try:
        widths = tuple(int(w) for w in args.widths.split(","))
    except ValueError:
        print(f"error: --widths: expected comma-separated integers, got {args.widths!r}", file=sys.stderr)
        return 2
    try:
        train_to_folder(args.out, scenes=args.scenes, targets=args.targets, epochs=args.epochs, seed=args.seed,
                        device=args.device, widths=widths, hidden=args.hidden, init=args.init,
                        show_every=args.show_every, wide_every=args.wide_every, lr=args.lr,
                        motion_compensation=not args.no_motion_compensation, log=lambda s: print(s, flush=True))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
