"""Optimal assignment on a sparse gated cost graph, solved per connected component.

A drone show gives thousands of tracks but each detection gates with one or two of them, so the
gated bipartite graph falls apart into tiny components. Stars (one track or one detection) are
solved in bulk with NumPy; only components with several tracks *and* several detections go to
scipy's linear_sum_assignment, each on its own small dense matrix.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

__all__ = ["assign_components", "assign_dense"]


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

    # The rest: one dense solve per component, edges grouped by a sort.
    hard = np.flatnonzero(~star & ~square)
    if len(hard):
        hard = hard[np.argsort(comp[hard], kind="stable")]
        bounds = np.flatnonzero(np.r_[True, comp[hard][1:] != comp[hard][:-1], True])
        for start, stop in zip(bounds[:-1], bounds[1:]):
            edges = hard[start:stop]
            r, c = assign_dense(rows[edges], cols[edges], cost[edges], threshold=threshold)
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


def assign_dense(rows: np.ndarray, cols: np.ndarray, cost: np.ndarray, *, threshold: float | None = None):
    """linear_sum_assignment on the dense matrix of the given edges.

    Non-edges are prohibited (max cardinality first) or, with ``threshold``, cost 0 against
    ``cost - threshold`` < 0 for edges (max weight). Returns (matched_rows, matched_cols) in the
    caller's indices, edges only.
    """
    unique_rows, r = _compact(rows)
    unique_cols, c = _compact(cols)
    # A non-edge must cost more than any full matching of real edges, so the solver first
    # maximises the number of gated pairs and only then their cost.
    spread = float(cost.max() - min(cost.min(), 0.0)) + 1.0
    big = spread * (min(len(unique_rows), len(unique_cols)) + 1)
    matrix = np.full((len(unique_rows), len(unique_cols)), big if threshold is None else 0.0)
    edge = np.zeros(matrix.shape, dtype=bool)
    matrix[r, c] = cost if threshold is None else cost - threshold
    edge[r, c] = True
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
