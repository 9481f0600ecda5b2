"""Neck placement between primaries: candidates, cycle prevention, gap removal, breaking, strengths.

Everything here is a pure function of arrays in SI units: positions ``x`` (N, 3) in m and radii ``r`` (N,)
in m. Neck lists are (K, 2) int64 arrays of pairs ``i < j`` in row-major (lexicographic) order, the order
the reference keeps its bonded pairs and its per-neck strengths in (model.md §5.2, §6.2-6.4).

Neighbour search is ``sootdem_cli.pairs.pairs_within_gap`` (a cell grid, cKDTree above 50,000 primaries); the two
inherently sequential loops (union-find over the candidates in row-major order, and the Gauss-Seidel
gap-removal sweeps) are numba kernels. Both scale to N = 1e6 in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from sootdem_cli.errors import DeckError
from sootdem_cli.pairs import pairs_within_gap

__all__ = [
    "NeckPlacement",
    "candidate_pairs",
    "insert_necks",
    "remove_gaps",
    "keep_fraction",
    "break_n",
    "neck_strengths",
]


# --------------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------------

def _as_xr(x, r) -> tuple[np.ndarray, np.ndarray]:
    x = np.ascontiguousarray(x, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {x.shape}")
    # a scalar radius is the reference's monodisperse r_part
    r = np.full(x.shape[0], float(r)) if r.ndim == 0 else np.ascontiguousarray(r)
    if r.shape != (x.shape[0],):
        raise ValueError(f"radii must have shape ({x.shape[0]},), got {r.shape}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(r))):
        raise DeckError("positions and radii must be finite", key="aggregate.path",
                        fix="check the aggregate file for NaN or infinite values")
    if r.size and np.min(r) <= 0.0:
        raise DeckError("every radius must be positive", key="material.r_part",
                        fix="give r_part > 0 (or positive radii in the aggregate file)")
    return x, r


def _check_d_crit(d_crit) -> float:
    d = float(d_crit)
    if not math.isfinite(d) or d < 0.0:
        raise DeckError(f"d_crit must be a finite length >= 0 m, got {d_crit!r}", key="neck.d_crit",
                        fix="use the reference value d_crit = 1e-9")
    return d


def _as_necks(necks) -> np.ndarray:
    a = np.asarray(necks, dtype=np.int64)
    if a.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"necks must have shape (K, 2), got {a.shape}")
    return a


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise TypeError("rng must be a numpy Generator (np.random.default_rng(run.rng_seed)) or an int seed")


# --------------------------------------------------------------------------------------------------
# candidates
# --------------------------------------------------------------------------------------------------

def candidate_pairs(x, r, d_crit) -> np.ndarray:
    """Pairs that get a neck at construction: i < j with |gap| < d_crit, gap = |x_i - x_j| - (r_i + r_j).

    The test is the reference's (model.md §5.2): strict inequality on the *absolute* gap, so a pair
    overlapping by more than d_crit is not a candidate. Rows are sorted lexicographically (i, then j),
    the reference's loop order, which cycle prevention depends on.
    """
    x, r = _as_xr(x, r)
    d_crit = _check_d_crit(d_crit)
    pairs, gap = pairs_within_gap(x, r, d_crit, return_gaps=True)
    pairs = pairs[np.abs(gap) < d_crit]
    return pairs  # in row-major order, as pairs_within_gap returns them


# --------------------------------------------------------------------------------------------------
# cycle prevention
# --------------------------------------------------------------------------------------------------

@njit(cache=True)
def _find(parent, a):
    root = a
    while parent[root] != root:
        root = parent[root]
    # second pass: point the whole path at the root so later finds are O(1)
    while parent[a] != root:
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@njit(cache=True)
def _greedy_forest(n, pairs, prevent):
    """Kruskal in the given order: keep[k] is False for a pair that would close a cycle (if prevent)."""
    parent = np.arange(n)
    rank = np.zeros(n, dtype=np.int64)
    k_tot = pairs.shape[0]
    keep = np.ones(k_tot, dtype=np.bool_)
    n_comp = n
    for k in range(k_tot):
        a = _find(parent, pairs[k, 0])
        b = _find(parent, pairs[k, 1])
        if a == b:
            if prevent:
                keep[k] = False
            continue
        if rank[a] < rank[b]:
            a, b = b, a
        parent[b] = a
        if rank[a] == rank[b]:
            rank[a] += 1
        n_comp -= 1
    return keep, n_comp


@dataclass(frozen=True)
class NeckPlacement:
    """Result of :func:`insert_necks`.

    necks: (K, 2) int64, i < j, row-major order.
    n_candidates: pairs that passed the |gap| < d_crit test.
    n_cycles_prevented: candidates skipped because they would close a cycle (0 with cycles="allow").
    n_components: connected components of the candidate graph, isolated particles included, so that
        with cycles="prevent" len(necks) == N - n_components.
    cycles: the rule used ("prevent" or "allow").
    """

    necks: np.ndarray
    n_candidates: int
    n_cycles_prevented: int
    n_components: int
    cycles: str

    @property
    def n_necks(self) -> int:
        return int(self.necks.shape[0])


def insert_necks(x, r, d_crit, cycles: str = "prevent") -> NeckPlacement:
    """Necks at construction from the initial positions.

    cycles="prevent" is the current reference (libgran cc8d543): candidates are visited in row-major order
    and a pair whose particles are already connected through earlier necks is skipped. The reference
    tracks connectivity with a quick-find array; a union-find (path compression, union by rank) answers
    the same "already connected?" question for every pair in the same order, so the kept set is identical
    and it is a spanning forest of the candidate graph: #necks = N - #components.

    cycles="allow" necks every candidate, loops included: the paper-era libgran 2a5c19f behaviour.
    """
    if cycles not in ("prevent", "allow"):
        raise DeckError(f"cycles must be 'prevent' or 'allow', got {cycles!r}", key="neck.cycles",
                        fix='use cycles = "prevent" (current reference) or "allow" (paper era)')
    x, r = _as_xr(x, r)
    cand = candidate_pairs(x, r, d_crit)
    n = x.shape[0]
    keep, n_comp = _greedy_forest(n, cand, cycles == "prevent")
    necks = np.ascontiguousarray(cand[keep])
    return NeckPlacement(necks=necks, n_candidates=int(cand.shape[0]),
                         n_cycles_prevented=int(cand.shape[0] - necks.shape[0]),
                         n_components=int(n_comp), cycles=cycles)


# --------------------------------------------------------------------------------------------------
# paper-era gap removal
# --------------------------------------------------------------------------------------------------

@njit(cache=True)
def _max_rel_gap(x, r, pairs):
    worst = 0.0
    for k in range(pairs.shape[0]):
        i = pairs[k, 0]
        j = pairs[k, 1]
        d = math.sqrt((x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2 + (x[i, 2] - x[j, 2]) ** 2)
        g = abs(d - r[i] - r[j]) / min(r[i], r[j])
        if g > worst:
            worst = g
    return worst


@njit(cache=True)
def _gauss_seidel(x, r, pairs, n_iter, rel_tol):
    """Sequential projection sweeps in place; returns (sweeps done, final max |gap| / min(r_i, r_j))."""
    done = 0
    resid = _max_rel_gap(x, r, pairs)
    while done < n_iter and resid >= rel_tol:
        for k in range(pairs.shape[0]):
            i = pairs[k, 0]
            j = pairs[k, 1]
            dx = x[j, 0] - x[i, 0]
            dy = x[j, 1] - x[i, 1]
            dz = x[j, 2] - x[i, 2]
            d = math.sqrt(dx * dx + dy * dy + dz * dz)
            if d == 0.0:
                continue  # coincident centres have no line of centres to move along
            s = 0.5 * (d - r[i] - r[j]) / d
            x[i, 0] += s * dx
            x[i, 1] += s * dy
            x[i, 2] += s * dz
            x[j, 0] -= s * dx
            x[j, 1] -= s * dy
            x[j, 2] -= s * dz
        done += 1
        resid = _max_rel_gap(x, r, pairs)
    return done, resid


def _max_overlap_all(x: np.ndarray, r: np.ndarray) -> float:
    _, gap = pairs_within_gap(x, r, 0.0, return_gaps=True)
    return float(max(0.0, -np.min(gap))) if gap.size else 0.0


def remove_gaps(x, r, d_crit, n_iter: int = 10000, tol: float = 1e-15) -> tuple[np.ndarray, dict]:
    """The paper-era overlap removal (``n_overlap_iter``, model.md §12.9), returning new positions.

    The pairs with |gap| <= d_crit (note <=, the removed step's test) are listed once from the input
    positions. Each sweep visits them in row-major order and moves both particles along their line of
    centres by half the gap, so that pair touches exactly (sequential Gauss-Seidel: later pairs see the
    earlier moves). Sweeps stop after ``n_iter`` or as soon as every listed pair has
    |gap| < tol * min(r_i, r_j).

    A relative tolerance below the float64 resolution of the coordinates can never be met, so it is
    floored at 16 machine epsilons of the largest coordinate (measured from the centroid, around which the
    sweeps are done to keep that floor low); ``report["tol_used"]`` gives the relative tolerance applied.

    Report keys: n_pairs, iterations, converged, tol_used, max_rel_gap (max |gap| / min(r_i, r_j) at the
    last check), max_gap (largest remaining positive gap among
    the listed pairs, m), max_overlap (largest remaining overlap among them, m), max_overlap_all (largest
    overlap among all pairs, m: moves can push unlisted neighbours into each other).
    """
    x, r = _as_xr(x, r)
    d_crit = _check_d_crit(d_crit)
    if int(n_iter) != n_iter or n_iter < 0:
        raise ValueError(f"n_iter must be an integer >= 0, got {n_iter!r}")
    tol = float(tol)
    if not (tol >= 0.0):
        raise ValueError("tol must be >= 0")
    pairs, gap = pairs_within_gap(x, r, d_crit, return_gaps=True)
    pairs = pairs[np.abs(gap) <= d_crit]  # in row-major order

    centre = x.mean(axis=0) if x.shape[0] else np.zeros(3)
    work = x - centre
    if pairs.shape[0]:
        floor = 16.0 * np.finfo(np.float64).eps * float(np.max(np.abs(work)) + np.max(r)) / float(np.min(r))
    else:
        floor = 0.0
    tol_used = max(tol, floor)
    if pairs.shape[0]:
        iters, resid = _gauss_seidel(work, r, np.ascontiguousarray(pairs), int(n_iter), tol_used)
    else:
        iters, resid = 0, 0.0
    x_new = work + centre

    if pairs.shape[0]:
        d = np.linalg.norm(x_new[pairs[:, 0]] - x_new[pairs[:, 1]], axis=1)
        g = d - (r[pairs[:, 0]] + r[pairs[:, 1]])
        max_gap = float(max(0.0, g.max()))
        max_ov = float(max(0.0, -g.min()))
    else:
        max_gap = max_ov = 0.0
    # judged where the sweeps ran: adding the centroid back can add one rounding of its own
    converged = bool(resid < tol_used) or pairs.shape[0] == 0
    report = {
        "n_pairs": int(pairs.shape[0]),
        "iterations": int(iters),
        "converged": converged,
        "tol_used": float(tol_used),
        "max_rel_gap": float(resid),
        "max_gap": max_gap,
        "max_overlap": max_ov,
        "max_overlap_all": _max_overlap_all(x_new, r),
    }
    return x_new, report


# --------------------------------------------------------------------------------------------------
# breaking at set-up
# --------------------------------------------------------------------------------------------------

def _keep_random_subset(necks: np.ndarray, n_keep: int, rng: np.random.Generator) -> np.ndarray:
    # sorting the chosen indices keeps the survivors in row-major order, which strengths are aligned to
    chosen = np.sort(rng.choice(necks.shape[0], size=n_keep, replace=False))
    return necks[chosen]


def keep_fraction(necks, frac, rng) -> np.ndarray:
    """The reference's ``frac_necks`` (model.md §6.2): keep floor(n0 * frac) of the n0 necks.

    The reference breaks one uniformly chosen neck at a time until the target remains. The survivors of
    that process are a uniformly random subset of the target size (every order of removals is equally
    likely, and so by symmetry is every surviving subset), so drawing the survivors directly without
    replacement is statistically the same; which necks break cannot match the reference bit for bit
    anyway (libstdc++ distributions, model.md §6.1). The target is computed in double precision as the
    reference does, so e.g. 100 * 0.29 = 28.999... keeps 28. Survivors stay in row-major order.
    """
    necks = _as_necks(necks)
    f = float(frac)
    if not (0.0 <= f <= 1.0):
        raise DeckError(f"frac_necks must be in [0, 1], got {frac!r}", key="neck.frac_necks",
                        fix="frac_necks is the fraction of the initial necks kept, e.g. 0.8")
    target = int(math.floor(necks.shape[0] * f))
    return _keep_random_subset(necks, target, _as_rng(rng))


def break_n(necks, n, rng) -> np.ndarray:
    """Break exactly ``n`` uniformly chosen necks (the reference's ``break_n_necks``); survivors in order."""
    necks = _as_necks(necks)
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise DeckError(f"break_n_necks must be an integer >= 0, got {n!r}", key="neck.break_n_necks")
    n = int(n)
    if n > necks.shape[0]:
        raise DeckError(f"break_n_necks = {n} but only {necks.shape[0]} necks exist",
                        key="neck.break_n_necks", fix=f"use at most {necks.shape[0]}")
    return _keep_random_subset(necks, necks.shape[0] - n, _as_rng(rng))


# --------------------------------------------------------------------------------------------------
# strengths
# --------------------------------------------------------------------------------------------------

def _positive_normal(rng: np.random.Generator, mean: float, std: float, n: int) -> tuple[np.ndarray, int]:
    """Normal(mean, std) truncated to (0, inf) by redrawing; returns the draws and how many were redrawn.

    With mean > 0 at least half of all draws are accepted, so the loop ends after a few rounds.
    """
    w = rng.normal(mean, std, size=n)
    bad = np.flatnonzero(w <= 0.0)
    n_redrawn = 0
    while bad.size:
        n_redrawn += int(bad.size)
        w[bad] = rng.normal(mean, std, size=bad.size)
        bad = bad[w[bad] <= 0.0]
    return w, n_redrawn


def _require(value, key: str, what: str):
    if value is None:
        raise DeckError(f"{what} is required by this strength method", key=f"neck.{key}")
    v = float(value)
    if not math.isfinite(v):
        raise DeckError(f"{key} must be finite, got {value!r}", key=f"neck.{key}")
    return v


def neck_strengths(n, method, rng, *, mean_neck_radius=None, std_neck_radius=None,
                   neck_strength_constant=None, e_mean=None, e_stdev=None) -> tuple[np.ndarray, dict]:
    """Per-neck breaking thresholds E_k in J, in the order of the necks they belong to (model.md §6.4).

    method="radius" (CLI drivers): neck radius w ~ Normal(mean_neck_radius, std_neck_radius) in m and
    E = neck_strength_constant * w**2 (C in J/m2). The reference squares a negative w into a positive
    strength; here a non-positive w is redrawn instead (a normal truncated to w > 0), because a neck radius
    cannot be negative.

    method="energy" (GUI): E ~ Normal(e_mean, e_stdev) in J directly. The reference GUI keeps negative
    draws, which break on the first step; here a non-positive E is redrawn (truncated normal).

    Report keys: method, n, n_redrawn (draws replaced because they were <= 0), mean, std, min, max (J),
    and the parameters used.
    """
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"n must be an integer >= 0, got {n!r}")
    n = int(n)
    rng = _as_rng(rng)
    if method == "radius":
        mean = _require(mean_neck_radius, "mean_neck_radius", "mean_neck_radius (m)")
        std = _require(std_neck_radius, "std_neck_radius", "std_neck_radius (m)")
        c = _require(neck_strength_constant, "neck_strength_constant", "neck_strength_constant (J/m2)")
        if mean <= 0.0:
            raise DeckError(f"mean_neck_radius must be > 0 m, got {mean_neck_radius!r}",
                            key="neck.mean_neck_radius")
        if std < 0.0:
            raise DeckError(f"std_neck_radius must be >= 0 m, got {std_neck_radius!r}",
                            key="neck.std_neck_radius")
        if c <= 0.0:
            raise DeckError(f"neck_strength_constant must be > 0 J/m2, got {neck_strength_constant!r}",
                            key="neck.neck_strength_constant")
        w, n_redrawn = _positive_normal(rng, mean, std, n)
        strengths = c * w * w
        params = {"mean_neck_radius": mean, "std_neck_radius": std, "neck_strength_constant": c}
    elif method == "energy":
        mean = _require(e_mean, "e_mean", "e_mean (J)")
        std = _require(e_stdev, "e_stdev", "e_stdev (J)")
        if mean <= 0.0:
            raise DeckError(f"e_mean must be > 0 J, got {e_mean!r}", key="neck.e_mean")
        if std < 0.0:
            raise DeckError(f"e_stdev must be >= 0 J, got {e_stdev!r}", key="neck.e_stdev")
        strengths, n_redrawn = _positive_normal(rng, mean, std, n)
        params = {"e_mean": mean, "e_stdev": std}
    else:
        raise DeckError(f"unknown neck strength method {method!r}", key="neck.strengths",
                        fix='use "radius" (mean_neck_radius, std_neck_radius, neck_strength_constant) '
                            'or "energy" (e_mean, e_stdev)')
    report = {
        "method": method,
        "n": n,
        "n_redrawn": int(n_redrawn),
        "mean": float(strengths.mean()) if n else float("nan"),
        "std": float(strengths.std()) if n else float("nan"),
        "min": float(strengths.min()) if n else float("nan"),
        "max": float(strengths.max()) if n else float("nan"),
        **params,
    }
    return strengths, report
