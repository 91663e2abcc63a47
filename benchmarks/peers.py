"""Peers that benchmarks/bench_scale.py times on the same frames as liswarm (benchmarks only).

- `sklearn_pipeline`: "the CPU way" — NumPy filters and distance-aware voxel downsampling,
  scikit-learn DBSCAN (``n_jobs=-1``), NumPy per-cluster reductions.
- `BruteForceDBSCAN`: the paper's way — every pairwise distance, in torch on the benchmark's
  device, chunked to fit memory; cores connected by min-label propagation with pointer jumping.
  Labels follow scikit-learn's rules (cores within eps share a cluster numbered by its smallest
  core index; a border point takes the smallest such number among its core neighbours).
- `h2d_floor_ms`: the floor of any GPU pipeline — a bare pinned host→device copy of a frame's bytes.

These are references for timing, not product code: the product path is Warp kernels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "BruteForceDBSCAN",
    "PeerResult",
    "h2d_floor_ms",
    "numpy_ground_plane",
    "numpy_preprocess",
    "numpy_voxel_downsample",
    "sklearn_pipeline",
]


@dataclass
class PeerResult:
    """A peer's output on one frame: the points it clustered, their labels, per-cluster rows."""

    points: np.ndarray  # float32 [M, 3], downsampled points that were clustered
    labels: np.ndarray  # int32 [M], -1 = noise
    clusters: dict  # name -> array [C, ...]: count, centroid, bbox_min, bbox_max, ...
    timings_ms: dict = field(default_factory=dict)

    @property
    def cluster_count(self) -> int:
        return int(len(self.clusters["count"]))


def numpy_ground_plane(points, config, *, seed: int = 0):
    """RANSAC ground plane in NumPy: (normal with z >= 0, d) with n.p + d = height, or None.

    Hypotheses from random triples (tilted ones rejected), scored on a subsample, the best refit
    by least squares on its inliers — the same recipe as liswarm's preprocessing stage.
    """
    pre = config.preprocess
    n = len(points)
    if n < 3 or not pre.ground_enabled:
        return None
    rng = np.random.default_rng(seed)
    # Open3D's segment_plane default of 1000 hypotheses (at least the stage's own count): with
    # 10% ground returns a random triple is all ground once in a thousand draws
    h, attempts = max(pre.ground_iterations, 1000), 16
    # up to 16 random triples per hypothesis; the first whose plane is near horizontal is kept
    tri = points[rng.integers(0, n, (h, attempts, 3))].astype(np.float64)
    normal = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
    norm = np.linalg.norm(normal, axis=2, keepdims=True)
    normal = np.where(norm > 1e-6, normal / np.maximum(norm, 1e-12), 0.0)
    normal *= np.where(normal[:, :, 2:3] < 0, -1.0, 1.0)
    good = (norm[:, :, 0] > 1e-6) & (normal[:, :, 2] >= np.cos(np.radians(getattr(pre, "ground_max_tilt_deg", 90.0))))
    first = np.argmax(good, axis=1)
    ok = good[np.arange(h), first]
    normal, tri = normal[np.arange(h), first], tri[np.arange(h), first]
    d = -(normal * tri[:, 0]).sum(1)
    stride = max(1, -(-n // 4096))  # hypotheses scored on ~4096 points: NumPy's cost is per pair
    sample = np.ascontiguousarray(points[::stride], dtype=np.float32)
    dist = sample @ np.ascontiguousarray(normal.T, dtype=np.float32)
    dist += d.astype(np.float32)
    scores = (np.abs(dist) <= pre.ground_distance_m).sum(0) * ok
    best = int(np.argmax(scores))
    if scores[best] < max(pre.ground_min_inlier_fraction * len(sample), 3):
        return None
    nrm, dd = normal[best], d[best]
    for _ in range(2):
        inl = points[np.abs(points @ nrm + dd) <= pre.ground_distance_m].astype(np.float64)
        if len(inl) < 3:
            return None
        c = inl.mean(0)
        nrm = np.linalg.eigh(np.cov((inl - c).T))[1][:, 0]
        nrm = -nrm if nrm[2] < 0 else nrm
        dd = -float(nrm @ c)
    return nrm, dd


def numpy_preprocess(points, reflectivity, offset_s, config):
    """Reflectivity band (NaN kept), maximum range, RANSAC ground and the height gate."""
    pre = config.preprocess
    refl_ok = np.isnan(reflectivity) | ((reflectivity >= pre.reflectivity_min) & (reflectivity <= pre.reflectivity_max))
    keep = refl_ok & (np.einsum("ij,ij->i", points, points) <= pre.max_range_m**2)
    points, reflectivity, offset_s = points[keep], reflectivity[keep], offset_s[keep]
    plane = numpy_ground_plane(points, config)
    if plane is not None:
        height = points @ plane[0].astype(np.float32) + np.float32(plane[1])
        keep = (np.abs(height) > pre.ground_distance_m) & (height >= pre.height_min_m)
        points, reflectivity, offset_s = points[keep], reflectivity[keep], offset_s[keep]
    return points, reflectivity, offset_s


def _voxel_keys(points, config) -> np.ndarray:
    """One int64 key per point: range band (2 bits) and 20-bit voxel coordinates in that band."""
    ds = config.downsample
    rng = np.linalg.norm(points, axis=1)
    band = np.searchsorted(np.asarray(ds.range_steps_m, np.float32), rng, side="right")
    size = np.asarray(ds.voxel_sizes_m, np.float32)[band]
    cell = np.floor(points / size[:, None]).astype(np.int64) + (1 << 19)
    return (band.astype(np.int64) << 60) | (cell[:, 0] << 40) | (cell[:, 1] << 20) | cell[:, 2]


def numpy_voxel_downsample(points, reflectivity, offset_s, config):
    """Distance-aware voxel grid in NumPy: per voxel centroid, mean reflectivity, earliest time, count."""
    if not config.downsample.enabled or len(points) == 0:
        return points, reflectivity, offset_s, np.ones(len(points), np.int32)
    _, inverse, counts = np.unique(_voxel_keys(points, config), return_inverse=True, return_counts=True)
    m = len(counts)
    centroid = np.stack([np.bincount(inverse, weights=points[:, j], minlength=m) for j in range(3)], axis=1)
    centroid = (centroid / counts[:, None]).astype(np.float32)
    valid = ~np.isnan(reflectivity)
    refl_sum = np.bincount(inverse, weights=np.where(valid, reflectivity, 0.0), minlength=m)
    refl_n = np.bincount(inverse, weights=valid.astype(np.float64), minlength=m)
    with np.errstate(invalid="ignore", divide="ignore"):
        refl = (refl_sum / refl_n).astype(np.float32)
    order = np.lexsort((offset_s, inverse))
    first = np.r_[0, np.flatnonzero(np.diff(inverse[order])) + 1]
    t0 = offset_s[order][first].astype(np.float32)
    return centroid, refl, t0, counts.astype(np.int32)


def numpy_cluster_rows(points, reflectivity, offset_s, labels) -> dict:
    """Per-cluster count, centroid, bbox, reflectivity mean/max, covariance, range, first/last time."""
    keep = labels >= 0
    lab = labels[keep]
    count = np.bincount(lab) if len(lab) else np.zeros(0, np.int64)
    if len(lab) == 0:
        empty3 = np.zeros((0, 3))
        return {"count": count, "centroid": empty3, "bbox_min": empty3, "bbox_max": empty3}
    order = np.argsort(lab, kind="stable")
    pts, refl, offs = points[keep][order].astype(np.float64), reflectivity[keep][order], offset_s[keep][order]
    starts = np.r_[0, np.cumsum(count)[:-1]]
    centroid = np.add.reduceat(pts, starts, axis=0) / count[:, None]
    d = pts - np.repeat(centroid, count, axis=0)
    cov = np.add.reduceat(d[:, :, None] * d[:, None, :], starts, axis=0) / count[:, None, None]
    with np.errstate(invalid="ignore"):
        refl_count = np.add.reduceat(~np.isnan(refl), starts)
        refl_mean = np.add.reduceat(np.nan_to_num(refl), starts) / np.maximum(refl_count, 1)
    return {
        "count": count,
        "centroid": centroid,
        "bbox_min": np.minimum.reduceat(pts, starts, axis=0),
        "bbox_max": np.maximum.reduceat(pts, starts, axis=0),
        "reflectivity_mean": refl_mean,
        "reflectivity_max": np.fmax.reduceat(refl, starts),
        "covariance": cov,
        "range": np.linalg.norm(centroid, axis=1),
        "time_first": np.minimum.reduceat(offs, starts),
        "time_last": np.maximum.reduceat(offs, starts),
    }


def sklearn_pipeline(points, reflectivity, offset_s, config) -> PeerResult:
    """The CPU way: NumPy filters and voxels, scikit-learn DBSCAN on every core, NumPy reductions."""
    from sklearn.cluster import DBSCAN

    timings = {}
    t0 = time.perf_counter()
    pts, refl, offs = numpy_preprocess(points, reflectivity, offset_s, config)
    t1 = time.perf_counter()
    vox, vrefl, voffs, _ = numpy_voxel_downsample(pts, refl, offs, config)
    t2 = time.perf_counter()
    if len(vox):
        labels = DBSCAN(eps=config.cluster.eps_m, min_samples=config.cluster.min_points, n_jobs=-1).fit(vox).labels_
    else:
        labels = np.zeros(0, np.int64)
    labels = labels.astype(np.int32)
    t3 = time.perf_counter()
    rows = numpy_cluster_rows(vox, vrefl, voffs, labels)
    t4 = time.perf_counter()
    for name, a, b in (("preprocess", t0, t1), ("downsample", t1, t2), ("cluster", t2, t3), ("reduce", t3, t4)):
        timings[name] = (b - a) * 1e3
    timings["total"] = (t4 - t0) * 1e3
    return PeerResult(points=vox, labels=labels, clusters=rows, timings_ms=timings)


def _torch_device(device: str) -> str:
    return "cuda:" + device.split(":", 1)[1] if device.startswith("cuda") else "cpu"


class BruteForceDBSCAN:
    """All-pairs DBSCAN in torch (the paper's brute force), chunked to ``budget`` distances at a time.

    Args:
        eps: neighbourhood radius [m].
        min_points: neighbours within eps, itself included, that make a core point.
        device: "cpu" or "cuda:N" (torch runs there).
        budget: pairwise distances held at once (memory = 4 bytes each, plus temporaries).
    """

    def __init__(self, eps: float, min_points: int, *, device: str = "cpu", budget: int | None = None):
        import torch

        self.torch = torch
        self.eps, self.min_points = float(eps), int(min_points)
        self.device = _torch_device(device)
        self.budget = budget or ((1 << 28) if self.device != "cpu" else (1 << 24))
        self.passes = 0  # all-pairs passes of the last run (degree + propagation + border)

    def _sync(self):
        if self.device != "cpu":
            self.torch.cuda.synchronize(self.device)

    def _within(self, a, b, b2):
        """Boolean [len(a), len(b)]: squared distance <= eps^2 (coordinates centred, float32)."""
        a2 = (a * a).sum(1, keepdim=True)
        d2 = a2 + b2[None, :] - 2.0 * (a @ b.T)
        return d2 <= self.eps * self.eps

    def labels(self, points: np.ndarray) -> np.ndarray:
        """int32 labels [N] of float32 points [N, 3] (-1 = noise), scikit-learn's numbering."""
        torch = self.torch
        n = len(points)
        if n == 0:
            return np.zeros(0, np.int32)
        x = torch.from_numpy(np.ascontiguousarray(points, np.float32)).to(self.device)
        x = x - x.mean(0, keepdim=True)  # centred: |a|^2 + |b|^2 - 2ab loses less precision
        x2 = (x * x).sum(1)
        chunk = max(1, self.budget // n)
        big = torch.iinfo(torch.int64).max
        # 1. degree (the point counts itself) -> core flags
        degree = torch.empty(n, dtype=torch.int64, device=self.device)
        for s in range(0, n, chunk):
            degree[s : s + chunk] = self._within(x[s : s + chunk], x, x2).sum(1)
        core = degree >= self.min_points
        self.passes = 1
        cidx = torch.nonzero(core).squeeze(1)
        xc, xc2 = x[cidx], x2[cidx]
        label = torch.full((n,), big, dtype=torch.int64, device=self.device)
        label[cidx] = cidx
        # 2. cores take the smallest label among their core neighbours until nothing changes;
        # pointer jumping (label = label[label]) shortens the chains between passes
        lab_c = cidx.clone()
        while len(cidx):
            new = torch.empty_like(lab_c)
            for s in range(0, len(cidx), chunk):
                near = self._within(xc[s : s + chunk], xc, xc2)
                cand = torch.where(near, lab_c[None, :], torch.full_like(lab_c[None, :], big))
                new[s : s + chunk] = cand.min(1).values
            self.passes += 1
            label[cidx] = new
            label[cidx] = label[label[cidx]]
            new = label[cidx]
            if torch.equal(new, lab_c):
                break
            lab_c = new
        # 3. border points: smallest root among core neighbours
        border = torch.nonzero(~core).squeeze(1)
        if len(border) and len(cidx):
            xb = x[border]
            for s in range(0, len(border), chunk):
                near = self._within(xb[s : s + chunk], xc, xc2)
                cand = torch.where(near, lab_c[None, :], torch.full_like(lab_c[None, :], big))
                label[border[s : s + chunk]] = cand.min(1).values
            self.passes += 1
        # 4. number clusters by their smallest core index (roots are exactly those indices)
        roots = torch.unique(label[cidx]) if len(cidx) else label[:0]
        out = torch.full((n,), -1, dtype=torch.int64, device=self.device)
        assigned = label != big
        out[assigned] = torch.searchsorted(roots, label[assigned])
        return out.to(torch.int32).cpu().numpy()

    def pipeline(self, points, reflectivity, offset_s, config) -> PeerResult:
        """Upload, filters, voxel grid and reductions in torch; clustering by brute force."""
        torch = self.torch
        timings = {}
        self._sync()
        t0 = time.perf_counter()
        p = torch.from_numpy(points).to(self.device)
        r = torch.from_numpy(reflectivity).to(self.device)
        o = torch.from_numpy(offset_s).to(self.device)
        pre = config.preprocess
        keep = (torch.isnan(r) | ((r >= pre.reflectivity_min) & (r <= pre.reflectivity_max))) & (
            (p * p).sum(1) <= pre.max_range_m**2
        )
        p, r, o = p[keep], r[keep], o[keep]
        # ground: the NumPy RANSAC (not the subject of this peer), then the mask on the device
        plane = numpy_ground_plane(p.cpu().numpy(), config)
        if plane is not None:
            height = p @ torch.tensor(plane[0], dtype=torch.float32, device=self.device) + float(plane[1])
            keep = (height.abs() > pre.ground_distance_m) & (height >= pre.height_min_m)
            p, r, o = p[keep], r[keep], o[keep]
        ds = config.downsample
        if ds.enabled and len(p):
            edges = torch.tensor(ds.range_steps_m, dtype=torch.float32, device=self.device)
            sizes = torch.tensor(ds.voxel_sizes_m, dtype=torch.float32, device=self.device)
            band = torch.bucketize(torch.linalg.norm(p, dim=1), edges, right=True)
            cell = torch.floor(p / sizes[band][:, None]).to(torch.int64) + (1 << 19)
            key = (band << 60) | (cell[:, 0] << 40) | (cell[:, 1] << 20) | cell[:, 2]
            _, inv, cnt = torch.unique(key, return_inverse=True, return_counts=True)
            m = len(cnt)
            vox = torch.zeros((m, 3), dtype=torch.float64, device=self.device).index_add_(0, inv, p.double())
            vox = (vox / cnt[:, None]).float()
            valid = ~torch.isnan(r)
            rs = torch.zeros(m, dtype=torch.float64, device=self.device).index_add_(
                0, inv, torch.where(valid, r, 0).double()
            )
            rn = torch.zeros(m, dtype=torch.float64, device=self.device).index_add_(0, inv, valid.double())
            vrefl = (rs / rn).float()
            voffs = torch.full((m,), float("inf"), device=self.device).scatter_reduce_(0, inv, o, reduce="amin")
        else:
            vox, vrefl, voffs = p, r, o
        self._sync()
        t1 = time.perf_counter()
        labels = self.labels(vox.cpu().numpy())
        t2 = time.perf_counter()
        lab = torch.from_numpy(labels).to(self.device).long()
        sel = lab >= 0
        c = int(lab.max().item()) + 1 if len(lab) else 0
        pts, ls = vox[sel].double(), lab[sel]
        count = torch.zeros(c, dtype=torch.int64, device=self.device).index_add_(0, ls, torch.ones_like(ls))
        centroid = torch.zeros((c, 3), dtype=torch.float64, device=self.device).index_add_(0, ls, pts) / count[:, None]
        idx3 = ls[:, None].expand(-1, 3)
        bmin = torch.full((c, 3), float("inf"), dtype=torch.float64, device=self.device)
        bmin = bmin.scatter_reduce_(0, idx3, pts, "amin")
        bmax = torch.full((c, 3), -float("inf"), dtype=torch.float64, device=self.device)
        bmax = bmax.scatter_reduce_(0, idx3, pts, "amax")
        d = pts - centroid[ls]
        cov = torch.zeros((c, 9), dtype=torch.float64, device=self.device).index_add_(
            0, ls, (d[:, :, None] * d[:, None, :]).reshape(-1, 9)
        ) / count[:, None]
        rows = {
            "count": count.cpu().numpy(),
            "centroid": centroid.cpu().numpy(),
            "bbox_min": bmin.cpu().numpy(),
            "bbox_max": bmax.cpu().numpy(),
            "covariance": cov.reshape(-1, 3, 3).cpu().numpy(),
            "range": torch.linalg.norm(centroid, dim=1).cpu().numpy(),
            **self._return_rows(vrefl[sel].double(), voffs[sel].double(), ls, c),
        }
        t3 = time.perf_counter()
        timings.update(downsample=(t1 - t0) * 1e3, cluster=(t2 - t1) * 1e3, reduce=(t3 - t2) * 1e3,
                       total=(t3 - t0) * 1e3)
        return PeerResult(points=vox.cpu().numpy(), labels=labels, clusters=rows, timings_ms=timings)

    def _return_rows(self, refl, offs, ls, c: int) -> dict:
        """Per-cluster reflectivity mean/max (NaN-aware, as numpy_cluster_rows) and first/last time."""
        torch = self.torch
        valid = ~torch.isnan(refl)
        zeros = torch.zeros(c, dtype=torch.float64, device=self.device)
        refl_sum = zeros.clone().index_add_(0, ls, torch.where(valid, refl, 0))
        refl_count = zeros.clone().index_add_(0, ls, valid.double())
        refl_max = torch.full_like(zeros, -float("inf")).scatter_reduce_(
            0, ls, torch.where(valid, refl, -float("inf")), "amax"
        )
        refl_max[refl_count == 0] = float("nan")  # np.fmax of only NaNs is NaN
        return {
            "reflectivity_mean": (refl_sum / refl_count.clamp(min=1)).cpu().numpy(),
            "reflectivity_max": refl_max.cpu().numpy(),
            "time_first": torch.full_like(zeros, float("inf")).scatter_reduce_(0, ls, offs, "amin").cpu().numpy(),
            "time_last": torch.full_like(zeros, -float("inf")).scatter_reduce_(0, ls, offs, "amax").cpu().numpy(),
        }

    def pair_rate(self, *, n: int = 4096, repeats: int = 3) -> float:
        """Measured pairwise tests per second of one chunked pass (for skipping hopeless sizes)."""
        rng = np.random.default_rng(0)
        x = self.torch.from_numpy(rng.uniform(-50, 50, (n, 3)).astype(np.float32)).to(self.device)
        x2 = (x * x).sum(1)
        chunk = max(1, self.budget // n)
        best = float("inf")
        for _ in range(repeats):
            self._sync()
            t0 = time.perf_counter()
            for s in range(0, n, chunk):
                self._within(x[s : s + chunk], x, x2).sum(1)
            self._sync()
            best = min(best, time.perf_counter() - t0)
        return n * n / best


def h2d_floor_ms(point_count: int, *, device: str, repeats: int = 20) -> float | None:
    """Median time [ms] of a bare pinned host→device copy of one frame's bytes (points,
    reflectivity, offsets: 20 bytes a point). None on the CPU device (there is no transfer)."""
    if not device.startswith("cuda") or point_count == 0:
        return None
    from liswarm.device import init_warp

    wp = init_warp()
    host = [wp.empty(point_count * k, dtype=wp.float32, device="cpu", pinned=True) for k in (3, 1, 1)]
    dev = [wp.empty(a.shape, dtype=wp.float32, device=device) for a in host]
    stream = wp.Stream(device)
    times = []
    for i in range(repeats + 2):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        for h, d in zip(host, dev):
            wp.copy(d, h, stream=stream)
        wp.synchronize_stream(stream)
        if i >= 2:  # the first copies pay for lazy initialisation
            times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))
