"""Morphology functions against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest

from sootdem_cli.analysis import morphology as m

R = 14e-9  # a soot primary radius, so that SI-sized numbers go through every function


def chain(n, r=R, axis=0):
    x = np.zeros((n, 3))
    x[:, axis] = 2.0 * r * np.arange(n)
    return x


def cube3(r=R):
    g = np.array([-2.0, 0.0, 2.0]) * r
    return np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T


def random_walk_aggregate(n, seed, r=R):
    """Touching spheres, each attached to a random earlier one without overlaps."""
    rng = np.random.default_rng(seed)
    x = [np.zeros(3)]
    while len(x) < n:
        v = rng.normal(size=3)
        p = x[rng.integers(len(x))] + 2.0 * r * v / np.linalg.norm(v)
        if np.all(np.linalg.norm(np.asarray(x) - p, axis=1) >= 2.0 * r * (1 - 1e-12)):
            x.append(p)
    return np.asarray(x)


# ---------------------------------------------------------------------------------- Rg and Df
def test_rg_straight_chain():
    n = 10
    assert m.radius_of_gyration(chain(n)) == pytest.approx(2 * R * np.sqrt((n * n - 1) / 12), rel=1e-12)


def test_rg_dimer_both_definitions():
    x = chain(2)
    assert m.radius_of_gyration(x, R, "centres") == pytest.approx(R, rel=1e-12)
    assert m.radius_of_gyration(x, R, "spheres") == pytest.approx(R * np.sqrt(1 + 3 / 5), rel=1e-12)


def test_rg_cube():
    # Spacing 2r: each axis has variance (2r)^2 * 2/3, so Rg^2 = 8 r^2.
    assert m.radius_of_gyration(cube3()) == pytest.approx(2 * np.sqrt(2) * R, rel=1e-12)


def test_rg_single_sphere():
    x = np.zeros((1, 3))
    assert m.radius_of_gyration(x) == 0.0
    assert m.radius_of_gyration(x, R, "spheres") == pytest.approx(np.sqrt(3 / 5) * R, rel=1e-12)


def test_rg_spheres_polydisperse_by_hand():
    # r = 1 and 2 at distance 3: masses 1 and 8, mass centre 8/3 from the first.
    x = np.array([[0.0, 0, 0], [3.0, 0, 0]])
    r = np.array([1.0, 2.0])
    expected = np.sqrt(((8 / 3) ** 2 + 8 * (1 / 3) ** 2 + 0.6 * (1 + 8 * 4)) / 9)
    assert m.radius_of_gyration(x, r, "spheres") == pytest.approx(expected, rel=1e-12)
    assert m.center_of_mass(x, r, mass_weighted=True) == pytest.approx([8 / 3, 0, 0])
    assert m.center_of_mass(x) == pytest.approx([1.5, 0, 0])


def test_rg_rejects_unknown_definition():
    with pytest.raises(ValueError):
        m.radius_of_gyration(chain(3), R, "volume")


def test_fractal_dimension_of_constructed_aggregate():
    n, k0, df = 150, 1.3, 1.78
    rg = R * (n / k0) ** (1 / df)
    assert m.fractal_dimension(n, rg, R, k0) == pytest.approx(df, rel=1e-12)
    assert m.fractal_dimension(n, rg, R, 2.0) == pytest.approx(np.log(n / 2.0) / np.log(rg / R), rel=1e-12)
    assert np.isnan(m.fractal_dimension(1, 0.0, R))


def test_fit_fractal_ensemble_recovers_law():
    n = np.array([20, 50, 100, 300])
    rg = R * (n / 1.3) ** (1 / 1.78)
    df, k0 = m.fit_fractal_ensemble(n, rg, R)
    assert df == pytest.approx(1.78, rel=1e-10)
    assert k0 == pytest.approx(1.3, rel=1e-10)


# ---------------------------------------------------------------------------------- contacts
def test_coordination_chain_and_default_gap():
    n = 10
    assert m.coordination_number(chain(n), R) == pytest.approx(2 * (n - 1) / n)
    assert m.default_gap(R) == pytest.approx(R / 10)
    # Spheres 0.05 r apart are within the default r/10 gap, 0.2 r apart are not.
    x = chain(2)
    x[1, 0] += 0.05 * R
    assert m.coordination_number(x, R) == pytest.approx(1.0)
    x[1, 0] += 0.15 * R
    assert m.coordination_number(x, R) == 0.0
    assert m.coordination_number(x, R, gap=0.3 * R) == pytest.approx(1.0)


def test_coordination_cube_counts_face_neighbours_only():
    # 3 axes x 3 x 3 lines x 2 bonds = 54 pairs; diagonals have a gap of 0.83 r.
    assert m.coordination_number(cube3(), R) == pytest.approx(2 * 54 / 27)


def test_pairs_count_overlaps_and_radii_shapes():
    x = np.array([[0.0, 0, 0], [1.5 * R, 0, 0], [10 * R, 0, 0]])
    pairs, gaps = m.pairs_within_gap(x, R, 0.0, return_gaps=True)
    assert pairs.tolist() == [[0, 1]]
    assert gaps[0] == pytest.approx(-0.5 * R)
    assert m.pairs_within_gap(x, np.full(3, R), 0.0).tolist() == [[0, 1]]
    assert m.pairs_within_gap(x[:1], R, 1.0).shape == (0, 2)
    with pytest.raises(ValueError):
        m.pairs_within_gap(x, np.ones(2), 0.0)


def test_clusters_two_disconnected_parts_and_singleton():
    a = chain(3)
    b = chain(4) + [0, 20 * R, 0]
    lone = np.array([[50 * R, 0, 0]])
    x = np.vstack((a, lone, b))
    labels, sizes = m.clusters(x, R)
    assert labels.tolist() == [0, 0, 0, 1, 2, 2, 2, 2]
    assert sizes.tolist() == [3, 1, 4]
    assert sizes[labels].tolist() == [3, 3, 3, 1, 4, 4, 4, 4]


# ---------------------------------------------------------------------------------- volumes
def test_aggregate_volume_subtracts_lens():
    d = 1.5 * R
    x = np.array([[0.0, 0, 0], [d, 0, 0]])
    lens = np.pi / 12 * (4 * R + d) * (2 * R - d) ** 2  # equal-sphere lens, textbook form
    sphere = 4 / 3 * np.pi * R**3
    assert m.aggregate_volume(x, R) == pytest.approx(2 * sphere - lens, rel=1e-12)
    assert m.aggregate_volume(x, R, subtract_overlaps=False) == pytest.approx(2 * sphere, rel=1e-12)
    # A small sphere wholly inside a big one adds nothing.
    x2 = np.array([[0.0, 0, 0], [0.2 * R, 0, 0]])
    assert m.aggregate_volume(x2, np.array([R, 0.5 * R])) == pytest.approx(sphere, rel=1e-12)


@pytest.mark.parametrize("method", ["exact", "sampled"])
def test_convexity_3d_single_sphere_is_one(method):
    assert m.convexity_3d(np.zeros((1, 3)), R, method=method) == pytest.approx(1.0, abs=1e-12)


def test_convexity_3d_dimer_exact():
    # Hull of two touching spheres: a capsule, (4/3) pi r^3 + pi r^2 (2r).
    assert m.convexity_3d(chain(2), R) == pytest.approx((8 / 3) / (4 / 3 + 2), rel=1e-12)


def test_convexity_3d_cube_exact_and_sampled():
    # Hull = 4r cube + faces x r + quarter cylinders on 12 edges + one ball: (160 + 40 pi / 3) r^3.
    expected = 36 * np.pi / (160 + 40 * np.pi / 3)
    assert m.convexity_3d(cube3(), R) == pytest.approx(expected, rel=1e-12)
    sampled = m.convexity_3d(cube3(), R, method="sampled")
    assert sampled == pytest.approx(expected, rel=1e-3)
    assert sampled <= expected  # the sampled hull errs on the large side


def test_convexity_3d_flat_and_linear_aggregates():
    line = chain(5)
    assert m.convex_hull_volume(line, R) == pytest.approx(np.pi * R**2 * 8 * R + 4 / 3 * np.pi * R**3, rel=1e-12)
    g = np.array([0.0, 2.0]) * R
    square = np.array(np.meshgrid(g, g, [0.0])).reshape(3, -1).T
    # Planar polygon: 2 r A + (pi / 2) r^2 P + (4/3) pi r^3 with A = 4 r^2, P = 8 r.
    expected = 2 * R * 4 * R**2 + 0.5 * np.pi * R**2 * 8 * R + 4 / 3 * np.pi * R**3
    assert m.convex_hull_volume(square, R) == pytest.approx(expected, rel=1e-12)
    assert m.convex_hull_volume(square, R, method="sampled") == pytest.approx(expected, rel=1e-3)


def test_hull_of_two_unequal_spheres_sampled_vs_analytic():
    r1, r2, d = 2.0, 1.0, 2.5
    x = np.array([[0.0, 0, 0], [0.3, d * 0.6, d * 0.8]])  # oblique axis
    s = (r1 - r2) / d
    c = np.sqrt(1 - s * s)
    cap = lambda h, rr: np.pi * h * h * (3 * rr - h) / 3  # noqa: E731
    rho1, rho2 = r1 * c, r2 * c
    length = d * c * c
    expected = cap(r1 * (1 + s), r1) + cap(r2 * (1 - s), r2) + np.pi * length * (rho1**2 + rho1 * rho2 + rho2**2) / 3
    x[1] = x[1] / np.linalg.norm(x[1]) * d
    got = m.convex_hull_volume(x, np.array([r1, r2]))
    assert got == pytest.approx(expected, rel=1e-3)
    with pytest.raises(ValueError):
        m.convex_hull_volume(x, np.array([r1, r2]), method="exact")


@pytest.mark.parametrize("seed", [0, 1])
def test_sampled_hull_within_stated_error_of_exact(seed):
    x = random_walk_aggregate(60, seed)
    exact = m.convex_hull_volume(x, R)
    sampled = m.convex_hull_volume(x, R, method="sampled")
    assert 0.0 <= sampled / exact - 1.0 < 1e-3


def _all_points_at_once(x, r, samples):
    """The sampled hull the way it was built before it was streamed: every sphere's samples in one qhull."""
    from scipy.spatial import ConvexHull

    pts = (x[:, None, :] + r[:, None, None] * samples[None, :, :]).reshape(-1, x.shape[1])
    return ConvexHull(pts).volume


def test_streamed_sampled_hull_equals_all_at_once(monkeypatch):
    # Polydisperse random walk: the candidate filter drops interior spheres and, with blocks of 3 spheres,
    # the hull is built in many blocks; neither may change it beyond rounding.
    x = random_walk_aggregate(120, 3)
    r = R * (0.7 + 0.6 * np.random.default_rng(3).random(len(x)))
    q, _ = m._principal_coordinates(x, r.max())
    u = m._corrected_sphere_samples(256)
    expected = _all_points_at_once(q, r, u)
    one_block = m.convex_hull_volume(x, r, method="sampled", n_points=256)
    monkeypatch.setattr(m, "HULL_CHUNK_POINTS", 3 * 256)
    streamed = m.convex_hull_volume(x, r, method="sampled", n_points=256)
    assert one_block == pytest.approx(expected, rel=1e-13)
    assert streamed == pytest.approx(expected, rel=1e-13)
    keep = m._hull_candidates(q, r, 3, u)
    assert 0 < keep.sum() < len(x)  # the filter is exercised


def test_streamed_sampled_hull_area_equals_all_at_once(monkeypatch):
    x = random_walk_aggregate(120, 4)
    r = R * (0.7 + 0.6 * np.random.default_rng(4).random(len(x)))
    c = x[:, [0, 2]] - x[:, [0, 2]].mean(axis=0)
    expected = _all_points_at_once(c, r, m._corrected_circle_samples(512))
    monkeypatch.setattr(m, "HULL_CHUNK_POINTS", 2 * 512)
    assert m.projected_hull_area(x, r, "xz") == pytest.approx(expected, rel=1e-13)


def test_union_area_in_blocks_equals_one_block(monkeypatch):
    # The disc union is resolved UNION_BLOCK discs at a time (memory O(block)); blocks of 3 discs and
    # neighbour tables split down to single discs give the one-block area, stacked identical discs included.
    x = np.concatenate([random_walk_aggregate(90, 6), np.zeros((3, 3))])
    r = R * (0.6 + 0.8 * np.random.default_rng(6).random(len(x)))
    r[-3:] = r[-1]  # three identical discs on top of each other
    one = {p: m.projected_union_area(x, r, p) for p in m.PLANES}
    monkeypatch.setattr(m, "UNION_BLOCK", 3)
    monkeypatch.setattr(m, "_NEIGHBOUR_CELLS", 1)
    for plane, area in one.items():
        assert m.projected_union_area(x, r, plane) == pytest.approx(area, rel=1e-12)


def test_candidate_depth_is_blocked(monkeypatch):
    # The (points x facets) distances are computed in row blocks; one row per block gives the same depths.
    x = random_walk_aggregate(80, 5)
    from scipy.spatial import ConvexHull

    hull = ConvexHull(x)
    whole = -(x @ hull.equations[:, :3].T + hull.equations[:, 3]).max(axis=1)
    monkeypatch.setattr(m, "_DEPTH_BLOCK", 1)
    np.testing.assert_allclose(m._depth_inside_hull(x, hull), whole, rtol=0, atol=1e-12 * R)


# ---------------------------------------------------------------------------------- 2-D
def test_convexity_2d_single_disc_is_one():
    c = m.convexity_2d_all(np.zeros((1, 3)), R)
    assert c == pytest.approx({"xy": 1.0, "xz": 1.0, "yz": 1.0, "mean": 1.0}, abs=1e-12)


def test_convexity_2d_chain_per_plane():
    n = 4
    x = chain(n)
    # Along x: stadium hull 2 L r + pi r^2 with L = 2 r (n - 1); end-on (yz) all discs coincide.
    expected = n * np.pi / (4 * (n - 1) + np.pi)
    c = m.convexity_2d_all(x, R)
    assert c["xy"] == pytest.approx(expected, rel=1e-12)
    assert c["xz"] == pytest.approx(expected, rel=1e-12)
    assert c["yz"] == pytest.approx(1.0, rel=1e-12)
    assert c["mean"] == pytest.approx((2 * expected + 1) / 3, rel=1e-12)


def test_convexity_2d_cube():
    # Every projection is a 3 x 3 grid of touching discs inside a rounded 4r square.
    c = m.convexity_2d_all(cube3(), R)
    for plane in ("xy", "xz", "yz"):
        assert c[plane] == pytest.approx(9 * np.pi / (32 + np.pi), rel=1e-12)


def test_union_area_two_overlapping_discs():
    d = 1.2 * R
    x = np.array([[0.0, 0, 0], [0.0, d, 0]])
    lens = 2 * R * R * np.arccos(d / (2 * R)) - 0.5 * d * np.sqrt(4 * R * R - d * d)
    assert m.projected_union_area(x, R, "xy") == pytest.approx(2 * np.pi * R * R - lens, rel=1e-12)
    assert m.projected_union_area(x, R, "xz") == pytest.approx(np.pi * R * R, rel=1e-12)


def test_union_area_three_discs_against_raster():
    x = np.array([[0.0, 0, 0], [1.3, 0.2, 0], [0.6, 1.1, 0]])
    r = np.array([1.0, 0.8, 0.9])
    got = m.projected_union_area(x, r, "xy")
    g = np.linspace(-1.2, 2.3, 1401)
    gx, gy = np.meshgrid(g, g)
    inside = np.zeros_like(gx, dtype=bool)
    for (cx, cy, _), rr in zip(x, r):
        inside |= (gx - cx) ** 2 + (gy - cy) ** 2 <= rr * rr
    raster = inside.sum() * (g[1] - g[0]) ** 2
    assert got == pytest.approx(raster, rel=2e-3)


def test_union_area_ring_with_hole_against_raster():
    t = 2 * np.pi * np.arange(12) / 12
    x = np.column_stack((3 * np.cos(t), 3 * np.sin(t), np.zeros(12)))
    got = m.projected_union_area(x, 0.9, "xy")
    g = np.linspace(-4.0, 4.0, 1601)
    gx, gy = np.meshgrid(g, g)
    inside = np.zeros_like(gx, dtype=bool)
    for cx, cy, _ in x:
        inside |= (gx - cx) ** 2 + (gy - cy) ** 2 <= 0.81
    assert not inside[800, 800]  # the hole is there
    assert got == pytest.approx(inside.sum() * (g[1] - g[0]) ** 2, rel=2e-3)


def test_sampled_hull_area_within_stated_error():
    x = chain(20)
    r = R * (1 + 1e-9 * np.arange(20))  # polydisperse by a hair: takes the sampled path
    err = m.projected_hull_area(x, r, "xy") / m.projected_hull_area(x, R, "xy") - 1
    assert 0.0 <= err < 1.3e-5


def test_hull_area_two_unequal_discs_vs_analytic():
    r1, r2, d = 2.0, 1.0, 2.5
    x = np.array([[0.0, 0, 0], [d, 0, 0]])
    a = np.arcsin((r1 - r2) / d)
    expected = r1 * r1 * (np.pi + 2 * a) / 2 + r2 * r2 * (np.pi - 2 * a) / 2 + (r1 + r2) * d * np.cos(a)
    assert m.projected_hull_area(x, np.array([r1, r2]), "xy") == pytest.approx(expected, rel=1e-5)


def test_convexity_2d_rejects_unknown_plane():
    with pytest.raises(ValueError):
        m.convexity_2d(chain(2), R, "xw")


# ---------------------------------------------------------------------------------- misc
def test_bounding_box_and_neck_fraction():
    b = m.bounding_box(chain(3), np.array([R, R, 2 * R]))
    assert b["min"] == pytest.approx([-R, -2 * R, -2 * R])
    assert b["max"] == pytest.approx([6 * R, 2 * R, 2 * R])
    assert b["extent"] == pytest.approx([7 * R, 4 * R, 4 * R])
    assert m.neck_fraction(3, 4) == 0.75
    assert m.neck_fraction(0, 0) == 0.0  # no necks inserted: 0, not NaN


def test_functions_reject_bad_input():
    with pytest.raises(ValueError):
        m.radius_of_gyration(np.zeros((0, 3)))
    with pytest.raises(ValueError):
        m.coordination_number(np.zeros((2, 2)), R)
    with pytest.raises(ValueError):
        m.aggregate_volume(chain(2), -R)


def test_restructure_morphology_measures_the_aggregate_not_a_drifted_fragment():
    """A two-primary fragment (held together by its neck) 400 nm from a compact 4-primary aggregate: Rg and
    convexity are those of the aggregate alone, the neck joins the fragment across its 2 nm gap, and the
    cluster count says the fragment is there."""
    from sootdem_cli.modes.restructure import morphology

    r = 14e-9
    body = np.array([[0, 0, 0], [2 * r, 0, 0], [r, np.sqrt(3) * r, 0], [r, r / np.sqrt(3), 2 * np.sqrt(2 / 3) * r]])
    fragment = np.array([[400e-9, 0, 0], [400e-9 + 2 * r + 2e-9, 0, 0]])
    x = np.vstack([body, fragment])
    radius = np.full(len(x), r)
    necks = np.array([[4, 5]])
    m = morphology(x, radius, 0.1 * r, necks)
    alone = morphology(body, radius[:4], 0.1 * r, np.empty((0, 2), np.int64))
    assert m["largest_cluster"] == 4 and m["n_clusters"] == 2
    for key in ("radius_of_gyration", "coordination_number", "convexity_3d", "convexity_2d_mean"):
        assert m[key] == pytest.approx(alone[key], rel=1e-12)
    assert morphology(x, radius, 0.1 * r, np.empty((0, 2), np.int64))["n_clusters"] == 3
