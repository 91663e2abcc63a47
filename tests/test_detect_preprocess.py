"""Preprocessing: reflectivity band, range gate, radius outliers, RANSAC ground, height gate."""

from __future__ import annotations

import numpy as np
import pytest

from liswarm.config import PreprocessConfig
from liswarm.errors import InputError


def _run(device, cfg, points, refl=None, offs=None):
    import warp as wp

    from liswarm.stages.preprocess import Preprocessor

    n = len(points)
    refl = np.full(n, 100, np.float32) if refl is None else refl
    offs = np.arange(n, dtype=np.float32) * 1e-6 if offs is None else offs
    pre = Preprocessor.from_config(cfg, capacity=64, device=device)
    res = pre.run(wp.array(points, dtype=wp.vec3, device=device), wp.array(refl, dtype=wp.float32, device=device),
                  wp.array(offs, dtype=wp.float32, device=device), n)
    return res, offs


def _tilted_scene(rng, tilt_deg, azimuth_deg, d):
    """A noisy tilted ground, clutter (trees, a wall), and flying points above it."""
    t, a = np.radians(tilt_deg), np.radians(azimuth_deg)
    normal = np.array([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a), np.cos(t)])
    u = np.cross(normal, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    uv = rng.uniform(-40, 40, size=(6000, 2))
    ground = -d * normal + uv[:, :1] * u + uv[:, 1:] * v + rng.normal(scale=0.02, size=(6000, 1)) * normal
    clutter = rng.uniform([-40, -40, -d], [40, 40, -d + 8], size=(1500, 3))
    flying_h = rng.uniform(10, 60, size=(300, 1))
    base = -d * normal + rng.uniform(-30, 30, size=(300, 1)) * u + rng.uniform(-30, 30, size=(300, 1)) * v
    flying = base + flying_h * normal
    pts = np.concatenate([ground, clutter, flying]).astype(np.float32)
    kind = np.repeat([0, 1, 2], [len(ground), len(clutter), len(flying)])
    return pts, kind, normal


@pytest.mark.parametrize("tilt, azimuth, d", [(0.0, 0.0, 1.5), (8.0, 30.0, 2.0), (17.0, 200.0, 1.2)])
def test_ground_plane_recovered(device, rng, tilt, azimuth, d):
    points, kind, normal = _tilted_scene(rng, tilt, azimuth, d)
    # hillsides up to 20° (the default accepts 10°: steeper planes are usually walls or canopy)
    cfg = PreprocessConfig(ground_distance_m=0.1, height_min_m=2.0, ground_max_tilt_deg=20.0)
    res, _ = _run(device, cfg, points)
    assert res.ground_plane is not None
    n_hat, d_hat = res.ground_plane
    angle = np.degrees(np.arccos(min(1.0, abs(float(n_hat @ normal)))))
    assert angle < 1.0
    assert abs(d_hat - d) < 0.02
    kept = res.points.numpy()
    # every flying point survives; almost no ground point does
    height = points @ normal + d
    assert res.count >= (kind == 2).sum()
    assert res.count <= (height >= cfg.height_min_m - 0.05).sum()
    assert res.removed["ground"] > 0.95 * (kind == 0).sum()
    flying = {tuple(p) for p in points[kind == 2]}
    assert flying <= {tuple(p) for p in kept}


def test_no_ground_nothing_removed(device, rng):
    # a sky-only frame: a swarm, no plane anywhere
    points = (rng.normal(size=(500, 3)) * 20 + np.array([0, 0, 80])).astype(np.float32)
    res, _ = _run(device, PreprocessConfig(), points)
    assert res.ground_plane is None and res.count == len(points)
    assert res.removed["ground"] == 0 and res.removed["below_height"] == 0
    np.testing.assert_array_equal(res.points.numpy(), points)


def test_flat_drone_layer_is_not_ground(device, rng):
    # a horizontal show formation 40 m above the sensor is a perfect plane, but not the ground
    grid = np.stack(np.meshgrid(np.arange(30), np.arange(30), indexing="ij"), -1).reshape(-1, 2) * 1.85
    layer = np.column_stack([grid, np.full(len(grid), 40.0)]) + rng.normal(scale=0.05, size=(len(grid), 3))
    res, _ = _run(device, PreprocessConfig(), layer.astype(np.float32))
    assert res.ground_plane is None and res.count == len(layer)


def test_reflectivity_band_and_range_gate(device, rng):
    n = 2000
    points = (rng.normal(size=(n, 3)) * 150).astype(np.float32)
    refl = rng.uniform(0, 255, n).astype(np.float32)
    refl[::7] = np.nan
    offs = rng.uniform(0, 0.1, n).astype(np.float32)
    cfg = PreprocessConfig(reflectivity_min=20, reflectivity_max=200, max_range_m=250, ground_enabled=False)
    res, _ = _run(device, cfg, points, refl, offs)
    band_ok = np.isnan(refl) | ((refl >= 20) & (refl <= 200))
    range_ok = (points.astype(np.float32) ** 2).sum(1) <= np.float32(250) ** 2
    keep = band_ok & range_ok
    assert res.count == keep.sum()
    np.testing.assert_array_equal(res.points.numpy(), points[keep])  # order preserved
    np.testing.assert_array_equal(res.reflectivity.numpy(), refl[keep])
    np.testing.assert_array_equal(res.offset_s.numpy(), offs[keep])
    assert res.removed["reflectivity"] == (~band_ok).sum()
    assert res.removed["range"] == (band_ok & ~range_ok).sum()


def test_radius_outliers_brute_force(device, rng):
    from scipy.spatial import cKDTree

    points = np.concatenate([rng.normal(size=(800, 3)) * 0.5, rng.uniform(-30, 30, size=(200, 3))]).astype(np.float32)
    cfg = PreprocessConfig(outlier_radius_m=0.6, outlier_min_neighbors=3, ground_enabled=False)
    res, _ = _run(device, cfg, points)
    counts = np.array([len(c) - 1 for c in cKDTree(points).query_ball_point(points, 0.6 * (1 - 1e-6))])
    keep = counts >= 3
    assert res.count == keep.sum() and res.removed["outlier"] == (~keep).sum()
    np.testing.assert_array_equal(res.points.numpy(), points[keep])


def test_empty_frame(device):
    res, _ = _run(device, PreprocessConfig(), np.zeros((0, 3), np.float32))
    assert res.count == 0 and res.ground_plane is None


@pytest.mark.parametrize(
    "kwargs",
    [
        {"reflectivity_min": 10.0, "reflectivity_max": 5.0},
        {"max_range_m": 0.0},
        {"outlier_min_neighbors": -1},
        {"outlier_min_neighbors": 2, "outlier_radius_m": 0.0},
        {"ground_iterations": 0},
        {"ground_distance_m": 0.0},
        {"ground_max_tilt_deg": 120.0},
        {"ground_max_depth_m": 0.0},
    ],
)
def test_bad_config_raises(device, kwargs):
    from liswarm.stages.preprocess import Preprocessor

    with pytest.raises(InputError):
        Preprocessor(**kwargs, device=device)
