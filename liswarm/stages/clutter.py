"""Static-clutter suppression on cluster rows: small fragments beside large static structures.

A tree or a building at 40-120 m returns one large cluster (wider than any drone or bird, the
pipeline's ``cluster.max_extent_m`` gate drops it) and, around it, small fragments of one to a
few points (leaf tips, edges) that look like a far drone. Those fragments lie close to a large
cluster of the same frame; the drones of a show fly in open sky, metres away from any cluster
wider than a drone. This host stage works on the per-cluster table (a few hundred rows) only.
"""

from __future__ import annotations

import numpy as np

from liswarm.errors import InputError

__all__ = ["near_clutter"]


def near_clutter(centroid, extent, *, clutter_extent_m: float, radius_m: float) -> np.ndarray:
    """Which clusters are fragments of static clutter (True) rather than candidate objects.

    A cluster is clutter when it is itself wider than ``clutter_extent_m`` or its centroid lies
    within ``radius_m`` of the centroid of such a wide cluster of the same frame.

    Args:
        centroid: cluster centroids [m], shape [C, 3].
        extent: bounding-box extent of each cluster [m], shape [C, 3].
        clutter_extent_m: a cluster whose largest extent exceeds this is clutter [m]
            (> 0; larger than any drone or bird: e.g. 0.8).
        radius_m: fragments this close to a wide cluster are clutter too [m] (>= 0).

    Returns:
        bool mask, shape [C].
    """
    centroid = np.asarray(centroid, np.float64).reshape(-1, 3)
    extent = np.asarray(extent, np.float64).reshape(-1, 3)
    if len(extent) != len(centroid):
        raise InputError(f"near_clutter: {len(extent)} extents for {len(centroid)} centroids")
    if not clutter_extent_m > 0:
        raise InputError(f"track.clutter_extent_m: must be > 0, got {clutter_extent_m!r}")
    if not radius_m >= 0:
        raise InputError(f"track.clutter_radius_m: must be >= 0, got {radius_m!r}")
    wide = extent.max(axis=1, initial=0.0) > clutter_extent_m
    out = wide.copy()
    if wide.any() and (~wide).any() and radius_m > 0:
        from scipy.spatial import cKDTree

        dist, _ = cKDTree(centroid[wide]).query(centroid[~wide], distance_upper_bound=radius_m)
        out[~wide] = np.isfinite(dist)
    return out
