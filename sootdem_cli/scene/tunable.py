r"""``method = "tunable"``: aggregates with a prescribed fractal dimension Df and prefactor k0.

The idea is that of FracVAL (Morán et al., Comput. Phys. Commun. 239 (2019) 225), implemented here from
its description: small sub-clusters are grown by particle-cluster aggregation (PCA, one monomer at a time)
and then merged pairwise, similar sizes first, by cluster-cluster aggregation (CCA). Every join places the
two parts at the centre-of-mass distance Gamma that makes the joined cluster obey the fractal law exactly,
so the final aggregate satisfies it to rounding error, not merely on average.

Definitions (all consistent with one another)
-------------------------------------------------
* Monomer masses m_i are proportional to r_i^3 (equal density).
* Radius of gyration, mass weighted, about the mass-weighted centre of mass c:

      Rg^2 = sum_i m_i |x_i - c|^2 / sum_i m_i                       (rg_definition = "centres", default)
      Rg^2 = sum_i m_i (|x_i - c|^2 + 3/5 r_i^2) / sum_i m_i         (rg_definition = "spheres")

  For equal spheres "centres" is exactly the reference's R_g (model.md §13: centres only, no sphere
  term), which is what the rest of sootdem reports, so the default generator's k0 means what an analysis
  of its output will measure. "spheres" adds each primary's own gyration radius, a convention some
  tunable-aggregation codes use; a k0 quoted from the literature is only comparable under the definition
  it was fitted with.
* Fractal law: N = k0 (Rg / a)^Df, with a the geometric mean of the N monomer radii actually drawn (for
  sigma_g = 1, a = r_mean). A cluster C of n monomers has the target Rg = a_C (n / k0)^(1/Df) with a_C the
  geometric mean of its own radii, so a cluster that happens to hold large primaries is not asked to be as
  compact as one of small primaries; the last join holds every primary, so there a_C = a.

The join distance Gamma
-----------------------
Put cluster 1 (n1 monomers, mass M1, gyration radius Rg1 about its own centre) at the origin and
cluster 2 (n2, M2, Rg2) with its centre at distance Gamma. The merged centre is at M2 Gamma / M from
cluster 1's (M = M1 + M2) and, by the parallel-axis theorem applied to each part (the 3/5 r^2 terms, if
present, are additive and unchanged),

      M Rg3^2 = M1 Rg1^2 + M1 (M2 Gamma / M)^2 + M2 Rg2^2 + M2 (M1 Gamma / M)^2
              = M1 Rg1^2 + M2 Rg2^2 + (M1 M2 / M) Gamma^2.

Setting Rg3 = Rg_{n1+n2} from the fractal law and solving,

      Gamma^2 = M^2 / (M1 M2) Rg3^2 - (M / M2) Rg1^2 - (M / M1) Rg2^2.

For equal monomers the masses become the counts n1, n2, n = n1 + n2 (FracVAL's formula). Rg1 and Rg2 are
the parts' *measured* gyration radii, so a sub-cluster that missed its own target (small clusters cannot
always meet it, e.g. a touching dimer) is corrected at the next join. PCA is the case n2 = 1 (Rg2 = 0, or
sqrt(3/5) r for "spheres").

Contact search
--------------
A join must also make one monomer i of cluster 1 touch one monomer j of cluster 2 (centre distance
s = r_i + r_j) without any other overlap. With d1_i = |x_i - c1| and d2_j = |x_j - c2|, x_j must lie at a
distance D from c1 that is in [|d1_i - s|, d1_i + s] (it touches i) and in [|Gamma - d2_j|, Gamma + d2_j]
(c2 is at Gamma from c1 and at d2_j from x_j); a pair (i, j) is a candidate when the two intervals
intersect. This test only involves distances, so it is orientation independent. For a random candidate:
draw D in the intersection (leaning to its outer end, which pushes less of cluster 2 into cluster 1), put x_j on the circle of points at s from x_i and D from c1, put c2 on the
circle of points at Gamma from c1 and d2_j from x_j, turn a randomly oriented cluster 2 so that its
monomer j points from c2 to x_j, and spin it about that line. Several such placements are tested at once
for overlaps (brute force for small clusters, cKDTree for large ones); the first clean one is kept.
If none is clean another candidate is tried, up to ``max_attempts`` per join.

Only the last join fixes the aggregate's Rg; earlier ones may miss their target and are corrected later.
So when no candidate can realise Gamma at all (the target asks for more or less extension than the two
parts can give) Gamma is moved to the nearest value that can be realised ("clamped"), and when a join
finds no overlap-free placement at its target within an eighth of its attempts Gamma is enlarged step by
step towards full extension ("relaxed": more extended placements interpenetrate less). Both are counted in
the report. The last join is never clamped or relaxed: if it fails, the whole aggregate is regrown with
fresh random numbers (``max_restarts`` times) before a RunError says so.

Layout: the primaries are split into a power of two of PCA sub-clusters of about ``pca_size``, so every CCA
level joins halves of equal size.

Envelope (measured, 3 seeds each, default settings, N = 200 and 1000): every target with Df = 1.5-2.2,
k0 = 1.0-1.8, sigma_g = 1-1.5 succeeds except Df = 2.2 with k0 = 1.8 and sigma_g = 1.5. At Df = 2.4,
N = 200 succeeds for k0 <= 1.3 with sigma_g <= 1.25, N = 1000 only for k0 = 1.0 with sigma_g <= 1.25
(k0 = 1.3 monodisperse: 2 seeds of 3). More compact targets cannot be packed by random joins of touching
spheres and end in a RunError once the bounded retries are spent (5-30 s). N = 1000 at Df = 1.78,
k0 = 1.3 takes about 0.25 s, N = 150 about 0.05 s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import connected_components
from scipy.sparse import coo_matrix
from scipy.spatial import cKDTree

from sootdem_cli.errors import DeckError, RunError

__all__ = ["tunable_aggregate"]

# relative N = k0 (Rg/a)^Df deviation the final aggregate must meet (the construction gives ~1e-14)
_LAW_TOL = 1e-9
# gap (relative to the smaller radius) allowed between the two monomers of each construction contact
_CONTACT_GAP_TOL = 1e-6
# placements tested together per candidate pair
_N_VARIANTS = 16
# D = lo + (hi - lo) U^_D_POWER: leaning towards the outer end of the admissible range puts x_j further
# from A's centre, so less of B is pushed into A (measured: N = 200, Df = 2.4, k0 = 1.3, sigma_g = 1.25
# failed 2 seeds of 3 with uniform D, 0 of 3 with 0.5, and polydisperse runs took half the time)
_D_POWER = 0.5
# a relaxed join spends max_attempts / _RELAX_FIRST tries at its target Gamma, then max_attempts /
# _RELAX_EACH at each enlarged Gamma, these fractions of the way to full extension
_RELAX_FIRST = 8
_RELAX_EACH = 16
_RELAX_STEPS = (0.03, 0.1, 0.2, 0.35, 0.5, 0.75, 1.0)
# above this many (placements x monomer pairs) the overlap test goes through a KD-tree
_BRUTE_LIMIT = 200_000


class _JoinFailed(Exception):
    pass


@dataclass
class _Cluster:
    ids: np.ndarray     # global monomer indices
    pos: np.ndarray     # (n, 3) in units of a, relative to the cluster's centre of mass
    rad: np.ndarray     # (n,) in units of a
    mass: np.ndarray    # (n,) proportional to rad^3
    rg2: float          # squared gyration radius (units of a), definition as chosen

    @property
    def n(self) -> int:
        return int(self.ids.shape[0])

    @property
    def m(self) -> float:
        return float(self.mass.sum())


# --------------------------------------------------------------------------------------------------
# small geometry helpers (vectorised over the leading axis)
# --------------------------------------------------------------------------------------------------

def _rg2(pos: np.ndarray, rad: np.ndarray, mass: np.ndarray, spheres: bool) -> tuple[np.ndarray, float]:
    """Centre of mass and squared gyration radius."""
    mtot = mass.sum()
    c = (mass[:, None] * pos).sum(axis=0) / mtot
    d2 = ((pos - c) ** 2).sum(axis=1)
    if spheres:
        d2 = d2 + 0.6 * rad * rad
    return c, float((mass * d2).sum() / mtot)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross spends most of its time validating axes on these tiny arrays
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def _perp_basis(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing each unit vector u (M, 3) to an orthonormal basis."""
    helper = np.zeros_like(u)
    use_y = np.abs(u[:, 0]) > 0.9
    helper[~use_y, 0] = 1.0
    helper[use_y, 1] = 1.0
    e1 = _unit(helper - (helper * u).sum(axis=1, keepdims=True) * u)
    e2 = _cross(u, e1)
    return e1, e2


def _random_units(rng: np.random.Generator, m: int) -> np.ndarray:
    return _unit(rng.normal(size=(m, 3)))


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    # a normalised 4-d Gaussian is a uniformly distributed unit quaternion
    w, x, y, z = _unit(rng.normal(size=4))
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _skew(k: np.ndarray) -> np.ndarray:
    s = np.zeros(k.shape[:-1] + (3, 3))
    s[..., 0, 1], s[..., 0, 2] = -k[..., 2], k[..., 1]
    s[..., 1, 0], s[..., 1, 2] = k[..., 2], -k[..., 0]
    s[..., 2, 0], s[..., 2, 1] = -k[..., 1], k[..., 0]
    return s


def _align(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotations (M, 3, 3) taking the unit vector p (3,) onto each unit vector q (M, 3)."""
    m = q.shape[0]
    k = _cross(np.broadcast_to(p, q.shape), q)
    cos = q @ p
    eye = np.broadcast_to(np.eye(3), (m, 3, 3))
    kx = _skew(k)
    out = np.empty((m, 3, 3))
    ok = cos > -1.0 + 1e-12
    out[ok] = eye[ok] + kx[ok] + (kx[ok] @ kx[ok]) / (1.0 + cos[ok])[:, None, None]
    if not np.all(ok):
        # antiparallel: half a turn about any axis perpendicular to p
        w, _ = _perp_basis(p[None, :])
        out[~ok] = 2.0 * np.outer(w[0], w[0]) - np.eye(3)
    return out


def _spin(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations (M, 3, 3) by angle (M,) about unit axis (M, 3) (Rodrigues)."""
    c = np.cos(angle)[:, None, None]
    s = np.sin(angle)[:, None, None]
    return c * np.eye(3) + s * _skew(axis) + (1.0 - c) * axis[:, :, None] * axis[:, None, :]


# --------------------------------------------------------------------------------------------------
# the join
# --------------------------------------------------------------------------------------------------

def _overlap_free(a_pos, a_rad, tree_a, p, b_rad, tol) -> np.ndarray:
    """Which of the M placements p (M, nB, 3) of cluster B overlap nothing in A beyond tol."""
    m, nb, _ = p.shape
    na = a_pos.shape[0]
    if m * nb * na <= _BRUTE_LIMIT:
        d = np.linalg.norm(p[:, :, None, :] - a_pos[None, None, :, :], axis=-1)
        allowed = (b_rad[:, None] + a_rad[None, :]) - tol * np.minimum(b_rad[:, None], a_rad[None, :])
        return ~np.any(d < allowed[None], axis=(1, 2))
    flat = p.reshape(-1, 3)
    rb = np.tile(b_rad, m)
    reach = float(a_rad.max() + b_rad.max())
    # equal radii: the nearest centre decides; otherwise look at a few and confirm the crowded points
    equal = a_rad.min() == a_rad.max()
    k = 1 if equal else min(8, na)
    dist, idx = tree_a.query(flat, k=k, distance_upper_bound=reach)
    dist = dist.reshape(len(flat), k)
    idx = idx.reshape(len(flat), k)
    found = np.isfinite(dist)
    ra = a_rad[np.where(found, idx, 0)]
    allowed = ra + rb[:, None] - tol * np.minimum(ra, rb[:, None])
    bad_pt = np.any(found & (dist < allowed), axis=1)
    crowded = np.flatnonzero(found[:, -1] & ~bad_pt) if not equal else np.zeros(0, dtype=np.int64)
    if crowded.size:
        lists = tree_a.query_ball_point(flat[crowded], reach)
        lengths = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        near = np.fromiter((i for x in lists for i in x), dtype=np.int64, count=int(lengths.sum()))
        q = np.repeat(crowded, lengths)
        dq = np.linalg.norm(a_pos[near] - flat[q], axis=1)
        rq = a_rad[near]
        hit = dq < rq + rb[q] - tol * np.minimum(rq, rb[q])
        bad_pt[q[hit]] = True
    return ~bad_pt.reshape(m, nb).any(axis=1)


# Elements of one block of a (monomers of A x monomers of B) pair matrix: the joins look at every pair, and
# the last join of 10^5 primaries has 2.5e9 of them (20 GB a matrix); in row blocks it needs 8 MB.
_PAIR_BLOCK = 1 << 20


def _row_blocks(na: int, nb: int):
    rows = max(1, _PAIR_BLOCK // max(1, nb))
    for start in range(0, na, rows):
        yield start, min(na, start + rows)


def _nearest_feasible_gamma(gamma, d1, d2, ra, rb) -> float:
    # Gamma is realisable by pair (i, j) iff max(|d1-s| - d2, d2 - (d1+s), 0) <= Gamma <= d1 + s + d2
    best, best_err = None, np.inf
    for a, b in _row_blocks(len(d1), len(d2)):
        s = ra[a:b, None] + rb[None, :]
        lo1 = np.abs(d1[a:b, None] - s)
        hi1 = d1[a:b, None] + s
        g_lo = np.maximum(np.maximum(lo1 - d2[None, :], d2[None, :] - hi1), 0.0)
        g_hi = hi1 + d2[None, :]
        clipped = np.clip(gamma, g_lo, g_hi)
        k = int(np.argmin(np.abs(clipped - gamma)))
        err = abs(clipped.flat[k] - gamma)
        if err < best_err:  # strict: the first of equal candidates in row-major order, as one argmin
            best, best_err = float(clipped.flat[k]), err
    return best


def _pair_bounds(gamma, d1, d2, ra, rb):
    """The admissible range [lo, hi] of |x_j| for the pairs (i, j) of rows d1 (any block) and all of d2,
    and which pairs have one."""
    s = ra[:, None] + rb[None, :]
    lo = np.maximum(np.abs(d1[:, None] - s), np.abs(gamma - d2[None, :]))
    hi = np.minimum(d1[:, None] + s, gamma + d2[None, :])
    # a hair of slack so that a Gamma clamped onto an interval end keeps its own pair
    return lo, np.maximum(hi, lo), lo <= hi + 1e-12 * (1.0 + gamma), s


class _Candidates:
    """The candidate pairs of a join, counted per monomer of A instead of listed: ``size`` of them, the
    k-th in row-major (i, j) order found by recomputing row i alone."""

    def __init__(self, gamma, d1, d2, ra, rb):
        self.gamma, self.d1, self.d2, self.ra, self.rb = gamma, d1, d2, ra, rb
        counts = np.empty(len(d1), dtype=np.int64)
        for a, b in _row_blocks(len(d1), len(d2)):
            counts[a:b] = _pair_bounds(gamma, d1[a:b], d2, ra[a:b], rb)[2].sum(axis=1)
        self.end = np.cumsum(counts)
        self.size = int(self.end[-1]) if len(self.end) else 0

    def pair(self, k: int):
        """(i, j, s_ij, lo_ij, hi_ij) of the k-th candidate."""
        i = int(np.searchsorted(self.end, k, side="right"))
        start = int(self.end[i - 1]) if i else 0
        lo, hi, ok, s = _pair_bounds(self.gamma, self.d1[i:i + 1], self.d2, self.ra[i:i + 1], self.rb)
        j = int(np.flatnonzero(ok[0])[k - start])
        return i, j, float(s[0, j]), float(lo[0, j]), float(hi[0, j])


def _try_place(ca, cb, d1, d2, gamma, cand, tree_a, rng, tol):
    """One candidate pair, _N_VARIANTS random placements; returns (positions of B, i, j) or None."""
    nv = _N_VARIANTS
    i, j, sij, lo_ij, hi_ij = cand.pair(int(rng.integers(cand.size)))

    # x_j: at sij from x_i and at distance D from A's centre
    dist = lo_ij + (hi_ij - lo_ij) * rng.uniform(size=nv) ** _D_POWER
    xi = ca.pos[i]
    if d1[i] > 1e-12:
        u = xi / d1[i]
        cos_t = np.clip((dist ** 2 - d1[i] ** 2 - sij ** 2) / (2.0 * sij * d1[i]), -1.0, 1.0)
        sin_t = np.sqrt(1.0 - cos_t ** 2)
        e1, e2 = _perp_basis(u[None, :])
        beta = rng.uniform(0.0, 2.0 * np.pi, size=nv)
        nrm = cos_t[:, None] * u + sin_t[:, None] * (np.cos(beta)[:, None] * e1 + np.sin(beta)[:, None] * e2)
    else:
        nrm = _random_units(rng, nv)
    xj = xi + sij * nrm

    if cb.n == 1:
        # a single primary: its centre is x_j, and |x_j| = D = Gamma by construction
        placed = xj[:, None, :]
        ok = np.flatnonzero(_overlap_free(ca.pos, ca.rad, tree_a, placed, cb.rad, tol))
        return None if ok.size == 0 else (placed[int(ok[0])], i, j)

    # B's centre: at Gamma from A's centre and at d2_j from x_j
    dj = np.linalg.norm(xj, axis=1)
    if np.any(dj < 1e-12):
        return None
    uj = xj / dj[:, None]
    g2 = d2[j]
    alpha = (gamma ** 2 - g2 ** 2 + dj ** 2) / (2.0 * dj)
    # Gamma^2 - alpha^2 in factored (Heron) form: the naive difference leaves a rounding residue whose
    # square root (~1e-8 Gamma) would open the contact when the circle shrinks to a point
    rho2 = (g2 - dj + gamma) * (g2 + dj - gamma) * (dj + gamma - g2) * (dj + gamma + g2) / (4.0 * dj * dj)
    rho = np.sqrt(np.maximum(rho2, 0.0))
    f1, f2 = _perp_basis(uj)
    phi = rng.uniform(0.0, 2.0 * np.pi, size=nv)
    cb_pos = alpha[:, None] * uj + rho[:, None] * (np.cos(phi)[:, None] * f1 + np.sin(phi)[:, None] * f2)

    # B's orientation: random, then monomer j turned onto the line from B's centre to x_j, then spun
    q = _random_rotation(rng)
    b = cb.pos @ q.T
    if g2 > 1e-12:
        v = _unit(xj - cb_pos)
        rot = _spin(v, rng.uniform(0.0, 2.0 * np.pi, size=nv)) @ _align(b[j] / g2, v)
    else:
        rot = np.stack([_random_rotation(rng) for _ in range(nv)])
    turned = np.einsum("mab,kb->mka", rot, b)
    # pin monomer j exactly on x_j: the contact is then exact and Gamma carries the rounding instead
    placed = xj[:, None, :] + (turned - turned[:, j:j + 1, :])

    if tree_a is not None and cb.n > 64:
        # overlaps cluster around the new contact: screen every placement with B's primaries nearest to
        # j first, so that most failing placements are dropped at a fraction of the full test's cost
        near_j = np.argsort(np.linalg.norm(cb.pos - cb.pos[j], axis=1))[:max(16, cb.n // 8)]
        keep = np.flatnonzero(_overlap_free(ca.pos, ca.rad, tree_a, placed[:, near_j], cb.rad[near_j], tol))
        if keep.size == 0:
            return None
        placed = placed[keep]
    ok = np.flatnonzero(_overlap_free(ca.pos, ca.rad, tree_a, placed, cb.rad, tol))
    if ok.size == 0:
        return None
    return placed[int(ok[0])], i, j


def _join(ca: _Cluster, cb: _Cluster, law: tuple[float, float], spheres: bool, rng, tol: float,
          max_attempts: int, relax: bool) -> tuple[_Cluster, tuple[int, int], int, int]:
    """Join cb onto ca at the fractal-law distance.

    Returns (cluster, contact ids, failed tries, how): how = 0 at the target Gamma, 1 when the target was
    out of geometric reach and Gamma was moved to the nearest reachable value, 2 when (relax only) no
    overlap-free placement existed at the target and Gamma was enlarged towards full extension.
    """
    k0, df = law
    n = ca.n + cb.n
    ma, mb = ca.m, cb.m
    mt = ma + mb
    # each cluster's own geometric-mean radius, so a cluster of large primaries is not asked to be
    # as compact as one of small primaries; the last join uses all primaries, i.e. the aggregate's a
    a_c = math.exp((np.log(ca.rad).sum() + np.log(cb.rad).sum()) / n)
    rg3_2 = a_c * a_c * (n / k0) ** (2.0 / df)
    gamma2 = mt * mt / (ma * mb) * rg3_2 - mt / mb * ca.rg2 - mt / ma * cb.rg2
    gamma = math.sqrt(max(gamma2, 0.0))

    d1 = np.linalg.norm(ca.pos, axis=1)
    d2 = np.linalg.norm(cb.pos, axis=1)
    ra, rb = ca.rad, cb.rad
    how = 0
    cand = _Candidates(gamma, d1, d2, ra, rb)
    if cand.size == 0:
        gamma = _nearest_feasible_gamma(gamma, d1, d2, ra, rb)
        how = 1
        cand = _Candidates(gamma, d1, d2, ra, rb)

    # the schedule of Gammas: the target first; a relaxed join then walks out to full extension
    schedule = [(gamma, max_attempts)]
    if relax:
        g_max = max(float((d1[a:b, None] + (ra[a:b, None] + rb[None, :]) + d2[None, :]).max())
                    for a, b in _row_blocks(len(d1), len(d2)))
        if g_max > gamma:
            # small clusters that fail a few tries at the target rarely succeed later: move on early
            first = max(1, max_attempts // _RELAX_FIRST)
            each = max(2, max_attempts // _RELAX_EACH)
            schedule = [(gamma, first)] + [(gamma + (g_max - gamma) * f, each) for f in _RELAX_STEPS]

    tree_a = cKDTree(ca.pos) if ca.n * cb.n * _N_VARIANTS > _BRUTE_LIMIT else None
    fails = 0
    for k, (g, tries) in enumerate(schedule):
        if k:
            cand = _Candidates(g, d1, d2, ra, rb)
            if cand.size == 0:
                continue
        for _ in range(tries):
            hit = _try_place(ca, cb, d1, d2, g, cand, tree_a, rng, tol)
            if hit is None:
                fails += 1
                continue
            placed, i, j = hit
            pos = np.concatenate([ca.pos, placed])
            rad = np.concatenate([ca.rad, cb.rad])
            mass = np.concatenate([ca.mass, cb.mass])
            c, rg2 = _rg2(pos, rad, mass, spheres)
            merged = _Cluster(ids=np.concatenate([ca.ids, cb.ids]), pos=pos - c, rad=rad, mass=mass, rg2=rg2)
            return merged, (int(ca.ids[i]), int(cb.ids[j])), fails, (2 if k else how)
    raise _JoinFailed(f"no overlap-free contact found joining clusters of {ca.n} and {cb.n} primaries "
                      f"in {fails} attempts")


def _monomer(gid: int, radius: float, spheres: bool) -> _Cluster:
    return _Cluster(ids=np.array([gid]), pos=np.zeros((1, 3)), rad=np.array([radius]),
                    mass=np.array([radius ** 3]), rg2=0.6 * radius * radius if spheres else 0.0)


def _grow(rad: np.ndarray, law, spheres, rng, tol, max_attempts, pca_size, stats) -> tuple[_Cluster, list]:
    """PCA sub-clusters of about pca_size primaries, then pairwise CCA, similar sizes first."""
    n = rad.shape[0]
    # a power of two of sub-clusters makes every CCA join one of two equal-sized halves, the case the
    # Gamma formula handles best (a small cluster joined to a large one barely moves the Rg)
    n_sub = 2 ** max(0, int(round(math.log2(max(n / pca_size, 1.0)))))
    bounds = np.linspace(0, n, n_sub + 1).round().astype(int)
    contacts = []
    clusters = []
    def join(a, b):
        # only the last join fixes the aggregate's Rg: the others may miss and be corrected later
        final = a.n + b.n == n
        cl, contact, fails, how = _join(a, b, law, spheres, rng, tol, max_attempts, relax=not final)
        contacts.append(contact)
        stats["retries"] += fails
        if cl.n >= 3:  # a dimer's distance is fixed: not a miss
            stats["clamped"] += how == 1
            stats["relaxed"] += how == 2
        if final:
            stats["final_how"] = how
        return cl

    for lo, hi in zip(bounds[:-1], bounds[1:]):
        cl = _monomer(int(lo), float(rad[lo]), spheres)
        for g in range(lo + 1, hi):
            cl = join(cl, _monomer(g, float(rad[g]), spheres))
        clusters.append(cl)
    while len(clusters) > 1:
        clusters.sort(key=lambda c: c.n)
        nxt = []
        for k in range(0, len(clusters) - 1, 2):
            nxt.append(join(clusters[k + 1], clusters[k]))  # the larger one stays put
        if len(clusters) % 2:
            nxt.append(clusters[-1])
        clusters = nxt
    return clusters[0], contacts


# --------------------------------------------------------------------------------------------------
# public entry point
# --------------------------------------------------------------------------------------------------

def _check_params(n, df, k0, r_mean, sigma_g, overlap_tol, max_attempts, max_restarts, pca_size,
                  rg_definition):
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise DeckError(f"n_part must be an integer >= 1, got {n!r}", key="generate.n_part")
    for key, value in (("df", df), ("k0", k0), ("sigma_g", sigma_g), ("overlap_tol", overlap_tol)):
        if not isinstance(value, (int, float, np.integer, np.floating)) or not math.isfinite(float(value)):
            raise DeckError(f"{key} must be a finite number, got {value!r}", key=f"generate.{key}")
    if not 1.0 < float(df) < 3.0:
        raise DeckError(f"df must lie strictly between 1 and 3, got {df!r}", key="generate.df",
                        fix="fresh flame soot has df = 1.78 (with k0 = 1.3)")
    if float(k0) <= 0.0:
        raise DeckError(f"k0 must be > 0, got {k0!r}", key="generate.k0", fix="e.g. k0 = 1.3")
    if not (isinstance(r_mean, (int, float, np.integer, np.floating)) and math.isfinite(float(r_mean))
            and float(r_mean) > 0.0):
        raise DeckError(f"the primary radius must be a positive length, got {r_mean!r}",
                        key="material.r_part", fix="e.g. r_part = 14e-9")
    if float(sigma_g) < 1.0:
        raise DeckError(f"sigma_g is a geometric standard deviation and must be >= 1, got {sigma_g!r}",
                        key="generate.sigma_g", fix="1.0 gives monodisperse primaries")
    if float(overlap_tol) < 0.0:
        raise DeckError(f"overlap_tol must be >= 0, got {overlap_tol!r}", key="generate.overlap_tol")
    for key, value in (("max_attempts", max_attempts), ("max_restarts", max_restarts),
                       ("pca_size", pca_size)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < (
                0 if key == "max_restarts" else 1):
            raise DeckError(f"{key} must be an integer >= {0 if key == 'max_restarts' else 1}, got {value!r}",
                            key=f"generate.{key}")
    if rg_definition not in ("centres", "spheres"):
        raise DeckError(f"rg_definition must be 'centres' or 'spheres', got {rg_definition!r}",
                        key="generate.rg_definition")


def _chain_limit(n: int, df: float, k0: float, spheres: bool) -> None:
    """Equal spheres cannot be more extended than a straight touching chain: reject such targets."""
    if n < 3:
        return
    rg2_chain = (n * n - 1) / 3.0 + (0.6 if spheres else 0.0)  # chain of unit spheres, pitch 2
    rg2_target = (n / k0) ** (2.0 / df)
    if rg2_target > rg2_chain:
        raise DeckError(
            f"N = {n} primaries with df = {df} and k0 = {k0} need Rg = {math.sqrt(rg2_target):.3g} r, more "
            f"than a straight chain of touching spheres ({math.sqrt(rg2_chain):.3g} r)",
            key="generate.df", fix="raise df or k0 (or use more primaries)")


def tunable_aggregate(n, df, k0, r_mean, sigma_g=1.0, rng=None, overlap_tol=1e-6, max_attempts=200,
                      *, max_restarts=3, pca_size=16, rg_definition="centres"):
    """Grow an aggregate of ``n`` primaries with N = k0 (Rg/a)^Df holding exactly (see the module doc).

    Parameters (SI): r_mean is the geometric mean primary radius (m); sigma_g the geometric standard
    deviation of log-normal radii (1.0 = monodisperse); rng a numpy Generator (or an int seed);
    overlap_tol the largest overlap allowed between any two primaries, relative to the smaller radius;
    max_attempts candidate contacts tried per join (16 placements each); max_restarts regrowths after a
    failed join; pca_size the size of the particle-cluster-grown sub-clusters; rg_definition "centres"
    (the reference's R_g for equal spheres, mass weighted otherwise) or "spheres" (plus 3/5 r_i^2).

    Returns (positions (N, 3) m centred on the centre of mass, radii (N,) m, report). Report keys: n,
    df_target, k0_target, rg (m), rg_definition, r_geo (m, the a of the law), df_achieved
    (ln(N/k0)/ln(Rg/a)), law_rel_dev ((N - k0 (Rg/a)^Df)/N), law_enforced (False for N <= 2, whose
    shape is fixed), max_rel_overlap (over all pairs, relative to the smaller radius), max_contact_gap
    (over the construction contacts, relative to the smaller radius), contacts ((N-1, 2) int64: the
    touching pairs the growth created, a spanning tree), n_retries (candidate contacts that had no
    overlap-free placement, regrowths included), n_gamma_clamped and n_gamma_relaxed (joins of three or
    more primaries that missed their own target, see the module doc), n_restarts, sigma_g, r_mean,
    pca_size.

    Raises DeckError (key generate.<name>, or material.r_part for r_mean) for bad parameters and
    RunError when no aggregate meeting the target was found within the retry bounds.
    """
    _check_params(n, df, k0, r_mean, sigma_g, overlap_tol, max_attempts, max_restarts, pca_size,
                  rg_definition)
    n, df, k0 = int(n), float(df), float(k0)
    # the construction contact itself is exact only to rounding, so a zero tolerance means "rounding"
    r_mean, sigma_g, tol = float(r_mean), float(sigma_g), max(float(overlap_tol), 1e-12)
    spheres = rg_definition == "spheres"
    if sigma_g == 1.0:
        _chain_limit(n, df, k0, spheres)
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(rng)

    if sigma_g > 1.0:
        radii = r_mean * np.exp(math.log(sigma_g) * rng.standard_normal(n))
    else:
        radii = np.full(n, r_mean)
    a = float(np.exp(np.mean(np.log(radii))))
    rad = radii / a

    stats = {"retries": 0, "clamped": 0, "relaxed": 0, "final_how": 0}
    restarts = 0
    failure = ""
    while True:
        try:
            if n == 1:
                cl, contacts = _monomer(0, float(rad[0]), spheres), []
            else:
                cl, contacts = _grow(rad, (k0, df), spheres, rng, tol, int(max_attempts), int(pca_size),
                                     stats)
            if stats["final_how"] and n >= 3:
                raise _JoinFailed("the last join could not realise the distance the fractal law needs")
            break
        except _JoinFailed as exc:
            failure = str(exc)
            if restarts >= max_restarts:
                raise RunError(
                    f"tunable aggregation failed for N = {n}, df = {df}, k0 = {k0}, sigma_g = {sigma_g} "
                    f"after {restarts} regrowths: {failure}; compact targets (df >= 2.4, or df = 2.2 with a "
                    f"large k0 and sigma_g) are beyond what random joins of touching, non-overlapping "
                    f"spheres can pack (lower df, k0 or sigma_g)") from None
            restarts += 1
            stats.update(clamped=0, relaxed=0, final_how=0)

    order = np.argsort(cl.ids)
    pos = cl.pos[order] * a
    rad_out = cl.rad[order] * a
    contacts = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    contacts = np.sort(contacts, axis=1)
    contacts = contacts[np.lexsort((contacts[:, 1], contacts[:, 0]))]
    return pos, rad_out, _verify(pos, rad_out, contacts, n, df, k0, a, spheres, tol, stats, restarts,
                                 r_mean, sigma_g, int(pca_size), rg_definition)


def _verify(pos, rad, contacts, n, df, k0, a, spheres, tol, stats, restarts, r_mean, sigma_g, pca_size,
            rg_definition) -> dict:
    """Check what the construction promises; a RunError here is a bug, not bad luck."""
    mass = (rad / a) ** 3
    com, rg2 = _rg2(pos / a, rad / a, mass, spheres)
    rg = math.sqrt(rg2) * a
    if n >= 2:
        df_achieved = math.log(n / k0) / math.log(rg / a) if rg > a * (1 + 1e-12) or rg < a * (1 - 1e-12) \
            else float("nan")
        law_dev = (n - k0 * (rg / a) ** df) / n
    else:
        df_achieved = law_dev = float("nan")

    max_ov = 0.0
    if n >= 2:
        pairs = cKDTree(pos).query_pairs(2.0 * float(rad.max()), output_type="ndarray")
        if pairs.size:
            d = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
            ov = (rad[pairs[:, 0]] + rad[pairs[:, 1]] - d) / np.minimum(rad[pairs[:, 0]], rad[pairs[:, 1]])
            max_ov = float(max(0.0, ov.max()))
    max_gap = 0.0
    if contacts.shape[0]:
        i, j = contacts[:, 0], contacts[:, 1]
        g = (np.linalg.norm(pos[i] - pos[j], axis=1) - rad[i] - rad[j]) / np.minimum(rad[i], rad[j])
        max_gap = float(np.max(np.abs(g)))
        graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
        n_comp = connected_components(graph, directed=False)[0]
    else:
        n_comp = n

    problems = []
    if n >= 3 and not abs(law_dev) < _LAW_TOL:
        problems.append(f"N = k0 (Rg/a)^Df is off by {law_dev:.3g} (relative)")
    if max_ov > tol:
        problems.append(f"primaries overlap by {max_ov:.3g} r (allowed {tol:.3g})")
    if max_gap > _CONTACT_GAP_TOL:
        problems.append(f"a construction contact has a gap of {max_gap:.3g} r")
    if n_comp != 1 or contacts.shape[0] != n - 1:
        problems.append(f"the aggregate is not connected ({n_comp} parts)")
    if np.linalg.norm(com) > 1e-9:
        problems.append("the aggregate is not centred on its centre of mass")
    if problems:
        raise RunError("tunable aggregate failed its checks: " + "; ".join(problems))

    return {
        "n": n,
        "df_target": df,
        "k0_target": k0,
        "rg": rg,
        "rg_definition": rg_definition,
        "r_geo": a,
        "df_achieved": df_achieved,
        "law_rel_dev": law_dev,
        "law_enforced": n >= 3,
        "max_rel_overlap": max_ov,
        "max_contact_gap": max_gap,
        "contacts": contacts,
        "n_retries": int(stats["retries"]),
        "n_gamma_clamped": int(stats["clamped"]),
        "n_gamma_relaxed": int(stats["relaxed"]),
        "n_restarts": int(restarts),
        "sigma_g": sigma_g,
        "r_mean": r_mean,
        "pca_size": pca_size,
    }
