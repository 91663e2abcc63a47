"""Per-cluster reductions and the distance-aware voxel grid against NumPy references."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.config import DownsampleConfig
from liswarm.errors import InputError


def _wp(device, points, refl, offs):
    import warp as wp

    return (wp.array(points, dtype=wp.vec3, device=device), wp.array(refl, dtype=wp.float32, device=device),
            wp.array(offs, dtype=wp.float32, device=device))


@pytest.mark.parametrize("with_reflectivity", [True, False])
def test_reductions_equal_numpy(device, rng, with_reflectivity):
    import warp as wp

    from liswarm.stages.reduce import ClusterReducer

    n, c = 3000, 37
    labels = rng.integers(-1, c, size=n).astype(np.int32)
    labels[:c] = np.arange(c)  # every cluster non-empty
    points = (rng.normal(size=(n, 3)) + np.array([120.0, -40.0, 60.0])).astype(np.float32)
    refl = rng.uniform(0, 255, n).astype(np.float32)
    if not with_reflectivity:
        refl[:] = np.nan
    else:
        refl[rng.random(n) < 0.1] = np.nan  # some points without a value
        refl[labels == 3] = np.nan  # one cluster without any
    offs = rng.uniform(0, 0.1, n).astype(np.float32)
    reducer = ClusterReducer(capacity=4, device=device)
    p, r, o = _wp(device, points, refl, offs)
    table = reducer.run(p, r, o, wp.array(labels, dtype=wp.int32, device=device), n, c)
    assert table.cluster_count == c
    for k in range(c):
        m = labels == k
        q = points[m].astype(np.float64)
        assert table.count[k] == m.sum()
        np.testing.assert_allclose(table.centroid[k], q.mean(0), rtol=0, atol=1e-4)
        np.testing.assert_array_equal(table.bbox_min[k], points[m].min(0))
        np.testing.assert_array_equal(table.bbox_max[k], points[m].max(0))
        np.testing.assert_allclose(table.covariance[k], np.cov(q.T, bias=True), atol=1e-5)
        np.testing.assert_allclose(table.range_m[k], np.linalg.norm(q.mean(0)), rtol=1e-6)
        assert table.offset_first_s[k] == offs[m].min() and table.offset_last_s[k] == offs[m].max()
        np.testing.assert_allclose(table.offset_mean_s[k], offs[m].astype(np.float64).mean(), rtol=1e-6)
        rv = refl[m][np.isfinite(refl[m])]
        if rv.size:
            np.testing.assert_allclose(table.reflectivity_mean[k], rv.astype(np.float64).mean(), rtol=1e-6)
            assert table.reflectivity_max[k] == rv.max()
        else:
            assert np.isnan(table.reflectivity_mean[k]) and np.isnan(table.reflectivity_max[k])
    assert table.device_arrays["centroid"].shape[0] == c


def test_reductions_empty(device):
    from liswarm.stages.reduce import ClusterReducer

    table = ClusterReducer(device=device).run(None, None, None, None, 0, 0)
    assert table.cluster_count == 0 and table.centroid.shape == (0, 3) and table.covariance.shape == (0, 3, 3)


def _voxel_reference(points, refl, offs, edges, sizes):
    p = points
    r2 = (p * p).sum(1)
    band = np.zeros(len(p), np.int64)
    for k, e in enumerate(edges):
        band[r2 >= np.float32(e) * np.float32(e)] = k + 1
    v = np.asarray(sizes, np.float32)[band]
    idx = np.floor(p / v[:, None]).astype(np.int64) + (1 << 19)
    keys = (band << 60) | (idx[:, 0] << 40) | (idx[:, 1] << 20) | idx[:, 2]
    uniq, inv, cnt = np.unique(keys, return_inverse=True, return_counts=True)
    V = len(uniq)
    cen = np.zeros((V, 3))
    np.add.at(cen, inv, p.astype(np.float64))
    cen /= cnt[:, None]
    fin = np.isfinite(refl)
    rs, rc = np.zeros(V), np.zeros(V)
    np.add.at(rs, inv[fin], refl[fin].astype(np.float64))
    np.add.at(rc, inv[fin], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        rmean = np.where(rc > 0, rs / rc, np.nan)
    first = np.full(V, np.inf, np.float32)
    np.minimum.at(first, inv, offs)
    return cen.astype(np.float32), rmean.astype(np.float32), first, cnt.astype(np.int32)


def test_voxels_equal_numpy(device, rng):
    from liswarm.stages.downsample import VoxelDownsampler

    cfg = DownsampleConfig()
    # points at every distance band, clumped so voxels merge several points
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    centres = dirs * rng.uniform(5, 220, size=(400, 1))
    points = (centres[:, None, :] + rng.normal(scale=0.08, size=(400, 12, 3))).reshape(-1, 3).astype(np.float32)
    n = len(points)
    refl = rng.uniform(0, 255, n).astype(np.float32)
    refl[rng.random(n) < 0.3] = np.nan
    offs = rng.uniform(0, 0.1, n).astype(np.float32)
    ds = VoxelDownsampler.from_config(cfg, capacity=100, device=device)
    res = ds.run(*_wp(device, points, refl, offs), n)
    cen, rmean, first, cnt = _voxel_reference(points, refl, offs, cfg.range_steps_m, cfg.voxel_sizes_m)
    assert res.voxel_count == len(cnt) < n
    np.testing.assert_array_equal(res.point_count.numpy(), cnt)
    np.testing.assert_allclose(res.points.numpy(), cen, rtol=0, atol=2e-5)
    np.testing.assert_allclose(res.reflectivity.numpy(), rmean, rtol=1e-6)
    np.testing.assert_array_equal(res.offset_s.numpy(), first)
    assert int(res.passed_device.numpy()[0]) == 0


def test_voxel_bands_never_merge(device):
    from liswarm.stages.downsample import VoxelDownsampler

    # two points 1 mm apart straddling the 100 m edge: different bands, different voxels
    points = np.array([[99.9995, 0, 0], [100.0005, 0, 0], [100.0006, 0, 0]], np.float32)
    ds = VoxelDownsampler.from_config(DownsampleConfig(), device=device)
    res = ds.run(*_wp(device, points, np.zeros(3, np.float32), np.zeros(3, np.float32)), 3)
    assert res.voxel_count == 2
    np.testing.assert_array_equal(res.point_count.numpy(), [1, 2])


def test_voxel_far_points_pass_through(device):
    from liswarm.stages.downsample import VoxelDownsampler

    points = np.array([[1e6, 0, 0], [1e6, 0, 0], [1, 1, 1]], np.float32)
    ds = VoxelDownsampler.from_config(DownsampleConfig(), device=device)
    res = ds.run(*_wp(device, points, np.zeros(3, np.float32), np.zeros(3, np.float32)), 3)
    assert res.voxel_count == 3 and int(res.passed_device.numpy()[0]) == 2


@pytest.mark.parametrize(
    "edges, sizes",
    [((100.0,), (0.1,)), ((100.0, 50.0), (0.1, 0.1, 0.1)), ((100.0,), (0.1, 0.0)), ((100.0,), (0.1, -1.0))],
)
def test_bad_downsample_config_raises(device, edges, sizes):
    from liswarm.stages.downsample import VoxelDownsampler

    with pytest.raises(InputError):
        VoxelDownsampler.from_config(DownsampleConfig(range_steps_m=edges, voxel_sizes_m=sizes), device=device)
