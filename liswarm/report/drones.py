"""The report's per planned drone part: a strip chart (drones × time) and the table of fault events."""

from __future__ import annotations

import base64
import html
from pathlib import Path

import numpy as np

__all__ = ["drones_section", "plot_drone_strip"]

# STRIP_STATES colours: out of view, in view not seen, seen, deviating, fault
_COLOURS = ("#f2f2f2", "#bdbdbd", "#2c7fb8", "#fdae61", "#d7191c")
_MAX_COLUMNS = 1200  # time bins of the image (a long show is binned: the worst state of a bin shows)


def _binned(states: np.ndarray, times: np.ndarray):
    """At most `_MAX_COLUMNS` columns; each keeps its frames' highest state code (fault over seen …)."""
    f = states.shape[1]
    if f <= _MAX_COLUMNS:
        return states, times
    edges = np.linspace(0, f, _MAX_COLUMNS + 1).astype(int)
    return np.maximum.reduceat(states, edges[:-1], axis=1), times[edges[:-1]]


def plot_drone_strip(path, times: np.ndarray, states: np.ndarray, names) -> Path:
    """Writes the strip chart PNG: one row per planned drone, one column per frame (or time bin).

    Args:
        path: the PNG to write.
        times: frame times [s], [F].
        states: `liswarm.conformance.STRIP_STATES` codes, uint8 [drones, F].
        names: drone names (rows are labelled when there are at most 40).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from liswarm.conformance import STRIP_STATES

    img, t = _binned(np.asarray(states, np.uint8), np.asarray(times, np.float64))
    d = img.shape[0]
    fig, ax = plt.subplots(figsize=(14, min(2.0 + 0.02 * d, 12.0) if d > 40 else 2.0 + 0.2 * d), dpi=100)
    t1 = float(t[-1]) if len(t) else 1.0
    ax.imshow(img, aspect="auto", interpolation="nearest", cmap=ListedColormap(_COLOURS), vmin=0,
              vmax=len(_COLOURS) - 1, extent=(float(t[0]) if len(t) else 0.0, t1, d - 0.5, -0.5))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("planned drone")
    if d <= 40:
        ax.set_yticks(range(d), [str(n) for n in names], fontsize=7)
    ax.legend(handles=[Patch(color=c, label=s) for c, s in zip(_COLOURS, STRIP_STATES)], loc="upper center",
              bbox_to_anchor=(0.5, 1.12), ncol=len(_COLOURS), fontsize=8, frameon=False)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path)


def drones_section(out_dir, conformance, counts: dict) -> str:
    """Writes drones.png and returns the report's HTML part: drones per status, the strip chart and
    the fault events with the drone each concerns."""
    times, states = conformance.strip()
    png = plot_drone_strip(Path(out_dir) / "drones.png", times, states, conformance.names)
    rows = "".join(
        f"<tr><td>{e['time_s']:.2f}</td><td>{html.escape(e['drone'] or '(none)')}</td><td>{html.escape(e['kind'])}"
        f"</td><td>{e['track_id']}</td><td>{html.escape(str(e['detail']))}</td></tr>" for e in conformance.events)
    status = ", ".join(f"{k}: {v}" for k, v in counts.items())
    image = base64.b64encode(png.read_bytes()).decode()
    return (f"<h2>Planned drones</h2><p>{html.escape(status)}</p>"
            f"<img alt='drones' style='max-width:100%' src='data:image/png;base64,{image}'/>"
            "<h3>Fault events</h3><table border='1' cellspacing='0' cellpadding='3'><tr><th>time [s]</th>"
            f"<th>drone</th><th>kind</th><th>track</th><th>detail</th></tr>{rows}</table>")
