"""Neighbour search: pairs of disks that overlap (the paper's Remark 1), in O(N log N)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

# Below this many robots a dense distance matrix is cheaper than building a k-d tree.
_DENSE_MAX = 48


def pairs_within(xy: np.ndarray, reach: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), i < j, with ‖xy_i − xy_j‖ < reach_i + reach_j.

    xy: (N, 2) or (N, 3) positions; reach: (N,) non-negative radii. Returns two int arrays.
    """
    n = len(xy)
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    if n <= _DENSE_MAX:
        i, j = np.triu_indices(n, k=1)
    else:
        pairs = cKDTree(xy).query_pairs(2.0 * float(reach.max()), output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
    d2 = np.sum((xy[i] - xy[j]) ** 2, axis=1)
    keep = d2 < (reach[i] + reach[j]) ** 2
    return i[keep], j[keep]


def padded_table(n: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Symmetric neighbour table (n, K) from pairs, padded with -1; K is the largest degree."""
    rows = np.concatenate([i, j])
    cols = np.concatenate([j, i])
    degree = np.bincount(rows, minlength=n)
    k = int(degree.max()) if n and len(rows) else 0
    table = np.full((n, k), -1, dtype=np.intp)
    if len(rows):
        order = np.argsort(rows, kind="stable")
        rows, cols = rows[order], cols[order]
        start = np.concatenate([[0], np.cumsum(degree)[:-1]])
        table[rows, np.arange(len(rows)) - start[rows]] = cols
    return table
