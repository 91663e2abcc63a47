"""PointNet without T-Net (paper §3.2.2): shared Conv1D layers on n×4 points, max-pool, MLP head.

Input per cluster: n points of (x, y, z, reflectivity), centred, turned so x points along the line
of sight (the view of an object then does not depend on its azimuth) and scaled by 1/0.5 m, with
reflectivity / 255 (0 where the format has none). The pooled point feature is fused with a small
vector of cluster descriptors computed batched in torch (`global_descriptors`): point count and
count per frame against range, frames, extents (sorted, in the view frame, across and along the
heading, and as angles), reflectivity statistics, a has-reflectivity flag and the estimated
velocity in the view frame. Optionally the alpha-shape features of
`liswarm.recognition.features` are appended (``alpha_features`` in the model meta).
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = [
    "DESCRIPTOR_NAMES", "LEGACY_DESCRIPTOR_NAMES", "FoldedPointNet", "PointNetClassifier", "global_descriptors",
    "prepare_points",
]

POSITION_SCALE_M = 0.5
# the descriptors of the first shipped weights (a meta file without descriptor_names means these)
LEGACY_DESCRIPTOR_NAMES = (
    "log_point_total", "range_100m", "frames_10", "extent_0", "extent_1", "extent_2",
    "refl_mean", "refl_std", "refl_max", "has_reflectivity", "speed_10mps",
)
DESCRIPTOR_NAMES = LEGACY_DESCRIPTOR_NAMES + (
    "log_points_per_frame_r2",  # returns per frame x range^2: cross-section x detection, range-free
    "extent_depth", "extent_lateral", "extent_vertical",  # view frame [m], not sorted
    "angular_extent_10mrad",  # largest of lateral / vertical extent over range
    "extent_along_heading", "extent_across_heading",  # horizontal, 0 when not moving [m]
    "speed_radial_10mps", "speed_lateral_10mps", "speed_vertical_10mps",  # |v| along the view axes
    "refl_min", "refl_median",
)
MOVING_MPS = 0.5  # below this the heading is not known


def _rotation(centroid: torch.Tensor):
    """cos, sin [C, 1] of the centroid's azimuth (the view rotation about z)."""
    az = torch.atan2(centroid[:, 1], centroid[:, 0])
    return torch.cos(az)[:, None], torch.sin(az)[:, None]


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
    c, s = _rotation(centroid)
    x = c * xyz[..., 0] + s * xyz[..., 1]
    y = -s * xyz[..., 0] + c * xyz[..., 1]
    refl = points[..., 3]
    has = torch.isfinite(refl)
    refl = torch.where(has, refl / 255.0, torch.zeros_like(refl))
    feat = torch.stack([x, y, xyz[..., 2]], dim=1) / POSITION_SCALE_M
    mask = torch.arange(n, device=points.device)[None, :] < counts[:, None]
    return torch.cat([feat, refl[:, None, :]], dim=1), mask, has & mask


def _masked_extent(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """max - min of ``values`` [C, ..., n] over the valid points (0 for an empty cluster)."""
    big = torch.finfo(values.dtype).max
    m = mask.reshape(mask.shape[0], *([1] * (values.dim() - 2)), mask.shape[-1])
    hi = torch.where(m, values, torch.full_like(values, -big)).amax(dim=-1)
    lo = torch.where(m, values, torch.full_like(values, big)).amin(dim=-1)
    return torch.where(mask.any(dim=1).reshape(-1, *([1] * (hi.dim() - 1))), hi - lo, torch.zeros_like(hi))


def global_descriptors(points, mask, has_refl, point_total, range_m, frames, velocity, centroid, *,
                       names=DESCRIPTOR_NAMES):
    """The descriptors ``names`` per cluster [C, D] (batched, any device).

    Args:
        points, mask, has_refl: the prepared input of `prepare_points` ([C, 4, n], [C, n], [C, n]).
        point_total: points accumulated per cluster [C]; range_m: [C] [m]; frames: [C].
        velocity: estimated velocity [m/s] in the sensor frame, [C, 3].
        centroid: cluster centres [m], [C, 3] (the view rotation of the velocity).
        names: which descriptors, in order (a subset of `DESCRIPTOR_NAMES`).
    """
    xyz = points[:, :3] * POSITION_SCALE_M  # view frame [m]
    view_ext = _masked_extent(xyz, mask)  # [C, 3]: depth, lateral, vertical
    ext = torch.sort(view_ext, dim=1, descending=True).values
    h = has_refl.float()
    hk = h.sum(dim=1)
    refl = points[:, 3]
    r_mean = (refl * h).sum(dim=1) / hk.clamp(min=1.0)
    r_std = (((refl - r_mean[:, None]) ** 2) * h).sum(dim=1).div(hk.clamp(min=1.0)).sqrt()
    r_max = torch.where(has_refl, refl, torch.zeros_like(refl)).amax(dim=1)
    total = point_total.float()
    rng = range_m.float().clamp(min=1.0)
    frames = frames.float()
    c, s = _rotation(centroid)
    v = velocity.float()
    v_r, v_l = c[:, 0] * v[:, 0] + s[:, 0] * v[:, 1], -s[:, 0] * v[:, 0] + c[:, 0] * v[:, 1]
    speed = torch.linalg.vector_norm(v, dim=1)
    heading = []  # both heading extents from one pass, made on first use

    def heading_extent(i):
        if not heading:
            heading.extend(_heading_extents(xyz, mask, v_r, v_l))
        return heading[i]

    table = {
        "log_point_total": lambda: torch.log1p(total) / math.log(1000.0),
        "range_100m": lambda: range_m.float() / 100.0,
        "frames_10": lambda: frames / 10.0,
        "extent_0": lambda: ext[:, 0],
        "extent_1": lambda: ext[:, 1],
        "extent_2": lambda: ext[:, 2],
        "refl_mean": lambda: r_mean,
        "refl_std": lambda: r_std,
        "refl_max": lambda: r_max,
        "has_reflectivity": lambda: (hk > 0).float(),
        "speed_10mps": lambda: speed / 10.0,
        "log_points_per_frame_r2": (
            lambda: torch.log1p(total / frames.clamp(min=1.0) * (rng / 100.0) ** 2) / math.log(1000.0)),
        "extent_depth": lambda: view_ext[:, 0],
        "extent_lateral": lambda: view_ext[:, 1],
        "extent_vertical": lambda: view_ext[:, 2],
        "angular_extent_10mrad": lambda: torch.maximum(view_ext[:, 1], view_ext[:, 2]) / rng / 0.01,
        "extent_along_heading": lambda: heading_extent(0),
        "extent_across_heading": lambda: heading_extent(1),
        "speed_radial_10mps": lambda: v_r.abs() / 10.0,
        "speed_lateral_10mps": lambda: v_l.abs() / 10.0,
        "speed_vertical_10mps": lambda: v[:, 2].abs() / 10.0,
        "refl_min": lambda: torch.where(has_refl, refl, torch.ones_like(refl)).amin(dim=1) * (hk > 0).float(),
        "refl_median": lambda: _masked_median(refl, has_refl),
    }
    unknown = [n for n in names if n not in table]
    if unknown:
        raise ValueError(f"unknown descriptors {unknown}")
    return torch.stack([table[n]() for n in names], dim=1)


def _heading_extents(xyz, mask, v_r, v_l):
    """Horizontal extents along and across the heading [m], 0 where the cluster is not moving."""
    hs = torch.sqrt(v_r**2 + v_l**2)
    moving = hs > MOVING_MPS
    ur, ul = v_r / hs.clamp(min=1e-6), v_l / hs.clamp(min=1e-6)
    along = ur[:, None] * xyz[:, 0] + ul[:, None] * xyz[:, 1]
    across = -ul[:, None] * xyz[:, 0] + ur[:, None] * xyz[:, 1]
    ext = _masked_extent(torch.stack([along, across], dim=1), mask)
    ext = torch.where(moving[:, None], ext, torch.zeros_like(ext))
    return ext[:, 0], ext[:, 1]


def _masked_median(values, mask):
    """Median of ``values`` [C, n] over ``mask`` (0 where nothing is valid)."""
    big = torch.finfo(values.dtype).max
    srt = torch.sort(torch.where(mask, values, torch.full_like(values, big)), dim=1).values
    k = mask.sum(dim=1)
    mid = ((k - 1).clamp(min=0) // 2)[:, None]
    med = srt.gather(1, mid)[:, 0]
    return torch.where(k > 0, med, torch.zeros_like(med))


class PointNetClassifier(nn.Module):
    """Shared Conv1D (4→32→64→128 as first shipped; the paper-sized 4→64→128→256 also fits),
    masked max-pool (optionally with a masked mean-pool beside it), fused with the descriptors,
    MLP head → logits.

    Args:
        widths: channels of the shared Conv1D layers.
        descriptor_count: length of the fused descriptor vector (0 = points only).
        hidden: width of the MLP head.
        class_count: output classes (drone, bird).
        mean_pool: also pool the point features by their masked mean.
    """

    def __init__(self, *, widths=(32, 64, 128), descriptor_count: int = len(DESCRIPTOR_NAMES), hidden: int = 64,
                 class_count: int = 2, mean_pool: bool = False):
        super().__init__()
        layers, c_in = [], 4
        for w in widths:
            layers += [nn.Conv1d(c_in, w, 1), nn.BatchNorm1d(w), nn.ReLU()]
            c_in = w
        self.shared = nn.Sequential(*layers)
        self.mean_pool = bool(mean_pool)
        pooled = c_in * (2 if self.mean_pool else 1)
        self.descriptor_norm = nn.BatchNorm1d(descriptor_count) if descriptor_count else None
        self.head = nn.Sequential(
            nn.Linear(pooled + descriptor_count, hidden), nn.BatchNorm1d(hidden), nn.ReLU(), nn.Dropout(0.2),
            nn.Linear(hidden, 64), nn.ReLU(), nn.Linear(64, class_count),
        )

    def forward(self, points: torch.Tensor, mask: torch.Tensor, descriptors: torch.Tensor | None = None):
        """Logits [C, classes] of points [C, 4, n] with validity mask [C, n] and descriptors [C, D]."""
        f = self._shared_points(points)  # [C, n, width]
        pooled = f.masked_fill(~mask[:, :, None], float("-inf")).amax(dim=1)
        pooled = torch.where(torch.isfinite(pooled), pooled, torch.zeros_like(pooled))  # clusters with no point
        if self.mean_pool:
            m = mask[:, :, None].to(f.dtype)
            mean = (f * m).sum(dim=1) / m.sum(dim=1).clamp(min=1.0)
            pooled = torch.cat([pooled, mean], dim=1)
        if self.descriptor_norm is not None:
            pooled = torch.cat([pooled, self.descriptor_norm(descriptors)], dim=1)
        return self.head(pooled)

    def _shared_points(self, points: torch.Tensor) -> torch.Tensor:
        """The shared layers on every point: [C, 4, n] -> [C, n, width].

        A kernel-1 Conv1d is a matrix product over the points: run as one on [C·n, channels]
        rows, the same weights and batch-norm statistics train ~20 % faster on a CPU (mkldnn's
        Conv1d backward dominated the step).
        """
        c, _, n = points.shape
        h = points.transpose(1, 2).reshape(c * n, -1)
        for layer in self.shared:
            h = nn.functional.linear(h, layer.weight[:, :, 0], layer.bias) if isinstance(layer, nn.Conv1d) else layer(h)
        return h.reshape(c, n, -1)


def _fold_batch_norm(weight: torch.Tensor, bias: torch.Tensor, bn: nn.BatchNorm1d):
    """(weight^T [in, out], bias [out]) of ``x @ weight^T + bias`` followed by ``bn`` in eval mode."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    return (weight * scale[:, None]).t().contiguous(), (bias - bn.running_mean) * scale + bn.bias


class FoldedPointNet:
    """Inference form of a trained `PointNetClassifier` (eval mode): each batch norm folded into
    the layer before it, ReLU in place, and the masked pooling done as one multiply.

    A frame of 500 clusters x 64 points spends most of its time in the shared layers; folding
    removes the batch-norm passes over the [C·n, width] rows (measured 62 -> ~25 ms on one CPU
    thread). Same logits as ``model.eval()(...)`` up to float rounding (tests/test_recog_weights.py).
    Pooling: the last shared layer ends in a ReLU, so features are >= 0 and zeroing invalid rows
    leaves the masked max unchanged (0 for a cluster with no point, as the module gives).
    """

    @torch.no_grad()
    def __init__(self, model: PointNetClassifier):
        mods = list(model.shared)
        self.shared = []
        for i in range(0, len(mods), 3):
            conv, bn = mods[i], mods[i + 1]
            self.shared.append(_fold_batch_norm(conv.weight[:, :, 0], conv.bias, bn))
        self.mean_pool = model.mean_pool
        dn = model.descriptor_norm
        if dn is not None:
            scale = dn.weight / torch.sqrt(dn.running_var + dn.eps)
            self.descriptor_affine = (scale, dn.bias - dn.running_mean * scale)
        else:
            self.descriptor_affine = None
        lin1, bn1, _, _, lin2, _, lin3 = list(model.head)
        self.head1 = _fold_batch_norm(lin1.weight, lin1.bias, bn1)
        self.head2 = (lin2.weight.t().contiguous(), lin2.bias.clone())
        self.head3 = (lin3.weight.t().contiguous(), lin3.bias.clone())

    def to(self, device) -> FoldedPointNet:
        move = lambda pair: tuple(t.to(device) for t in pair)  # noqa: E731
        self.shared = [move(p) for p in self.shared]
        self.head1, self.head2, self.head3 = move(self.head1), move(self.head2), move(self.head3)
        if self.descriptor_affine is not None:
            self.descriptor_affine = move(self.descriptor_affine)
        return self

    def __call__(self, points: torch.Tensor, mask: torch.Tensor, descriptors: torch.Tensor | None = None, *,
                 all_valid: bool = False):
        """Logits [C, classes], the same arguments as `PointNetClassifier.forward`; ``all_valid``:
        the caller knows every row is valid (skips the masking pass)."""
        c, _, n = points.shape
        h = points.transpose(1, 2).reshape(c * n, -1)
        for w, b in self.shared:
            h = torch.addmm(b, h, w).relu_()
        f = h.view(c, n, -1)
        if not all_valid:
            m = mask[:, :, None].to(f.dtype)
            f.mul_(m)
        pooled = f.amax(dim=1)
        if self.mean_pool:
            valid = float(n) if all_valid else m.sum(dim=1).clamp(min=1.0)
            pooled = torch.cat([pooled, f.sum(dim=1) / valid], dim=1)
        if self.descriptor_affine is not None:
            scale, shift = self.descriptor_affine
            pooled = torch.cat([pooled, descriptors * scale + shift], dim=1)
        h = torch.addmm(self.head1[1], pooled, self.head1[0]).relu_()
        h = torch.addmm(self.head2[1], h, self.head2[0]).relu_()
        return torch.addmm(self.head3[1], h, self.head3[0])
