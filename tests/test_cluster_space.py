"""The angular clustering space against a NumPy reference, and DBSCAN in it against sklearn."""

import numpy as np
import pytest
from sklearn.cluster import DBSCAN as SkDBSCAN

from liswarm import InputError
from liswarm.device import init_warp
from liswarm.stages.cluster import dbscan
from liswarm.stages.cluster_space import ClusterSpace


def _reference(points, r_ref):
    p = points.astype(np.float64)
    el = np.arctan2(p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    az = np.arctan2(p[:, 1], p[:, 0])
    return np.column_stack([az * np.cos(el) * r_ref, el * r_ref, np.linalg.norm(p, axis=1)])


def test_angular_coordinates_match_numpy(device, rng):
    wp = init_warp()
    pts = rng.uniform([20, -40, -5], [250, 40, 80], size=(3000, 3)).astype(np.float32)
    space = ClusterSpace("angular", reference_range_m=100.0, capacity=16, device=device)  # grows
    out = space.run(wp.array(pts, dtype=wp.vec3, device=device), len(pts))
    np.testing.assert_allclose(out.numpy()[: len(pts)], _reference(pts, 100.0), rtol=1e-5, atol=2e-4)


def test_angular_space_resolves_near_pair_and_joins_far_returns(device, rng):
    wp = init_warp()
    # two 0.25 m drones with a 0.30 m gap between their bodies at 50 m: returns every ~9 cm
    near = np.concatenate([c + rng.uniform(-0.125, 0.125, (40, 3)) for c in ([50, 0, 10], [50, 0.55, 10])])
    # one drone at 200 m whose 3 returns are 0.5 m apart across the beam
    far = np.array([[200, 0, 40], [200, 0.5, 40], [200, 0.25, 40.4]])
    pts = np.concatenate([near, far]).astype(np.float32)
    space = ClusterSpace("angular", reference_range_m=100.0, device=device)
    coords = space.run(wp.array(pts, dtype=wp.vec3, device=device), len(pts)).numpy()[: len(pts)]
    labels = dbscan(coords, 0.5, 1, device=device)
    np.testing.assert_array_equal(labels, SkDBSCAN(eps=0.5, min_samples=1).fit(coords).labels_)
    assert len(set(labels[:40])) == 1 and len(set(labels[40:80])) == 1 and labels[0] != labels[40]
    assert len(set(labels[80:])) == 1
    # the metric space with the same eps merges the near pair
    metric = dbscan(pts, 0.5, 1, device=device)
    assert metric[0] == metric[40]


def test_unknown_space_is_input_error():
    with pytest.raises(InputError, match="cluster.space"):
        ClusterSpace("polar")
    with pytest.raises(InputError, match="reference_range_m"):
        ClusterSpace("angular", reference_range_m=0.0)


def test_detector_angular_space_plain_and_enqueued_paths_agree(device, rng):
    """The Detector clusters in the angular space on both paths, with identical results."""
    from liswarm import Frame
    from liswarm.config import Config
    from liswarm.stages.detect import Detector

    config = Config()
    config.cluster.space = "angular"
    config.preprocess.ground_enabled = False
    near = np.concatenate([c + rng.uniform(-0.125, 0.125, (40, 3)) for c in ([50, 0, 10], [50, 0.55, 10])])
    far = np.array([[200, 0, 40], [200, 0.5, 40], [200, 0.25, 40.4]])
    frame = Frame.from_arrays(np.concatenate([near, far]), reflectivity=np.full(83, 50.0))
    plain = Detector.from_config(config, device=device).detect(frame)
    enqueued = Detector.from_config(config, device=device).detect_enqueued(frame)
    assert plain.clusters.cluster_count == 3
    np.testing.assert_array_equal(plain.labels, enqueued.labels)
    np.testing.assert_allclose(plain.clusters.centroid, enqueued.clusters.centroid, atol=1e-5)
