"""Morphology of one aggregate: pure functions of primary positions and radii.

Every function takes ``x`` (N, 3) centre positions in m and, where needed, ``r`` radii in m (an (N,)
array or one scalar for a monodisperse aggregate). Everything is SI. The reference implementation
(soot-dem, soot-dem-gui; ``shared/docs/reference_io.md`` §7, ``model.md`` §13) is followed where it defines
a quantity; where we depart from it or where the reference has nothing, the docstring says so.

Accuracy summary (checked by ``tests/test_morphology.py``):

* ``convexity_3d``/``convex_hull_volume``: exact (Steiner formula) for monodisperse aggregates; for
  polydisperse ones a volume-corrected Fibonacci sampling that overestimates the hull volume by 0 to
  1e-3 relative at the default ``n_points=2048`` (2e-4 to 4e-4 for fractal and compact aggregates, 8.5e-4
  for a flat plate, the worst case; the single sphere is exact to rounding), so convexity comes out low
  by as much.
* ``convexity_2d``: union area exact (boundary-arc integration); hull area exact for monodisperse
  aggregates, otherwise area-corrected polygon sampling that overestimates the hull area by 0 to 1.3e-5
  relative at the default ``n_boundary=512`` (the worst case is a straight chain).
* ``aggregate_volume``: exact when no point lies inside three or more spheres.

Memory: everything here is O(N) with a small constant (it runs at every dump of a restructuring run).
The sampled hulls drop the spheres and discs that cannot reach the hull (exactly, see
``_hull_candidates``) and hand qhull the rest ``HULL_CHUNK_POINTS`` points at a time, keeping only the hull
vertices between blocks; the result is the all-at-once hull to rounding (1e-15 relative, tested).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sootdem_cli import pairs as pair_search
from sootdem_cli.pairs import connected_labels

__all__ = [
    "center_of_mass",
    "radius_of_gyration",
    "fractal_dimension",
    "fit_fractal_ensemble",
    "pairs_within_gap",
    "default_gap",
    "coordination_number",
    "clusters",
    "aggregate_volume",
    "convex_hull_volume",
    "convexity_3d",
    "projected_union_area",
    "projected_hull_area",
    "convexity_2d",
    "convexity_2d_all",
    "bounding_box",
    "neck_fraction",
    "PLANES",
]

#: Projection planes: name -> the two coordinate axes kept.
PLANES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}

_FOUR_THIRDS_PI = 4.0 / 3.0 * np.pi


# --------------------------------------------------------------------------------------------- inputs
def _positions(x, dim=3) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != dim:
        raise ValueError(f"positions must have shape (N, {dim}), got {x.shape}")
    if x.shape[0] == 0:
        raise ValueError("an aggregate needs at least one primary")
    return x


def _radii(r, n: int) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.shape != (n,):
        raise ValueError(f"radii must be a scalar or have shape ({n},), got {r.shape}")
    if np.any(r <= 0.0):
        raise ValueError("radii must be positive")
    return r


def _is_monodisperse(r: np.ndarray) -> bool:
    return bool(np.ptp(r) <= 1e-12 * r.max())


# ------------------------------------------------------------------------------------- mass and size
def center_of_mass(x, r=None, mass_weighted: bool = False) -> np.ndarray:
    """Centre of the aggregate (m), shape (3,).

    ``mass_weighted=False`` (default) is the unweighted mean of the centres, as the reference computes it.
    ``mass_weighted=True`` weights each primary by its mass, taken proportional to r^3 (uniform density);
    it needs ``r`` and equals the unweighted mean for monodisperse aggregates.
    """
    x = _positions(x)
    if not mass_weighted:
        return x.mean(axis=0)
    if r is None:
        raise ValueError("mass_weighted=True needs the radii r")
    m = _radii(r, x.shape[0]) ** 3
    return (m[:, None] * x).sum(axis=0) / m.sum()


def radius_of_gyration(x, r=None, definition: str = "centres") -> float:
    """Radius of gyration (m).

    ``definition="centres"``: Rg = sqrt(mean_i |x_i - x_cm|^2) over the unweighted centres, with no
    sphere self-term: the reference's definition (point masses; ``r`` is ignored).

    ``definition="spheres"``: the radius of gyration of the solid spheres, mass weighted with m_i ~ r_i^3,
    Rg^2 = sum_i m_i (|x_i - x_cm,m|^2 + 3/5 r_i^2) / sum_i m_i, where x_cm,m is the mass-weighted centre
    and 3/5 r^2 is a solid sphere's own squared radius of gyration. A single sphere gives sqrt(3/5) r.
    """
    x = _positions(x)
    if definition == "centres":
        d = x - x.mean(axis=0)
        return float(np.sqrt(np.mean(np.einsum("ij,ij->i", d, d))))
    if definition == "spheres":
        if r is None:
            raise ValueError('definition="spheres" needs the radii r')
        r = _radii(r, x.shape[0])
        m = r**3
        d = x - (m[:, None] * x).sum(axis=0) / m.sum()
        return float(np.sqrt(np.sum(m * (np.einsum("ij,ij->i", d, d) + 0.6 * r**2)) / m.sum()))
    raise ValueError(f'definition must be "centres" or "spheres", got {definition!r}')


def fractal_dimension(n, rg, r_mean, k0: float = 1.3) -> float:
    """Fractal dimension Df from the fractal law N = k0 (Rg / r)^Df for a given prefactor k0.

    Df = ln(N / k0) / ln(Rg / r). Not computed by the reference at all (our addition). The answer
    depends on which Rg is passed (the fractal-law literature, and the AFM paper's k0 = 1.3, Df = 1.78
    check, use the centres' Rg). Returns NaN where the law cannot be inverted (Rg <= r, e.g. a single
    primary).
    """
    ratio = float(rg) / float(r_mean)
    if not np.isfinite(ratio) or ratio <= 1.0 or n <= 0 or k0 <= 0.0:
        return float("nan")
    return float(np.log(float(n) / k0) / np.log(ratio))


def fit_fractal_ensemble(n, rg, r_mean) -> tuple[float, float]:
    """Fit (Df, k0) of N = k0 (Rg / r)^Df over an ensemble of aggregates.

    Ordinary least squares of ln N against ln(Rg / r); ``n``, ``rg`` and ``r_mean`` are sequences with
    one entry per aggregate (``r_mean`` may be a scalar). Needs at least two distinct Rg / r values.
    Returns (Df, k0).
    """
    n = np.asarray(n, dtype=np.float64)
    ratio = np.asarray(rg, dtype=np.float64) / np.asarray(r_mean, dtype=np.float64)
    if n.shape != ratio.shape or n.size < 2:
        raise ValueError("need at least two aggregates with matching n and rg")
    lx = np.log(ratio)
    if np.ptp(lx) == 0.0:
        raise ValueError("all aggregates have the same Rg / r: the law's slope is undetermined")
    df, ln_k0 = np.polyfit(lx, np.log(n), 1)
    return float(df), float(np.exp(ln_k0))


# ---------------------------------------------------------------------------------------- contacts
def default_gap(r) -> float:
    """The default coordination gap (deck.derived.default_coordination_gap) of the mean radius (m)."""
    from sootdem_cli.deck.derived import default_coordination_gap

    return default_coordination_gap(float(np.mean(r)))


def pairs_within_gap(x, r, gap: float, return_gaps: bool = False):
    """Pairs (i < j) of primaries whose surface gap |x_i - x_j| - r_i - r_j is <= ``gap`` (m).

    Overlapping pairs (negative gap) count. A KD-tree finds every pair within the largest possible centre
    distance 2 max(r) + gap, then the exact gap filters them. Returns an (K, 2) int array sorted
    lexicographically, plus the (K,) gaps if ``return_gaps``. Exactly touching spheres have a gap of
    rounding size: pass a small positive ``gap`` to count them reliably. (sootdem_cli.pairs.pairs_within_gap,
    with the positions and radii checked and a scalar radius broadcast.)
    """
    x = _positions(x)
    return pair_search.pairs_within_gap(x, _radii(r, x.shape[0]), gap, return_gaps)


def coordination_number(x, r, gap: float | None = None, pairs=None) -> float:
    """Mean number of neighbours: 2 * (pairs with surface gap <= ``gap``) / N.

    The reference GUI's definition (overlaps count). ``gap`` defaults to mean(r) / 10, the GUI's
    threshold. A straight chain of N touching spheres gives 2 (N - 1) / N. ``pairs``: those pairs, found
    already by pairs_within_gap at this gap (a dump that also writes their pairs_per_primary searches once).
    """
    x = _positions(x)
    if pairs is None:
        r = _radii(r, x.shape[0])
        pairs = pairs_within_gap(x, r, default_gap(r) if gap is None else gap)
    return 2.0 * len(pairs) / x.shape[0]


def pairs_per_primary(pairs, n: int) -> np.ndarray:
    """Per primary of n, how many of the (K, 2) ``pairs`` it is in: of pairs_within_gap's, the neighbours within
    the gap of its surface (the VTU `coordination` field, whose mean is coordination_number at the same gap);
    of the necks, its neck count."""
    return np.bincount(np.asarray(pairs, np.int64).reshape(-1), minlength=n)


def clusters(x, r, gap: float | None = None, bonds=None) -> tuple[np.ndarray, np.ndarray]:
    """Connected components of the graph joining primaries with surface gap <= ``gap`` (m), and the pairs
    ``bonds`` ((k, 2) primary indices, e.g. necks) whatever their gap.

    Isolated primaries are singleton clusters, as in the reference. ``gap`` defaults to mean(r) / 10.
    Returns ``(labels, sizes)``: labels (N,) ints in 0..n_clusters-1 (numbered in order of each
    cluster's lowest primary index, so primary 0 is always in cluster 0) and sizes (n_clusters,) with
    ``sizes[labels[i]]`` the size of primary i's cluster.
    """
    x = _positions(x)
    r = _radii(r, x.shape[0])
    gap = default_gap(r) if gap is None else gap
    n = x.shape[0]
    pairs = pairs_within_gap(x, r, gap)
    if bonds is not None and len(bonds):
        pairs = np.concatenate([pairs.reshape(-1, 2), np.asarray(bonds, np.int64).reshape(-1, 2)])
    _, labels = connected_labels(n, pairs)
    return labels, np.bincount(labels).astype(np.int64)


# ------------------------------------------------------------------------------------------ volumes
def _lens_volume(d, r1, r2):
    """Volume shared by two spheres at centre distance d (vectorised)."""
    d, r1, r2 = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (d, r1, r2)))
    out = np.zeros(d.shape)
    inside = d <= np.abs(r1 - r2)
    out[inside] = _FOUR_THIRDS_PI * np.minimum(r1, r2)[inside] ** 3
    lens = ~inside & (d < r1 + r2)
    dl, a, b = d[lens], r1[lens], r2[lens]
    out[lens] = np.pi * (a + b - dl) ** 2 * (dl**2 + 2.0 * dl * (a + b) - 3.0 * (a - b) ** 2) / (12.0 * dl)
    return out


def aggregate_volume(x, r, subtract_overlaps: bool = True) -> float:
    """Volume of the primaries (m^3).

    sum_i (4/3) pi r_i^3 minus, with ``subtract_overlaps``, the lens volume of every overlapping pair.
    That is the exact volume of the union of the spheres as long as no point lies in three or more
    spheres (a point in k spheres is subtracted k(k-1)/2 times instead of k-1, so triple overlaps make it
    too small). ``subtract_overlaps=False`` is the reference's N (4/3) pi r^3.
    """
    x = _positions(x)
    r = _radii(r, x.shape[0])
    vol = float(np.sum(_FOUR_THIRDS_PI * r**3))
    if subtract_overlaps and x.shape[0] > 1:
        pairs, gaps = pairs_within_gap(x, r, 0.0, return_gaps=True)
        pairs = pairs[gaps < 0.0]
        if len(pairs):
            d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
            vol -= float(np.sum(_lens_volume(d, r[pairs[:, 0]], r[pairs[:, 1]])))
    return vol


def _principal_coordinates(x: np.ndarray, scale: float) -> tuple[np.ndarray, int]:
    """Centred coordinates on the principal axes, and the number of axes with real extent."""
    c = x - x.mean(axis=0)
    if x.shape[0] == 1:
        return c, 0
    # Eigenvectors of the 3 x 3 scatter matrix rather than an SVD of c: always three axes, even for N < 3.
    _, axes = np.linalg.eigh(c.T @ c)
    q = c @ axes[:, ::-1]
    extent = np.ptp(q, axis=0)
    # Relative tolerance: a thickness of 1e-9 of the aggregate size changes the Steiner volume by
    # about as much, so treating it as flat is exact to that order and spares qhull a sliver.
    tol = 1e-9 * max(extent.max(initial=0.0), scale)
    return q, int(np.sum(extent > tol))


def _steiner_hull_volume(x: np.ndarray, r: float) -> float:
    """Exact volume of the convex hull of equal spheres: the Minkowski sum of the centres' hull and a ball.

    Steiner: V(P + rB) = V(P) + S(P) r + (r^2 / 2) sum_edges L_e theta_e + (4/3) pi r^3, with theta_e the
    exterior dihedral angle at edge e (the angle between the two facets' outward normals).
    """
    from scipy.spatial import ConvexHull, QhullError

    q, rank = _principal_coordinates(x, r)
    ball = _FOUR_THIRDS_PI * r**3
    if rank == 0:
        return ball
    if rank == 1:
        return np.pi * r**2 * float(np.ptp(q[:, 0])) + ball
    if rank == 3:
        try:
            hull = ConvexHull(q)
        except QhullError:
            rank = 2
    if rank == 2:
        hull2 = ConvexHull(q[:, :2])
        # In 2-D qhull's "volume" is the area and its "area" the perimeter.
        return 2.0 * r * hull2.volume + 0.5 * np.pi * r**2 * hull2.area + ball
    normals = hull.equations[:, :3]
    edge_term = 0.0
    for k in range(3):
        nb = hull.neighbors[:, k]
        once = np.arange(len(nb)) < nb  # each edge is seen from both facets; count it once
        others = [j for j in range(3) if j != k]
        a = hull.simplices[once, others[0]]
        b = hull.simplices[once, others[1]]
        length = np.linalg.norm(q[a] - q[b], axis=1)
        n1, n2 = normals[once], normals[nb[once]]
        # atan2 of sine and cosine, not arccos: coplanar facet pairs (every triangulated flat face) must
        # give an angle of rounding size, and arccos(1 - eps) is sqrt(2 eps) ~ 1e-8.
        sin_t = np.linalg.norm(np.cross(n1, n2), axis=1)
        cos_t = np.einsum("ij,ij->i", n1, n2)
        edge_term += float(np.sum(length * np.arctan2(sin_t, cos_t)))
    return hull.volume + hull.area * r + 0.5 * r**2 * edge_term + ball


def _fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly equal-area unit vectors, both poles included (z = +1 for the first, -1 for the last)."""
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - 2.0 * i / (n - 1)
    rho = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack((rho * np.cos(phi), rho * np.sin(phi), z))


@lru_cache(maxsize=8)
def _corrected_sphere_samples(n: int) -> np.ndarray:
    """Fibonacci samples pushed out radially so that their hull has exactly a unit ball's volume.

    An inscribed polytope always misses volume (about 5.4 / n relative for n points); scaling the
    vertices by (V_ball / V_polytope)^(1/3) removes that bias exactly for one sphere and, on average,
    for the spherical parts of any hull.
    """
    from scipy.spatial import ConvexHull

    u = _fibonacci_sphere(n)
    return u * (_FOUR_THIRDS_PI / ConvexHull(u).volume) ** (1.0 / 3.0)


#: Points handed to qhull at once when a hull of sampled spheres or discs is built: 2^16 points is 1.5 MB of
#: coordinates (and some tens of MB inside qhull) whatever the size of the aggregate.
HULL_CHUNK_POINTS = 1 << 16
#: Elements of one block of the (primaries x facets) signed-distance matrix of the centres' hull (8 MB).
_DEPTH_BLOCK = 1 << 20


def _depth_inside_hull(q: np.ndarray, hull) -> np.ndarray:
    """Distance of each point of ``q`` inside the hull (negative outside), in row blocks: the whole
    (points x facets) matrix would be N x F doubles, 1.2 GB for 1.5e5 primaries and 1000 facets."""
    normals, offsets = hull.equations[:, :-1], hull.equations[:, -1]
    depth = np.empty(q.shape[0])
    rows = max(1, _DEPTH_BLOCK // max(1, len(offsets)))
    for start in range(0, q.shape[0], rows):
        block = q[start:start + rows]
        depth[start:start + rows] = -(block @ normals.T + offsets).max(axis=1)
    return depth


def _hull_candidates(q: np.ndarray, r: np.ndarray, rank: int, samples: np.ndarray) -> np.ndarray:
    """Which spheres (discs) can put a sample point on the hull of all the sampled spheres.

    A sphere inside the hull of the others adds nothing. Every sample of sphere i lies at r_i |u| from its
    centre, and the sampled polytope of a sphere contains the ball of radius r inr(u) (inr: the inradius of
    the unit samples' hull). The spheres at the vertices of the centres' hull H are kept, so the hull of the
    kept samples contains H + min(r) inr(u) B; sphere i's samples are inside it when its centre lies at
    depth >= r_i |u| - min(r) inr(u) inside H. Dropping those spheres leaves the hull unchanged (to qhull's
    rounding), it only spares qhull their points.
    """
    from scipy.spatial import ConvexHull, QhullError

    keep = np.ones(q.shape[0], dtype=bool)
    dim = q.shape[1]
    if rank < dim or q.shape[0] <= dim:
        return keep
    try:
        hull = ConvexHull(q[:, :dim])
    except QhullError:
        return keep
    reach, inradius = _sample_reach(samples.tobytes(), samples.shape)
    depth = _depth_inside_hull(q, hull)
    keep = depth < r * reach - r.min() * inradius + 1e-12 * r.max()
    keep[hull.vertices] = True
    return keep


@lru_cache(maxsize=8)
def _sample_reach(data: bytes, shape: tuple) -> tuple[float, float]:
    """(largest |u|, inradius of the hull of u) of the unit samples u."""
    from scipy.spatial import ConvexHull

    u = np.frombuffer(data).reshape(shape)
    return float(np.linalg.norm(u, axis=1).max()), float(-ConvexHull(u).equations[:, -1].max())


def _sampled_hull(centres: np.ndarray, radii: np.ndarray, samples: np.ndarray):
    """Convex hull of the points centres_i + radii_i samples_k, built HULL_CHUNK_POINTS points at a time.

    The hull of a union is the hull of the union of the parts' hull vertices, so each block of spheres is
    hulled together with the vertices kept so far and only the new vertices are kept: memory stays that of
    one block plus the hull (whose vertices are about one sphere's samples plus a few per sphere on the
    hull), instead of every sphere's samples at once. One block gives exactly the all-at-once hull.
    """
    from scipy.spatial import ConvexHull

    per = max(1, HULL_CHUNK_POINTS // len(samples))
    kept = np.empty((0, centres.shape[1]))
    hull = None
    for start in range(0, centres.shape[0], per):
        c, rad = centres[start:start + per], radii[start:start + per]
        pts = (c[:, None, :] + rad[:, None, None] * samples[None, :, :]).reshape(-1, centres.shape[1])
        if len(kept):
            pts = np.concatenate((kept, pts))
        hull = ConvexHull(pts)
        kept = pts[hull.vertices]
    return hull


def _sampled_hull_volume(x: np.ndarray, r: np.ndarray, n_points: int) -> float:
    q, rank = _principal_coordinates(x, r.max())
    u = _corrected_sphere_samples(int(n_points))
    keep = _hull_candidates(q, r, rank, u)
    return float(_sampled_hull(q[keep], r[keep], u).volume)


def convex_hull_volume(x, r, *, method: str = "auto", n_points: int = 2048) -> float:
    """Volume (m^3) of the convex hull of the spheres (not of their centres).

    ``method="exact"`` (monodisperse only) uses the Steiner formula for the Minkowski sum of the centres'
    hull with a ball: exact to rounding, degenerate (single, collinear, coplanar) aggregates included.
    ``method="sampled"`` samples ``n_points`` points per sphere on a Fibonacci lattice (both poles
    included; unlike the reference's 32 x 32 polar grid, which crowds the north pole and never samples
    the south one) and takes scipy's ConvexHull. The points sit on a sphere slightly larger than r, chosen
    so that one sphere's sampled hull has exactly its volume. That leaves the flat and cylindrical parts of
    an aggregate's hull pushed out by about 0.9e-3 r at 2048 points, so the volume comes out high by 0 to
    1e-3 relative (error about 1.75 / n_points on a flat plate, the worst case; 2e-4 to 4e-4 on chains,
    fractal and compact aggregates; measured against the exact formula and the analytic hull of two
    unequal spheres). ``"auto"`` is exact for monodisperse aggregates, sampled otherwise.
    """
    x = _positions(x)
    r = _radii(r, x.shape[0])
    mono = _is_monodisperse(r)
    if method == "auto":
        method = "exact" if mono else "sampled"
    if method == "exact":
        if not mono:
            raise ValueError('method="exact" needs equal radii; use "sampled" or "auto"')
        return float(_steiner_hull_volume(x, float(r.mean())))
    if method == "sampled":
        if n_points < 4:
            raise ValueError("n_points must be at least 4")
        return _sampled_hull_volume(x, r, n_points)
    raise ValueError(f'method must be "auto", "exact" or "sampled", got {method!r}')


def convexity_3d(x, r, *, method: str = "auto", n_points: int = 2048, subtract_overlaps: bool = True) -> float:
    """3-D convexity: aggregate volume / volume of the convex hull of the spheres (dimensionless, <= 1).

    Numerator: :func:`aggregate_volume` (pairwise lens overlaps subtracted unless ``subtract_overlaps``
    is False, which reproduces the reference). Denominator: :func:`convex_hull_volume` (see there for
    ``method`` and ``n_points``). One sphere gives 1 (exact for the default method; 1 to rounding with
    ``"sampled"`` too). The reference samples a 32 x 32 grid without correction, so its hull is too
    small and its convexity slightly too high.
    """
    return aggregate_volume(x, r, subtract_overlaps) / convex_hull_volume(x, r, method=method, n_points=n_points)


# --------------------------------------------------------------------------------------- projections
def _project(x, plane: str) -> np.ndarray:
    if plane not in PLANES:
        raise ValueError(f"plane must be one of {sorted(PLANES)}, got {plane!r}")
    return _positions(x)[:, list(PLANES[plane])]


def _arc_integral(cx, cy, rad, t1, t2):
    """(1/2) of the contour integral of (x dy - y dx) along a circle arc from angle t1 to t2 (ccw)."""
    return 0.5 * (rad * rad * (t2 - t1) + rad * cx * (np.sin(t2) - np.sin(t1)) - rad * cy * (np.cos(t2) - np.cos(t1)))


#: Discs whose boundary arcs are resolved together by the union area (their neighbour lists, a few MB).
UNION_BLOCK = 2048


#: Largest (discs x neighbours) table of one neighbour query (8 MB of indices and as much of distances).
_NEIGHBOUR_CELLS = 1 << 20


def _neighbours(tree, c: np.ndarray, lo: int, hi: int, reach: float) -> tuple[np.ndarray, np.ndarray]:
    """(owner, other) for every disc ``owner`` in lo..hi-1 and every other disc within ``reach`` of it."""
    counts = tree.query_ball_point(c[lo:hi], reach, return_length=True)
    k = int(counts.max())
    if (hi - lo) * k > _NEIGHBOUR_CELLS and hi - lo > 1:
        mid = (lo + hi) // 2
        a, b = _neighbours(tree, c, lo, mid, reach), _neighbours(tree, c, mid, hi, reach)
        return np.concatenate((a[0], b[0])), np.concatenate((a[1], b[1]))
    _, idx = tree.query(c[lo:hi], k=k, distance_upper_bound=reach)
    idx = np.asarray(idx, dtype=np.int64).reshape(hi - lo, k)
    owner = np.broadcast_to(np.arange(lo, hi, dtype=np.int64)[:, None], idx.shape)
    keep = (idx < c.shape[0]) & (idx != owner)  # a missing neighbour has index n
    return owner[keep], idx[keep]


def _disc_union_area(c: np.ndarray, r: np.ndarray) -> float:
    """Exact area of a union of discs by Green's theorem over the uncovered boundary arcs.

    UNION_BLOCK discs at a time, each with the discs within reach of it (both orders of every pair), so that
    memory is O(block) however many discs overlap in the projection: all pairs at once took about 100 bytes
    a pair, and a projected 10^5-primary aggregate has 1.7 million of them.
    """
    n = c.shape[0]
    c = c - c.mean(axis=0)  # keeps the arc terms, which cancel in the sum, of modest size
    eps = 1e-12 * r.max()
    if n == 1:
        return float(np.pi * r[0] ** 2)
    from scipy.spatial import cKDTree

    tree = cKDTree(c)
    reach = 2.0 * r.max()

    def overlapping(lo, hi, reach):
        owner, other = _neighbours(tree, c, lo, hi, reach)
        d = np.linalg.norm(c[owner] - c[other], axis=1)
        near = d < r[owner] + r[other]
        owner, other, d = owner[near], other[near], d[near]
        # Disc a lies inside disc b if d + r_a <= r_b; identical discs (stacked spheres in a projection) each
        # lie inside the other, and the one with the lower index is kept.
        owner_in = d + r[owner] <= r[other] + eps
        other_in = d + r[other] <= r[owner] + eps
        return owner, other, d, owner_in, other_in

    covered = np.zeros(n, dtype=bool)
    # A disc can only lie inside one at most r_max - r_min (+ eps) away: a short search (none but stacked
    # discs for equal radii) instead of a second pass over every overlapping pair.
    inside_reach = float(r.max() - r.min()) + 2.0 * eps
    for lo in range(0, n, UNION_BLOCK):
        owner, other, _, owner_in, other_in = overlapping(lo, min(n, lo + UNION_BLOCK), inside_reach)
        covered[owner[owner_in & ~(other_in & (owner < other))]] = True

    two_pi = 2.0 * np.pi
    area = 0.0
    crossed = np.zeros(n, dtype=bool)
    for lo in range(0, n, UNION_BLOCK):
        owner, other, dd, owner_in, other_in = overlapping(lo, min(n, lo + UNION_BLOCK), reach)
        # Each crossing pair covers an arc of both circles; here, the arc of the owner.
        live = ~covered[owner] & ~covered[other] & ~owner_in & ~other_in
        owner, other, dd = owner[live], other[live], dd[live]
        if not len(owner):
            continue
        delta = c[other] - c[owner]
        centre_angle = np.arctan2(delta[:, 1], delta[:, 0])
        ro, rt = r[owner], r[other]
        half = np.arccos(np.clip((ro * ro + dd * dd - rt * rt) / (2.0 * ro * dd), -1.0, 1.0))
        start = np.mod(centre_angle - half, two_pi)
        stop = start + 2.0 * half
        # Intervals that wrap past 2 pi are unrolled into [0, 2 pi) pieces.
        wrap = stop > two_pi
        owner = np.concatenate((owner, owner[wrap]))
        s_all = np.concatenate((start, np.zeros(wrap.sum())))
        e_all = np.concatenate((np.minimum(stop, two_pi), stop[wrap] - two_pi))
        # All circles of the block at once: circle k's angles are shifted by 8 (k - lo) (8 > 2 pi), so one sort
        # orders the intervals circle by circle and one running maximum is the covered reach within each
        # circle (the reach carried over from the circle before stays below its base). Uncovered arcs are the
        # gaps between the reach and the next start.
        order = np.lexsort((s_all, owner))
        owner, s_all, e_all = owner[order], s_all[order], e_all[order]
        base = 8.0 * (owner - lo)
        reach_ = np.maximum.accumulate(e_all + base)
        gap_start = np.maximum(np.concatenate(([-np.inf], reach_[:-1])), base) - base
        gap_stop = s_all
        last = np.ones(len(owner), dtype=bool)
        last[:-1] = owner[1:] != owner[:-1]
        # the arc from each circle's last reach round to 2 pi
        gap_start = np.concatenate((gap_start, reach_[last] - base[last]))
        gap_stop = np.concatenate((gap_stop, np.full(int(last.sum()), two_pi)))
        gap_owner = np.concatenate((owner, owner[last]))
        open_ = gap_stop > gap_start
        k = gap_owner[open_]
        area += float(np.sum(_arc_integral(c[k, 0], c[k, 1], r[k], gap_start[open_], gap_stop[open_])))
        crossed[owner] = True
    # circles crossed by none: whole
    whole = ~covered & ~crossed
    area += float(np.pi * np.sum(r[whole] ** 2))
    return float(area)


def _steiner_hull_area(c: np.ndarray, r: float) -> float:
    """Exact area of the convex hull of equal discs: A(P) + perimeter(P) r + pi r^2."""
    from scipy.spatial import ConvexHull, QhullError

    q, rank = _principal_coordinates(c, r)
    disc = np.pi * r * r
    if rank == 0:
        return disc
    if rank == 2:
        try:
            hull = ConvexHull(q)
            return hull.volume + hull.area * r + disc
        except QhullError:
            pass
    return 2.0 * float(np.ptp(q[:, 0])) * r + disc


@lru_cache(maxsize=8)
def _corrected_circle_samples(m: int) -> np.ndarray:
    """m points on a circle pushed out so their polygon has exactly the unit disc's area."""
    t = 2.0 * np.pi * np.arange(m) / m
    scale = np.sqrt(np.pi / (0.5 * m * np.sin(2.0 * np.pi / m)))
    return scale * np.column_stack((np.cos(t), np.sin(t)))


def projected_union_area(x, r, plane: str = "xy") -> float:
    """Area (m^2) of the union of the primaries' projected discs on ``plane``; exact to rounding."""
    c = _project(x, plane)
    return _disc_union_area(c, _radii(r, c.shape[0]))


def projected_hull_area(x, r, plane: str = "xy", *, n_boundary: int = 512) -> float:
    """Area (m^2) of the convex hull of the projected discs on ``plane``.

    Exact (2-D Steiner formula) for equal radii. Otherwise ``n_boundary`` points per disc circle, pushed
    out so that one disc's polygon has exactly the disc's area; that pushes straight hull edges out by
    (2 pi / n)^2 / 12 r, so the area comes out high by 0 to 1.3e-5 relative at 512 (a straight chain is
    the worst case; about 1e-6 for fractal aggregates).
    """
    c = _project(x, plane)
    r = _radii(r, c.shape[0])
    if _is_monodisperse(r):
        return float(_steiner_hull_area(c, float(r.mean())))
    u = _corrected_circle_samples(int(n_boundary))
    # Centred but not rotated: the samples' orientation relative to the aggregate is part of the result.
    q = c - c.mean(axis=0)
    keep = _hull_candidates(q, r, _principal_coordinates(c, r.max())[1], u)
    return float(_sampled_hull(q[keep], r[keep], u).volume)


def convexity_2d(x, r, plane: str = "xy", *, n_boundary: int = 512) -> float:
    """2-D convexity of the projection on ``plane`` ("xy", "xz" or "yz"): projected area / hull area.

    Projected area: the exact area of the union of the projected discs (overlaps counted once).
    Hull area: the convex hull of the discs (not of their centres), see :func:`projected_hull_area`.
    One disc gives 1 (to rounding). Not in the reference (our definition,
    following what TEM/SEM studies of restructured soot report).
    """
    return projected_union_area(x, r, plane) / projected_hull_area(x, r, plane, n_boundary=n_boundary)


def convexity_2d_all(x, r, *, n_boundary: int = 512) -> dict:
    """2-D convexity on the xy, xz and yz planes and their mean: ``{"xy", "xz", "yz", "mean"}``."""
    out = {p: convexity_2d(x, r, p, n_boundary=n_boundary) for p in PLANES}
    out["mean"] = float(np.mean([out[p] for p in PLANES]))
    return out


# --------------------------------------------------------------------------------------------- misc
def bounding_box(x, r) -> dict:
    """Axis-aligned box enclosing the spheres (m): ``{"min": (3,), "max": (3,), "extent": (3,)}``."""
    x = _positions(x)
    r = _radii(r, x.shape[0])
    lo = (x - r[:, None]).min(axis=0)
    hi = (x + r[:, None]).max(axis=0)
    return {"min": lo, "max": hi, "extent": hi - lo}


def neck_fraction(n_necks, n_inserted) -> float:
    """Necking fraction: the neck count over the necks the deck inserted (before ``frac_necks`` or
    ``break_n_necks`` removed any); 0 when it inserted none."""
    if not n_inserted:
        return 0.0
    return float(n_necks) / float(n_inserted)
