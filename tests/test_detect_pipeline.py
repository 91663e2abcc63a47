"""The detection pipeline on a synthetic frame: ground, clutter and a small swarm."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import DBSCAN as SkDBSCAN

import liswarm
from liswarm.config import Config
from liswarm.errors import InputError


def _scene(rng, with_reflectivity=True):
    ground = np.column_stack([rng.uniform(-60, 60, (8000, 2)), rng.normal(-1.8, 0.02, 8000)])
    grid = np.stack(np.meshgrid(np.arange(5), np.arange(4), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
    centres = grid * 1.85 + np.array([20.0, -5.0, 30.0])
    drones = (centres[:, None, :] + rng.uniform(-0.15, 0.15, size=(len(centres), 60, 3))).reshape(-1, 3)
    pts = np.concatenate([ground, drones])
    refl = rng.uniform(5, 200, len(pts)) if with_reflectivity else None
    truth = np.concatenate([np.full(len(ground), -1), np.repeat(np.arange(len(centres)), 60)])
    frame = liswarm.Frame.from_arrays(pts, reflectivity=refl, offset_s=rng.uniform(0, 0.1, len(pts)), truth=truth)
    return frame, len(centres)


@pytest.mark.parametrize("with_reflectivity", [True, False])
def test_detector_finds_each_drone(device, rng, with_reflectivity):
    from liswarm.stages.detect import Detector

    frame, drones = _scene(rng, with_reflectivity)
    cfg = Config()
    cfg.cluster.eps_m, cfg.cluster.min_points = 0.3, 3
    det = Detector.from_config(cfg, capacity=1000, device=device)
    res = det.detect(frame)
    assert res.report.ground_plane is not None
    assert res.report.removed["ground"] > 7500
    assert res.clusters.cluster_count == drones
    # labels on the clustered points equal scikit-learn's
    ref = SkDBSCAN(eps=0.3, min_samples=3).fit(res.points).labels_
    np.testing.assert_array_equal(res.labels, ref)
    # table rows agree with the points
    for c in range(drones):
        idx = res.cluster_indices(c)
        assert len(idx) == res.clusters.count[c]
        np.testing.assert_allclose(res.clusters.centroid[c], res.points[idx].astype(np.float64).mean(0), atol=1e-4)
    assert np.isnan(res.clusters.reflectivity_mean).all() != with_reflectivity
    assert set(res.timings_ms) == {"upload", "preprocess", "downsample", "cluster", "reduce"}
    # a second frame reuses the buffers
    res2 = det.detect(frame)
    assert res2.clusters.cluster_count == drones


def test_detector_empty_frame(device):
    from liswarm.stages.detect import Detector

    frame = liswarm.Frame.from_arrays(np.zeros((0, 3), np.float32))
    res = Detector.from_config(Config(), device=device).detect(frame)
    assert res.clusters.cluster_count == 0 and res.points.shape == (0, 3)


def test_detector_bad_input(device):
    from liswarm.stages.detect import Detector

    with pytest.raises(InputError):
        Detector.from_config(Config(), device=device).detect(np.zeros((3, 3), np.float32))
    cfg = Config()
    cfg.cluster.eps_m = -1.0
    with pytest.raises(InputError, match="cluster.eps_m"):
        Detector.from_config(cfg, device=device)
