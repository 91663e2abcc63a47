"""Alpha-shape features against trimesh / scipy references, and degenerate clusters."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from liswarm.recognition.features import FEATURE_NAMES, alpha_shape, cluster_features


def _solid_sample(mesh, count, rng):
    """Points uniform inside ``mesh`` plus its surface (a dense solid sample)."""
    lo, hi = mesh.bounds
    p = rng.uniform(lo, hi, size=(count, 3))
    p = p[mesh.contains(p)]
    surface, _ = trimesh.sample.sample_surface_even(mesh, count // 3, seed=1)
    return np.concatenate([p, surface])


def test_alpha_volume_of_non_convex_mesh_matches_trimesh(rng):
    # an annulus is not convex: the hull overestimates it, a small alpha radius recovers it
    mesh = trimesh.creation.annulus(r_min=0.5, r_max=1.0, height=0.6, sections=48)
    pts = _solid_sample(mesh, 9000, rng)
    shape = alpha_shape(pts, 0.15)
    assert not shape.degenerate
    assert shape.volume == pytest.approx(mesh.volume, rel=0.04)
    assert shape.hull_volume > 1.25 * mesh.volume  # the hole is in the hull
    assert shape.area == pytest.approx(mesh.area, rel=0.12)
    assert shape.mesh().area == pytest.approx(shape.area, rel=1e-6)


def test_alpha_radius_inf_is_the_convex_hull(rng):
    pts = rng.normal(size=(300, 3)) * (0.3, 0.2, 0.05)
    shape = alpha_shape(pts, np.inf)
    hull = ConvexHull(pts)
    assert shape.volume == pytest.approx(hull.volume, rel=1e-9)
    assert shape.area == pytest.approx(hull.area, rel=1e-9)
    # a closed boundary: every edge of the boundary triangles is shared by two of them
    mesh = trimesh.Trimesh(shape.vertices, shape.faces, process=True)
    assert mesh.is_watertight


def test_alpha_box_volume(rng):
    box = trimesh.creation.box(extents=(0.5, 0.4, 0.1))
    pts = _solid_sample(box, 4000, rng)
    assert alpha_shape(pts, 0.2).volume == pytest.approx(box.volume, rel=0.05)


@pytest.mark.parametrize(
    "points",
    [
        np.zeros((0, 3)),
        np.ones((1, 3)),
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float),
        np.ones((12, 3)),  # duplicates of one point
        np.c_[np.random.default_rng(0).random((20, 2)), np.zeros(20)],  # coplanar
        np.outer(np.linspace(0, 1, 9), [1.0, 2.0, 3.0]),  # collinear
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]] * 3, float),  # 4 distinct, repeated
    ],
)
def test_degenerate_clusters_have_defined_features(points):
    f = cluster_features(points, np.full(len(points), np.nan), radius_m=1.0, range_m=120.0, frames=3)
    assert f.shape == (len(FEATURE_NAMES),)
    assert np.isfinite(f).all()
    named = dict(zip(FEATURE_NAMES, f))
    assert named["point_count"] == len(points)
    assert named["has_reflectivity"] == 0.0
    assert named["range_m"] == pytest.approx(120.0)
    distinct = len(np.unique(points, axis=0)) if len(points) else 0
    if distinct < 4 or np.linalg.matrix_rank(points - points.mean(axis=0)) < 3:
        assert named["degenerate"] == 1.0 and named["alpha_volume"] == 0.0
    else:  # the tetrahedron: its volume is 1/6
        assert named["alpha_volume"] == pytest.approx(1 / 6, rel=1e-6)


def test_features_of_a_flat_elongated_cluster(rng):
    pts = rng.uniform(-1, 1, size=(400, 3)) * (0.6, 0.15, 0.02)
    refl = rng.uniform(10, 50, size=400)
    named = dict(zip(FEATURE_NAMES, cluster_features(pts, refl)))
    assert named["extent_0"] == pytest.approx(1.2, rel=0.05)
    assert named["extent_1"] == pytest.approx(0.3, rel=0.08)
    assert named["eig_ratio_1"] == pytest.approx((0.15 / 0.6) ** 2, rel=0.2)
    assert named["refl_mean"] == pytest.approx(refl.mean() / 255, rel=1e-5)
    assert named["has_reflectivity"] == 1.0
