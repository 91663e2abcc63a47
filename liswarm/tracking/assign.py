"""Optimal assignment on a sparse gated cost graph, solved per connected component.

A drone show gives thousands of tracks but each detection gates with one or two of them, so the
gated bipartite graph falls apart into tiny components. Stars (one track or one detection) are
solved in bulk with NumPy, and so are the other small components (up to `ENUMERATE_MAX` tracks
and detections): every matching of each is scored at once, shape by shape. Only larger
components, and small ones whose best matching is tied to rounding, go to scipy's
linear_sum_assignment, each on its own small dense matrix.
"""

from __future__ import annotations

from functools import lru_cache
from math import comb, factorial

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

__all__ = ["ENUMERATE_MAX", "assign_components", "assign_dense"]

ENUMERATE_MAX = 5  # components with at most this many rows and columns are solved in bulk …
_MATCHINGS_MAX = 256  # … when they have at most this many matchings (past it a solver call is cheaper)
_TIE = 1e-9  # relative margin by which the best matching must win, else the solver decides


def assign_components(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray, row_count: int, col_count: int,
                      *, threshold: float | None = None):
    """Optimal matching of a sparse bipartite graph, component by component.

    Without ``threshold``: min-cost maximum matching: within each component as many rows as
    possible are paired (only given edges count), then the summed cost is minimised, as
    linear_sum_assignment on the component's matrix does with non-edges set to a prohibitive cost.
    With ``threshold``: max-weight matching with edge weights ``threshold - cost`` (an unpaired row
    or column costs ``threshold`` / 2): a pair is only made when it beats leaving both ends
    alone, so a coasting track cannot push a chain of neighbours one detection along.

    Args:
        rows: row (track) index per edge, shape [E].
        cols: column (detection) index per edge, shape [E].
        cost: edge cost, shape [E] (finite).
        row_count: number of rows (tracks).
        col_count: number of columns (detections).
        threshold: cost of leaving a row and a column unpaired (see above); edges costing as
            much or more are never used.

    Returns:
        (matched_rows, matched_cols): index arrays of equal length, sorted by row.
    """
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    cost = np.asarray(cost, dtype=np.float64)
    if threshold is not None:
        keep = cost < threshold
        rows, cols, cost = rows[keep], cols[keep], cost[keep]
    if len(rows) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    nodes = row_count + col_count
    graph = coo_matrix((np.ones(len(rows)), (rows, cols + row_count)), shape=(nodes, nodes))
    _, label = connected_components(graph, directed=False)
    comp = label[rows]
    comp_rows = np.bincount(label[:row_count], minlength=label.max() + 1)
    comp_cols = np.bincount(label[row_count:], minlength=label.max() + 1)
    star = (comp_rows[comp] == 1) | (comp_cols[comp] == 1)

    # Stars: the single track takes its cheapest detection (or the single detection its cheapest
    # track): one edge per component, chosen by a sort instead of a solver call.
    star_edges = np.flatnonzero(star)
    order = star_edges[np.lexsort((cost[star_edges], comp[star_edges]))]
    first = order[np.r_[True, comp[order][1:] != comp[order][:-1]]] if len(order) else order
    out_rows = [rows[first]]
    out_cols = [cols[first]]

    # 2 tracks × 2 detections (two neighbours whose gates overlap): both matchings compared in bulk
    square = ~star & (comp_rows[comp] == 2) & (comp_cols[comp] == 2)
    r2, c2 = _assign_two_by_two(rows[square], cols[square], cost[square], comp[square], threshold)
    out_rows.append(r2)
    out_cols.append(c2)

    # Small components: every matching scored at once, shape by shape
    e = ENUMERATE_MAX + 1
    small = ~star & ~square & _ENUMERABLE[np.minimum(comp_rows[comp], e - 1), np.minimum(comp_cols[comp], e - 1)]
    small &= (comp_rows[comp] < e) & (comp_cols[comp] < e)
    rs, cs, undecided = _assign_small(rows[small], cols[small], cost[small], comp[small], comp_rows, comp_cols,
                                      threshold)
    out_rows.append(rs)
    out_cols.append(cs)

    # The rest (and near-ties of the small ones): one dense solve per component, grouped by a sort.
    hard = np.flatnonzero((~star & ~square & ~small) | np.isin(comp, undecided))
    if len(hard):
        r, c = _assign_each(rows[hard], cols[hard], cost[hard], comp[hard], threshold)
        out_rows.append(r)
        out_cols.append(c)
    matched_rows = np.concatenate(out_rows)
    matched_cols = np.concatenate(out_cols)
    order = np.argsort(matched_rows, kind="stable")
    return matched_rows[order], matched_cols[order]


def _assign_two_by_two(rows, cols, cost, comp, threshold=None):
    """Components of exactly two rows and two columns: the better of the two full matchings.

    (With a threshold, every kept edge has positive weight, so a full matching of the two
    diagonals always beats any single edge of it: comparing the two diagonals is enough.)
    """
    if len(rows) == 0:
        return rows, cols
    groups, g = np.unique(comp, return_inverse=True)
    count = len(groups)
    r_lo = np.full(count, np.iinfo(np.int64).max)
    c_lo = np.full(count, np.iinfo(np.int64).max)
    np.minimum.at(r_lo, g, rows)
    np.minimum.at(c_lo, g, cols)
    lr = (rows != r_lo[g]).astype(np.int64)  # local row 0/1
    lc = (cols != c_lo[g]).astype(np.int64)
    table = np.full((count, 2, 2), np.inf)
    table[g, lr, lc] = cost
    has = np.isfinite(table)
    val = np.where(has, table, 0.0)
    card_a = has[:, 0, 0].astype(int) + has[:, 1, 1]  # matching {(0,0), (1,1)}
    card_b = has[:, 0, 1].astype(int) + has[:, 1, 0]  # matching {(0,1), (1,0)}
    sum_a = val[:, 0, 0] + val[:, 1, 1]
    sum_b = val[:, 0, 1] + val[:, 1, 0]
    if threshold is None:
        pick_a = (card_a > card_b) | ((card_a == card_b) & (sum_a <= sum_b))
    else:  # max weight: sum of (threshold - cost) over the present edges
        pick_a = threshold * card_a - sum_a >= threshold * card_b - sum_b
    # an edge is chosen when it lies on the picked matching's diagonal
    chosen = np.where(pick_a[g], lr == lc, lr != lc)
    return rows[chosen], cols[chosen]


_ENUMERABLE = np.array([[sum(comb(r, k) * comb(c, k) * factorial(k) for k in range(min(r, c) + 1)) <= _MATCHINGS_MAX
                         for c in range(ENUMERATE_MAX + 1)] for r in range(ENUMERATE_MAX + 1)])


@lru_cache(maxsize=None)
def _matchings(row_count: int, col_count: int) -> np.ndarray:
    """Every matching of ``row_count`` rows into ``col_count`` columns: [M, row_count], the
    column of each row or ``col_count`` for none."""
    out = []

    def extend(row, used, chosen):
        if row == row_count:
            out.append(list(chosen))
            return
        for col in range(col_count + 1):
            if col == col_count or not used >> col & 1:
                chosen.append(col)
                extend(row + 1, used | (1 << col if col < col_count else 0), chosen)
                chosen.pop()

    extend(0, 0, [])
    return np.array(out, np.int64)


def _local_index(comp, node, node_count):
    """Rank of each edge's node among its component's nodes, and the nodes by (component, rank)."""
    key = comp * node_count + node
    nodes, inverse = np.unique(key, return_inverse=True)
    first = np.r_[0, np.flatnonzero(np.diff(nodes // node_count)) + 1]
    rank = np.arange(len(nodes)) - np.repeat(first, np.diff(np.r_[first, len(nodes)]))
    return rank[inverse], nodes % node_count, nodes // node_count, rank


def _assign_small(rows, cols, cost, comp, comp_rows, comp_cols, threshold=None):
    """Components of at most `ENUMERATE_MAX` rows and columns (`_ENUMERABLE`): the optimum over all their matchings
    (the same objective as `assign_dense`), computed for all components of one shape at once.

    Returns (matched_rows, matched_cols, undecided components): a component whose best matching
    beats the next by less than a relative `_TIE` is left to the solver, so the choice is the
    solver's wherever rounding could decide it.
    """
    empty = np.zeros(0, np.int64)
    if len(rows) == 0:
        return empty, empty, empty
    row_count, col_count = int(rows.max()) + 1, int(cols.max()) + 1
    lr, row_of, row_comp, row_rank = _local_index(comp, rows, row_count)
    lc, col_of, col_comp, col_rank = _local_index(comp, cols, col_count)
    out_rows, out_cols, undecided = [], [], []
    shape = comp_rows[comp] * (ENUMERATE_MAX + 1) + comp_cols[comp]
    for key in np.unique(shape):
        r, c = divmod(int(key), ENUMERATE_MAX + 1)
        sel = shape == key
        groups, g = np.unique(comp[sel], return_inverse=True)
        matchings = _matchings(r, c)  # [M, r]
        # weight of each row's choice: -inf (threshold) or +inf (none) off the edges, 0 unmatched
        table = np.full((len(groups), r, c + 1), np.inf if threshold is None else -np.inf)
        table[:, :, c] = 0.0
        table[g, lr[sel], lc[sel]] = cost[sel] if threshold is None else threshold - cost[sel]
        total = table[:, np.arange(r)[None, :], matchings].sum(axis=2)  # [G, M]
        if threshold is None:  # most pairs first, then the least cost
            pairs = (matchings < c).sum(axis=1)
            valid = np.isfinite(total)
            most = np.where(valid, pairs[None, :], -1).max(axis=1)
            score = np.where(valid & (pairs[None, :] == most[:, None]), -total, -np.inf)
        else:  # the most weight
            score = total
        best = np.argmax(score, axis=1)
        top = score[np.arange(len(groups)), best]
        margin = _TIE * (1.0 + np.abs(top))
        close = (score >= (top - margin)[:, None]).sum(axis=1) > 1
        undecided.append(groups[close])
        keep = ~close
        chosen = matchings[best[keep]]  # [G', r]
        gi, ri = np.nonzero(chosen < c)
        comp_g = groups[keep][gi]
        out_rows.append(row_of[np.searchsorted(row_comp * (ENUMERATE_MAX + 1) + row_rank,
                                               comp_g * (ENUMERATE_MAX + 1) + ri)])
        out_cols.append(col_of[np.searchsorted(col_comp * (ENUMERATE_MAX + 1) + col_rank,
                                               comp_g * (ENUMERATE_MAX + 1) + chosen[gi, ri])])
    return np.concatenate(out_rows), np.concatenate(out_cols), np.concatenate(undecided)


def _assign_each(rows, cols, cost, comp, threshold=None):
    """`assign_dense` on each component, its local indices found for all components at once."""
    order = np.argsort(comp, kind="stable")
    rows, cols, cost, comp = rows[order], cols[order], cost[order], comp[order]
    lr, row_of, row_comp, _ = _local_index(comp, rows, int(rows.max()) + 1)
    lc, col_of, col_comp, _ = _local_index(comp, cols, int(cols.max()) + 1)
    bounds = np.flatnonzero(np.r_[True, comp[1:] != comp[:-1], True])
    comps = comp[bounds[:-1]]
    row_lo, row_hi = np.searchsorted(row_comp, comps), np.searchsorted(row_comp, comps, side="right")
    col_lo, col_hi = np.searchsorted(col_comp, comps), np.searchsorted(col_comp, comps, side="right")
    out_rows, out_cols = [], []
    for i in range(len(comps)):
        e = slice(bounds[i], bounds[i + 1])
        matrix, edge = _dense_matrix(lr[e], lc[e], cost[e], row_hi[i] - row_lo[i], col_hi[i] - col_lo[i], threshold)
        sol_r, sol_c = linear_sum_assignment(matrix)
        keep = edge[sol_r, sol_c]
        out_rows.append(row_of[row_lo[i] + sol_r[keep]])
        out_cols.append(col_of[col_lo[i] + sol_c[keep]])
    return np.concatenate(out_rows), np.concatenate(out_cols)


def _dense_matrix(r, c, cost, row_count, col_count, threshold=None):
    """The cost matrix `assign_dense` solves (local indices r, c) and its edge mask."""
    if threshold is None:
        # A non-edge must cost more than any full matching of real edges, so the solver first
        # maximises the number of gated pairs and only then their cost.
        spread = float(cost.max() - min(cost.min(), 0.0)) + 1.0
        matrix = np.full((row_count, col_count), spread * (min(row_count, col_count) + 1))
        matrix[r, c] = cost
    else:
        matrix = np.zeros((row_count, col_count))
        matrix[r, c] = cost - threshold
    edge = np.zeros(matrix.shape, dtype=bool)
    edge[r, c] = True
    return matrix, edge


def assign_dense(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray, *, threshold: float | None = None):
    """linear_sum_assignment on the dense matrix of the given edges.

    Non-edges are prohibited (max cardinality first) or, with ``threshold``, cost 0 against
    ``cost - threshold`` < 0 for edges (max weight). Returns (matched_rows, matched_cols) in the
    caller's indices, edges only.
    """
    unique_rows, r = _compact(rows)
    unique_cols, c = _compact(cols)
    matrix, edge = _dense_matrix(r, c, cost, len(unique_rows), len(unique_cols), threshold)
    sol_r, sol_c = linear_sum_assignment(matrix)
    keep = edge[sol_r, sol_c]
    return unique_rows[sol_r[keep]], unique_cols[sol_c[keep]]


def _compact(values: np.ndarray):
    """(sorted unique values, index of each value among them): np.unique without its overhead."""
    order = np.argsort(values, kind="stable")
    sorted_values = values[order]
    new = np.r_[True, sorted_values[1:] != sorted_values[:-1]]
    inverse = np.empty(len(values), np.int64)
    inverse[order] = np.cumsum(new) - 1
    return sorted_values[new], inverse
