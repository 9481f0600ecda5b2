"""The tunable (FracVAL-like) generator: fractal law, no overlaps, connectivity, polydispersity, errors."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sootdem_cli.errors import DeckError, RunError
from sootdem_cli.scene.tunable import tunable_aggregate

R = 14e-9


def rg_centres(x: np.ndarray, r: np.ndarray) -> float:
    m = r ** 3
    c = (m[:, None] * x).sum(0) / m.sum()
    return math.sqrt((m * ((x - c) ** 2).sum(1)).sum() / m.sum())


def pair_table(x, r):
    pairs = cKDTree(x).query_pairs(2 * r.max() * 1.01, output_type="ndarray")
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    rmin = np.minimum(r[pairs[:, 0]], r[pairs[:, 1]])
    gap = (d - r[pairs[:, 0]] - r[pairs[:, 1]]) / rmin
    return pairs, gap


def check_aggregate(x, r, tol=1e-6):
    """Independent checks of the generator's promises: no overlap, every primary touches, connected."""
    n = len(x)
    pairs, gap = pair_table(x, r)
    assert gap.min() > -tol, "overlap beyond tolerance"
    touching = pairs[gap <= 1e-6]
    g = coo_matrix((np.ones(len(touching)), (touching[:, 0], touching[:, 1])), shape=(n, n))
    assert connected_components(g, directed=False)[0] == 1, "not connected by contacts"
    assert np.allclose(((r ** 3)[:, None] * x).sum(0) / (r ** 3).sum(), 0.0, atol=1e-12 * R)


def test_hits_df_over_seeds():
    errors = []
    for seed in range(5):
        x, r, rep = tunable_aggregate(200, 1.78, 1.3, R, rng=np.random.default_rng(seed))
        check_aggregate(x, r)
        rg = rg_centres(x, r)
        assert rg == pytest.approx(rep["rg"], rel=1e-12)
        df = math.log(200 / 1.3) / math.log(rg / R)  # the reference's centres R_g, monodisperse
        errors.append(df - 1.78)
        assert abs(rep["law_rel_dev"]) < 1e-9
        assert rep["df_achieved"] == pytest.approx(df, abs=1e-9)
        assert rep["max_rel_overlap"] <= 1e-6 and rep["max_contact_gap"] <= 1e-6
        assert rep["contacts"].shape == (199, 2)
    assert abs(np.mean(errors)) < 0.05
    assert max(abs(e) for e in errors) < 1e-9  # the construction is exact, not just right on average


def test_polydisperse():
    x, r, rep = tunable_aggregate(150, 1.8, 1.4, R, sigma_g=1.3, rng=np.random.default_rng(4))
    check_aggregate(x, r)
    a = math.exp(np.log(r).mean())
    assert rep["r_geo"] == pytest.approx(a)
    assert 150 == pytest.approx(1.4 * (rg_centres(x, r) / a) ** 1.8, rel=1e-9)
    assert np.log(r).std() == pytest.approx(math.log(1.3), rel=0.25)
    assert a == pytest.approx(R, rel=0.1)
    assert r.max() / r.min() > 1.5


def test_spheres_definition():
    x, r, rep = tunable_aggregate(100, 1.9, 1.2, R, sigma_g=1.2, rng=1, rg_definition="spheres")
    check_aggregate(x, r)
    m = r ** 3
    rg2 = (m * ((x ** 2).sum(1) + 0.6 * r ** 2)).sum() / m.sum()
    a = math.exp(np.log(r).mean())
    assert 100 == pytest.approx(1.2 * (math.sqrt(rg2) / a) ** 1.9, rel=1e-9)
    assert rep["rg"] == pytest.approx(math.sqrt(rg2), rel=1e-12)


def test_other_targets():
    for n, df, k0 in [(60, 1.5, 1.0), (120, 2.2, 1.3), (7, 1.78, 1.3)]:
        x, r, rep = tunable_aggregate(n, df, k0, R, rng=2)
        check_aggregate(x, r)
        assert abs(rep["law_rel_dev"]) < 1e-9


def test_reproducible():
    a = tunable_aggregate(80, 1.78, 1.3, R, sigma_g=1.2, rng=np.random.default_rng(9))
    b = tunable_aggregate(80, 1.78, 1.3, R, sigma_g=1.2, rng=np.random.default_rng(9))
    c = tunable_aggregate(80, 1.78, 1.3, R, sigma_g=1.2, rng=np.random.default_rng(10))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0])


def test_one_and_two_primaries():
    x, r, rep = tunable_aggregate(1, 1.78, 1.3, R, rng=0)
    assert x.shape == (1, 3) and np.all(x == 0) and r[0] == R
    assert rep["rg"] == 0.0 and not rep["law_enforced"] and rep["contacts"].shape == (0, 2)
    x, r, rep = tunable_aggregate(2, 1.78, 1.3, R, rng=0)
    assert np.linalg.norm(x[0] - x[1]) == pytest.approx(2 * R, rel=1e-12)
    assert not rep["law_enforced"]  # a dimer's shape is fixed, the law cannot be imposed
    check_aggregate(x, r)


def test_speed():
    t = time.perf_counter()
    tunable_aggregate(150, 1.78, 1.3, R, rng=0)
    # well under a second on an idle core; generous for a shared test machine
    assert time.perf_counter() - t < 3.0


@pytest.mark.parametrize("kwargs, key", [
    (dict(n=0), "generate.n_part"),
    (dict(n=2.5), "generate.n_part"),
    (dict(df=1.0), "generate.df"),
    (dict(df=3.0), "generate.df"),
    (dict(df=float("nan")), "generate.df"),
    (dict(k0=0.0), "generate.k0"),
    (dict(sigma_g=0.9), "generate.sigma_g"),
    (dict(r_mean=-1e-9), "material.r_part"),
    (dict(overlap_tol=-1.0), "generate.overlap_tol"),
    (dict(n=100, df=1.05, k0=1.0), "generate.df"),  # more extended than a straight chain
])
def test_bad_parameters(kwargs, key):
    args = dict(n=50, df=1.78, k0=1.3, r_mean=R)
    args.update(kwargs)
    with pytest.raises(DeckError) as e:
        tunable_aggregate(args.pop("n"), args.pop("df"), args.pop("k0"), args.pop("r_mean"), **args)
    assert e.value.key == key


def test_impossible_target_fails_clearly():
    with pytest.raises(RunError) as e:
        tunable_aggregate(64, 2.9, 3.0, R, rng=0, max_attempts=4, max_restarts=0)
    assert "df = 2.9" in str(e.value) and "k0 = 3.0" in str(e.value)


def test_pair_blocks_do_not_change_the_aggregate(monkeypatch):
    # The joins scan their (A x B) monomer pairs in row blocks, so that memory stays O(N); the block size
    # must not change which pair is drawn or where: tiny blocks give the same aggregate bit for bit,
    # relaxed and clamped joins (polydisperse) included.
    from sootdem_cli.scene import tunable

    args = (300, 1.78, 1.3, 14e-9)
    x0, r0, info0 = tunable.tunable_aggregate(*args, sigma_g=1.25, rng=np.random.default_rng(1))
    monkeypatch.setattr(tunable, "_PAIR_BLOCK", 7)
    x1, r1, info1 = tunable.tunable_aggregate(*args, sigma_g=1.25, rng=np.random.default_rng(1))
    assert info0["n_gamma_relaxed"] > 0 and info0["n_gamma_clamped"] > 0
    np.testing.assert_array_equal(x0, x1)
    np.testing.assert_array_equal(r0, r1)
