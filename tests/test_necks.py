"""Neck placement: candidates, cycle prevention, gap removal, breaking at set-up, strengths."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.stats import truncnorm

from sootdem_cli.errors import DeckError
from sootdem_cli.scene.necks import (
    NeckPlacement,
    break_n,
    candidate_pairs,
    insert_necks,
    keep_fraction,
    neck_strengths,
    remove_gaps,
)

R = 14e-9
D_CRIT = 1e-9


def ring(n: int, r: float = R) -> np.ndarray:
    """n touching spheres on a circle: n contacts closing one loop."""
    theta = 2.0 * np.pi * np.arange(n) / n
    radius = r / np.sin(np.pi / n)
    return np.c_[radius * np.cos(theta), radius * np.sin(theta), np.zeros(n)]


def cube(m: int, r: float = R) -> np.ndarray:
    g = np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return g * 2.0 * r


def quick_find_forest(n: int, pairs: np.ndarray) -> np.ndarray:
    """The reference's algorithm, literally: relabel every member of j's subset on each accepted pair."""
    subset = list(range(n))
    kept = []
    for i, j in pairs:
        if subset[i] == subset[j]:
            continue
        kept.append((i, j))
        old = subset[j]
        subset = [subset[i] if s == old else s for s in subset]
    return np.array(kept, dtype=np.int64).reshape(-1, 2)


def n_components(n: int, pairs: np.ndarray) -> int:
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[0]


# ---------------------------------------------------------------------------------------------------
# candidates and cycle prevention
# ---------------------------------------------------------------------------------------------------

def test_ring_has_n_candidates_and_n_minus_one_necks():
    x = ring(12)
    p = insert_necks(x, R, D_CRIT)
    assert isinstance(p, NeckPlacement)
    assert p.n_candidates == 12
    assert p.n_necks == 11
    assert p.n_cycles_prevented == 1
    assert p.n_components == 1
    # row-major order: the loop is closed by the last pair visited, (0, 11) comes early, so (10, 11) goes
    assert [tuple(v) for v in p.necks] == [(0, 1), (0, 11)] + [(k, k + 1) for k in range(1, 10)]


def test_touching_cube_3x3x3():
    x = cube(3)
    cand = candidate_pairs(x, R, D_CRIT)
    assert len(cand) == 54
    p = insert_necks(x, R, D_CRIT)
    assert p.n_candidates == 54 and p.n_necks == 26 and p.n_components == 1
    assert p.n_cycles_prevented == 28
    assert n_components(27, p.necks) == 1  # a spanning tree: connected with N - 1 edges


def test_two_disconnected_parts_and_an_isolated_sphere():
    a = cube(3)
    b = ring(8) + np.array([1e-6, 0.0, 0.0])
    lone = np.array([[-1e-6, 0.0, 0.0]])
    x = np.concatenate([a, b, lone])
    p = insert_necks(x, R, D_CRIT)
    assert p.n_components == 3
    assert p.n_necks == len(x) - 3 == 26 + 7
    assert p.n_candidates == 54 + 8


def test_allow_keeps_every_candidate():
    x = cube(3)
    p = insert_necks(x, R, D_CRIT, cycles="allow")
    assert p.n_necks == p.n_candidates == 54
    assert p.n_cycles_prevented == 0 and p.n_components == 1
    assert np.array_equal(p.necks, candidate_pairs(x, R, D_CRIT))


def test_bad_cycles_value():
    with pytest.raises(DeckError) as e:
        insert_necks(cube(2), R, D_CRIT, cycles="forbid")
    assert e.value.key == "neck.cycles"


def test_strict_absolute_gap_rule():
    # unit radii and binary-exact gaps, so "equal to d_crit" really is equal
    r = 1.0
    d = 0.5
    x = np.array([
        [0.0, 0, 0], [2.25, 0, 0],        # gap +0.25: in
        [10.0, 0, 0], [12.5, 0, 0],       # gap = d_crit exactly: out (strict)
        [20.0, 0, 0], [21.75, 0, 0],      # overlap 0.25: in
        [30.0, 0, 0], [31.25, 0, 0],      # overlap 0.75 > d_crit: out
        [40.0, 0, 0], [42.75, 0, 0],      # gap 0.75: out
    ])
    cand = candidate_pairs(x, r, d)
    assert [tuple(v) for v in cand] == [(0, 1), (4, 5)]


def test_candidates_sorted_and_polydisperse():
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 2e-7, size=(400, 3))
    r = rng.uniform(8e-9, 16e-9, size=400)
    cand = candidate_pairs(x, r, 3e-9)
    assert np.all(cand[:, 0] < cand[:, 1])
    assert np.array_equal(cand, cand[np.lexsort((cand[:, 1], cand[:, 0]))])
    # brute force
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    gap = d - (r[:, None] + r[None])
    i, j = np.nonzero(np.triu(np.abs(gap) < 3e-9, k=1))
    assert np.array_equal(cand, np.c_[i, j])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_union_find_matches_reference_quick_find(seed):
    rng = np.random.default_rng(seed)
    # a dense random packing with many loops: spheres of radius 1 with generous d_crit
    x = rng.uniform(0, 12, size=(300, 3))
    p = insert_necks(x, 1.0, 0.8)
    cand = candidate_pairs(x, 1.0, 0.8)
    assert np.array_equal(p.necks, quick_find_forest(len(x), cand))
    assert p.n_necks == len(x) - n_components(len(x), cand) == len(x) - p.n_components


def test_large_lattice_is_fast_enough():
    x = cube(40) + np.random.default_rng(0).normal(scale=1e-10, size=(40 ** 3, 3))
    p = insert_necks(x, R, D_CRIT)
    assert p.n_candidates == 3 * 40 * 40 * 39
    assert p.n_necks == 40 ** 3 - 1


# ---------------------------------------------------------------------------------------------------
# gap removal
# ---------------------------------------------------------------------------------------------------

def chain_with_gaps(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A wiggly chain (no self-contact) whose consecutive gaps are uniform in [-0.9, 0.9] nm."""
    rng = np.random.default_rng(seed)
    gaps = rng.uniform(-0.9e-9, 0.9e-9, size=n - 1)
    steps = np.c_[np.ones(n - 1), rng.uniform(-0.3, 0.3, size=(n - 1, 2))]
    steps /= np.linalg.norm(steps, axis=1)[:, None]
    x = np.concatenate([[[0.0, 0.0, 0.0]], np.cumsum(steps * (2 * R + gaps)[:, None], axis=0)])
    return x, gaps


def test_remove_gaps_closes_a_chain():
    x, gaps = chain_with_gaps(30, seed=5)
    assert np.abs(gaps).max() > 0.8e-9
    x_new, rep = remove_gaps(x, R, D_CRIT, tol=1e-12)
    assert rep["n_pairs"] == 29
    assert rep["converged"] and 0 < rep["iterations"] < 10000
    assert rep["tol_used"] == pytest.approx(1e-12)
    d = np.linalg.norm(np.diff(x_new, axis=0), axis=1) - 2 * R
    assert np.abs(d).max() < 1e-12 * R
    assert rep["max_gap"] == pytest.approx(max(0.0, d.max()), abs=1e-30)
    assert rep["max_overlap"] == pytest.approx(max(0.0, -d.min()), abs=1e-30)
    assert rep["max_overlap_all"] >= rep["max_overlap"]
    assert rep["max_overlap_all"] < 1e-12 * R  # no non-neighbours pushed together on this chain


def test_remove_gaps_default_tolerance_floor_is_reported():
    x, _ = chain_with_gaps(20, seed=1)
    x_new, rep = remove_gaps(x, R, D_CRIT)
    assert rep["converged"]
    assert rep["tol_used"] >= 1e-15
    assert rep["max_rel_gap"] < rep["tol_used"]
    assert max(rep["max_gap"], rep["max_overlap"]) < 1e-12 * R


def test_remove_gaps_uses_non_strict_test_and_iteration_cap():
    r, d = 1.0, 0.5
    x = np.array([[0.0, 0, 0], [2.5, 0, 0], [10.0, 0, 0], [12.75, 0, 0]])  # gap = d_crit: listed
    x_new, rep = remove_gaps(x, r, d)
    assert rep["n_pairs"] == 1
    assert np.linalg.norm(x_new[1] - x_new[0]) == pytest.approx(2.0, abs=1e-14)
    assert np.array_equal(x_new[2:], x[2:])
    # a loop that cannot be closed in one sweep stops at the cap and says so
    x = ring(10) * 1.02
    x_new, rep = remove_gaps(x, R, 2 * R, n_iter=1, tol=1e-15)
    assert rep["iterations"] == 1 and not rep["converged"]


def test_remove_gaps_nothing_to_do():
    x = np.array([[0.0, 0, 0], [1e-6, 0, 0]])
    x_new, rep = remove_gaps(x, R, D_CRIT)
    assert rep["n_pairs"] == 0 and rep["iterations"] == 0 and rep["converged"]
    assert np.array_equal(x_new, x)


# ---------------------------------------------------------------------------------------------------
# frac_necks and break_n_necks
# ---------------------------------------------------------------------------------------------------

NECKS = insert_necks(cube(4), R, D_CRIT).necks  # 63 necks


@pytest.mark.parametrize("frac", [0.0, 0.1, 0.5, 0.8, 0.98, 1.0])
def test_keep_fraction_counts(frac):
    kept = keep_fraction(NECKS, frac, np.random.default_rng(7))
    assert len(kept) == math.floor(len(NECKS) * frac)
    rows = {tuple(v) for v in NECKS}
    assert all(tuple(v) in rows for v in kept)
    assert np.array_equal(kept, kept[np.lexsort((kept[:, 1], kept[:, 0]))])  # still row-major


def test_keep_fraction_floor_in_double_precision():
    necks = np.c_[np.arange(100), np.arange(100) + 1]
    assert len(keep_fraction(necks, 0.29, np.random.default_rng(0))) == 28  # 100 * 0.29 = 28.999...


def test_keep_fraction_reproducible_and_uniform():
    a = keep_fraction(NECKS, 0.5, np.random.default_rng(11))
    b = keep_fraction(NECKS, 0.5, np.random.default_rng(11))
    c = keep_fraction(NECKS, 0.5, np.random.default_rng(12))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # every neck survives with probability target / n0
    small = NECKS[:10]
    counts = np.zeros(10)
    index = {tuple(v): k for k, v in enumerate(small)}
    rng = np.random.default_rng(1)
    for _ in range(3000):
        for v in keep_fraction(small, 0.3, rng):
            counts[index[tuple(v)]] += 1
    assert np.allclose(counts / 3000, 0.3, atol=0.04)


def test_keep_fraction_bad_fraction():
    with pytest.raises(DeckError) as e:
        keep_fraction(NECKS, 1.2, np.random.default_rng(0))
    assert e.value.key == "neck.frac_necks"


def test_break_n_exact_and_reproducible():
    a = break_n(NECKS, 20, np.random.default_rng(3))
    assert len(a) == len(NECKS) - 20
    assert np.array_equal(a, break_n(NECKS, 20, np.random.default_rng(3)))
    assert len(break_n(NECKS, 0, np.random.default_rng(3))) == len(NECKS)
    assert len(break_n(NECKS, len(NECKS), np.random.default_rng(3))) == 0
    with pytest.raises(DeckError) as e:
        break_n(NECKS, len(NECKS) + 1, np.random.default_rng(3))
    assert e.value.key == "neck.break_n_necks"
    with pytest.raises(DeckError):
        break_n(NECKS, -1, np.random.default_rng(3))


# ---------------------------------------------------------------------------------------------------
# strengths
# ---------------------------------------------------------------------------------------------------

def test_radius_strengths_positive_and_redrawn():
    s, rep = neck_strengths(20000, "radius", np.random.default_rng(0), mean_neck_radius=2e-9,
                            std_neck_radius=2e-9, neck_strength_constant=0.05)
    assert s.shape == (20000,) and np.all(s > 0)
    # P(w <= 0) = Phi(-1) = 15.9 %: about that many draws were redrawn (and some twice)
    assert 0.15 * 20000 < rep["n_redrawn"] < 0.21 * 20000
    assert rep["method"] == "radius" and rep["n"] == 20000
    assert rep["min"] == pytest.approx(s.min()) and rep["mean"] == pytest.approx(s.mean())
    # w follows the normal truncated to w > 0
    w = np.sqrt(s / 0.05)
    expected = truncnorm(a=-1.0, b=np.inf, loc=2e-9, scale=2e-9).mean()
    assert w.mean() == pytest.approx(expected, rel=0.02)


def test_radius_strengths_without_negative_draws():
    s, rep = neck_strengths(1000, "radius", 5, mean_neck_radius=5e-9, std_neck_radius=5e-10,
                            neck_strength_constant=1.0)
    assert rep["n_redrawn"] == 0
    assert np.mean(s) == pytest.approx((5e-9) ** 2 + (5e-10) ** 2, rel=0.03)
    s2, _ = neck_strengths(1000, "radius", 5, mean_neck_radius=5e-9, std_neck_radius=5e-10,
                           neck_strength_constant=1.0)
    assert np.array_equal(s, s2)


def test_energy_strengths_gui_example():
    s, rep = neck_strengths(20000, "energy", np.random.default_rng(1), e_mean=5e-19, e_stdev=4e-19)
    assert np.all(s > 0)
    assert 0.09 * 20000 < rep["n_redrawn"] < 0.13 * 20000  # Phi(-1.25) = 10.6 %
    expected = truncnorm(a=-1.25, b=np.inf, loc=5e-19, scale=4e-19).mean()
    assert s.mean() == pytest.approx(expected, rel=0.02)


def test_zero_strengths_requested():
    s, rep = neck_strengths(0, "energy", 0, e_mean=1e-19, e_stdev=0.0)
    assert s.shape == (0,) and rep["n_redrawn"] == 0


@pytest.mark.parametrize("kwargs, key", [
    (dict(mean_neck_radius=1e-9, std_neck_radius=-1e-10, neck_strength_constant=1.0),
     "neck.std_neck_radius"),
    (dict(mean_neck_radius=1e-9, std_neck_radius=1e-10, neck_strength_constant=0.0),
     "neck.neck_strength_constant"),
    (dict(mean_neck_radius=-1e-9, std_neck_radius=1e-10, neck_strength_constant=1.0),
     "neck.mean_neck_radius"),
    (dict(mean_neck_radius=1e-9, neck_strength_constant=1.0), "neck.std_neck_radius"),
])
def test_radius_parameter_errors(kwargs, key):
    with pytest.raises(DeckError) as e:
        neck_strengths(10, "radius", 0, **kwargs)
    assert e.value.key == key


def test_energy_parameter_errors_and_unknown_method():
    with pytest.raises(DeckError) as e:
        neck_strengths(10, "energy", 0, e_mean=1e-19, e_stdev=-1.0)
    assert e.value.key == "neck.e_stdev"
    with pytest.raises(DeckError) as e:
        neck_strengths(10, "energy", 0, e_mean=0.0, e_stdev=1e-19)
    assert e.value.key == "neck.e_mean"
    with pytest.raises(DeckError) as e:
        neck_strengths(10, "weibull", 0)
    assert e.value.key == "neck.strengths"
