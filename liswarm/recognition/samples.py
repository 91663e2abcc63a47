"""`ClusterSamples`: the padded per-cluster point sets the classifier consumes."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["ClusterSamples", "pad_point_sets"]


@dataclass
class ClusterSamples:
    """One batch of clusters, each with its accumulated points.

    Attributes:
        points: [C, n, 4] float32, centred xyz [m] + reflectivity (0-255, NaN without intensity);
            a torch tensor (on the kernels' device, shared with Warp without a copy) or numpy.
            Rows past ``counts[c]`` repeat the valid ones.
        counts: int32 [C], valid rows of ``points`` (<= n).
        point_total: int32 [C], points accumulated before sampling to n (the cluster's real size).
        frames: int32 [C], frames accumulated (1, 3, 5, 10 or fewer when the history is short).
        centroid: float32 [C, 3], centre subtracted from the points [m].
        range_m: float32 [C], distance of the centroid from the sensor [m].
        velocity: float32 [C, 3], estimated velocity [m/s] (0 without history).
    """

    points: object
    counts: np.ndarray
    point_total: np.ndarray
    frames: np.ndarray
    centroid: np.ndarray
    range_m: np.ndarray
    velocity: np.ndarray = field(default=None)

    def __post_init__(self):
        if self.velocity is None:
            self.velocity = np.zeros((len(self.counts), 3), np.float32)

    def __len__(self) -> int:
        return int(len(self.counts))

    def numpy_points(self) -> np.ndarray:
        """``points`` as a host numpy array [C, n, 4]."""
        p = self.points
        if isinstance(p, np.ndarray):
            return p
        return p.detach().cpu().numpy()

    def numpy_counts(self) -> np.ndarray:
        return np.asarray(self.counts)

    def subset(self, index) -> ClusterSamples:
        """The clusters at ``index`` (an index array or boolean mask)."""
        index = np.asarray(index)
        p = self.points
        if not isinstance(p, np.ndarray):
            import torch

            p = p[torch.as_tensor(np.flatnonzero(index) if index.dtype == bool else index, device=p.device)]
        else:
            p = p[index]
        return ClusterSamples(
            p, self.counts[index], self.point_total[index], self.frames[index], self.centroid[index],
            self.range_m[index], self.velocity[index],
        )

    @staticmethod
    def concatenate(parts: list[ClusterSamples]) -> ClusterSamples:
        """One batch of all ``parts`` (host numpy points)."""
        cat = np.concatenate
        return ClusterSamples(
            cat([p.numpy_points() for p in parts]), cat([p.counts for p in parts]), cat([p.point_total for p in parts]),
            cat([p.frames for p in parts]), cat([p.centroid for p in parts]), cat([p.range_m for p in parts]),
            cat([p.velocity for p in parts]),
        )


def pad_point_sets(sets: list[np.ndarray], n: int, *, frames=None) -> ClusterSamples:
    """Host reference of the gather kernel: point sets [k_i, 4] (absolute xyz + reflectivity) →
    `ClusterSamples` with the same sampling rule (all points and repeats up to n, an even
    stride above n), centred on each set's mean."""
    c = len(sets)
    out = np.zeros((c, n, 4), np.float32)
    total = np.array([len(s) for s in sets], np.int32)
    centroid = np.zeros((c, 3), np.float32)
    for i, s in enumerate(sets):
        k = len(s)
        if k == 0:
            continue
        centroid[i] = s[:, :3].mean(axis=0)
        j = np.arange(n)
        v = (j * k) // n if k > n else j % k
        out[i] = s[v]
        out[i, :, :3] -= centroid[i]
    frames = np.ones(c, np.int32) if frames is None else np.asarray(frames, np.int32)
    return ClusterSamples(
        out, np.minimum(total, n), total, frames, centroid, np.linalg.norm(centroid, axis=1).astype(np.float32)
    )
