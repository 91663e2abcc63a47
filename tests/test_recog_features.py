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


def test_network_descriptors_of_a_known_cluster():
    import torch

    from liswarm.recognition.model import DESCRIPTOR_NAMES, global_descriptors, prepare_points
    from liswarm.recognition.samples import pad_point_sets

    # a 1.0 m (lateral) x 0.2 m (depth) x 0.1 m (vertical) slab 100 m away along +y, moving along
    # the line of sight at 10 m/s: its heading extents are its depth and its lateral size
    corners = np.array([[dx, dy, dz] for dx in (-0.5, 0.5) for dy in (-0.1, 0.1) for dz in (-0.05, 0.05)])
    refl = np.array([10.0, 20, 30, 40, 50, 60, 70, 80])
    s = pad_point_sets([np.c_[corners + [0.0, 100.0, 0.0], refl]], 64, frames=[2])
    s.velocity = np.array([[0.0, 10.0, 0.0]], np.float32)
    t = lambda a: torch.as_tensor(np.asarray(a))  # noqa: E731
    x, mask, has = prepare_points(t(s.points), t(s.centroid), t(s.counts))
    d = global_descriptors(x, mask, has, t(s.point_total), t(s.range_m), t(s.frames), t(s.velocity), t(s.centroid))
    named = dict(zip(DESCRIPTOR_NAMES, d[0].tolist()))
    assert named["extent_depth"] == pytest.approx(0.2, abs=1e-5)
    assert named["extent_lateral"] == pytest.approx(1.0, abs=1e-5)
    assert named["extent_vertical"] == pytest.approx(0.1, abs=1e-5)
    assert named["extent_along_heading"] == pytest.approx(0.2, abs=1e-5)
    assert named["extent_across_heading"] == pytest.approx(1.0, abs=1e-5)
    assert named["speed_radial_10mps"] == pytest.approx(1.0, abs=1e-6)
    assert named["speed_lateral_10mps"] == pytest.approx(0.0, abs=1e-6)
    assert named["angular_extent_10mrad"] == pytest.approx(1.0 / 100.0 / 0.01, rel=1e-4)
    assert named["log_points_per_frame_r2"] == pytest.approx(np.log1p(8 / 2) / np.log(1000), rel=1e-5)
    assert named["refl_median"] == pytest.approx(40 / 255, rel=1e-5)  # the lower middle of 8
    assert named["refl_min"] == pytest.approx(10 / 255, rel=1e-5)
    # no reflectivity (a format without intensity): the reflectivity statistics are 0
    s.points[..., 3] = np.nan
    x, mask, has = prepare_points(t(s.points), t(s.centroid), t(s.counts))
    d = global_descriptors(x, mask, has, t(s.point_total), t(s.range_m), t(s.frames), t(s.velocity), t(s.centroid))
    named = dict(zip(DESCRIPTOR_NAMES, d[0].tolist()))
    reflectivity = ("refl_mean", "refl_std", "refl_max", "refl_min", "refl_median", "has_reflectivity")
    assert all(named[k] == 0.0 for k in reflectivity)
    assert torch.isfinite(d).all()
