"""One object, one detection: fragments of one airframe that DBSCAN split are joined.

A drone seen with a few returns can come out as two clusters 0.5-0.8 m apart, just over eps
(5.6 % of drone-frames of a dense counter-UAV scene), and each starts a track. DBSCAN stays
exact; this host post-step on the cluster rows joins clusters whose joint bounding box still
fits the largest airframe configured (``track.airframe_max_m``): two drones 30 cm apart make a
box wider than any one airframe and stay two. A group is joined only when its whole box fits
(a chain of close clusters is not one object because its links are short). NumPy/SciPy, not
a device kernel: it works on the per-cluster table only (hundreds of rows).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = ["fragment_groups", "join_fragments"]


def fragment_groups(bbox_min: np.ndarray, bbox_max: np.ndarray, *, airframe_max_m: float) -> np.ndarray:
    """The group of each cluster [C] int64 (0..G-1, in order of first member): clusters whose
    joint box fits within ``airframe_max_m`` along every axis share a group.

    Args:
        bbox_min, bbox_max: cluster boxes [m], [C, 3].
        airframe_max_m: the largest airframe's extent [m] (0: every cluster its own group).
    """
    lo = np.asarray(bbox_min, np.float64).reshape(-1, 3)
    hi = np.asarray(bbox_max, np.float64).reshape(-1, 3)
    count = len(lo)
    if count < 2 or airframe_max_m <= 0:
        return np.arange(count, dtype=np.int64)
    centre = (lo + hi) / 2.0
    # two boxes can share a box of the airframe's size only if their centres are that close
    pairs = cKDTree(centre).query_pairs(airframe_max_m * np.sqrt(3.0), output_type="ndarray")
    if len(pairs):
        joint = np.maximum(hi[pairs[:, 0]], hi[pairs[:, 1]]) - np.minimum(lo[pairs[:, 0]], lo[pairs[:, 1]])
        pairs = pairs[np.all(joint <= airframe_max_m, axis=1)]
    if len(pairs) == 0:
        return np.arange(count, dtype=np.int64)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(count, count))
    _, group = connected_components(graph, directed=False)
    # a group whose whole box does not fit is not one object: its members stay apart
    g_lo = np.full((group.max() + 1, 3), np.inf)
    g_hi = np.full((group.max() + 1, 3), -np.inf)
    np.minimum.at(g_lo, group, lo)
    np.maximum.at(g_hi, group, hi)
    too_big = np.any(g_hi - g_lo > airframe_max_m, axis=1)[group]
    group = np.where(too_big, group.max() + 1 + np.arange(count), group)
    _, first, inverse = np.unique(group, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first)] = np.arange(len(first))
    return rank[inverse]


def join_fragments(group: np.ndarray, *, count, centroid, time_s, bbox_min, bbox_max, label, score, cluster) -> dict:
    """The cluster rows joined by ``group`` (`fragment_groups`): centroid and time weighted by
    point count, the joint box, summed points; label, score and cluster index of the member
    with most points. Returns columns position, time_s, size, points, label, score, cluster."""
    group = np.asarray(group, np.int64)
    count = np.asarray(count, np.int64)
    n = int(group.max()) + 1 if len(group) else 0
    if n == len(group):  # nothing joined: the rows as they are (in group order = row order)
        return {"position": np.asarray(centroid, np.float64), "time_s": np.asarray(time_s, np.float64),
                "size": np.asarray(bbox_max, np.float64) - np.asarray(bbox_min, np.float64), "points": count,
                "label": np.asarray(label), "score": np.asarray(score, np.float64), "cluster": np.asarray(cluster)}
    weight = np.maximum(count, 1).astype(np.float64)
    total = np.bincount(group, weights=weight, minlength=n)
    position = np.stack([np.bincount(group, weights=weight * centroid[:, a], minlength=n) for a in range(3)], 1)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    np.minimum.at(lo, group, bbox_min)
    np.maximum.at(hi, group, bbox_max)
    order = np.lexsort((-count, group))  # per group, the member with most points first
    lead = order[np.r_[True, group[order][1:] != group[order][:-1]]]
    return {"position": position / total[:, None],
            "time_s": np.bincount(group, weights=weight * time_s, minlength=n) / total,
            "size": hi - lo, "points": np.bincount(group, weights=count, minlength=n).astype(np.int64),
            "label": np.asarray(label)[lead], "score": np.asarray(score, np.float64)[lead],
            "cluster": np.asarray(cluster)[lead]}
