"""PointNet without T-Net (paper §3.2.2): shared Conv1D layers on n×4 points, max-pool, MLP head.

Input per cluster: n points of (x, y, z, reflectivity), centred, turned so x points along the line
of sight (the view of an object then does not depend on its azimuth) and scaled by 1/0.5 m, with
reflectivity / 255 (0 where the format has none). The pooled point feature is fused with a small
vector of cluster descriptors computed batched in torch (`global_descriptors`): point count, range,
frames, PCA extents, reflectivity statistics and a has-reflectivity flag. Optionally the alpha-shape
features of `liswarm.recognition.features` are appended (``alpha_features`` in the model meta).
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["DESCRIPTOR_NAMES", "PointNetClassifier", "global_descriptors", "prepare_points"]

POSITION_SCALE_M = 0.5
DESCRIPTOR_NAMES = (
    "log_point_total", "range_100m", "frames_10", "extent_0", "extent_1", "extent_2",
    "refl_mean", "refl_std", "refl_max", "has_reflectivity", "speed_10mps",
)


def prepare_points(points: torch.Tensor, centroid: torch.Tensor, counts: torch.Tensor):
    """Network input [C, 4, n] and a validity mask [C, n] from padded samples [C, n, 4].

    Args:
        points: centred xyz [m] + reflectivity (0-255 or NaN), shape [C, n, 4].
        centroid: cluster centres [m] in the sensor frame, shape [C, 3] (for the view rotation).
        counts: valid rows per cluster, shape [C].
    """
    n = points.shape[1]
    xyz = points[..., :3]
    # rotate about z by the centroid's azimuth: x' along the horizontal line of sight
    az = torch.atan2(centroid[:, 1], centroid[:, 0])
    c, s = torch.cos(az)[:, None], torch.sin(az)[:, None]
    x = c * xyz[..., 0] + s * xyz[..., 1]
    y = -s * xyz[..., 0] + c * xyz[..., 1]
    refl = points[..., 3]
    has = torch.isfinite(refl)
    refl = torch.where(has, refl / 255.0, torch.zeros_like(refl))
    feat = torch.stack([x, y, xyz[..., 2]], dim=1) / POSITION_SCALE_M
    mask = torch.arange(n, device=points.device)[None, :] < counts[:, None]
    return torch.cat([feat, refl[:, None, :]], dim=1), mask, has & mask


def global_descriptors(points, mask, has_refl, point_total, range_m, frames, speed) -> torch.Tensor:
    """`DESCRIPTOR_NAMES` per cluster [C, D] from the prepared input [C, 4, n] (batched, any device)."""
    m = mask.float()
    k = m.sum(dim=1).clamp(min=1.0)
    xyz = points[:, :3] * POSITION_SCALE_M
    big = torch.finfo(points.dtype).max
    hi = torch.where(mask[:, None], xyz, torch.full_like(xyz, -big)).amax(dim=2)
    lo = torch.where(mask[:, None], xyz, torch.full_like(xyz, big)).amin(dim=2)
    ext = torch.where(mask.any(dim=1)[:, None], hi - lo, torch.zeros_like(hi))
    ext = torch.sort(ext, dim=1, descending=True).values
    h = has_refl.float()
    hk = h.sum(dim=1)
    refl = points[:, 3]
    r_mean = (refl * h).sum(dim=1) / hk.clamp(min=1.0)
    r_std = (((refl - r_mean[:, None]) ** 2) * h).sum(dim=1).div(hk.clamp(min=1.0)).sqrt()
    r_max = torch.where(has_refl, refl, torch.zeros_like(refl)).amax(dim=1)
    return torch.stack(
        [
            torch.log1p(point_total.float()) / math.log(1000.0), range_m / 100.0, frames.float() / 10.0,
            ext[:, 0], ext[:, 1], ext[:, 2], r_mean, r_std, r_max, (hk > 0).float(), speed / 10.0,
        ],
        dim=1,
    )


class PointNetClassifier(nn.Module):
    """Shared Conv1D (4→32→64→128 as shipped; the paper-sized 4→64→128→256 also fits), masked
    max-pool, fused with the descriptors, MLP head → logits.

    Args:
        widths: channels of the shared Conv1D layers.
        descriptor_count: length of the fused descriptor vector (0 = points only).
        hidden: width of the MLP head.
        class_count: output classes (drone, bird).
    """

    def __init__(self, *, widths=(32, 64, 128), descriptor_count: int = len(DESCRIPTOR_NAMES), hidden: int = 64, class_count: int = 2):
        super().__init__()
        layers, c_in = [], 4
        for w in widths:
            layers += [nn.Conv1d(c_in, w, 1), nn.BatchNorm1d(w), nn.ReLU()]
            c_in = w
        self.shared = nn.Sequential(*layers)
        self.descriptor_norm = nn.BatchNorm1d(descriptor_count) if descriptor_count else None
        self.head = nn.Sequential(
            nn.Linear(c_in + descriptor_count, hidden), nn.BatchNorm1d(hidden), nn.ReLU(), nn.Dropout(0.2),
            nn.Linear(hidden, 64), nn.ReLU(), nn.Linear(64, class_count),
        )

    def forward(self, points: torch.Tensor, mask: torch.Tensor, descriptors: torch.Tensor | None = None):
        """Logits [C, classes] of points [C, 4, n] with validity mask [C, n] and descriptors [C, D]."""
        f = self.shared(points)
        f = f.masked_fill(~mask[:, None, :], float("-inf")).amax(dim=2)
        f = torch.where(torch.isfinite(f), f, torch.zeros_like(f))  # clusters with no point
        if self.descriptor_norm is not None:
            f = torch.cat([f, self.descriptor_norm(descriptors)], dim=1)
        return self.head(f)
