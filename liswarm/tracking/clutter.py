"""Static structure is never a drone: tracks of tree tops, poles, roofs and wall edges.

A fragment of a tree top or a pole head is small enough to pass every size gate and, with a few
points, the classifier may call it a drone. Two things tell it apart from a drone that merely
holds still (a hovering show formation, a drone frozen by a fault, a drone by a wall):

- it stays in one place (horizontally: fragments slide up and down a pole or a trunk) for the
  whole time it is seen (a drone was seen arriving, or will be seen leaving; a formation that
  holds for the whole recording is the exception, hence:)
- it stands on, or next to, background structure: returns that belong to no detection lie
  within ``contact_m`` of its bounding box (the rest of the tree, the pole below it) in most of
  the frames that saw it. Drones fly in open sky: a drone hovering 1 m from a wall keeps a gap
  of ~0.8 m from its box to the wall, more than ``contact_m``.

`background_gap` measures that gap per detection from the frame's own points; `ClutterJudge`
keeps each track's detected extent and contact count and labels the static, touching ones
clutter, for good (a remembered clutter spot makes a new track born on it clutter at once).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["ClutterJudge", "background_gap"]

_OWN_MARGIN_M = 0.15  # a detection's own raw returns reach this far past its (downsampled) box


def background_gap(points: np.ndarray, centroid: np.ndarray, extent: np.ndarray, *, reach_m: float) -> np.ndarray:
    """Gap from each detection's bounding box to the nearest return of no detection [m], [D].

    Returns inside the detection's own box grown by a voxel's reach (`_OWN_MARGIN_M`) are its
    own: they do not count. Gaps beyond ``reach_m`` are reported as inf.

    Args:
        points: the frame's returns [m], [P, 3] (ground and clutter included).
        centroid: detection centres [m], [D, 3] (boxes are centred there: an approximation for
            few-point clusters).
        extent: box sizes [m], [D, 3].
        reach_m: largest gap looked for [m].
    """
    centroid = np.asarray(centroid, np.float64).reshape(-1, 3)
    half = np.asarray(extent, np.float64).reshape(-1, 3) / 2.0
    gap = np.full(len(centroid), np.inf)
    if len(centroid) == 0 or len(points) == 0:
        return gap
    points = np.asarray(points, np.float64)
    box_radius = np.linalg.norm(half, axis=1) + _OWN_MARGIN_M + reach_m
    lists = cKDTree(points).query_ball_point(centroid, box_radius)
    counts = np.array([len(item) for item in lists])
    if counts.sum() == 0:
        return gap
    det = np.repeat(np.arange(len(centroid)), counts)
    near = points[np.concatenate([np.asarray(item, np.int64) for item in lists])]
    # a point inside the detection's own grown box is its own (a neighbouring drone's points are
    # background here, but a formation's spacing keeps them farther than contact_m)
    excess = np.maximum(np.abs(near - centroid[det]) - half[det], 0.0)
    owned = np.all(excess <= _OWN_MARGIN_M, axis=1)
    d = np.linalg.norm(excess, axis=1)
    d[owned] = np.inf
    np.minimum.at(gap, det, d)
    gap[gap > reach_m] = np.inf
    return gap


class ClutterJudge:
    """Which tracks are static structure, from their detections (arrays beside the tracker's).

    Args:
        static_m: a track whose detection centroids all lie within a box this much wider than its
            largest detection stayed in one place [m].
        min_seen_s: … over at least this long between its first and last detection [s] …
        min_detections: … with at least this many detections …
        contact_share: … of which at least this share touched background (`background_gap` ≤ contact).
    """

    def __init__(self, *, static_m: float, min_seen_s: float, min_detections: int, contact_share: float):
        self.static_m, self.min_seen_s = static_m, min_seen_s
        self.min_detections, self.contact_share = min_detections, contact_share
        self.spots = np.zeros((0, 3))  # where clutter was found (a track born there again is clutter)

    def is_clutter(self, lo, hi, size, first_t, last_t, count, touching) -> np.ndarray:
        """Per track: static, seen long enough, touching background (arrays [N, 3], [N]).

        ``lo``, ``hi``: the box of the track's detection centroids; ``size``: its largest detection
        box (a fragment of a tree whose returns come and go moves its centroid within it)."""
        # horizontally only: fragments of a pole or a trunk come and go up and down along it
        static = np.all((hi - lo <= self.static_m + size)[:, :2], axis=1)
        long_seen = (last_t - first_t >= self.min_seen_s) & (count >= self.min_detections)
        touch = touching >= self.contact_share * np.maximum(count, 1)
        found = static & long_seen & touch
        if len(self.spots) and len(lo):
            centre = (lo + hi) / 2.0
            dist, _ = cKDTree(self.spots).query(centre, distance_upper_bound=self.static_m)
            found |= static & np.isfinite(dist) & (touching > 0)
        return found

    def remember(self, positions: np.ndarray) -> None:
        """Adds new clutter spots [M, 3]."""
        if len(positions):
            self.spots = np.concatenate([self.spots, np.asarray(positions, np.float64).reshape(-1, 3)])
