"""Cell-list neighbour search and the half neighbour list with per-contact history.

The list holds each pair once (i < j) in compressed-row form, rows sorted by j, so a pair's slot is found
by binary search. Memory is O(N): the cells are not a dense grid but the particles sorted by the linear
key of their cell, so a sparse fractal aggregate costs no more than a dense one. A pair is listed while its
centre distance is below its own reach, max(soft cutoff, r_i + r_j) + skin, not the largest radii's.

The pair state byte lives in the pair's slot. History (tangential, rolling and torsional springs, 72 B)
exists only for the pairs that can touch before the next rebuild (NEAR, or TOUCHING): ``hslot[s]`` is the
pair's row of ``hist``, -1 for the others (at 10^5 log-normal primaries most listed pairs are vdW partners
that never touch). Both are carried over to the new list at every rebuild; a pair that left the list, or lost
its history row, had no contact, and a pair without contact holds zero springs, so nothing is lost.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from sootdem_cli.engine.jit import KERNEL

BONDED = np.uint8(1)
TOUCHING = np.uint8(2)
# The pair's surface gap was below the build's ``near_gap`` (the skin) at the last rebuild: only such pairs
# can touch before the next one, so a step that evaluates contacts alone skips the others unread.
NEAR = np.uint8(4)
# The pair's surface gap was below the build's ``split_gap`` (skin + run.soft_split) at the last rebuild: only
# such pairs can come within the split gap before the next one, where the near part of the soft forces acts
# at every step (multiple time stepping split by distance, forces.soft_split_weight).
SPLIT_NEAR = np.uint8(8)


# Most cells along one axis: keeps the linear cell key far from int64 overflow whatever the extent.
MAX_CELLS_PER_AXIS = 1 << 20


@njit(**KERNEL)
def _cell_setup(x, cell):
    n = x.shape[0]
    lo0 = x[0, 0]
    lo1 = x[0, 1]
    lo2 = x[0, 2]
    hi0 = lo0
    hi1 = lo1
    hi2 = lo2
    for i in range(n):
        lo0 = min(lo0, x[i, 0])
        lo1 = min(lo1, x[i, 1])
        lo2 = min(lo2, x[i, 2])
        hi0 = max(hi0, x[i, 0])
        hi1 = max(hi1, x[i, 1])
        hi2 = max(hi2, x[i, 2])
    extent = max(hi0 - lo0, hi1 - lo1, hi2 - lo2)
    if extent / cell > MAX_CELLS_PER_AXIS:
        # Larger cells stay correct (a cell is never smaller than the list radius), only slower.
        cell = extent / MAX_CELLS_PER_AXIS
    nx = int((hi0 - lo0) / cell) + 1
    ny = int((hi1 - lo1) / cell) + 1
    nz = int((hi2 - lo2) / cell) + 1
    return lo0, lo1, lo2, nx, ny, nz, cell


@njit(**KERNEL, inline="always")
def _cell_of(x, i, lo0, lo1, lo2, cell):
    return (int((x[i, 0] - lo0) / cell), int((x[i, 1] - lo1) / cell), int((x[i, 2] - lo2) / cell))


@njit(**KERNEL)
def _occupied_cells(sorted_keys):
    """The distinct keys of the occupied cells, ascending, and where each cell's particles start in the sorted
    order (one entry more: the end)."""
    n = sorted_keys.shape[0]
    m = 1
    for q in range(1, n):
        if sorted_keys[q] != sorted_keys[q - 1]:
            m += 1
    cell_keys = np.empty(m, np.int64)
    cell_start = np.empty(m + 1, np.int64)
    cell_keys[0] = sorted_keys[0]
    cell_start[0] = 0
    u = 0
    for q in range(1, n):
        if sorted_keys[q] != sorted_keys[q - 1]:
            u += 1
            cell_keys[u] = sorted_keys[q]
            cell_start[u] = q
    cell_start[m] = n
    return cell_keys, cell_start


@njit(**KERNEL, parallel=True)
def _scan(x, radius, soft_cut, skin, nx, ny, nz, cell_keys, cell_start, order, row_start, nbr, fill):
    """Count (fill=False) or store (fill=True) the neighbours j > i of every i closer than their reach,
    max(soft_cut, r_i + r_j) + skin (no cell holds a partner beyond the cell size).

    A cell at a time: the three neighbouring cells along z of each of the nine columns around it have
    consecutive keys, so they are one run of the sorted particles, found by two binary searches over the
    occupied cells and shared by every particle of the cell. (A search for each of the 27 cells and each particle
    took 2.6 s a pass at 10^6 primaries, 2026-12-25.) Race-free: a particle's row is written only by the thread
    that holds its cell."""
    n = x.shape[0]
    counts = np.zeros(n, np.int64)
    for u in prange(cell_keys.shape[0]):
        key = cell_keys[u]
        ck = key % nz
        cj = (key // nz) % ny
        ci = key // (nz * ny)
        first = cell_start[u]
        last = cell_start[u + 1]
        z_lo = max(ck - 1, 0)
        z_hi = min(ck + 1, nz - 1)
        for a in range(max(ci - 1, 0), min(ci + 2, nx)):
            for b in range(max(cj - 1, 0), min(cj + 2, ny)):
                column = (a * ny + b) * nz
                lo = cell_start[np.searchsorted(cell_keys, column + z_lo, side="left")]
                hi = cell_start[np.searchsorted(cell_keys, column + z_hi, side="right")]
                for qi in range(first, last):
                    i = order[qi]
                    ri = radius[i]
                    c = counts[i]
                    base = row_start[i] if fill else 0
                    for q in range(lo, hi):
                        j = order[q]
                        if j <= i:
                            continue
                        dx = x[i, 0] - x[j, 0]
                        dy = x[i, 1] - x[j, 1]
                        dz = x[i, 2] - x[j, 2]
                        reach = max(soft_cut, ri + radius[j]) + skin
                        if dx * dx + dy * dy + dz * dz < reach * reach:
                            if fill:
                                nbr[base + c] = j
                            c += 1
                    counts[i] = c
        if fill:
            for qi in range(first, last):
                i = order[qi]
                # Insertion sort: rows are short, and sorted rows make slot lookups a binary search.
                s0 = row_start[i]
                for t in range(s0 + 1, s0 + counts[i]):
                    val = nbr[t]
                    k = t - 1
                    while k >= s0 and nbr[k] > val:
                        nbr[k + 1] = nbr[k]
                        k -= 1
                    nbr[k + 1] = val
    return counts


@njit(**KERNEL, inline="always")
def find_slot(row_start, nbr, i, j):
    """Slot of pair (i, j), i < j, in the half list, or -1."""
    lo = row_start[i]
    hi = row_start[i + 1]
    while lo < hi:
        mid = (lo + hi) >> 1
        if nbr[mid] < j:
            lo = mid + 1
        else:
            hi = mid
    if lo < row_start[i + 1] and nbr[lo] == j:
        return lo
    return -1


@njit(**KERNEL, parallel=True)
def _carry_state(row_start, nbr, old_start, old_nbr, old_state, state, old_of):
    """Each new pair's slot in the old list (``old_of``, -1 if it is new) and its TOUCHING bit from there."""
    n = row_start.shape[0] - 1
    for i in prange(n):
        for s in range(row_start[i], row_start[i + 1]):
            o = find_slot(old_start, old_nbr, i, nbr[s])
            old_of[s] = o
            if o >= 0:
                state[s] = old_state[o] & TOUCHING


@njit(**KERNEL, parallel=True)
def _carry_history(old_of, old_hslot, old_hist, hslot, hist):
    for s in prange(hslot.shape[0]):
        h = hslot[s]
        o = old_of[s]
        if h >= 0 and o >= 0:
            oh = old_hslot[o]
            if oh >= 0:
                for m in range(3):
                    for c in range(3):
                        hist[h, m, c] = old_hist[oh, m, c]


@njit(**KERNEL)
def _history_slots(state, hslot):
    """A row of history for each pair that can touch before the next rebuild, in list order; returns how many."""
    k = 0
    for s in range(state.shape[0]):
        if (state[s] & (NEAR | TOUCHING)) != 0:
            hslot[s] = k
            k += 1
        else:
            hslot[s] = -1
    return k


# The work of a row of the list, in units of one listed pair (34 ns), for the split into chunks: a neck
# (45 ns), the primary's own share of a step (kicks, drift, effects on it alone: 23 ns) and, in chunk c > 0,
# the c buffers of lower chunks added into its forces (4 ns each). Measured one phase at a time on the
# 150-primary restructuring scene, one thread, 2026-12-25. A model, not a measurement of each scene: it
# keeps a split by pair count from loading one thread with most of the necks, or of the primaries where
# pairs are few. On that scene it moves the boundary by two rows, and the threads' measured balance scatters
# by more than that from one run to the next (docs/performance.md).
CHUNK_COST_NECK = 1.32
CHUNK_COST_PRIMARY = 0.69
CHUNK_COST_SUM = 0.13


@njit(**KERNEL)
def _in_first_primary_order(neck_ij):
    """Whether the necks are in the order of their first primary min(i, j) (as inserted; a relabelling of the
    primaries breaks it): then each chunk's necks are those of its rows (align_neck_chunks)."""
    prev = -1
    for k in range(neck_ij.shape[0]):
        first = min(neck_ij[k, 0], neck_ij[k, 1])
        if first < prev:
            return False
        prev = first
    return True


@njit(**KERNEL)
def _fill_chunks(cost, most, bounds):
    """Fill the chunks one after the other with rows while a chunk's work stays within ``most``; whether the
    last chunk's rows fit too. ``cost``: the rows' work summed from row 0 (without the sums of buffers)."""
    n = cost.shape[0] - 1
    n_chunks = bounds.shape[0] - 1
    lo = 0
    for c in range(n_chunks - 1):
        extra = CHUNK_COST_SUM * c
        a = lo
        b = n
        while a < b:
            m = (a + b + 1) // 2
            if cost[m] - cost[lo] + extra * (m - lo) <= most:
                a = m
            else:
                b = m - 1
        bounds[c + 1] = a
        lo = a
    return cost[n] - cost[lo] + CHUNK_COST_SUM * (n_chunks - 1) * (n - lo) <= most


@njit(**KERNEL)
def _chunks(row_start, neck_ij, neck_alive, n_chunks):
    """Row boundaries that give each chunk (the parallel kernels' work split) about the same work: its pairs,
    its necks, its primaries and its sums (CHUNK_COST_*). Necks count in the row of their first primary when
    they are in that order (align_neck_chunks then gives each chunk those of its rows); otherwise every chunk
    gets an equal share of them, which does not move the boundaries."""
    n = row_start.shape[0] - 1
    necks_here = np.zeros(n, np.int64)
    if _in_first_primary_order(neck_ij):
        for k in range(neck_ij.shape[0]):
            if neck_alive[k]:
                necks_here[min(neck_ij[k, 0], neck_ij[k, 1])] += 1
    cost = np.empty(n + 1)
    cost[0] = 0.0
    for i in range(n):
        cost[i + 1] = cost[i] + (row_start[i + 1] - row_start[i]) + CHUNK_COST_NECK * necks_here[i] + CHUNK_COST_PRIMARY
    bounds = np.empty(n_chunks + 1, np.int64)
    bounds[0] = 0
    bounds[n_chunks] = n
    if n_chunks == 1:
        return bounds
    # Bisection on the largest chunk's work: the least for which the rows fit into n_chunks chunks.
    least = cost[n] / n_chunks
    most = cost[n] + CHUNK_COST_SUM * (n_chunks - 1) * n
    for _ in range(64):
        middle = 0.5 * (least + most)
        if _fill_chunks(cost, middle, bounds):
            most = middle
        else:
            least = middle
    _fill_chunks(cost, most, bounds)
    return bounds


@njit(**KERNEL)
def _mark_near(x, radius, row_start, nbr, near_gap, split_gap, state):
    n = row_start.shape[0] - 1
    for i in range(n):
        for s in range(row_start[i], row_start[i + 1]):
            j = nbr[s]
            dx = x[i, 0] - x[j, 0]
            dy = x[i, 1] - x[j, 1]
            dz = x[i, 2] - x[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            rsum = radius[i] + radius[j]
            reach = rsum + near_gap
            if d2 < reach * reach:
                state[s] |= NEAR
            split_reach = rsum + split_gap
            if split_gap >= 0.0 and d2 < split_reach * split_reach:
                state[s] |= SPLIT_NEAR


@njit(**KERNEL)
def build(x, radius, radius_list, soft_cut, skin, near_gap, split_gap, old_start, old_nbr, old_hist, old_hslot,
          old_state, neck_ij, neck_alive, n_chunks):
    """A new half list of every pair closer than its reach max(soft_cut, r_i + r_j) + skin (centre distance;
    ``radius_list``, the largest reach, sizes the cells), state and history carried over; pairs whose
    surface gap is below ``near_gap`` are marked NEAR (and get a history row), below ``split_gap`` SPLIT_NEAR
    (inf marks every pair; a negative split_gap none).

    Returns (row_start, nbr, hist, hslot, state, chunk_rows).
    """
    n = x.shape[0]
    if n == 0:
        return (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros((0, 3, 3)), np.zeros(0, np.int32),
                np.zeros(0, np.uint8), np.zeros(n_chunks + 1, np.int64))
    lo0, lo1, lo2, nx, ny, nz, cell = _cell_setup(x, radius_list)
    keys = np.empty(n, np.int64)
    for i in range(n):
        ci, cj, ck = _cell_of(x, i, lo0, lo1, lo2, cell)
        keys[i] = (ci * ny + cj) * nz + ck
    order = np.argsort(keys)
    cell_keys, cell_start = _occupied_cells(keys[order])
    row_start = np.zeros(n + 1, np.int64)
    dummy = np.zeros(0, np.int64)
    counts = _scan(x, radius, soft_cut, skin, nx, ny, nz, cell_keys, cell_start, order, row_start, dummy, False)
    for i in range(n):
        row_start[i + 1] = row_start[i] + counts[i]
    n_pairs = row_start[n]
    nbr = np.empty(n_pairs, np.int64)
    _scan(x, radius, soft_cut, skin, nx, ny, nz, cell_keys, cell_start, order, row_start, nbr, True)
    state = np.zeros(n_pairs, np.uint8)
    carried = old_start.shape[0] == n + 1
    old_of = np.full(n_pairs if carried else 0, -1, np.int64)
    if carried:
        _carry_state(row_start, nbr, old_start, old_nbr, old_state, state, old_of)
    for k in range(neck_ij.shape[0]):
        if neck_alive[k]:
            s = find_slot(row_start, nbr, neck_ij[k, 0], neck_ij[k, 1])
            if s >= 0:
                state[s] |= BONDED
    _mark_near(x, radius, row_start, nbr, near_gap, split_gap, state)
    hslot = np.empty(n_pairs, np.int32)
    hist = np.zeros((_history_slots(state, hslot), 3, 3))
    if carried:
        _carry_history(old_of, old_hslot, old_hist, hslot, hist)
    return row_start, nbr, hist, hslot, state, _chunks(row_start, neck_ij, neck_alive, n_chunks)


@njit(**KERNEL)
def align_neck_chunks(neck_ij, chunk_rows, neck_chunks):
    """Each thread's range of necks (``neck_chunks``, written): where the necks are in the order of their first
    primary min(i, j), the necks whose first primary lies in the rows of chunk c (Pairs.chunk_rows), so that a
    chunk's necks, like its pairs (i < j), write only to rows from its first one on; returns 1. Otherwise
    (e.g. after engine/ordering.py relabelled the primaries) equal shares of the list; returns 0."""
    k_all = neck_ij.shape[0]
    n_chunks = chunk_rows.shape[0] - 1
    neck_chunks[0] = 0
    neck_chunks[n_chunks] = k_all
    if not _in_first_primary_order(neck_ij):
        for c in range(1, n_chunks):
            neck_chunks[c] = (k_all * c) // n_chunks
        return 0
    k = 0
    for c in range(1, n_chunks):
        while k < k_all and min(neck_ij[k, 0], neck_ij[k, 1]) < chunk_rows[c]:
            k += 1
        neck_chunks[c] = k
    return 1


def list_radius(pair_cutoff: float, max_radius: float, skin: float) -> float:
    """Largest centre distance of the list (its cell size): the largest interaction range plus the skin."""
    return max(pair_cutoff, 2.0 * max_radius) + skin


def empty_list(n: int, n_chunks: int):
    return (np.zeros(n + 1, np.int64), np.zeros(0, np.int64), np.zeros((0, 3, 3)), np.zeros(0, np.int32),
            np.zeros(0, np.uint8), np.zeros(n_chunks + 1, np.int64))

