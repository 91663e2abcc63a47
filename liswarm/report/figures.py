"""The run report: swarm in three planes, a few trajectories, fault timeline, stage timings.

One PNG (report.png) and one self-contained HTML page (report.html) that embeds it.
"""

from __future__ import annotations

import base64
import html
import json
from pathlib import Path

import numpy as np

__all__ = ["write_report"]

PLANES = (("x", "y", 0, 1), ("x", "z", 0, 2), ("y", "z", 1, 2))


def _swarm_planes(axes, hyps: np.ndarray, labels: np.ndarray):
    """Track positions of the last frame over their trails of the last 2 s, coloured by class
    (drone, bird, unknown, clutter: `liswarm.report.planes.CLASS_COLORS`), with a legend."""
    from liswarm.report.planes import CLASS_COLORS

    if not len(hyps):
        for ax in axes:
            ax.set_title("no tracks")
        return
    colors = {**CLASS_COLORS, "clutter": CLASS_COLORS["background"], "unknown": CLASS_COLORS["unlabelled"]}
    names = np.asarray(labels).astype(str) if len(labels) == len(hyps) else np.full(len(hyps), "drone")
    last = hyps[:, 0].max()
    trail, now = hyps[:, 0] >= last - 20, hyps[:, 0] == last
    for ax, (a, b, i, j) in zip(axes, PLANES):
        for name in ("clutter", "unknown", "bird", "drone"):  # drones drawn over the rest
            m = names == name
            if not m.any():
                continue
            tracks = len(np.unique(hyps[m & now, 1]))
            ax.scatter(hyps[m & trail, 2 + i], hyps[m & trail, 2 + j], c=colors[name], s=1, alpha=0.25,
                       linewidths=0)
            ax.scatter(hyps[m & now, 2 + i], hyps[m & now, 2 + j], c=colors[name], s=6, linewidths=0,
                       label=f"{name} ({tracks} tracks now)")
        ax.set_xlabel(f"{a} [m]")
        ax.set_ylabel(f"{b} [m]")
        ax.set_title(f"tracks, {a}-{b} plane")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(loc="upper left", fontsize=7, markerscale=2)


def _trajectories(ax, hyps: np.ndarray, count: int = 6):
    if not len(hyps):
        return
    ids, lengths = np.unique(hyps[:, 1], return_counts=True)
    for track_id in ids[np.argsort(-lengths)][:count]:
        rows = hyps[hyps[:, 1] == track_id]
        ax.plot(rows[:, 0], rows[:, 4], lw=1, label=f"track {int(track_id)}")
    ax.set_xlabel("frame")
    ax.set_ylabel("z [m]")
    ax.set_title(f"altitude of the {count} longest tracks")
    ax.legend(fontsize=6)


def _fault_timeline(ax, faults, truth_faults):
    kinds = sorted({f.kind for f in faults} | {str(_get(f, "kind")) for f in truth_faults or []})
    rows = {k: i for i, k in enumerate(kinds)}
    if truth_faults:
        ax.scatter([float(_get(f, "time_s")) for f in truth_faults], [rows[str(_get(f, "kind"))] for f in truth_faults],
                   marker="|", s=300, c="tab:gray", label="injected")
    if faults:
        ax.scatter([f.time_s for f in faults], [rows[f.kind] for f in faults], marker="x", c="tab:red",
                   label="reported")
    ax.set_yticks(range(len(kinds)), kinds)
    ax.set_xlabel("time [s]")
    ax.set_title("fault events")
    if kinds:
        ax.legend(fontsize=7)


def _get(item, key):
    return item[key] if isinstance(item, dict) else getattr(item, key)


def _timings(ax, timings: dict):
    names = [n for n in timings if n != "total"]
    med = [timings[n]["median_ms"] for n in names]
    p95 = [timings[n]["p95_ms"] for n in names]
    y = np.arange(len(names))
    ax.barh(y, p95, color="tab:blue", alpha=0.3, label="p95")
    ax.barh(y, med, color="tab:blue", label="median")
    ax.set_yticks(y, names)
    ax.invert_yaxis()
    ax.set_xlabel("ms per frame")
    total = timings.get("total", {})
    ax.set_title(f"stage timings (total median {total.get('median_ms', float('nan')):.1f} ms)")
    ax.legend(fontsize=7)


def write_report(out_dir, *, summary: dict, hyps: np.ndarray, labels: np.ndarray, faults: list, truth_faults=None,
                 conformance=None) -> Path:
    """Writes report.png and report.html into ``out_dir``; returns the HTML path. With a plan
    (``conformance``, a `liswarm.conformance.PlanConformance`) also drones.png: the per-drone
    strip chart, shown in the page with the fault events by drone."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    fig = plt.figure(figsize=(16, 9), dpi=100)
    grid = fig.add_gridspec(2, 3)
    _swarm_planes([fig.add_subplot(grid[0, k]) for k in range(3)], hyps, labels)
    _trajectories(fig.add_subplot(grid[1, 0]), hyps)
    _fault_timeline(fig.add_subplot(grid[1, 1]), faults, truth_faults)
    _timings(fig.add_subplot(grid[1, 2]), summary.get("timings", {}))
    fig.suptitle(f"liswarm — {summary.get('input', '')}")
    fig.tight_layout()
    png = out / "report.png"
    fig.savefig(png)
    plt.close(fig)

    keys = ("frames", "points", "drones", "birds", "tracks", "faults", "device")
    shown = {k: summary[k] for k in keys if k in summary}
    for key in ("metrics", "fault_match"):
        if key in summary:
            shown[key] = summary[key]
    image = base64.b64encode(png.read_bytes()).decode()
    drones = ""
    if conformance is not None:
        from liswarm.report.drones import drones_section

        drones = drones_section(out, conformance, summary.get("plan_drones", {}))
    page = (
        "<!doctype html><html><head><meta charset='utf-8'><title>liswarm report</title></head><body>"
        f"<h1>liswarm report</h1><p>{html.escape(str(summary.get('input', '')))}</p>"
        f"<pre>{html.escape(json.dumps(shown, indent=2, default=str))}</pre>"
        f"<img alt='report' style='max-width:100%' src='data:image/png;base64,{image}'/>{drones}</body></html>"
    )
    path = out / "report.html"
    path.write_text(page)
    return path
