"""A LiDAR frame (or a few, stacked) in three planes, x–y, x–z and y–z, coloured by class.

Classes come from the per-point truth (object id → kind); without truth every point is
drawn as "unlabelled". Clutter and background (truth −1) are grey, drones blue, birds
orange, debris red. Matplotlib runs headless (Agg) and is imported only here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from liswarm.errors import InputError

__all__ = ["CLASS_COLORS", "save_planes"]

CLASS_COLORS = {"background": "#9a9a9a", "drone": "#1f5fd6", "bird": "#f08a00", "debris": "#d61f1f",
                "unlabelled": "#333333"}
_PLANES = (("x", "y", 0, 1), ("x", "z", 0, 2), ("y", "z", 1, 2))


def _classes(truth, kinds) -> np.ndarray:
    if truth is None or kinds is None:
        return np.full(0 if truth is None else len(truth), "unlabelled", dtype="<U10")
    kinds = np.asarray(kinds)
    out = np.full(len(truth), "background", dtype="<U10")
    obj = truth >= 0
    if obj.any():
        if truth[obj].max() >= len(kinds):
            raise InputError(f"truth: object id {int(truth[obj].max())} has no kind (kinds has {len(kinds)} rows)")
        out[obj] = kinds[truth[obj]]
    return out


def save_planes(frames, path, *, kinds=None, title: str | None = None, dpi: int = 130) -> Path:
    """Writes a PNG with the points of ``frames`` in the x–y, x–z and y–z planes.

    Args:
        frames: a `liswarm.Frame` or a list of them (stacked, e.g. 10 frames = 1 s).
        path: PNG file to write.
        kinds: kind per object id (e.g. ``sim.objects["kind"]``); colours points by class.
        title: figure title; default says the frame range and point count.
        dpi: resolution.

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = [frames] if not isinstance(frames, (list, tuple)) else list(frames)
    if not frames:
        raise InputError("save_planes: no frames to draw")
    pts = np.concatenate([f.points for f in frames])
    has_truth = all(f.truth is not None for f in frames)
    truth = np.concatenate([f.truth for f in frames]) if has_truth else None
    cls = _classes(truth, kinds) if truth is not None else np.full(len(pts), "unlabelled", dtype="<U10")
    fig = plt.figure(figsize=(16, 9.5))
    grid = fig.add_gridspec(2, 2, height_ratios=(1, 1.25))
    axes = [fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, :])]
    order = ("background", "unlabelled", "drone", "bird", "debris")  # objects drawn over clutter
    for ax, (a, b, i, j) in zip(axes, _PLANES):
        for name in order:
            m = cls == name
            if not m.any():
                continue
            big = name in ("drone", "bird", "debris")
            ax.scatter(pts[m, i], pts[m, j], s=4 if big else 0.6, c=CLASS_COLORS[name], linewidths=0,
                       alpha=1.0 if big else 0.5, label=f"{name} ({int(m.sum())})", rasterized=True)
        ax.set_xlabel(f"{a} [m]")
        ax.set_ylabel(f"{b} [m]")
        ax.set_title(f"{a}–{b} plane")
        if (a, b) == ("y", "z"):
            ax.set_aspect("equal", adjustable="box")
            ax.invert_xaxis()  # as the sensor sees it (looking along +x, +y is to the left)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper left", markerscale=4, fontsize=8)
    first, last = frames[0], frames[-1]
    fig.suptitle(title or f"frames {first.index}–{last.index} (t = {first.time_s:.2f}–{last.time_s:.2f} s), "
                          f"{len(pts)} points")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
