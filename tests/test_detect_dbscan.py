"""Exact hash-grid DBSCAN: labels equal scikit-learn's, numbering included."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.cluster import DBSCAN as SkDBSCAN

import liswarm
from liswarm.errors import InputError


def _sk(points, eps, min_points):
    return SkDBSCAN(eps=eps, min_samples=min_points).fit(points).labels_.astype(np.int32)


def _blobs(rng, centers, per, spread, offset=0.0):
    c = rng.uniform(-1, 1, size=(centers, 3)) * 10 + offset
    pts = c[:, None, :] + rng.normal(scale=spread, size=(centers, per, 3))
    return rng.permutation(pts.reshape(-1, 3)).astype(np.float32)


def _check_invariants(points, labels, eps, min_points):
    """Implementation-independent DBSCAN checks (brute force)."""
    d2 = ((points[:, None, :].astype(np.float64) - points[None, :, :]) ** 2).sum(-1)
    near = d2 <= eps * eps
    core = near.sum(1) >= min_points
    assert (labels[core] >= 0).all()
    ci = np.flatnonzero(core)
    a, b = np.nonzero(near[np.ix_(ci, ci)])
    assert (labels[ci[a]] == labels[ci[b]]).all(), "cores within eps share a label"
    for i in np.flatnonzero(~core):
        neighbour_labels = set(labels[near[i] & core].tolist())
        if neighbour_labels:
            assert labels[i] in neighbour_labels
        else:
            assert labels[i] == -1


CASES = {
    "uniform": lambda rng: (rng.random((1500, 3)) * 6).astype(np.float32),
    "blobs": lambda rng: _blobs(rng, 20, 60, 0.25),
    "negative_large": lambda rng: _blobs(rng, 15, 50, 0.25, offset=-1.0e4),
    "large_positive": lambda rng: _blobs(rng, 15, 50, 0.25, offset=2.5e4),
    "duplicates": lambda rng: np.repeat((rng.random((300, 3)) * 5).astype(np.float32), 3, axis=0),
    "all_noise": lambda rng: (np.arange(400)[:, None] * np.array([[3.0, 0.0, 0.0]])).astype(np.float32),
    "giant": lambda rng: (rng.random((2000, 3)) * np.array([4, 4, 1])).astype(np.float32),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("min_points", [1, 2, 5, 10])
def test_labels_equal_sklearn(device, rng, case, min_points):
    points = CASES[case](rng)
    eps = 0.35
    labels = liswarm.dbscan(points, eps, min_points, device=device)
    assert labels.dtype == np.int32 and labels.shape == (len(points),)
    np.testing.assert_array_equal(labels, _sk(points, eps, min_points))


def test_giant_cluster_is_one(device, rng):
    points = (rng.random((2000, 3)) * np.array([3, 3, 1])).astype(np.float32)
    labels = liswarm.dbscan(points, 0.5, 3, device=device)
    assert set(labels.tolist()) == {0}


def test_invariants_random(device, rng):
    for _ in range(3):
        points = _blobs(rng, 8, 40, 0.3)
        eps, mp = float(rng.uniform(0.2, 0.5)), int(rng.integers(1, 8))
        labels = liswarm.dbscan(points, eps, mp, device=device)
        _check_invariants(points, labels, eps, mp)
        np.testing.assert_array_equal(labels, _sk(points, eps, mp))


def test_exact_eps_ties(device):
    # pairs exactly eps apart on a dyadic grid: sklearn counts them (<=), so must we
    points = (np.arange(40, dtype=np.float32)[:, None] * np.array([[0.25, 0, 0]], np.float32))
    points = np.concatenate([points, points + np.float32([0, 0.25, 0])])
    for mp in (1, 3, 4):
        np.testing.assert_array_equal(liswarm.dbscan(points, 0.25, mp, device=device), _sk(points, 0.25, mp))


def test_swarm_matches_sklearn(device, rng):
    grid = np.stack(np.meshgrid(np.arange(6), np.arange(6), np.arange(2), indexing="ij"), -1).reshape(-1, 3) * 1.85
    pts = grid[:, None, :] + rng.uniform(-0.15, 0.15, size=(len(grid), 40, 3)) + np.array([30.0, -20.0, 50.0])
    pts = rng.permutation(pts.reshape(-1, 3)).astype(np.float32)
    np.testing.assert_array_equal(liswarm.dbscan(pts, 0.3, 5, device=device), _sk(pts, 0.3, 5))


def test_warp_array_in_warp_array_out(device, rng):
    import warp as wp

    points = _blobs(rng, 5, 30, 0.2)
    out = liswarm.dbscan(wp.array(points, dtype=wp.vec3, device=device), 0.3, 4)
    assert isinstance(out, wp.array) and str(out.device) == device
    np.testing.assert_array_equal(out.numpy(), _sk(points, 0.3, 4))
    out2 = liswarm.dbscan(wp.array(points, dtype=wp.float32, device=device), 0.3, 4)
    np.testing.assert_array_equal(out2.numpy(), out.numpy())


def test_stage_reuses_and_grows_buffers(device, rng):
    import warp as wp

    from liswarm.stages.cluster import DBSCAN

    stage = DBSCAN(0.3, 3, capacity=16, device=device)
    for n in (10, 500, 200, 1200):
        points = _blobs(rng, max(n // 40, 1), 40, 0.2)[:n]
        labels, count = stage.run(wp.array(points, dtype=wp.vec3, device=device), len(points))
        ref = _sk(points, 0.3, 3)
        np.testing.assert_array_equal(labels.numpy(), ref)
        assert count == ref.max() + 1
    assert stage.capacity >= 1200


def test_empty_input(device):
    out = liswarm.dbscan(np.zeros((0, 3), np.float32), 0.5, 2, device=device)
    assert out.shape == (0,) and out.dtype == np.int32


@pytest.mark.parametrize(
    "points, eps, min_points",
    [
        (np.array([[0, 0, 0], [np.nan, 0, 0]], np.float32), 0.5, 2),
        (np.array([[0, 0, 0], [np.inf, 0, 0]], np.float32), 0.5, 2),
        (np.zeros((4, 3), np.int32), 0.5, 2),
        (np.zeros((4, 2), np.float32), 0.5, 2),
        (np.zeros(4, np.float32), 0.5, 2),
        (np.zeros((4, 3), np.float32), 0.0, 2),
        (np.zeros((4, 3), np.float32), -1.0, 2),
        (np.zeros((4, 3), np.float32), float("nan"), 2),
        (np.zeros((4, 3), np.float32), 0.5, 0),
        (np.zeros((4, 3), np.float32), 0.5, 2.5),
        ([[0, 0, 0]], 0.5, 2),
    ],
)
def test_bad_input_raises(device, points, eps, min_points):
    with pytest.raises(InputError):
        liswarm.dbscan(points, eps, min_points, device=device)


def test_bad_warp_input_raises(device):
    import warp as wp

    bad = wp.array(np.array([[0, 0, 0], [0, np.nan, 0]], np.float32), dtype=wp.vec3, device=device)
    with pytest.raises(InputError, match="row 1"):
        liswarm.dbscan(bad, 0.5, 1)


@pytest.mark.parametrize("case", ["blobs", "negative_large", "duplicates", "all_noise"])
@pytest.mark.parametrize("min_points", [1, 5])
def test_hashgrid_search_equal_sklearn(device, rng, case, min_points):
    import warp as wp

    from liswarm.stages.cluster import DBSCAN

    points = CASES[case](rng)
    stage = DBSCAN(0.35, min_points, capacity=len(points), device=device, neighbor_search="hashgrid")
    labels, count = stage.run(wp.array(points, dtype=wp.vec3, device=device), len(points))
    ref = _sk(points, 0.35, min_points)
    np.testing.assert_array_equal(labels.numpy(), ref)
    assert count == ref.max() + 1


def test_far_coordinates_fall_back_to_hash_grid(device, rng):
    # 4 km out with eps 2 mm: too many cells for the 21-bit keys, so the hash grid takes over
    points = _blobs(rng, 10, 30, 0.001, offset=4000.0)
    np.testing.assert_array_equal(liswarm.dbscan(points, 0.002, 3, device=device), _sk(points, 0.002, 3))


def test_bad_neighbor_search_raises(device):
    from liswarm.stages.cluster import DBSCAN

    with pytest.raises(InputError):
        DBSCAN(0.3, 2, device=device, neighbor_search="kdtree")


@pytest.mark.slow
def test_fuzz_against_sklearn(device):
    rng = np.random.default_rng(7)
    for trial in range(60):
        n = int(rng.integers(1, 4000))
        scale = float(rng.uniform(0.5, 20))
        points = rng.random((n, 3)) * scale
        if trial % 4 == 0:
            points = np.round(points, 1)  # many exact ties and duplicates
        points = (points + rng.choice([0.0, -3e3, 1e4])).astype(np.float32)
        eps, mp = float(rng.uniform(0.05, 1.5)), int(rng.integers(1, 12))
        np.testing.assert_array_equal(liswarm.dbscan(points, eps, mp, device=device), _sk(points, eps, mp),
                                      err_msg=f"trial {trial}: n={n} eps={eps} min_points={mp}")


def test_device_count_enqueue(device, rng):
    # one capacity-wide launch sequence for every frame size: the count lives on the device
    import warp as wp

    from liswarm.stages.cluster import DBSCAN

    stage = DBSCAN(0.3, 4, capacity=3000, device=device)
    buf = wp.zeros(3000, dtype=wp.vec3, device=device)
    count = wp.zeros(1, dtype=wp.int32, device=device)
    for n in (2500, 700, 1, 0, 1900):  # a big frame first: its leftovers must not leak into the next
        points = _blobs(rng, max(n // 50, 1), 50, 0.2, offset=-200.0)[:n]
        buf.assign(np.concatenate([points, rng.uniform(-5, 5, (3000 - n, 3)).astype(np.float32)]))
        count.fill_(n)
        stage.enqueue(buf, count, coordinate_bound=300.0)
        ref = _sk(points, 0.3, 4) if n else np.zeros(0, np.int32)
        np.testing.assert_array_equal(stage.labels.numpy()[:n], ref)
        assert int(stage.cluster_count.numpy()[0]) == (ref.max() + 1 if n else 0)


def test_enqueue_captures_into_a_graph(device, rng):
    # captured once, replayed for a frame of another size: no host read inside enqueue
    import warp as wp

    from liswarm.stages.cluster import DBSCAN

    stage = DBSCAN(0.3, 4, capacity=2000, device=device)
    buf = wp.zeros(2000, dtype=wp.vec3, device=device)
    count = wp.zeros(1, dtype=wp.int32, device=device)
    count.fill_(10)
    stage.enqueue(buf, count, coordinate_bound=10.0)  # load the kernels before capturing
    with wp.ScopedCapture(device=device) as capture:
        stage.enqueue(buf, count, coordinate_bound=10.0)
    for n in (1500, 1200):
        points = (rng.random((n, 3)) * 5).astype(np.float32)
        buf.assign(np.concatenate([points, np.zeros((2000 - n, 3), np.float32)]))
        count.fill_(n)
        wp.capture_launch(capture.graph)
        np.testing.assert_array_equal(stage.labels.numpy()[:n], _sk(points, 0.3, 4))
