"""Per-cluster shape features: a 3-D alpha shape (paper §3.2.1) and point statistics.

The alpha shape keeps the Delaunay tetrahedra whose circumradius is below ``radius_m`` (= 1/alpha);
its volume is the sum of the kept tetrahedra, its area that of their boundary faces (faces used by
exactly one kept tetrahedron), measured as a trimesh mesh. Degenerate clusters (fewer than 4 distinct
points, coplanar or collinear points) get zero volume/area and ``degenerate = 1``, never an error.
Host code (scipy's Qhull); it runs on the small per-cluster point sets of `ClusterSamples`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FEATURE_NAMES", "AlphaShape", "alpha_shape", "cluster_features", "sample_features"]

FEATURE_NAMES = (
    "point_count",
    "log_point_count",
    "extent_0",  # PCA extents, largest first [m]
    "extent_1",
    "extent_2",
    "eig_ratio_1",  # lambda2 / lambda1
    "eig_ratio_2",  # lambda3 / lambda1
    "alpha_volume",  # [m^3]
    "alpha_area",  # [m^2]
    "compactness",  # 36 pi V^2 / A^3: 1 for a ball
    "hull_fill",  # alpha volume / convex-hull volume
    "refl_mean",  # reflectivity / 255, 0 without reflectivity
    "refl_std",
    "refl_max",
    "has_reflectivity",
    "range_m",
    "frames",
    "speed_mps",  # estimated from the cluster's centroid chain
    "degenerate",
)


@dataclass
class AlphaShape:
    """The alpha shape of one point set.

    Attributes:
        volume: sum of the kept tetrahedra [m^3].
        area: area of the boundary faces [m^2].
        hull_volume: convex-hull volume [m^3] (0 when degenerate).
        tetrahedra: kept tetrahedra, int [T, 4] indices into the distinct points.
        faces: boundary triangles, int [F, 3].
        vertices: the distinct points, float64 [V, 3].
        degenerate: True when no 3-D triangulation exists (< 4 distinct or coplanar points).
    """

    volume: float
    area: float
    hull_volume: float
    tetrahedra: np.ndarray
    faces: np.ndarray
    vertices: np.ndarray
    degenerate: bool

    def mesh(self):
        """The boundary as a `trimesh.Trimesh` (may be empty)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _empty(vertices: np.ndarray) -> AlphaShape:
    none = np.zeros((0, 4), np.int64)
    return AlphaShape(0.0, 0.0, 0.0, none, np.zeros((0, 3), np.int64), vertices, True)


def _circumradius(p: np.ndarray) -> np.ndarray:
    """Circumradius of tetrahedra p [T, 4, 3]; inf for flat ones."""
    a = p[:, 1:] - p[:, :1]  # [T, 3, 3] edge vectors from vertex 0
    rhs = 0.5 * (a * a).sum(axis=2)  # centre c satisfies a_i . c = |a_i|^2 / 2
    det = np.linalg.det(a)
    radius = np.full(len(p), np.inf)
    ok = np.abs(det) > 1e-15
    if ok.any():
        centre = np.linalg.solve(a[ok], rhs[ok][..., None])[..., 0]
        radius[ok] = np.linalg.norm(centre, axis=1)
    return radius


def alpha_shape(points, radius_m: float) -> AlphaShape:
    """The 3-D alpha shape of ``points`` with alpha = 1 / ``radius_m``.

    Args:
        points: positions [m], shape [n, 3].
        radius_m: keep tetrahedra with circumradius below this [m]; inf gives the convex hull.
    """
    from scipy.spatial import Delaunay, QhullError

    vertices = np.unique(np.asarray(points, np.float64).reshape(-1, 3), axis=0)
    if len(vertices) < 4:
        return _empty(vertices)
    # Qhull works best near the origin; the volume does not depend on the shift
    centred = vertices - vertices.mean(axis=0)
    scale = np.abs(centred).max()
    if scale <= 0 or np.linalg.matrix_rank(centred / scale, tol=1e-6) < 3:
        return _empty(vertices)
    try:
        tri = Delaunay(centred)
    except (QhullError, ValueError):
        return _empty(vertices)
    simplices = tri.simplices
    corners = centred[simplices]
    tet_volume = np.abs(np.linalg.det(corners[:, 1:] - corners[:, :1])) / 6.0
    hull_volume = float(tet_volume.sum())
    keep = _circumradius(corners) < radius_m
    kept = simplices[keep]
    volume = float(tet_volume[keep].sum())
    faces = _boundary_faces(kept)
    tri_pts = centred[faces]
    cross = np.cross(tri_pts[:, 1] - tri_pts[:, 0], tri_pts[:, 2] - tri_pts[:, 0])
    area = float(0.5 * np.linalg.norm(cross, axis=1).sum())
    return AlphaShape(volume, area, hull_volume, kept, faces, vertices, False)


def _boundary_faces(tets: np.ndarray) -> np.ndarray:
    """Triangles used by exactly one of the tetrahedra [T, 4]."""
    if len(tets) == 0:
        return np.zeros((0, 3), np.int64)
    faces = np.concatenate([tets[:, [1, 2, 3]], tets[:, [0, 2, 3]], tets[:, [0, 1, 3]], tets[:, [0, 1, 2]]])
    s = np.sort(faces, axis=1).astype(np.int64)
    base = int(tets.max()) + 1
    key = (s[:, 0] * base + s[:, 1]) * base + s[:, 2]  # one int64 per face: a 1-D unique is fast
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    return faces[counts[inverse] == 1]


def cluster_features(
    points, reflectivity=None, *, radius_m: float = 0.3, range_m: float = 0.0, frames: int = 1, speed_mps: float = 0.0
) -> np.ndarray:
    """The `FEATURE_NAMES` vector of one cluster.

    Args:
        points: positions [m], shape [n, 3] (n may be 0).
        reflectivity: [n] on the 0-255 scale, NaN (or None) where the format has none.
        radius_m: alpha-shape radius (1/alpha) [m].
        range_m: cluster range from the sensor [m].
        frames: frames accumulated into the point set.
        speed_mps: estimated speed [m/s].

    Returns:
        float32 [len(FEATURE_NAMES)].
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    n = len(pts)
    out = dict.fromkeys(FEATURE_NAMES, 0.0)
    out.update(point_count=n, log_point_count=np.log1p(n), range_m=range_m, frames=frames, speed_mps=speed_mps)
    if n >= 2:
        centred = pts - pts.mean(axis=0)
        eig, vec = np.linalg.eigh(centred.T @ centred / n)
        order = np.argsort(eig)[::-1]
        eig, vec = np.maximum(eig[order], 0.0), vec[:, order]
        proj = centred @ vec
        ext = proj.max(axis=0) - proj.min(axis=0)
        out.update(extent_0=ext[0], extent_1=ext[1], extent_2=ext[2])
        if eig[0] > 0:
            out.update(eig_ratio_1=eig[1] / eig[0], eig_ratio_2=eig[2] / eig[0])
    shape = alpha_shape(pts, radius_m) if n >= 4 else _empty(pts)
    out.update(alpha_volume=shape.volume, alpha_area=shape.area, degenerate=float(shape.degenerate))
    if shape.area > 0:
        out["compactness"] = 36.0 * np.pi * shape.volume**2 / shape.area**3
    if shape.hull_volume > 0:
        out["hull_fill"] = shape.volume / shape.hull_volume
    if reflectivity is not None and n:
        refl = np.asarray(reflectivity, np.float64).reshape(-1)
        refl = refl[np.isfinite(refl)] / 255.0
        if len(refl):
            out.update(refl_mean=refl.mean(), refl_std=refl.std(), refl_max=refl.max(), has_reflectivity=1.0)
    return np.array([out[k] for k in FEATURE_NAMES], np.float32)


def sample_features(samples, *, radius_m: float = 0.3) -> np.ndarray:
    """`cluster_features` of every cluster of a `ClusterSamples` batch: float32 [C, F].

    Uses the full accumulated point sets (``samples.cluster_points``) when present, else the
    padded network input.
    """
    pts, counts = samples.numpy_points(), samples.numpy_counts()
    speed = np.linalg.norm(samples.velocity, axis=1)
    rows = []
    for c in range(len(counts)):
        p = pts[c, : int(counts[c])]
        row = cluster_features(
            p[:, :3], p[:, 3], radius_m=radius_m, range_m=float(samples.range_m[c]), frames=int(samples.frames[c]),
            speed_mps=float(speed[c]),
        )
        row[0] = samples.point_total[c]  # the real size, not the sampled one
        row[1] = np.log1p(samples.point_total[c])
        rows.append(row)
    return np.stack(rows) if rows else np.zeros((0, len(FEATURE_NAMES)), np.float32)
