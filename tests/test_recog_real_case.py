"""Issue 16's real case: a Livox Avia, one quadcopter 1.5-2.5 m away, xyz only, 8-20 returns a
frame, through the whole pipeline with the shipped weights; and a bird of that size."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.config import ClassifyConfig, Config
from liswarm.pipeline import SwarmPipeline
from liswarm.recognition.wide_world import real_case_scene


def _labels(kind, seed, span_m, range_m, weights=""):
    scene = real_case_scene(kind, seed=seed, span_m=span_m, range_m=range_m, seconds=2.0)
    config = Config()
    config.classify = ClassifyConfig(weights=weights)
    pipe = SwarmPipeline(config, device="cpu")
    labels, returns = [], []
    for frame in scene.frames():
        returns.append(int((frame.truth == 0).sum()))
        assert np.isnan(frame.reflectivity).all()  # xyz only
        det = pipe.step(frame).detections
        truth = scene.sim.positions_at([0], frame.time_s)[0]
        gap = np.linalg.norm(det.position - truth, axis=1) if len(det.position) else np.zeros(0)
        labels.append(str(det.label[int(np.argmin(gap))]) if len(gap) and gap.min() < 0.5 else "missed")
    paths = pipe.classifier.reflectivity_paths
    assert paths["with_reflectivity"] == 0 and paths["without_reflectivity"] > 0
    return np.array(labels), np.array(returns)


# the shipped weights still call this quadcopter a bird in 30-100 % of its frames; a fine-tune on
# the wider world fixed most frames (87-90 %, one seed 50 %) but cost the rosette world 1-1.5
# points, so it was not shipped (issue 16, item 5). strict: the day the weights pass, this says so.
@pytest.mark.xfail(strict=True, reason="shipped weights not yet retrained for near, reflectivity-free drones")
@pytest.mark.parametrize("seed,span_m,range_m", [(0, 0.5, 1.5), (1, 0.6, 2.0), (2, 0.7, 2.5)])
def test_near_quadcopter_without_reflectivity_is_a_drone(seed, span_m, range_m):
    labels, returns = _labels("drone", seed, span_m, range_m)
    assert ((returns >= 8) & (returns <= 20)).all(), returns
    assert (labels == "drone").mean() >= 0.9, dict(zip(*np.unique(labels, return_counts=True)))


@pytest.mark.parametrize("seed,span_m,range_m", [(0, 0.5, 1.5), (1, 0.6, 2.0), (2, 0.7, 2.5)])
def test_near_bird_of_that_size_is_a_bird(seed, span_m, range_m):
    labels, returns = _labels("bird", seed, span_m, range_m)
    assert (returns <= 20).all() and np.median(returns) >= 8
    assert (labels == "bird").mean() >= 0.9, dict(zip(*np.unique(labels, return_counts=True)))


# the shipped "near" weights (classify.weights = "near"): the wide-world fine-tune labels these
# quadcopters drone in 65-100 % of frames (the default: 20-70 %), birds of their size stay birds;
# the 90 % in every scene is not reached yet, so this checks what they do reach
@pytest.mark.parametrize("seed,span_m,range_m", [(0, 0.5, 1.5), (1, 0.6, 2.0), (2, 0.7, 2.5)])
def test_near_weights_label_the_near_quadcopter_a_drone_and_keep_birds(seed, span_m, range_m):
    drone, _ = _labels("drone", seed, span_m, range_m, weights="near")
    default, _ = _labels("drone", seed, span_m, range_m)
    assert (drone == "drone").mean() >= 0.6 and (drone == "drone").mean() >= (default == "drone").mean()
    bird, _ = _labels("bird", seed, span_m, range_m, weights="near")
    assert (bird == "bird").mean() >= 0.9
