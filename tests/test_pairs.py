"""The numpy pair search and components (sootdem_cli/pairs.py) give what scipy's cKDTree and csgraph give."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from sootdem_cli import pairs as pair_search
from sootdem_cli.pairs import connected_labels, pairs_within


def kd_pairs(x, cutoff):
    if len(x) < 2:
        return np.zeros((0, 2), np.int64)
    q = cKDTree(x).query_pairs(cutoff, output_type="ndarray").astype(np.int64).reshape(-1, 2)
    return q[np.lexsort((q[:, 1], q[:, 0]))]


def packing(rng, n, r=14e-9):
    """Spheres dropped one by one at random spots next to the ones placed: touching, overlapping, apart."""
    x = np.zeros((n, 3))
    for k in range(1, n):
        d = rng.normal(size=3)
        x[k] = x[rng.integers(k)] + 2 * r * rng.uniform(0.85, 1.05) * d / np.linalg.norm(d)
    return x


@pytest.mark.parametrize("seed", range(6))
def test_the_pairs_of_sphere_packings_are_cKDTree_pairs_sorted(seed):
    rng = np.random.default_rng(seed)
    x = packing(rng, int(rng.integers(2, 400)))
    for reach in (0.0, 1e-9, 28e-9, 28e-9 + 2e-9, 60e-9):
        got = pairs_within(x, reach)
        assert got.dtype == np.int64 and got.shape[1] == 2
        assert np.array_equal(got, kd_pairs(x, reach))


def test_ties_duplicates_and_every_dimension():
    rng = np.random.default_rng(7)
    for dim in (1, 2, 3):
        for _ in range(20):
            x = np.round(rng.normal(size=(int(rng.integers(0, 120)), dim)), 1)  # many exact distances
            for cutoff in (0.0, 0.1, 0.5, 1.0):
                assert np.array_equal(pairs_within(x, cutoff), kd_pairs(x, cutoff)), (dim, cutoff)
    assert pairs_within(np.zeros((0, 3)), 1.0).shape == (0, 2)
    assert pairs_within(np.zeros((3, 3)), 0.0).tolist() == [[0, 1], [0, 2], [1, 2]]


def test_tiny_cutoff_against_a_wide_spread_and_blocks_of_points(monkeypatch):
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.0, size=(500, 3))
    x[1] = x[0] + 1e-12
    assert np.array_equal(pairs_within(x, 1e-9), kd_pairs(x, 1e-9))
    monkeypatch.setattr(pair_search, "_BLOCK", 37)
    assert np.array_equal(pairs_within(x, 0.1), kd_pairs(x, 0.1))


def test_large_point_sets_go_through_cKDTree_with_the_same_result(monkeypatch):
    rng = np.random.default_rng(4)
    x = packing(rng, 300)
    grid = pairs_within(x, 30e-9)
    monkeypatch.setattr(pair_search, "_TREE_ABOVE", 100)
    assert np.array_equal(pairs_within(x, 30e-9), grid)


@pytest.mark.parametrize("seed", range(5))
def test_components_are_numbered_like_csgraph(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 300))
    edges = rng.integers(0, n, size=(int(rng.integers(0, n)), 2))
    count, labels = connected_labels(n, edges)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    want_count, want = connected_components(graph, directed=False)
    assert count == want_count and np.array_equal(labels, want)
    assert labels[0] == 0 and np.all(np.maximum.accumulate(labels) <= np.arange(n))


def test_components_of_long_chains_and_of_no_edges():
    n = 1000
    chain = np.stack((np.arange(n - 1), np.arange(1, n)), axis=1)[::-1]
    count, labels = connected_labels(n, chain)
    assert count == 1 and not labels.any()
    # A long path in random order: spreading labels neighbour by neighbour would take n rounds.
    n = 50_000
    order = np.random.default_rng(0).permutation(n)
    two = np.concatenate((order[: n // 2], order[n // 2:]))
    chains = np.concatenate((np.stack((two[: n // 2 - 1], two[1: n // 2]), axis=1),
                             np.stack((two[n // 2: -1], two[n // 2 + 1:]), axis=1)))
    count, labels = connected_labels(n, chains)
    first, second = sorted((order[: n // 2].min(), order[n // 2:].min()))
    assert count == 2 and labels[first] == 0 and labels[second] == 1
    assert np.array_equal(labels[order[: n // 2]], np.full(n // 2, labels[order[0]]))
    count, labels = connected_labels(4, np.zeros((0, 2), np.int64))
    assert count == 4 and labels.tolist() == [0, 1, 2, 3]
