"""Dense sub-cells of the exact DBSCAN (octants of the eps cells, all points mutually within eps):
labels and core flags still equal scikit-learn's when many points sit in dense sub-cells."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import DBSCAN as SkDBSCAN


def _run(points, eps, min_points, device):
    import warp as wp

    from liswarm.stages.cluster import DBSCAN

    stage = DBSCAN(eps, min_points, capacity=len(points), device=device)
    labels, count = stage.run(wp.array(points, dtype=wp.vec3, device=device), len(points))
    block_starts = int((stage.block_end.numpy()[: len(points)] > 0).sum())
    return labels.numpy().copy(), stage.core_flags.numpy()[: len(points)].copy(), count, block_starts


def _check(points, eps, min_points, device):
    sk = SkDBSCAN(eps=eps, min_samples=min_points).fit(points)
    labels, core, count, block_starts = _run(points, eps, min_points, device)
    np.testing.assert_array_equal(labels, sk.labels_.astype(np.int32))
    np.testing.assert_array_equal(np.flatnonzero(core), sk.core_sample_indices_)
    assert count == sk.labels_.max() + 1
    return block_starts


def _tight_blobs_with_bridges(rng):
    # tight blobs (most sub-cells dense), chains of single points linking some of them, and noise
    centres = rng.uniform(-3, 3, size=(25, 3))
    blobs = centres[:, None, :] + rng.normal(scale=0.04, size=(25, 30, 3))
    t = np.linspace(0, 1, 12)[:, None]
    chains = [centres[a] + t * (centres[b] - centres[a]) for a, b in rng.integers(0, 25, size=(8, 2))]
    noise = rng.uniform(-3.5, 3.5, size=(300, 3))
    pts = np.concatenate([blobs.reshape(-1, 3), *chains, noise])
    return rng.permutation(pts).astype(np.float32)


@pytest.mark.parametrize("min_points", [1, 2, 5, 12, 40])
def test_dense_blobs_equal_sklearn(device, rng, min_points):
    points = _tight_blobs_with_bridges(rng)
    assert _check(points, 0.3, min_points, device) > 0  # the sub-cell blocks were on


@pytest.mark.parametrize("min_points", [2, 4, 9])
def test_dense_duplicates_on_lattice_equal_sklearn(device, rng, min_points):
    # stacked duplicates on a lattice of spacing eps / 2 (points on octant faces, pairs exactly
    # eps apart) with jittered points between: ties and sub-cell boundaries together
    g = np.stack(np.meshgrid(*[np.arange(8)] * 3, indexing="ij"), -1).reshape(-1, 3) * 0.125
    reps = rng.integers(1, 7, size=len(g))
    lattice = np.repeat(g, reps, axis=0)
    jitter = rng.uniform(0, 0.875, size=(400, 3))
    points = rng.permutation(np.concatenate([lattice, jitter])).astype(np.float32)
    assert _check(points, 0.25, min_points, device) > 0


def test_subcells_off_far_out_still_exact(device, rng):
    # eps 2 mm at 1 km: the float32 binning slack makes the octant diagonal exceed eps, so the
    # sub-cell shortcuts must switch themselves off; labels stay exact
    c = rng.uniform(-0.05, 0.05, size=(10, 3))
    pts = c[:, None, :] + rng.normal(scale=6e-4, size=(10, 30, 3))
    points = (pts.reshape(-1, 3) + np.array([1000.0, -700.0, 300.0])).astype(np.float32)
    assert _check(points, 2e-3, 4, device) == 0
