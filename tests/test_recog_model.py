"""PointNet training and inference; the shipped weights on freshly simulated scenes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from liswarm.recognition.classifier import Classifier
from liswarm.recognition.dataset import Dataset
from liswarm.recognition.samples import pad_point_sets
from liswarm.recognition.train import train_pointnet


def _synthetic(rng, count):
    """Hand-made clusters: 'drones' are flat crosses (bright), 'birds' long thin wings (dark)."""
    sets, labels = [], []
    for i in range(count):
        bird = i % 2
        span = rng.uniform(0.3, 0.6)
        k = int(rng.integers(8, 120))
        if bird:
            p = rng.uniform(-0.5, 0.5, (k, 3)) * (0.15 * span, span, 0.02)
        else:
            t = rng.uniform(-0.5, 0.5, k) * span
            arm = rng.integers(0, 2, k)
            p = np.c_[np.where(arm, t, 0), np.where(arm, 0, t), rng.normal(0, 0.02, k)]
        refl = rng.normal(8 if bird else 40, 3, k)
        sets.append(np.c_[p + rng.uniform(20, 120) * np.array([1.0, 0.1, 0.2]), refl])
        labels.append(bird)
    s = pad_point_sets(sets, 64)
    n = len(labels)
    return Dataset(s, np.array(labels), np.zeros(n, np.float32), np.zeros(n, np.float32), np.zeros(n, np.int32),
                   np.ones(n, np.int32))


def test_a_few_training_steps_lower_the_loss(rng):
    data = _synthetic(rng, 256)
    result = train_pointnet(data, epochs=8, batch_size=64, lr=3e-3, widths=(16, 32, 64), hidden=32)
    assert len(result.losses) == 8
    assert result.losses[-1] < 0.6 * result.losses[0]
    clf = Classifier(result.model, result.meta)
    labels, scores = clf.predict(_synthetic(np.random.default_rng(99), 64).samples)
    truth = np.array(["drone", "bird"] * 32)
    assert (labels == truth).mean() > 0.9
    assert ((scores >= 0.5) & (scores <= 1)).all()


def test_unknown_below_points_and_missing_reflectivity(rng):
    data = _synthetic(rng, 64)
    result = train_pointnet(data, epochs=1, batch_size=32, widths=(16, 32), hidden=16, unknown_below_points=5)
    clf = Classifier(result.model, result.meta)
    sets = [np.c_[rng.normal(0, 0.1, (k, 3)) + [50, 0, 5], np.full(k, np.nan)] for k in (1, 4, 5, 30)]
    labels, scores = clf.predict(pad_point_sets(sets, 64))
    assert labels[:2].tolist() == ["unknown", "unknown"] and scores[:2].tolist() == [0.0, 0.0]
    assert set(labels[2:]) <= {"drone", "bird"} and np.isfinite(scores).all()
    # torch input on the classifier's device gives the same answer as numpy input
    s = pad_point_sets(sets, 64)
    s.points = torch.as_tensor(s.points)
    assert clf.predict(s)[0].tolist() == labels.tolist()
    empty = clf.predict(pad_point_sets([], 64))
    assert len(empty[0]) == 0


def test_shipped_weights_on_fresh_simulated_scenes():
    from liswarm.recognition.classifier import CLASSES
    from liswarm.recognition.dataset import build_dataset

    clf = Classifier.load()
    assert clf.meta.get("train_seed") != 4242
    data = build_dataset(4242, 8, targets_per_scene=6, frame_counts=(10,))
    known = data.samples.point_total >= clf.unknown_below_points
    labels, _ = clf.predict(data.samples)
    truth = np.asarray(CLASSES)[data.label]
    near = data.samples.range_m < 200
    assert known.sum() >= 40
    accuracy = (labels == truth)[known & near].mean()
    # the target is 0.99 (measured on 60 fresh scenes: see the eval-classifier report);
    # on these 175 samples the shipped weights miss 2 (0.989; the previous ones 1); 0.98 leaves
    # room for 3 misses and still fails the first shipped weights (0.964)
    assert accuracy >= 0.98, f"10-frame accuracy {accuracy:.4f} on {int((known & near).sum())} samples"


def test_commands_refuse_bad_options(tmp_path):
    from liswarm.errors import InputError
    from liswarm.recognition.command import eval_classifier, train

    with pytest.raises(InputError, match="training seed"):
        eval_classifier(weights=None, json=tmp_path / "e.json", scenes=1, targets=1, seed=0, train_scenes=1,
                        segment="truth", downsampling=False, device="cpu")
    with pytest.raises(InputError, match="--segment"):
        eval_classifier(weights=None, json=tmp_path / "e.json", scenes=1, targets=1, seed=5, train_scenes=1,
                        segment="voxels", downsampling=False, device="cpu")
    with pytest.raises(InputError, match="scenes"):
        train(out=tmp_path, scenes=0, targets=1, epochs=1, seed=0, alpha_features=False, init=None, threads=0,
              device="cpu", widths="8,16", hidden=8)


_NO_CLI = """
import sys

class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("typer", "rich", "safetensors"):
            raise ImportError(f"{name} is not installed here")

sys.meta_path.insert(0, _Block())
from liswarm.recognition.train import main
sys.exit(main(sys.argv[1:]))
"""


def test_headless_training_entry_point(tmp_path):
    # a GPU box with numpy/scipy/torch/warp/trimesh/scikit-learn only (no typer, rich or
    # safetensors) trains and writes weights that liswarm loads
    import subprocess
    import sys

    args = ["--out", str(tmp_path), "--scenes", "1", "--targets", "3", "--epochs", "1", "--widths", "8,16",
            "--hidden", "8"]
    run = subprocess.run([sys.executable, "-c", _NO_CLI, *args], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "wrote" in run.stdout
    clf = Classifier.load(tmp_path / "pointnet.safetensors")
    assert clf.meta["train_scenes"] == 1 and clf.meta["widths"] == [8, 16] and clf.meta["train_seeds"] == [0]
    bad = subprocess.run([sys.executable, "-c", _NO_CLI, "--out", str(tmp_path), "--scenes", "0"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "scenes" in bad.stderr


def test_training_targets_never_fly_through_the_sensor():
    from liswarm.recognition.dataset import MIN_RANGE_M, draw_targets
    from liswarm.sim import SensorConfig

    sensor = SensorConfig()
    rng = np.random.default_rng(5)
    origin = np.asarray(sensor.position)
    closest = []
    for _ in range(200):
        for t in draw_targets(rng, sensor, 6, seconds=1.5, ranges=(5.0, 40.0)):  # near and fast: the hard case
            path = np.asarray(t.position) + np.linspace(0, 1.5, 31)[:, None] * np.asarray(t.velocity)
            closest.append(np.linalg.norm(path - origin, axis=1).min())
    assert min(closest) >= MIN_RANGE_M - 1e-6


def test_show_scenes_in_the_training_set():
    # every second scene a small drone show: its samples are the show's drones and birds, labelled
    # by the simulator's object kinds, at the show's range
    from liswarm.recognition.dataset import SHOW_NEAR_M, build_dataset

    data = build_dataset(7, 2, targets_per_scene=4, show_every=2, frame_counts=(1, 3))
    show = data.scene == 1
    assert show.sum() > 4 * (data.scene == 0).sum()  # 40 drones against 4 lone targets
    assert set(np.unique(data.label[show])) <= {0, 1} and (data.label[show] == 0).mean() > 0.8
    r = data.samples.range_m[show]
    assert r.min() > SHOW_NEAR_M[0] - 30 and r.max() < SHOW_NEAR_M[1] + 40 + 30
    assert (data.speed[show] < 20).all()
    # lone-target scenes alone, as before
    plain = build_dataset(7, 1, targets_per_scene=4, frame_counts=(1,))
    assert (plain.scene == 0).all() and len(plain) > 0
    # the objects' true reflectivity rides along (analysis only), within the simulator's clip range
    for d in (data, plain):
        assert len(d.reflectivity) == len(d) and ((d.reflectivity >= 5) & (d.reflectivity <= 120)).all()


def test_band_report_scores_each_band_like_counting_by_hand(rng):
    from types import SimpleNamespace

    from liswarm.recognition.evaluate import POINT_BANDS, band_report

    n = 400
    samples = SimpleNamespace(range_m=rng.uniform(5, 260, n), point_total=rng.integers(0, 40, n))
    data = SimpleNamespace(label=rng.integers(0, 2, n), speed=rng.uniform(0, 20, n), samples=samples,
                           frames_wanted=rng.choice([1, 3, 5, 10], n))
    pred = np.where(rng.random(n) < 0.8, data.label, 1 - data.label)
    known = samples.point_total >= 3
    report = band_report(pred, data, known)
    for band, (lo, hi) in POINT_BANDS.items():
        sel = known & (samples.point_total >= lo) & (samples.point_total < hi)
        assert report["points"][band] == pytest.approx((pred[sel] == data.label[sel]).mean())
        in_band = (samples.point_total >= lo) & (samples.point_total < hi)
        assert report["detail"]["points"][band]["unknown"] == int((in_band & ~known).sum())
    far = known & (samples.range_m >= 100) & (samples.range_m < 200) & (data.frames_wanted == 10)
    assert report["range_by_frames"]["10"]["100-200"] == pytest.approx((pred[far] == data.label[far]).mean())


def test_heading_extent_against_projecting_by_hand(rng):
    from liswarm.recognition.evaluate import heading_extent

    sets = [rng.normal(0, 1, (k, 4)) + [60, 10, 5, 40] for k in (1, 5, 40, 70)]
    s = pad_point_sets(sets, 64)
    s.velocity = np.array([[3, 4, 1], [0.1, 0.2, 5], [-2, 1, 0], [0, -7, 0]], np.float32)  # 2nd: too slow horizontally
    ext = heading_extent(s)
    assert ext[0] == 0.0 and np.isnan(ext[1])
    for i in (2, 3):
        p = s.points[i, : s.counts[i], :2].astype(np.float64)
        u = s.velocity[i, :2] / np.linalg.norm(s.velocity[i, :2])
        assert ext[i] == pytest.approx(np.ptp(p @ u))


def test_motion_compensation_removes_the_smear_of_fast_targets():
    # 10 frames of a target at 12-20 m/s streak 11-18 m plain; compensated they keep about its size
    from liswarm.recognition.dataset import build_dataset
    from liswarm.recognition.evaluate import heading_extent

    kw = dict(targets_per_scene=4, frame_counts=(10,), ranges=(10.0, 60.0), speeds=(12.0, 20.0))
    mc = build_dataset(11, 2, **kw)
    plain = build_dataset(11, 2, motion_compensation=False, **kw)
    ext_mc, ext_plain = heading_extent(mc.samples), heading_extent(plain.samples)
    fast_mc = (mc.speed >= 12) & np.isfinite(ext_mc) & (mc.samples.frames == 10)
    fast_plain = (plain.speed >= 12) & np.isfinite(ext_plain) & (plain.samples.frames == 10)
    assert fast_mc.sum() >= 10 and fast_plain.sum() >= 10
    assert np.median(ext_plain[fast_plain]) > 8.0
    assert np.median(ext_mc[fast_mc]) < 2.0


def test_eval_classifier_reports_motion_compensation(tmp_path):
    import json

    from liswarm.cli import main

    out = tmp_path / "e.json"
    args = ["eval-classifier", "--json", str(out), "--scenes", "1", "--targets", "6", "--train-scenes", "1",
            "--seed", "5", "--no-downsampling", "--wide-scenes", "2"]
    assert main(args) == 0
    res = json.loads(out.read_text())
    # issue 16's sections beside the existing keys
    for key in ("by_sensor", "by_range_band", "by_family", "by_reflectivity", "calibration", "coverage"):
        assert key in res, key
    assert set(res["by_range_band"]) == {"<10", "10-50", "50-100", "100-200", "200-300"}
    assert set(res["by_reflectivity"]) == {"present", "absent"}
    assert all("points" in v for v in res["by_sensor"].values())
    assert 0.0 <= res["calibration"]["rosette_world"]["ece"] <= 1.0 and res["coverage"]["rosette_world"] == 1.0
    m = res["motion_compensation"]
    assert m["with"] == res["nn"]["overall"] and m["without"] == m["report"]["overall"]
    assert m["gain_points"] == pytest.approx(100 * (m["with"] - m["without"]))
    assert set(m["along_heading_m"]) == {"static", "0-5", "5-10", "10-20"}
    assert m["along_heading_m"]["static"]["with"] is None
    assert m["plain_weights"] == "the weights under test"
    assert main(args + ["--plain-weights", str(tmp_path / "missing.safetensors")]) == 2


def test_fine_tuning_keeps_every_training_seed(tmp_path):
    from liswarm.errors import InputError
    from liswarm.recognition.command import eval_classifier
    from liswarm.recognition.train import train_to_folder

    kw = dict(scenes=1, targets=3, epochs=1, widths=(8, 16), hidden=8, log=lambda s: None)
    first = train_to_folder(tmp_path / "a", seed=2, **kw)
    second = train_to_folder(tmp_path / "b", seed=3, init=first, **kw)
    meta = Classifier.load(second).meta
    assert meta["train_seeds"] == [2, 3] and meta["train_scenes_total"] == 2
    # the scenes of the first seed are not fresh for the fine-tuned weights either
    with pytest.raises(InputError, match="training seed"):
        eval_classifier(weights=second, json=tmp_path / "e.json", scenes=1, targets=1, seed=2, train_scenes=1,
                        segment="truth", downsampling=False, motion=False, device="cpu")


def test_show_scenes_are_windows_of_a_whole_show():
    # a show holds each formation for seconds: scenes from its start would only ever see the first
    from liswarm.recognition.dataset import _show_scene
    from liswarm.sim import SensorConfig

    rng = np.random.default_rng(3)
    seen = set()
    for _ in range(6):
        sim, kinds, speed, span, refl, frames = _show_scene(rng, SensorConfig(), 1.5, "cpu")
        first = next(frames)
        rest = list(frames)
        assert len(rest) + 1 == 15 and rest[-1].index == first.index + 14
        assert first.time_s == pytest.approx(first.index * sim.frame_period_s)
        seen.add(sim.plan.formation_at(first.time_s))
        assert (kinds[kinds >= 0] == 0).sum() == 40 and (speed >= 0).all()
    assert len(seen) >= 3, seen
