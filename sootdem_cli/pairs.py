"""Pairs of points closer than a distance, and the connected components such pairs join, in plain numpy.

The set-up of every run needs a few pair searches (neck candidates, start overlaps, touching contacts, gap
reports) on at most a few thousand primaries. scipy's cKDTree answered them, but importing scipy.spatial
(and scipy.sparse for the components) took 0.25-0.5 s of every run's start on the project's 2-core machine,
more than the searches themselves. A cell grid with cells one cutoff wide finds the same pairs: a point's
partners lie in its own cell or one of the adjacent ones. It takes 0.3 ms for 150 primaries and 20 ms for
5,000, but 13 s for a million points where cKDTree takes 2 s (measured on that machine), so above
_TREE_ABOVE points the search is cKDTree's, imported then. Results come sorted (i, then j) either way, so
no caller depends on a search's internal order.
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["pairs_within", "pairs_within_gap", "connected_labels"]

# Cells per axis are capped so that the linear cell index fits an int64 however small the cutoff is
# against the extent of the points; a cell wider than the cutoff only adds candidates that the distance
# test then drops.
_MAX_CELLS_PER_AXIS = 1 << 20
# Points searched at once.
_BLOCK = 1 << 15
_TREE_ABOVE = 50_000


def pairs_within(x, cutoff: float) -> np.ndarray:
    """(K, 2) int64 array of every pair i < j with |x_i - x_j| <= ``cutoff``, sorted by i, then j.

    ``x`` is (N, d) with d = 1, 2 or 3. The same pairs as ``cKDTree(x).query_pairs(cutoff)``, the distance
    compared squared (the sum of the squared coordinate differences against cutoff ** 2).
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] not in (1, 2, 3):
        raise ValueError(f"points must be an (N, 1..3) array, got shape {x.shape}")
    n, dim = x.shape
    cutoff = float(cutoff)
    if n < 2 or not cutoff >= 0.0:
        return np.zeros((0, 2), dtype=np.int64)
    if n > _TREE_ABOVE:
        return _tree_pairs(x, cutoff)
    lo = x.min(axis=0)
    extent = float((x.max(axis=0) - lo).max())
    # Cells a little wider than the cutoff: two points at exactly the cutoff must not land two cells apart
    # through the rounding of (x - lo) / width.
    eps = np.finfo(np.float64).eps
    width = max(cutoff * (1.0 + 1e-6) + 64.0 * eps * float(np.abs(x).max()), extent / (_MAX_CELLS_PER_AXIS - 1),
                np.finfo(np.float64).tiny)
    # One empty layer of cells on every side, so that the neighbour offsets never wrap around an axis.
    cell = np.floor((x - lo) / width).astype(np.int64) + 1
    shape = cell.max(axis=0) + 2
    strides = np.ones(dim, dtype=np.int64)
    for k in range(dim - 2, -1, -1):
        strides[k] = strides[k + 1] * shape[k + 1]
    key = cell @ strides
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    offsets = np.array(list(itertools.product((-1, 0, 1), repeat=dim)), dtype=np.int64) @ strides
    # Every point against the points of its cell and the adjacent ones: (point, offset) rows, each the
    # index range [start, stop) of that neighbour cell in the sorted points; in blocks of points, so that
    # the candidate rows of a million points never all exist at once.
    found_i, found_j = [], []
    for lo_point in range(0, n, _BLOCK):
        block = np.arange(lo_point, min(lo_point + _BLOCK, n), dtype=np.int64)
        probe = (key[block, None] + offsets[None, :]).ravel()
        start = np.searchsorted(sorted_key, probe, side="left")
        count = np.searchsorted(sorted_key, probe, side="right") - start
        total = int(count.sum())
        row_i = np.repeat(np.repeat(block, len(offsets)), count)
        first = np.repeat(np.cumsum(count) - count, count)
        row_j = order[np.repeat(start, count) + (np.arange(total, dtype=np.int64) - first)]
        keep = row_i < row_j
        i, j = row_i[keep], row_j[keep]
        diff = x[i] - x[j]
        d2 = diff[:, 0] * diff[:, 0]
        for k in range(1, dim):
            d2 += diff[:, k] * diff[:, k]
        near = d2 <= cutoff * cutoff
        found_i.append(i[near])
        found_j.append(j[near])
    return _sorted(np.concatenate(found_i), np.concatenate(found_j))


def _sorted(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    pairs = np.empty((len(i), 2), dtype=np.int64)
    rank = np.lexsort((j, i))
    pairs[:, 0] = i[rank]
    pairs[:, 1] = j[rank]
    return pairs


def _tree_pairs(x: np.ndarray, cutoff: float) -> np.ndarray:
    """cKDTree's pairs (i < j), sorted by i, then j, as _sorted sorts them, by one key i n + j sorted in place:
    24 bytes a pair at most (cKDTree's array, its copy, _sorted's index and gathers held 64; this is the
    search of every dump's coordination and of the set-up's contacts at 10^5 primaries and more)."""
    from scipy.spatial import cKDTree

    n = len(x)
    found = cKDTree(x).query_pairs(cutoff, output_type="ndarray").reshape(-1, 2)
    key = found[:, 0].astype(np.int64)
    key *= n
    key += found[:, 1]
    del found
    key.sort()
    pairs = np.empty((len(key), 2), dtype=np.int64)
    np.floor_divide(key, n, out=pairs[:, 0])
    np.remainder(key, n, out=pairs[:, 1])
    return pairs


def pairs_within_gap(x, r, gap: float, return_gaps: bool = False):
    """Pairs (i < j) of spheres (centres ``x``, radii ``r``, an (N,) array) whose surface gap
    |x_i - x_j| - r_i - r_j is <= ``gap``, overlaps included, sorted by i, then j; with their gaps if
    ``return_gaps``. Every pair within the largest possible centre distance 2 max(r) + gap, filtered by the
    exact gap."""
    x = np.asarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    gap = float(gap)
    cutoff = 2.0 * float(r.max()) + gap if len(r) else 0.0
    if x.shape[0] < 2 or cutoff <= 0.0:
        pairs = np.empty((0, 2), dtype=np.int64)
        return (pairs, np.empty(0)) if return_gaps else pairs
    pairs = pairs_within(x, cutoff)
    # The candidates' gaps a block at a time: the (K, 3) gathers of all of them at once were most of a
    # search's memory at 10^5 primaries.
    gaps = np.empty(len(pairs))
    for lo in range(0, len(pairs), _BLOCK):
        i, j = pairs[lo:lo + _BLOCK, 0], pairs[lo:lo + _BLOCK, 1]
        gaps[lo:lo + _BLOCK] = np.linalg.norm(x[i] - x[j], axis=1) - r[i] - r[j]
    keep = gaps <= gap
    pairs = pairs[keep].reshape(-1, 2)
    return (pairs, gaps[keep]) if return_gaps else pairs


def connected_labels(n: int, pairs) -> tuple[int, np.ndarray]:
    """Components of the graph of ``n`` nodes joined by ``pairs``: (count, label of every node).

    Labels number the components by their smallest node (the component of node 0 is 0, the next smallest
    node not in it starts component 1, ...), as ``scipy.sparse.csgraph.connected_components`` numbers them
    on an undirected graph.
    """
    n = int(n)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    root = np.arange(n, dtype=np.int64)
    if len(pairs):
        a, b = pairs[:, 0], pairs[:, 1]
        # Shiloach-Vishkin: the root of every tree takes the smallest root across its edges, then every node
        # jumps to its root; each round merges every tree with a neighbour, so the rounds are O(log n)
        # (spreading labels node by node took 93 s on a chain of 10^5 primaries in random order, this 0.06 s).
        # Parents only ever point to smaller nodes, so each component ends at its smallest node.
        while True:
            ra, rb = root[a], root[b]
            differ = ra != rb
            if not differ.any():
                break
            np.minimum.at(root, np.maximum(ra, rb)[differ], np.minimum(ra, rb)[differ])
            while True:
                jumped = root[root]
                if np.array_equal(jumped, root):
                    break
                root = jumped
    _, labels = np.unique(root, return_inverse=True)
    return int(labels.max()) + 1 if n else 0, labels.astype(np.int64).reshape(n)
