"""Temperature scaling and the expected calibration error against independent references."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.recognition.calibration import expected_calibration_error, fit_temperature, softmax_scores


def _ece_reference(conf, correct, bins):
    """ECE written out bin by bin with np.digitize (right-closed bins, 1.0 in the last)."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    which = np.clip(np.digitize(conf, edges[1:-1], right=False), 0, bins - 1)
    total = 0.0
    for b in range(bins):
        inside = which == b
        if inside.any():
            total += inside.mean() * abs(correct[inside].mean() - conf[inside].mean())
    return total


@pytest.mark.parametrize("bins", [1, 10, 15])
def test_ece_matches_a_bin_by_bin_reference(rng, bins):
    conf = rng.uniform(0.5, 1.0, 5000)
    conf[:10] = 1.0
    correct = rng.random(5000) < conf ** 2
    assert expected_calibration_error(conf, correct, bins=bins) == pytest.approx(_ece_reference(conf, correct, bins),
                                                                                  abs=1e-12)
    assert expected_calibration_error([], [], bins=bins) == 0.0


def _overconfident(rng, n, sharpen=3.0):
    """Two-class logits 3x too sharp for labels drawn from the true probabilities."""
    z = rng.normal(0, 1.5, n)
    y = (rng.random(n) < 1 / (1 + np.exp(-z))).astype(np.int64)  # P(class 1) = sigmoid(z)
    logits = np.stack([np.zeros(n), sharpen * z], axis=1)
    return logits, y


def test_temperature_fit_recovers_the_sharpening_and_reduces_held_out_ece(rng):
    fit_logits, fit_y = _overconfident(rng, 20000)
    t = fit_temperature(fit_logits, fit_y)
    assert t == pytest.approx(3.0, rel=0.1)
    # held-out samples, never seen by the fit
    logits, y = _overconfident(rng, 20000)

    def ece(temp):
        p = softmax_scores(logits, temp)
        return expected_calibration_error(p.max(axis=1), p.argmax(axis=1) == y)

    assert ece(t) < 0.02 < ece(1.0)
    # the fitted T minimises the held-out NLL against a grid search (scipy-free reference)
    grid = np.linspace(1.0, 6.0, 501)
    nll = [-np.log(softmax_scores(fit_logits, g)[np.arange(len(fit_y)), fit_y]).mean() for g in grid]
    assert t == pytest.approx(grid[int(np.argmin(nll))], abs=0.02)


def test_temperature_keeps_every_label(rng):
    logits = rng.normal(size=(500, 2)) * 4
    assert np.array_equal(softmax_scores(logits, 0.3).argmax(1), softmax_scores(logits, 7.0).argmax(1))


def _classifier(tmp_path, **meta):
    import torch

    from liswarm.recognition.classifier import Classifier
    from liswarm.recognition.model import DESCRIPTOR_NAMES, PointNetClassifier
    from liswarm.recognition.weights_io import save_weights

    torch.manual_seed(0)
    model = PointNetClassifier(widths=(16, 32), hidden=16).eval()
    base = {"classes": ["drone", "bird"], "widths": [16, 32], "hidden": 16, "descriptor_count": len(DESCRIPTOR_NAMES)}
    return Classifier.load(save_weights(tmp_path / "w.safetensors", model.state_dict(), dict(base, **meta)))


def _samples(rng, count=40, refl_every=2):
    from liswarm.recognition.samples import pad_point_sets

    sets = []
    for i, k in enumerate(rng.integers(3, 90, count)):
        refl = rng.uniform(0, 255, k) if i % refl_every == 0 else np.full(k, np.nan)
        sets.append(np.c_[rng.normal(0, 0.3, (k, 3)) + [40, 0, 10], refl])
    return pad_point_sets(sets, 64)


def test_classifier_applies_the_meta_temperature_and_the_score_threshold(tmp_path, rng):
    s = _samples(rng)
    plain = _classifier(tmp_path)
    logits = plain.logits(s).numpy()
    hot = _classifier(tmp_path, temperature=2.5)
    labels, scores = hot.predict(s)
    want = softmax_scores(logits, 2.5)
    assert np.allclose(scores, want.max(axis=1), atol=1e-6)
    assert np.array_equal(labels, plain.predict(s)[0])  # temperature keeps the labels
    from liswarm.recognition.classifier import Classifier

    cut = float(np.median(scores))
    strict = Classifier.load(tmp_path / "w.safetensors", unknown_below_score=cut)
    got, got_scores = strict.predict(s)
    assert np.array_equal(got == "unknown", got_scores < cut) and (got == "unknown").any()
    with pytest.raises(Exception, match="unknown_below_score"):
        Classifier.load(tmp_path / "w.safetensors", unknown_below_score=1.5)


def test_classifier_counts_clusters_with_and_without_reflectivity(tmp_path, rng):
    clf = _classifier(tmp_path)
    s = _samples(rng, count=30, refl_every=3)
    clf.predict(s)
    clf.predict(s.subset(np.arange(5)))
    has = np.isfinite(s.points[:, :, 3]).any(axis=1)
    first = has[:5]
    assert clf.reflectivity_paths == {"with_reflectivity": int(has.sum() + first.sum()),
                                      "without_reflectivity": int((~has).sum() + (~first).sum())}
