"""`liswarm train` and `liswarm eval-classifier` (registered by liswarm/cli.py; heavy imports inside)."""

from __future__ import annotations

import json as _json
from pathlib import Path

import typer

from liswarm.errors import InputError
from liswarm.recognition.train import (
    DEFAULT_EPOCHS,
    DEFAULT_HIDDEN,
    DEFAULT_SCENES,
    DEFAULT_SHOW_EVERY,
    DEFAULT_TARGETS,
    DEFAULT_WIDTHS,
    TRAIN_SEED,
)

__all__ = ["eval_classifier", "train"]

EVAL_SEED = 20261213  # never used for training


def _dataset(seed, scenes, targets, label, segment="truth", downsample=None, motion_compensation=True):
    from functools import partial

    from liswarm.progress import progress
    from liswarm.recognition.dataset import build_dataset

    return build_dataset(
        seed, scenes, targets_per_scene=targets, segment=segment, downsample=downsample,
        motion_compensation=motion_compensation, progress=partial(progress, description=label),
    )


def _nn_report(clf, data) -> dict:
    """`band_report` of the network ``clf`` on ``data`` (below ``unknown_below_points``: unknown)."""
    import numpy as np

    from liswarm.recognition.classifier import CLASSES
    from liswarm.recognition.evaluate import band_report

    index = {c: i for i, c in enumerate(CLASSES)}
    labels, _ = clf.predict(data.samples)
    pred = np.array([index.get(s, -1) for s in labels])
    return band_report(pred, data, data.samples.point_total >= clf.unknown_below_points)


def train(
    out: Path = typer.Option(..., "--out", help="Folder for pointnet.safetensors + pointnet.json."),
    scenes: int = typer.Option(DEFAULT_SCENES, help="Simulated scenes (each 1.5 s)."),
    targets: int = typer.Option(DEFAULT_TARGETS, help="Targets per scene."),
    epochs: int = typer.Option(DEFAULT_EPOCHS, help="Training epochs."),
    seed: int = typer.Option(TRAIN_SEED, help="Seed of the training scenes and of the network."),
    alpha_features: bool = typer.Option(False, help="Fuse the alpha-shape features into the network."),
    init: Path = typer.Option(None, "--init", help="Start from these weights (fine-tuning)."),
    threads: int = typer.Option(1, help="torch CPU threads (0 = torch's default; 1 is fastest on a busy machine)."),
    device: str = typer.Option("cpu", help="Device of the simulation and the training: cpu or cuda:0."),
    widths: str = typer.Option(",".join(map(str, DEFAULT_WIDTHS)),
                               help="Conv1D widths, e.g. 64,128,256 (paper-sized)."),
    hidden: int = typer.Option(DEFAULT_HIDDEN, help="Width of the MLP head."),
    show_every: int = typer.Option(DEFAULT_SHOW_EVERY, help="Every this many scenes a small drone show (0 = none)."),
    motion_compensation: bool = typer.Option(
        True, help="Accumulate the samples motion-compensated (the pipeline's default)."),
):
    """Train the drone/bird PointNet on simulated scenes and write its weights."""
    from functools import partial

    from liswarm.progress import progress
    from liswarm.recognition.train import train_to_folder

    try:
        layer_widths = tuple(int(w) for w in str(widths).split(","))
    except ValueError:
        raise InputError(f"--widths: expected comma-separated integers, got {widths!r}") from None
    if threads > 0:
        import torch

        torch.set_num_threads(threads)
    train_to_folder(out, scenes=scenes, targets=targets, epochs=epochs, seed=seed, device=device,
                    widths=layer_widths, hidden=hidden, alpha_features=alpha_features, init=init, show_every=show_every,
                    motion_compensation=motion_compensation, log=typer.echo,
                    progress=partial(progress, description="simulating training scenes"))


def _table(results: dict):
    from rich.console import Console
    from rich.table import Table

    models = [m for m, r in results.items() if isinstance(r, dict) and "detail" in r]  # the classifiers
    table = Table(title="drone vs bird accuracy [%] (fresh simulated scenes)")
    table.add_column("band")
    for m in models:
        table.add_column(m, justify="right")
    table.add_column("scored", justify="right")  # samples in the accuracy
    table.add_column("unknown", justify="right")  # below unknown_below_points: left out of accuracy
    rows = [("frames", k) for k in ("1", "3", "5", "10")] + [("range", b) for b in ("<50", "50-100", "100-200", ">200")]
    rows += [("speed", b) for b in ("static", "0-5", "5-10", "10-20")]
    rows += [("points", b) for b in ("<6", "6-9", "10-19", "20+") if b in results["nn"].get("points", {})]
    fmt = lambda v: "-" if v is None else f"{100 * v:.2f}"  # noqa: E731
    detail = results["nn"]["detail"]
    for group, band in rows:
        cell = detail[group].get(band, {})
        table.add_row(f"{group} {band}", *[fmt(results[m][group].get(band)) for m in models],
                      str(cell.get("samples", 0)), str(cell.get("unknown", 0)))
    table.add_row("all", *[fmt(results[m]["overall"]) for m in models], "", "")
    Console().print(table)
    by = results["nn"]["range_by_frames"]
    grid = Table(title="NN accuracy [%] by frames x range band")
    grid.add_column("frames")
    for band in ("<50", "50-100", "100-200", ">200"):
        grid.add_column(band, justify="right")
    for k in ("1", "3", "5", "10"):
        if k in by:
            grid.add_row(k, *[fmt(by[k].get(b)) for b in ("<50", "50-100", "100-200", ">200")])
    Console().print(grid)


def eval_classifier(
    weights: Path = typer.Option(None, "--weights", help="Weights file (default: the shipped weights)."),
    json: Path = typer.Option(..., "--json", help="Write the results here."),
    scenes: int = typer.Option(60, help="Fresh simulated scenes."),
    targets: int = typer.Option(6, help="Targets per scene."),
    seed: int = typer.Option(EVAL_SEED, help="Seed of the evaluation scenes (must differ from training's)."),
    train_scenes: int = typer.Option(60, help="Scenes (training seed) to fit the kNN/SVM/RF baselines on."),
    segment: str = typer.Option("truth", help="Segment objects by 'truth' ids or by 'dbscan' (as the pipeline)."),
    downsampling: bool = typer.Option(True, help="Also measure the cost of distance-aware downsampling."),
    motion: bool = typer.Option(True, help="Also measure motion-compensated against plain accumulation."),
    plain_weights: Path = typer.Option(
        None, "--plain-weights",
        help="Weights trained on plain accumulation (liswarm train --no-motion-compensation) "
             "to score the plain samples; "
             "default: the weights under test.",
    ),
    wide_scenes: int = typer.Option(40, help="Fresh scenes of the wider world (every sensor and airframe; 0 = skip)."),
    device: str = typer.Option("cpu", help="Device of the network: cpu or cuda:0."),
):
    """Evaluate the NN and the kNN/SVM/RF baselines by range, speed and frames accumulated."""
    from liswarm.recognition.baselines import BASELINES, fit_baselines, predict_baseline
    from liswarm.recognition.classifier import Classifier
    from liswarm.recognition.evaluate import band_report
    from liswarm.recognition.features import sample_features
    from liswarm.recognition.train import training_seeds

    if segment not in ("truth", "dbscan"):
        raise InputError(f"--segment: unknown value {segment!r} (valid: truth, dbscan)")
    clf = Classifier.load(weights, device=device)
    train_seed = clf.meta.get("train_seed", TRAIN_SEED)
    if seed in training_seeds(clf.meta):
        raise InputError(f"--seed: {seed} is a training seed of these weights; evaluate on fresh scenes")
    if seed == clf.meta.get("calibration_seed"):
        raise InputError(f"--seed: {seed} is the calibration seed of these weights; evaluate on fresh scenes")
    test = _dataset(seed, scenes, targets, "simulating test scenes", segment=segment)
    known = test.samples.point_total >= clf.unknown_below_points
    results = {"nn": _nn_report(clf, test)}
    results.update(_wide_sections(clf, test, seed, wide_scenes, targets, segment))
    # baselines: fitted on the training seed's scenes (never the test seed), same features
    base = _dataset(train_seed, train_scenes, targets, "simulating baseline training scenes")
    keep = base.samples.point_total >= clf.unknown_below_points
    models = fit_baselines(sample_features(base.samples.subset(keep)), base.label[keep])
    feats = sample_features(test.samples)
    for name in BASELINES:
        results[name] = band_report(predict_baseline(models[name], feats), test, known)
    if downsampling:
        results["downsampling"] = _downsampling_cost(clf, seed, scenes, targets, segment, results["nn"])
    if motion:
        plain_clf = clf if plain_weights is None else Classifier.load(plain_weights, device=device)
        results["motion_compensation"] = _motion_compensation_effect(
            clf, plain_clf, test, seed, scenes, targets, segment, results["nn"], plain_weights=plain_weights)
    results["meta"] = {
        "seed": seed, "train_seed": train_seed, "scenes": scenes, "samples": len(test), "segment": segment,
        "unknown": int((~known).sum()), "unknown_below_points": clf.unknown_below_points,
        "weights": str(weights or "shipped"),
    }
    _table(results)
    for world, cal in results["calibration"].items():
        typer.echo(f"{world}: ECE {cal['ece']:.4f} calibrated (T = {clf.temperature:.3f}), {cal['ece_raw']:.4f} raw; "
                   f"coverage {cal['coverage']:.4f}")
    if "downsampling" in results:
        d = results["downsampling"]
        # (no backslashes inside f-string expressions: Python 3.11 rejects them)
        text = d.get("note") or "accuracy {:.4f} with vs {:.4f} without".format(d["with"], d["without"])
        typer.echo(f"downsampling: {text}")
    if "motion_compensation" in results:
        m = results["motion_compensation"]
        smear = m["along_heading_m"]["10-20"]
        typer.echo("motion compensation: accuracy {:.4f} with vs {:.4f} plain; 10-frame samples at 10-20 m/s span "
                   "{} m along the heading with vs {} m plain (median)".format(
                       m["with"], m["without"], smear["with"], smear["without"]))
    json = Path(json)
    json.parent.mkdir(parents=True, exist_ok=True)
    json.write_text(_json.dumps(results, indent=1))
    typer.echo(f"wrote {json}")


def _wide_sections(clf, test, seed, wide_scenes, targets, segment) -> dict:
    """Calibration and coverage on today's test scenes, and (``wide_scenes`` > 0) the sections by
    sensor, range band, family and reflectivity on the wider world's scenes of the same seed."""
    from liswarm.recognition.wide_eval import calibration_report, predictions, wide_report

    out = {"calibration": {"rosette_world": calibration_report(predictions(clf, test), test)},
           "temperature": clf.temperature, "unknown_below_score": clf.unknown_below_score}
    if wide_scenes > 0:
        from functools import partial

        from liswarm.progress import progress
        from liswarm.recognition.dataset import build_dataset

        wide = build_dataset(seed, wide_scenes, targets_per_scene=targets, segment=segment, wide_every=1,
                             progress=partial(progress, description="simulating wider-world test scenes"))
        rep = wide_report(clf, wide)
        out["calibration"]["wide_world"] = rep.pop("calibration")
        out["wide_world"] = {"overall": rep.pop("overall"), "scenes": wide_scenes, "samples": len(wide)}
        out.update(rep)
    out["coverage"] = {k: v["coverage"] for k, v in out["calibration"].items()}
    return out


def _downsampling_cost(clf, seed, scenes, targets, segment, plain: dict) -> dict:
    """NN accuracy on the same scenes with the distance-aware voxel downsampler applied."""
    try:
        from liswarm.recognition.dataset import VoxelDownsample

        downsample = VoxelDownsample(device="cpu")
    except ImportError as exc:
        return {"note": f"liswarm.stages.downsample not available ({exc})"}

    test = _dataset(seed, scenes, targets, "simulating downsampled test scenes", segment=segment, downsample=downsample)
    rep = _nn_report(clf, test)
    return {"with": rep["overall"], "without": plain["overall"],
            "cost_points": 100 * (plain["overall"] - rep["overall"]), "report": rep}


def _motion_compensation_effect(clf, plain_clf, test, seed, scenes, targets, segment, compensated: dict, *,
                                plain_weights=None) -> dict:
    """The same scenes accumulated without motion compensation: the NN's accuracy (``plain_clf``)
    and the smear, the median extent along the heading of the moving 10-frame samples, by speed band.

    ``test`` is the compensated dataset of ``seed`` (``compensated`` its report); the plain one is
    simulated again from the same seed, so both hold the same objects and frames.
    """
    import numpy as np

    from liswarm.recognition.evaluate import SPEED_BANDS, heading_extent

    plain = _dataset(seed, scenes, targets, "simulating plain-accumulation test scenes", segment=segment,
                     motion_compensation=False)
    rep = _nn_report(plain_clf, plain)

    def smear(data):
        ext = heading_extent(data.samples)
        ten = data.frames_wanted == 10
        out = {}
        for band, (lo, hi) in SPEED_BANDS.items():
            e = ext[ten & (data.speed >= lo) & (data.speed < hi) & np.isfinite(ext)]
            out[band] = round(float(np.median(e)), 3) if len(e) else None
        return out

    with_mc, without = smear(test), smear(plain)
    return {
        "with": compensated["overall"], "without": rep["overall"],
        "gain_points": 100 * (compensated["overall"] - rep["overall"]),
        "speed": {b: {"with": compensated["speed"][b], "without": rep["speed"][b]} for b in SPEED_BANDS},
        "frames": {k: {"with": compensated["frames"].get(k), "without": rep["frames"][k]} for k in rep["frames"]},
        "along_heading_m": {b: {"with": with_mc[b], "without": without[b]} for b in SPEED_BANDS},
        "plain_weights": str(plain_weights or "the weights under test"),
        "report": rep,
    }
