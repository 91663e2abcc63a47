"""`Classifier`: drone / bird / unknown for a batch of `ClusterSamples`, on the kernels' device."""

from __future__ import annotations

import numpy as np

from liswarm.errors import InputError

__all__ = ["CLASSES", "Classifier"]

CLASSES = ("drone", "bird")
UNKNOWN = "unknown"
# point rows (clusters x samples) from which torch's CPU thread pool pays off: below, one thread
# (see `_cpu_threads`); 500 clusters x 64 points ran 35 ms on one thread, 20 ms on two (2-core CPU)
PARALLEL_ROWS = 16384


def _torch_device(device, samples=None):
    import torch

    if device is not None:
        name = str(device)
        return torch.device("cuda:0" if name == "cuda" else name)
    if samples is not None and isinstance(samples.points, torch.Tensor):
        return samples.points.device
    return torch.device("cpu")


def _descriptor_names(meta: dict) -> tuple:
    """The fused descriptors of a meta; older metas without ``descriptor_names`` used the first
    ``descriptor_count`` of `DESCRIPTOR_NAMES` (then the alpha-shape features)."""
    from liswarm.recognition.model import DESCRIPTOR_NAMES

    if "descriptor_names" in meta:
        return tuple(meta["descriptor_names"])
    alpha = len(meta.get("alpha_mean", [])) if meta.get("alpha_features") else 0
    return DESCRIPTOR_NAMES[: int(meta.get("descriptor_count", len(DESCRIPTOR_NAMES))) - alpha]


class Classifier:
    """The PointNet classifier with its weights and meta.

    Use `Classifier.load` (or `Classifier.from_config`); `predict` labels every cluster of a batch.
    """

    def __init__(self, model, meta: dict, *, device=None):
        self.model = model.eval()
        self.meta = meta
        self.device = _torch_device(device)
        self.model.to(self.device)
        from liswarm.recognition.model import FoldedPointNet

        self.network = FoldedPointNet(self.model).to(self.device)  # what logits() runs
        self.unknown_below_points = int(meta.get("unknown_below_points", 3))
        # calibrated scores: softmax(logits / temperature), fitted on held-out scenes
        # (liswarm/recognition/calibration.py); below unknown_below_score the label is "unknown"
        self.temperature = float(meta.get("temperature", 1.0))
        self.unknown_below_score = float(meta.get("unknown_below_score", 0.0))
        # clusters the network ran on, with and without reflectivity (kept on the device until read)
        self._paths = None
        self.alpha_features = bool(meta.get("alpha_features", False))
        self.descriptor_names = _descriptor_names(meta)
        self.batch_size = 4096

    @classmethod
    def load(cls, weights=None, *, device=None, unknown_below_points: int | None = None,
             unknown_below_score: float | None = None) -> Classifier:
        """Loads a weights file: a path, or a shipped set by name (None, "" or "default": the default;
        "near": the wide-world fine-tune for near, reflectivity-free targets; `weights_io.SHIPPED_BY_NAME`).

        ``unknown_below_score`` (0-1): a cluster whose calibrated score is below it is "unknown"
        (None: the meta's, else 0 = off).

        Raises:
            InputError: the file is missing, not a safetensors file, or not liswarm's PointNet.
        """
        from liswarm.recognition.model import DESCRIPTOR_NAMES, PointNetClassifier
        from liswarm.recognition.weights_io import load_weights, shipped_weights

        path = shipped_weights(weights)
        state, meta = load_weights(path)
        names = meta.get("descriptor_names", [])
        unknown = [n for n in names if n not in DESCRIPTOR_NAMES] if isinstance(names, list) else [names]
        if unknown:
            raise InputError(f"{path}: descriptors {unknown!r} unknown to this liswarm")
        try:
            model = PointNetClassifier(
                widths=tuple(int(w) for w in meta["widths"]),
                descriptor_count=int(meta["descriptor_count"]),
                hidden=int(meta["hidden"]),
                class_count=len(meta["classes"]),
                mean_pool=bool(meta.get("mean_pool", False)),
            )
            model.load_state_dict(state, strict=True)
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"{path}: weights do not fit liswarm's PointNet ({first[:160]})") from None
        if tuple(meta["classes"]) != CLASSES:
            raise InputError(f"{path}: classes {meta['classes']!r}, expected {list(CLASSES)}")
        if unknown_below_points is not None:
            meta = dict(meta, unknown_below_points=int(unknown_below_points))
        if unknown_below_score is not None:
            if not 0.0 <= float(unknown_below_score) <= 1.0:
                raise InputError(f"classify.unknown_below_score: must be in [0, 1], got {unknown_below_score!r}")
            meta = dict(meta, unknown_below_score=float(unknown_below_score))
        return cls(model, meta, device=device)

    @classmethod
    def from_config(cls, config, *, device=None) -> Classifier:
        """`load` with a `liswarm.config.ClassifyConfig`'s ``weights`` and ``unknown_below_*`` thresholds."""
        return cls.load(config.weights or None, device=device, unknown_below_points=config.unknown_below_points,
                        unknown_below_score=config.unknown_below_score)

    def logits(self, samples, *, alpha=None):
        """Raw logits [C, 2] (torch, on this classifier's device)."""
        import torch

        from liswarm.recognition.model import global_descriptors, prepare_points

        dev = self.device
        pts = samples.points
        pts = torch.as_tensor(pts) if isinstance(pts, np.ndarray) else pts
        pts = pts.to(dev, non_blocking=True)
        tab = lambda a: torch.as_tensor(np.ascontiguousarray(a)).to(dev)  # noqa: E731
        centroid, counts = tab(samples.centroid), tab(samples.counts)
        total, rng_m, frames = tab(samples.point_total), tab(samples.range_m), tab(samples.frames)
        velocity = tab(np.asarray(samples.velocity, np.float32))
        if self.alpha_features and alpha is None:
            alpha = self._alpha(samples)
        out = []
        with torch.inference_mode():
            for a in range(0, len(samples), self.batch_size):
                b = slice(a, a + self.batch_size)
                x, mask, has = prepare_points(pts[b], centroid[b], counts[b])
                self._count_paths(has.any(dim=1))
                d = global_descriptors(x, mask, has, total[b], rng_m[b], frames[b], velocity[b], centroid[b],
                                       names=self.descriptor_names)
                if self.alpha_features:
                    d = torch.cat([d, tab(alpha[b])], dim=1)
                full = bool((np.asarray(samples.counts[b]) >= x.shape[2]).all())  # host counts: no device sync
                out.append(self.network(x, mask, d, all_valid=full))
        return torch.cat(out) if out else torch.zeros((0, len(CLASSES)), device=dev)

    def _count_paths(self, has_refl):
        import torch

        counts = torch.stack([has_refl.sum(), (~has_refl).sum()])
        self._paths = counts if self._paths is None else self._paths + counts

    @property
    def reflectivity_paths(self) -> dict:
        """Clusters classified so far with and without reflectivity (the has_reflectivity
        descriptor 1 / 0): ``{"with_reflectivity": n, "without_reflectivity": m}``."""
        w, wo = (0, 0) if self._paths is None else (int(v) for v in self._paths.cpu().tolist())
        return {"with_reflectivity": w, "without_reflectivity": wo}

    def _alpha(self, samples) -> np.ndarray:
        from liswarm.recognition.features import sample_features

        f = sample_features(samples, radius_m=float(self.meta.get("alpha_radius_m", 0.3)))
        mean, std = np.asarray(self.meta["alpha_mean"], np.float32), np.asarray(self.meta["alpha_std"], np.float32)
        return (f - mean) / std

    def predict(self, samples) -> tuple[np.ndarray, np.ndarray]:
        """Labels and scores of every cluster.

        Args:
            samples: a `ClusterSamples` batch (points torch on any device, or numpy).

        Returns:
            (labels: str array [C] of "drone" / "bird" / "unknown", scores: float32 [C], the
            calibrated probability of the label; 0 for "unknown", which clusters with fewer than
            ``unknown_below_points`` accumulated points get, and clusters whose score is below
            ``unknown_below_score``, which keep their score).
        """
        import torch

        if len(samples) == 0:
            return np.zeros(0, dtype="<U7"), np.zeros(0, np.float32)
        rows = len(samples) * int(samples.points.shape[1])
        with _cpu_threads(torch, 1 if self.device.type == "cpu" and rows < PARALLEL_ROWS else None):
            logits = self.logits(samples)
            prob = torch.softmax(logits if self.temperature == 1.0 else logits / self.temperature, dim=1)
        score, idx = prob.max(dim=1)
        score, idx = score.float().cpu().numpy(), idx.cpu().numpy()
        labels = np.asarray(CLASSES, dtype="<U7")[idx]
        few = np.asarray(samples.point_total) < self.unknown_below_points
        labels[few] = UNKNOWN
        score = np.where(few, 0.0, score).astype(np.float32)
        if self.unknown_below_score > 0.0:
            labels[score < self.unknown_below_score] = UNKNOWN
        return labels, score


class _cpu_threads:
    """Runs a block with torch limited to ``count`` intra-op threads (None: unchanged).

    A small batch (a hundred clusters x 64 points): on the CPU, torch's thread pool spends more
    time waking and spinning than computing, measured 17-30x slower with 2 threads than with 1
    on a busy 2-core machine (conv1d 4->32 on 110 clusters: 25 ms vs 0.7 ms).
    """

    def __init__(self, torch, count):
        self.torch, self.count, self.saved = torch, count, None

    def __enter__(self):
        if self.count is not None:
            self.saved = self.torch.get_num_threads()
            if self.saved != self.count:
                self.torch.set_num_threads(self.count)
        return self

    def __exit__(self, *exc):
        if self.saved is not None and self.saved != self.count:
            self.torch.set_num_threads(self.saved)
