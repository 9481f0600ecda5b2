"""Primaries in cache order: the engine may hold its primaries in another order than the scene's.

A force evaluation reads, for every pair of the neighbour list, both primaries' positions, velocities and
radii, and adds to both forces. Where the two sit far apart in memory each such access is a cache miss;
at 10^5-10^6 primaries (0.1-1 GB of state) a scene in a random order steps 2-4x slower than in a local one
(benchmarks/ordering.py). The reverse Cuthill-McKee order of the neighbour list's graph puts the partners of
a primary a few slots away (mean |i - j| of 13-18 on generated aggregates, against 1198 for the Morton curve of
the cells at 10^6, which jumps between octants); on aggregates that are already in a local order, as generated
ones are, neither steps faster than their own order (docs/performance.md).

The order is a relabelling of every per-primary array and of every primary index the engine holds: the
half neighbour list with its contact history (a pair whose two primaries swap roles, i < j, has its
sliding and torsion springs reversed, see ``swap_springs``), the necks (same rule), the rigid bodies'
per-primary history, and the parameter slots that name a primary (each effect's ``PRIMARY_INDEX``).
Simulation undoes it for everything the user sees.
"""

from __future__ import annotations

import numpy as np

from sootdem_cli.engine.effects import EFFECTS
from sootdem_cli.engine.neighbors import _chunks, align_neck_chunks
from sootdem_cli.engine.records import Pairs, Params, Particles


def graph_order(pairs) -> np.ndarray:
    """The primaries in reverse Cuthill-McKee order of the neighbour list's graph (scipy): breadth-first
    from a peripheral primary, so that the two primaries of a pair sit close in memory (the bandwidth
    max |i - j| of the pair matrix is kept small). ``order[k]`` is the primary that goes to place k."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    n = len(pairs.row_start) - 1
    rows = np.repeat(np.arange(n, dtype=np.int32), np.diff(pairs.row_start))
    cols = pairs.nbr.astype(np.int32)
    both_rows = np.concatenate([rows, cols])
    both_cols = np.concatenate([cols, rows])
    del rows, cols
    graph = csr_matrix((np.ones(len(both_rows), np.int8), (both_rows, both_cols)), shape=(n, n))
    return reverse_cuthill_mckee(graph, symmetric_mode=True).astype(np.int64)


def swap_springs(hist: np.ndarray, swap: np.ndarray) -> None:
    """The springs of the pairs (or necks) whose first and second primary trade places, as the other primary
    sees them. Swapping i and j reverses the normal n = (x_i - x_j)/d and the relative sliding velocity and
    relative spin along n (kernels/pair.py relative_velocities), so the sliding (0) and torsion (2) springs
    change sign; the rolling velocity -a (n x w_i - n x w_j) is the same either way (1 is kept)."""
    hist[swap, 0, :] *= -1.0
    hist[swap, 2, :] *= -1.0


def relabel(state, order: np.ndarray) -> np.ndarray:
    """Put primary ``order[k]`` of ``state`` at place k, in place, for every array and index of the state.
    Returns, per neck, whether its two primaries traded places (the caller keeps track of that to give
    the user the neck's own orientation back)."""
    n = len(order)
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n)
    state.particles = Particles(*[a[order] for a in state.particles])

    # The old arrays go as soon as the new ones exist (at 10^6 primaries the list is most of the state).
    pr = state.pairs
    state.pairs = None
    n_chunks = len(pr.chunk_rows) - 1
    rows = np.repeat(np.arange(n), np.diff(pr.row_start))
    a = rank[rows]
    b = rank[pr.nbr]
    del rows
    swap = a > b
    lo = np.where(swap, b, a)
    hi = np.where(swap, a, b)
    del a, b
    by_pair = np.argsort(lo * n + hi, kind="stable")
    row_start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(lo, minlength=n), out=row_start[1:])
    nbr = hi[by_pair]
    del lo, hi
    pstate = pr.pstate[by_pair]
    hslot = pr.hslot[by_pair]
    # The history rows stay where they are (each pair keeps its row); the pairs whose primaries traded
    # places see their springs from the other side.
    hist = pr.hist.copy()
    swapped = hslot[swap[by_pair]]
    swap_springs(hist, swapped[swapped >= 0])
    pr = None
    del swap, by_pair, swapped
    nk = state.necks
    ij = rank[nk.ij] if len(nk.ij) else nk.ij.copy()
    # A neck keeps the sense of its pair (first < second, or not): the list and the breaking find its pair
    # slot by it.
    neck_swap = (ij[:, 0] < ij[:, 1]) != (nk.ij[:, 0] < nk.ij[:, 1])
    ij[neck_swap] = ij[neck_swap][:, ::-1]
    state.pairs = Pairs(row_start=row_start, nbr=nbr, hist=hist, hslot=hslot, pstate=pstate,
                        chunk_rows=_chunks(row_start, ij, nk.alive, n_chunks))

    hist = nk.hist.copy()
    swap_springs(hist, neck_swap)
    state.necks = nk._replace(ij=ij, hist=hist)
    state.scratch.aligned[0] = align_neck_chunks(ij, state.pairs.chunk_rows, state.necks.chunks)

    # Indexing the second axis gives arrays numpy need not lay out in C order; the compiled kernels are
    # specialised for C order (any other layout would compile the engine a second time, and slower).
    bd = state.bodies
    if bd.hist.shape[1] == n:
        state.bodies = bd._replace(hist=np.ascontiguousarray(bd.hist[:, order]),
                                   touch=np.ascontiguousarray(bd.touch[:, order]))

    P = state.params.P.copy()
    IP = state.params.IP.copy()
    vectors = {"P": P, "IP": IP}
    for effect in EFFECTS:
        for vector, slot in getattr(effect, "PRIMARY_INDEX", ()):
            old = int(vectors[vector][slot])
            if 0 <= old < n:
                vectors[vector][slot] = rank[old]
    state.params = Params(P=P, IP=IP)

    sc = state.scratch
    if sc.fbuf.shape[1] == n:
        # The force buffers carry nothing from one evaluation to the next (each clears the rows it sums), so they
        # are new zeros rather than permuted: a permuted copy would make chunk 0's buffer resident, which the
        # forces never touch (forces.pair_phase writes chunk 0's part into f, fs and tq). np.zeros, not
        # np.zeros_like: zeros_like fills its array and so maps every page (+458 MiB for 480 MB, measured).
        state.scratch = sc._replace(**{name: np.zeros(getattr(sc, name).shape) for name in ("fbuf", "tqbuf", "fsbuf")})
    return neck_swap


def pair_spread(pairs, order: np.ndarray | None = None) -> float:
    """Mean |i - j| of the list's pairs: how far apart in memory the two primaries of a pair are (with the
    primaries put in ``order``, if given)."""
    n = len(pairs.row_start) - 1
    if len(pairs.nbr) == 0:
        return 0.0
    rows = np.repeat(np.arange(n), np.diff(pairs.row_start))
    cols = pairs.nbr
    if order is not None:
        rank = np.empty(n, np.int64)
        rank[order] = np.arange(n)
        rows, cols = rank[rows], rank[cols]
    return float(np.abs(cols - rows).mean())
