"""The show plan: formations, transitions assigned by linear_sum_assignment, replication.

Formations are built in a local frame facing the sensor (u = right as the sensor sees it,
v = up, w = away from the sensor), centred on the show centre, at ``spacing_m`` between
neighbours. Each formation is held, then every drone flies to its slot in the next one;
slots are assigned by scipy's linear_sum_assignment on squared distances so paths are
short (above 1000 drones in matching tiles of ~200, since the full problem grows as D³). The whole show sways
slowly about its vertical axis.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ShowPlan", "formation_points"]

_EXACT = 1000  # drones assigned exactly in one problem
_BLOCK = 200  # tile size above that
# 5x7 dot-matrix glyphs of the "letters" formation
_GLYPHS = {
    "L": ["10000", "10000", "10000", "10000", "10000", "10000", "11111"],
    "S": ["01111", "10000", "10000", "01110", "00001", "00001", "11110"],
}


def _grid(n, s):
    cols = int(math.ceil(math.sqrt(n * 1.3)))
    rows = int(math.ceil(n / cols))
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    uv = np.stack([(j.ravel() - (cols - 1) / 2) * s, (i.ravel() - (rows - 1) / 2) * s], axis=1)[:n]
    return np.column_stack([uv, np.zeros(n)])


def _sphere(n, s):
    radius = s * math.sqrt(n / (4 * math.pi)) * 1.05
    k = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * k / n)
    azim = np.pi * (1 + 5 ** 0.5) * k
    return radius * np.column_stack([np.sin(polar) * np.cos(azim), np.cos(polar), np.sin(polar) * np.sin(azim)])


def _ring(n, s):
    # an annulus facing the sensor: concentric circles from r_in to r_out, counts ∝ circumference
    r_out = s * math.sqrt(n / (math.pi * 0.75)) + s
    radii = np.arange(0.5 * r_out, r_out + 1e-9, s)
    if radii.size == 0:
        radii = np.array([r_out])
    counts = np.maximum(1, np.floor(2 * np.pi * radii / s)).astype(int)
    counts = np.maximum(1, np.round(counts * n / counts.sum())).astype(int)
    counts[-1] += n - counts.sum()
    pts = []
    for r, c in zip(radii, counts):
        if c <= 0:
            continue
        a = np.arange(c) * 2 * np.pi / c + r  # offset each circle so spokes do not line up
        pts.append(np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(c)]))
    return np.concatenate(pts)[:n]


def _helix(n, s):
    size = s * math.sqrt(n)
    radius, height, turns = 0.25 * size, size, 1.5
    arc = math.hypot(2 * math.pi * radius * turns, height)
    per = max(2, int(arc // s))
    strands = int(math.ceil(n / per))
    k = np.arange(n)
    strand, pos = k % strands, k // strands
    frac = pos / max(1, per - 1)
    ang = 2 * np.pi * (turns * frac + strand / strands)
    return np.column_stack([radius * np.cos(ang), (frac - 0.5) * height, radius * np.sin(ang)])


def _letters(n, s, text="LS"):
    rows = []
    for r in range(7):
        rows.append("0".join(_GLYPHS[c][r] for c in text))
    bitmap = np.array([[ch == "1" for ch in row] for row in rows])[::-1]  # row 0 at the bottom
    on_v, on_u = np.nonzero(bitmap)
    cols = bitmap.shape[1]
    pitch = max(s, s * math.sqrt(n) / cols * 1.6)  # pixel pitch so the text is about as big as the other formations
    q = max(1, int(round(pitch / s)))
    layers = int(math.ceil(n / (q * q * on_u.size)))
    sub = (np.arange(q) - (q - 1) / 2) * (pitch / q)
    cells = []
    for layer in range(layers):
        for du in sub:
            for dv in sub:
                cells.append(np.column_stack([(on_u - (cols - 1) / 2) * pitch + du, (on_v - 3) * pitch + dv,
                                              np.full(on_u.size, (layer - (layers - 1) / 2) * s)]))
    cells = np.concatenate(cells)
    pick = np.round(np.linspace(0, len(cells) - 1, n)).astype(int) if n else np.zeros(0, int)
    return cells[np.unique(pick)] if len(np.unique(pick)) == n else cells[pick]


_MAKERS = {"grid": _grid, "sphere": _sphere, "ring": _ring, "helix": _helix, "letters": _letters}


def formation_points(name: str, count: int, spacing_m: float) -> np.ndarray:
    """Slots of a formation in the local (u right, v up, w away) frame [m], shape [count, 3]."""
    if count == 0:
        return np.zeros((0, 3))
    pts = _MAKERS[name](count, spacing_m)
    return pts - pts.mean(axis=0)


def _assign(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Permutation p with dst[p] the slot of each src drone, minimising total squared distance.

    Exact (linear_sum_assignment) up to ``_EXACT`` drones. Above, both sets are cut the same way
    into tiles of about ``_BLOCK`` drones (strips by rank along u, then by rank along v inside a
    strip) and each tile pair is assigned exactly: paths stay short, the cost stays near-linear.
    """
    from scipy.optimize import linear_sum_assignment

    n = len(src)
    perm = np.empty(n, dtype=np.int64)
    if n <= _EXACT:
        cost = ((src[:, None, :] - dst[None, :, :]) ** 2).sum(-1)
        rows, cols = linear_sum_assignment(cost)
        perm[rows] = cols
        return perm
    strips = max(1, int(round(math.sqrt(n / _BLOCK))))
    cuts = np.linspace(0, n, strips + 1).round().astype(int)
    order_s, order_d = np.argsort(src[:, 0], kind="stable"), np.argsort(dst[:, 0], kind="stable")
    for a, b in zip(cuts[:-1], cuts[1:]):
        ss, dd = order_s[a:b], order_d[a:b]
        ss, dd = ss[np.argsort(src[ss, 1], kind="stable")], dd[np.argsort(dst[dd, 1], kind="stable")]
        tiles = max(1, int(round((b - a) / _BLOCK)))
        tcut = np.linspace(0, b - a, tiles + 1).round().astype(int)
        for c, e in zip(tcut[:-1], tcut[1:]):
            bs, bd = ss[c:e], dd[c:e]
            cost = ((src[bs, None, :] - dst[None, bd, :]) ** 2).sum(-1)
            rows, cols = linear_sum_assignment(cost)
            perm[bs[rows]] = bd[cols]
    return perm


class ShowPlan:
    """Every drone's planned (fault-free) position over time.

    Attributes:
        drone_ids: object ids of the drones, int64 [drones] (0..drones-1).
        formations: names of the formations in flight order.
        keyframes: slots of each formation in the local frame, [formations, drones, 3] [m],
            rows already permuted so row i is drone i's slot.
        segment_s: time per formation (hold, then transition to the next) [s]: the scenario
            length shared by the formations, at least ``min_segment_s`` (transitions stay at
            show speeds, a few m/s).
        hold_fraction: part of each segment spent holding the formation.
        centre: world position of the show centre [m], shape (3,).
        axes: world directions of u, v, w as rows, [3, 3].
        copy_offsets: local offsets of the replicated copies [copies, 3] (one zero row if off).
    """

    def __init__(self, *, formations, drones, seconds, centre, axes, spacing_m, replicate_to=None,
                 sway_deg=12.0, sway_period_s=40.0, min_segment_s=6.0):
        self.formations = tuple(formations)
        self.base_count = int(drones)
        # a real show holds each picture for seconds: short scenarios fly only the first formations
        self.segment_s = max(float(seconds) / len(self.formations), float(min_segment_s))
        self.hold_fraction = 0.45
        self.centre = np.asarray(centre, dtype=np.float64)
        self.axes = np.asarray(axes, dtype=np.float64)
        self.sway_rad, self.sway_period_s = math.radians(sway_deg), float(sway_period_s)
        frames = [formation_points(f, self.base_count, spacing_m) for f in self.formations]
        keys = [frames[0]]
        for nxt in frames[1:]:
            keys.append(nxt[_assign(keys[-1], nxt)])
        base = np.stack(keys) if keys else np.zeros((1, 0, 3))
        self.copy_offsets = np.zeros((1, 3))
        if replicate_to is not None and replicate_to > self.base_count:
            self.copy_offsets = self._copy_grid(base, int(replicate_to), spacing_m)
        copies = len(self.copy_offsets)
        total = self.base_count * copies if replicate_to is None else int(replicate_to)
        tiled = (base[:, None, :, :] + self.copy_offsets[None, :, None, :]).reshape(len(base), -1, 3)
        self.keyframes = tiled[:, :total]
        self.drone_ids = np.arange(total, dtype=np.int64)

    def _copy_grid(self, base, total, spacing_m):
        # copies side by side with spacing_m between the outermost drones of neighbours (paper §5.5)
        extent = np.ptp(base.reshape(-1, 3), axis=0) + spacing_m
        count = int(math.ceil(total / self.base_count))
        cw = 1 if count <= 4 else max(1, int(round(count ** (1 / 3) / 1.5)))
        cu = int(math.ceil(math.sqrt(count / cw)))
        cv = int(math.ceil(count / (cu * cw)))
        grid = np.stack(np.meshgrid(np.arange(cu), np.arange(cv), np.arange(cw), indexing="ij"), -1).reshape(-1, 3)
        grid = grid[np.lexsort((np.abs(grid[:, 0] - (cu - 1) / 2), grid[:, 2], grid[:, 1]))][:count]
        offsets = (grid - (np.array([cu, cv, cw]) - 1) / 2) * extent
        return offsets

    @property
    def drone_count(self) -> int:
        return int(self.drone_ids.size)

    def local_positions(self, t_s: float) -> np.ndarray:
        """Planned positions in the local show frame [m], [drones, 3]."""
        seg = self.segment_s
        k = int(min(max(t_s, 0.0) // seg, len(self.formations) - 1))
        frac = (t_s - k * seg) / seg
        cur = self.keyframes[k]
        if k + 1 >= len(self.formations) or frac <= self.hold_fraction:
            return cur.copy()
        a = min(1.0, (frac - self.hold_fraction) / (1 - self.hold_fraction))
        a = a * a * (3 - 2 * a)  # smoothstep: drones start and stop gently
        return (1 - a) * cur + a * self.keyframes[k + 1]

    def positions(self, t_s: float) -> np.ndarray:
        """Planned world positions at time ``t_s`` [m], float64 [drones, 3]."""
        local = self.local_positions(float(t_s))
        ang = self.sway_rad * math.sin(2 * math.pi * float(t_s) / self.sway_period_s)
        c, s = math.cos(ang), math.sin(ang)
        u = c * local[:, 0] - s * local[:, 2]
        w = s * local[:, 0] + c * local[:, 2]
        return self.centre + u[:, None] * self.axes[0] + local[:, 1:2] * self.axes[1] + w[:, None] * self.axes[2]

    def velocities(self, t_s: float, *, h: float = 1e-3) -> np.ndarray:
        """Planned velocities [m/s], [drones, 3] (central difference)."""
        return (self.positions(t_s + h) - self.positions(t_s - h)) / (2 * h)

    def formation_at(self, t_s: float) -> str:
        k = int(min(max(t_s, 0.0) // self.segment_s, len(self.formations) - 1))
        return self.formations[k]
