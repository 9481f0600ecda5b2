"""Checks a scene must pass before the engine starts: a start that can only blow up is refused at once."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sootdem_cli.errors import DeckError
from sootdem_cli.pairs import pairs_within, pairs_within_gap

# Largest initial overlap accepted, relative to the smaller radius. A contact overlapping by 10 % of
# r = 14 nm stores k delta^2 / 2 = 1e-14 J at k = 1e4 N/m: enough to throw the pair apart at ~1 km/s.
MAX_START_OVERLAP = 0.10


def check_start_overlaps(x: np.ndarray, radius: np.ndarray, limit: float = MAX_START_OVERLAP, file=None):
    """Refuse primaries that start overlapping by more than ``limit`` of the smaller radius (naming them)."""
    if len(x) < 2:
        return
    pairs = pairs_within(x, 2.0 * float(radius.max()))
    if len(pairs) == 0:
        return
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    rel = (radius[pairs[:, 0]] + radius[pairs[:, 1]] - d) / np.minimum(radius[pairs[:, 0]], radius[pairs[:, 1]])
    bad = np.nonzero(rel > limit)[0]
    if len(bad) == 0:
        return
    worst = bad[np.argsort(rel[bad])[::-1][:3]]
    listed = ", ".join(f"{pairs[k, 0]} and {pairs[k, 1]} ({100 * rel[k]:.1f} %)" for k in worst)
    raise DeckError(f"{len(bad)} pair(s) of primaries overlap by more than {100 * limit:.0f} % of the smaller radius "
                    f"at the start, e.g. {listed}: the contact springs would throw them apart at km/s",
                    file=file, key="aggregate.path",
                    fix="separate them in the aggregate file (neck.remove_gaps = true only closes gaps and overlaps "
                        "below neck.d_crit)")


# --- time step: the spring-dashpot network's modes against the integrator's stability region ---------------
#
# The engine's step (leapfrog; dashpots on the half-step velocity, "lagged", or on the one predicted at the end
# of the step) applied to one linear mode x'' = -omega^2 x - nu x' is stable exactly where
#     (omega dt)^2 / 4 + c nu dt < 1,   c = 1/2 lagged, 1 predicted
# (the spectral radius of the step's 3x3 map of (x, v, a), _mode_map, is then <= 1; the boundary is linear in
# omega^2 and nu). An aggregate's modes are the eigenvectors of the mass-scaled stiffness and damping matrices
# K~ = M^-1/2 K M^-1/2 and C~ of its springs and dashpots (necks, touching contacts, and a wall spring on every
# primary when the scene has a substrate or a tip), so the step is stable while the largest eigenvalue of
# dt^2/4 K~ + c dt C~ stays below 1: exact for one kind of spring (C proportional to K), and for the rest a
# limit the dt ladders of tests/test_stability.py measure. A primary's neighbours lie in different directions,
# so a star of z springs in 3D is slower than a row of z + 1 primaries, which counting springs per primary
# ((z + 1) / 2 times the pair) assumes: that count refused the published deposition deck on 5-necked
# primaries that run stably.
#
# Measured (tests/test_stability.py, dt ladder 0.90, 0.97, 1.03, 1.10, 1.25 of this limit, 2026-12-18): necked rows
# and stars of 1 to 6 springs, contacts, and the published decks' scenes on dense aggregates (up to six necks),
# lagged and predicted dashpots, are all stable at 0.97 and blow up at 1.03. The check refuses above
# REFUSE_FRACTION = 1 of the limit: the margin is the ladder's +-3 %.
REFUSE_FRACTION = 1.0
ACCURATE_OMEGA_DT = 0.6


def _mode_map(omega: float, nu: float, dt: float, lagged: bool) -> np.ndarray:
    """One engine step of x'' = -omega^2 x - nu u as a linear map of (x, v, a)."""
    out = np.empty((3, 3))
    for col in range(3):
        x, v, a = np.eye(3)[col]
        vh = v + 0.5 * dt * a
        x1 = x + dt * vh
        u = vh if lagged else vh + 0.5 * dt * a
        a1 = -omega * omega * x1 - nu * u
        out[:, col] = (x1, vh + 0.5 * dt * a1, a1)
    return out


def mode_is_stable(omega: float, nu: float, dt: float, lagged: bool) -> bool:
    return float(np.abs(np.linalg.eigvals(_mode_map(omega, nu, dt, lagged))).max()) <= 1.0 + 1e-9


def damping_weight(lagged: bool) -> float:
    return 0.5 if lagged else 1.0


def largest_stable_dt(omega: float, nu: float, lagged: bool) -> float:
    """Largest dt with (omega dt)^2 / 4 + c nu dt <= 1 (the root of the quadratic)."""
    c = damping_weight(lagged) * nu
    if omega <= 0.0:
        return 1.0 / c if c > 0 else math.inf
    q = 0.25 * omega * omega
    return (-c + math.sqrt(c * c + 4.0 * q)) / (2.0 * q)


def _skew(n: np.ndarray) -> np.ndarray:
    """[n]x of each row: the matrices with [n]x u = n x u."""
    s = np.zeros((len(n), 3, 3))
    s[:, 0, 1], s[:, 0, 2] = -n[:, 2], n[:, 1]
    s[:, 1, 0], s[:, 1, 2] = n[:, 2], -n[:, 0]
    s[:, 2, 0], s[:, 2, 1] = -n[:, 1], n[:, 0]
    return s


def _pair_jacobians(x, radius, pairs, walls: bool):
    """Per pair and mode (normal, sliding, rolling, torsion) the 3 x 12 map B of the generalised velocities
    (v_i, v_j, w_i, w_j) to the mode's relative velocity; the mode's force on them is B^T f (pair.spring_pair:
    sliding torque -a n x f on both, rolling a n x f and torsion r f on i, opposite on j). For a wall the
    j columns are dropped (its normal is the row of ``x`` itself)."""
    i = pairs[:, 0]
    if walls:
        n = x
        ri = radius[i]
        rj = None
    else:
        j = pairs[:, 1]
        d = x[j] - x[i]
        n = d / np.linalg.norm(d, axis=1)[:, None]
        ri, rj = radius[i], radius[j]
    nn = n[:, :, None] * n[:, None, :]
    tangent = np.eye(3)[None] - nn
    s = _skew(n)
    r_eff = ri if walls else 2.0 * ri * rj / (ri + rj)
    z = np.zeros_like(nn)
    if walls:
        blocks = {"n": (nn, z), "t": (tangent, ri[:, None, None] * s), "r": (z, -r_eff[:, None, None] * s),
                  "o": (z, r_eff[:, None, None] * nn)}
        return {k: np.concatenate(v, axis=2) for k, v in blocks.items()}
    blocks = {"n": (nn, -nn, z, z),
              "t": (tangent, -tangent, ri[:, None, None] * s, rj[:, None, None] * s),
              "r": (z, z, -r_eff[:, None, None] * s, r_eff[:, None, None] * s),
              "o": (z, z, r_eff[:, None, None] * nn, -r_eff[:, None, None] * nn)}
    return {k: np.concatenate(v, axis=2) for k, v in blocks.items()}


class _SymmetricMatrix:
    """A sparse symmetric matrix held as its summed (row, column, value) entries, in numpy alone: the check
    runs at every start, where importing scipy.sparse took 0.2-0.3 s on the project's 2-core machine."""

    def __init__(self, dim: int, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray):
        if len(rows) > 1 and np.any(rows[1:] < rows[:-1]):
            order = np.argsort(rows, kind="stable")
            rows, cols, vals = rows[order], cols[order], vals[order]
        self.dim, self.rows, self.cols, self.vals = dim, rows, cols, vals
        # Each row's entries are contiguous: a product sums them segment by segment (2.3x faster than
        # np.bincount for the 28,000 entries of a 150-primary scene).
        self._starts = np.flatnonzero(np.concatenate(([True], rows[1:] != rows[:-1]))) if len(rows) else rows
        self._row_of_start = rows[self._starts]

    @property
    def nnz(self) -> int:
        return len(self.vals)

    def __matmul__(self, v: np.ndarray) -> np.ndarray:
        out = np.zeros(self.dim)
        if len(self.vals):
            out[self._row_of_start] = np.add.reduceat(self.vals * v[self.cols], self._starts)
        return out

    def combined(self, a: float, other: "_SymmetricMatrix", b: float) -> "_SymmetricMatrix":
        """a self + b other; both were assembled on one pattern (see _assemble)."""
        return _SymmetricMatrix(self.dim, self.rows, self.cols, a * self.vals + b * other.vals)

    def toarray(self) -> np.ndarray:
        out = np.zeros((self.dim, self.dim))
        np.add.at(out, (self.rows, self.cols), self.vals)
        return out


def _assemble(dim: int, parts: dict) -> dict:
    """The matrices of ``parts`` ({name: (rows, cols, vals) lists}), duplicates summed, on one shared pattern."""
    keys = {what: np.concatenate(rows) * dim + np.concatenate(cols) if rows else np.zeros(0, np.int64)
            for what, (rows, cols, _) in parts.items()}
    pattern, inverse = np.unique(np.concatenate(list(keys.values())), return_inverse=True)
    out, at = {}, 0
    for what, (_, _, vals) in parts.items():
        k = len(keys[what])
        summed = np.bincount(inverse[at:at + k], weights=np.concatenate(vals) if vals else None,
                             minlength=len(pattern)) if k else np.zeros(len(pattern))
        out[what] = _SymmetricMatrix(dim, pattern // dim, pattern % dim, summed)
        at += k
    return out


# Above this many degrees of freedom (about 5,000 primaries) the eigenpair is ARPACK's (scipy), whose restarted
# Lanczos keeps only 20 vectors; below it a Lanczos run without restarts keeps all of them.
_ARPACK_ABOVE = 30_000
_LANCZOS_TOL = 1e-9


def _uses_arpack(dim: int) -> bool:
    """Whether a scene of ``dim`` degrees of freedom is checked with ARPACK (and the springs as products)."""
    return dim > max(_ARPACK_ABOVE, 60)


def _largest_eigenpair(a, dim: int):
    """Largest eigenvalue of the sparse symmetric PSD matrix ``a`` and its eigenvector: a _SymmetricMatrix,
    or (when _uses_arpack) a LinearOperator (spring_operator.ScaledSprings)."""
    # A fixed start vector keeps the verdict reproducible (a dense eigh of 900 x 900 took 0.5-15 s on the
    # shared 2-core machine: Lanczos needs a few dozen products with the sparse matrix instead).
    start = 1.0 + np.arange(dim) % 7
    if _uses_arpack(dim):
        if getattr(a, "is_zero", False):
            return 0.0, np.zeros(dim)
        from scipy.sparse.linalg import eigsh

        lam, vec = eigsh(a, k=1, which="LA", tol=_LANCZOS_TOL, v0=start)
        return float(lam[0]), vec[:, 0]
    if a.nnz == 0 or not np.any(a.vals):
        return 0.0, np.zeros(dim)
    if dim <= 60:
        lam, vec = np.linalg.eigh(a.toarray())
        return float(lam[-1]), vec[:, -1]
    return _lanczos_largest(a, start)


def _lanczos_largest(a: _SymmetricMatrix, start: np.ndarray):
    """Lanczos with full reorthogonalisation from ``start`` until the largest Ritz pair's residual
    |A y - theta y| is below _LANCZOS_TOL |theta| (ARPACK's test); exact once the Krylov space is whole."""
    dim = a.dim
    basis = np.empty((min(dim, 128), dim))
    alpha, beta = [], []
    q = start / np.linalg.norm(start)
    check = 16
    for m in range(dim):
        if m == len(basis):
            basis = np.concatenate((basis, np.empty((min(dim, 2 * m) - m, dim))))
        basis[m] = q
        w = a @ q
        alpha.append(float(q @ w))
        w -= alpha[-1] * q + (beta[-1] * basis[m - 1] if m else 0.0)
        for _ in range(2):  # twice is enough to keep the basis orthogonal to rounding
            w -= basis[:m + 1].T @ (basis[:m + 1] @ w)
        beta.append(float(np.linalg.norm(w)))
        if m + 1 == check or m + 1 == dim or beta[-1] == 0.0:
            # Few tests, spaced out: a small eigh is LAPACK's, and OpenBLAS's thread pool made one of
            # 40 x 40 take 23 ms instead of 0.25 ms on the shared 2-core machine under load.
            check = max(check + 8, int(1.25 * check))
            t = np.diag(alpha) + np.diag(beta[:-1], 1) + np.diag(beta[:-1], -1)
            theta, y = np.linalg.eigh(t)
            top = float(theta[-1])
            if beta[-1] * abs(y[-1, -1]) <= _LANCZOS_TOL * abs(top) or m + 1 == dim or beta[-1] == 0.0:
                vec = basis[:m + 1].T @ y[:, -1]
                return top, vec / np.linalg.norm(vec)
        q = w / beta[-1]
    raise AssertionError("unreachable: the Krylov space is whole after dim steps")


_MODES = ("n", "t", "r", "o")  # normal, sliding, rolling, torsion: _pair_jacobians' keys


def _spring_matrices(x, radius, inv_sqrt, sets, points) -> dict:
    """The mass-scaled stiffness and damping matrices {"k": K~, "g": G~} of the springs ``sets`` ((pairs, wall,
    k per mode, g per mode) blocks; a wall's pairs are (i,) rows) and ``points`` ((dofs, k) ties).

    A large scene goes to ARPACK and gets them as products recomputed pair by pair (spring_operator): assembled
    (scipy's sparse matrices, a block of pairs at a time) they were 4.7 KB a primary, most of a dynamic mode's
    peak at 10^5 primaries (benchmarks/memory.py). A small one is assembled in numpy: importing scipy.sparse
    and compiling the products would cost every start more than the products save."""
    dim = len(inv_sqrt)
    if _uses_arpack(dim):
        from sootdem_cli.scene.spring_operator import ScaledSprings, SpringOperator

        springs = SpringOperator(x, radius, inv_sqrt, [(w[:, 0] if wall else w, wall, k, g)
                                                       for w, wall, k, g in sets], points)
        return {"k": ScaledSprings(springs, 1.0, 0.0), "g": ScaledSprings(springs, 0.0, 1.0)}
    return _assemble(dim, _spring_entries(x, radius, inv_sqrt, sets, points))


def _spring_entries(x, radius, inv_sqrt, sets, points) -> dict:
    """The (rows, cols, vals) entry lists of K~ and G~ that _assemble sums (the numpy path)."""
    parts = {"k": ([], [], []), "g": ([], [], [])}

    def enter(what, rows, cols, vals):
        for entries, new in zip(parts[what], (rows, cols, vals)):
            entries.append(new)

    def add(pairs, wall, k_modes, g_modes):
        # In blocks of pairs, each pair's four modes summed into one 12 x 12 (6 x 6 for a wall) block before
        # it enters the entry lists: entries for every mode of every pair at once took 27 KB a pair (4.2 GB
        # of a 10^5-primary deposition's set-up), and the Jacobians of all pairs at once as much again.
        for start in range(0, len(pairs), _PAIR_CHUNK):
            chunk = pairs[start:start + _PAIR_CHUNK]
            i = chunk[:, 0]
            if wall:
                dofs = np.concatenate([6 * i[:, None] + np.arange(3), 6 * i[:, None] + 3 + np.arange(3)], axis=1)
                jac = _pair_jacobians(np.tile([0.0, 0.0, 1.0], (len(i), 1)), radius, chunk, True)
            else:
                j = chunk[:, 1]
                dofs = np.concatenate([6 * i[:, None] + np.arange(3), 6 * j[:, None] + np.arange(3),
                                       6 * i[:, None] + 3 + np.arange(3), 6 * j[:, None] + 3 + np.arange(3)],
                                      axis=1)
                jac = _pair_jacobians(x, radius, chunk, False)
            blocks = {"k": None, "g": None}
            for mode, k_coeff, g_coeff in zip(_MODES, k_modes, g_modes):
                coeffs = {"k": k_coeff, "g": g_coeff}
                if not any(coeffs.values()):
                    continue
                b = jac[mode] * inv_sqrt[dofs][:, None, :]
                btb = np.einsum("pki,pkj->pij", b, b)
                for what, coeff in coeffs.items():
                    if coeff != 0.0:
                        blocks[what] = coeff * btb if blocks[what] is None else blocks[what] + coeff * btb
            if blocks["k"] is None and blocks["g"] is None:
                continue
            for what, block in blocks.items():
                if block is not None:
                    enter(what, np.repeat(dofs, dofs.shape[1], axis=1).ravel(),
                          np.tile(dofs, (1, dofs.shape[1])).ravel(), block.ravel())

    for pairs, wall, k_modes, g_modes in sets:
        add(pairs, wall, k_modes, g_modes)
    for dofs, k in points:
        enter("k", dofs, dofs, k * inv_sqrt[dofs] ** 2)
    return parts


def touching_pairs(scene) -> np.ndarray:
    """Pairs within a nanometre of touching at the start and not necked: the contact springs that act."""
    n = scene.n
    if n < 2:
        return np.zeros((0, 2), np.int64)
    pairs, gap = pairs_within_gap(scene.x, scene.radius, 1e-9, return_gaps=True)
    touching = pairs[gap < 1e-9]  # a nanometre closes under van der Waals at once
    if len(scene.necks) and len(touching):
        necked = set(map(tuple, np.sort(scene.necks, axis=1).tolist()))
        keep = [tuple(pq) not in necked for pq in np.sort(touching, axis=1).tolist()]
        touching = touching[np.array(keep, bool)]
    return touching.astype(np.int64)


@dataclass
class TimeStepLimits:
    """The fastest modes of a scene and the time steps they allow."""

    dt: float
    lagged: bool
    omega_max: float        # rad/s, top of sqrt(eig(M^-1 K))
    nu_max: float           # 1/s, top of eig(M^-1 C)
    omega_primary: int      # the primary that moves most in the stiffest mode (-1: none)
    nu_primary: int
    mode_primary: int       # the primary that moves most in the mode that sets dt_stable
    dt_stable: float        # largest dt at which every mode is stable under the engine's step
    dt_accurate: float      # omega dt <= ACCURATE_OMEGA_DT in the stiffest mode
    n_necks: np.ndarray
    n_contacts: np.ndarray

    @property
    def dt_refused_above(self) -> float:
        return REFUSE_FRACTION * self.dt_stable

    def where(self, i: int) -> str:
        return f"primary {i} ({int(self.n_necks[i])} necks, {int(self.n_contacts[i])} contacts)" if i >= 0 else "-"

    def describe(self) -> list[str]:
        dt = self.dt
        dashpot = "lagged" if self.lagged else "predicted"
        return [f"stiffest mode: omega = {self.omega_max:.4g} rad/s (omega dt = {self.omega_max * dt:.3f}) "
                f"around {self.where(self.omega_primary)}",
                f"strongest damping: nu = {self.nu_max:.4g} 1/s (nu dt = {self.nu_max * dt:.3f}) around "
                f"{self.where(self.nu_primary)}",
                f"stable dt < {self.dt_stable:.3g} s ({dashpot} dashpots; set by the mode around "
                f"{self.where(self.mode_primary)}; run.dt = {dt:.3g} s is {dt / self.dt_stable:.2f} of it); "
                f"accurate dt <= {self.dt_accurate:.3g} s (omega dt <= {ACCURATE_OMEGA_DT:g})"]


# Pairs whose sparse-matrix entries the numpy path of the time-step check builds at once.
_PAIR_CHUNK = 8192


def time_step_limits(scene) -> TimeStepLimits:
    """The exact linear stability limit of this scene's springs and dashpots (see the note above)."""
    from sootdem_cli.engine.effects import EFFECTS
    from sootdem_cli.engine import params as p

    n = scene.n
    x, radius, P = scene.x, scene.radius, scene.P
    # Where the springs act (effects' SPRINGS), and how many of each a primary has (for the messages).
    necks = scene.necks if scene.has(p.EFF_NECK) else np.zeros((0, 2), np.int64)
    contacts = touching_pairs(scene) if scene.has(p.EFF_CONTACT) else np.zeros((0, 2), np.int64)
    acting = {"necks": necks, "touching": contacts, "wall": np.arange(n)[:, None]}
    mobile = scene.fixed == 0
    inv_sqrt = np.concatenate([np.where(mobile, 1.0 / np.sqrt(scene.mass), 0.0)[:, None].repeat(3, 1),
                               np.where(mobile, 1.0 / np.sqrt(scene.inertia), 0.0)[:, None].repeat(3, 1)],
                              axis=1).ravel()  # dof 6 i + (0..2 translation, 3..5 rotation)
    keys = ((p.K_N, p.G_N), (p.K_T, p.G_T), (p.K_R, p.G_R), (p.K_O, p.G_O))  # the modes of _MODES
    sets, points = [], []
    for effect in EFFECTS:
        springs = getattr(effect, "SPRINGS", None)
        if springs is None or not scene.has(effect.BITS[0]):
            continue
        base, where = springs
        sets.append((acting[where], where == "wall", [float(P[base + k]) for k, _ in keys],
                     [float(P[base + g]) for _, g in keys]))
    for effect in EFFECTS:
        # Springs to fixed points (no dashpot): k / m on the diagonal of each tied primary's translations.
        if hasattr(effect, "point_springs") and scene.has(effect.BITS[0]):
            tied, k = effect.point_springs(P)
            points.append(((6 * np.asarray(tied)[:, None] + np.arange(3)).ravel(), float(k)))
    dim = 6 * n
    mats = _spring_matrices(x, radius, inv_sqrt, sets, points)
    lagged = bool(scene.IP[p.FLAGS] & p.LAGGED_DASHPOTS)
    c = damping_weight(lagged)

    def primary_of(vec):
        return int(np.argmax((vec.reshape(n, 6) ** 2).sum(axis=1))) if np.any(vec) else -1

    omega2, vec_k = _largest_eigenpair(mats["k"], dim)
    nu, vec_g = _largest_eigenpair(mats["g"], dim)
    omega = math.sqrt(max(omega2, 0.0))
    nu = max(nu, 0.0)
    # Largest dt with lambda_max(dt^2/4 K~ + c dt C~) = 1: Newton from the bound that puts the stiffest and the
    # most damped modes into one (lambda is convex and increasing in dt, so the iterates approach from below).
    dt_stable = largest_stable_dt(omega, nu, lagged)
    where = primary_of(vec_g if c * nu * dt_stable > 0.25 * (omega * dt_stable) ** 2 else vec_k)
    if math.isfinite(dt_stable):
        for _ in range(8):
            # alpha K + beta G on the shared pattern (numpy) or as products (large): no third matrix is held.
            step_matrix = mats["k"].combined(0.25 * dt_stable ** 2, mats["g"], c * dt_stable)
            lam, vec = _largest_eigenpair(step_matrix, dim)
            slope = vec @ (0.5 * dt_stable * (mats["k"] @ vec) + c * (mats["g"] @ vec))
            where = primary_of(vec)
            if lam <= 0.0 or slope <= 0.0:
                break
            step = (1.0 - lam) / slope
            dt_stable += step
            if abs(step) < 1e-4 * dt_stable:
                break
    accurate = ACCURATE_OMEGA_DT / omega if omega > 0 else math.inf
    return TimeStepLimits(dt=scene.dt, lagged=lagged, omega_max=omega, nu_max=nu, omega_primary=primary_of(vec_k),
                          nu_primary=primary_of(vec_g), mode_primary=where, dt_stable=dt_stable,
                          dt_accurate=accurate, n_necks=np.bincount(necks.ravel(), minlength=n),
                          n_contacts=np.bincount(contacts.ravel(), minlength=n))


def check_time_step(scene, policy: str = "warn", file=None, limits: TimeStepLimits | None = None) -> list[str]:
    """Refuse a dt at which this scene's fastest mode is unstable; return the accuracy warning, if any.

    The one time-step verdict: `sootdem check` and `sootdem run` both call it on the scene the run builds.
    """
    if policy == "off" or scene.n == 0:
        return []
    lim = limits or time_step_limits(scene)
    dt = scene.dt
    if dt > lim.dt_refused_above:
        raise DeckError(f"run.dt = {dt:.3g} s is beyond the stability limit of this aggregate: the mode around "
                        f"{lim.where(lim.mode_primary)} is stable only for dt < {lim.dt_stable:.3g} s with "
                        f"{'lagged' if lim.lagged else 'predicted'} dashpots (omega dt = {lim.omega_max * dt:.2f}, "
                        f"nu dt = {lim.nu_max * dt:.2f} in the stiffest and the most damped modes)",
                        file=file, key="run.dt",
                        fix=f"use dt <= {lim.dt_refused_above:.3g} s (or run.dt_check = \"off\")")
    out = []
    if dt > lim.dt_accurate:
        out.append(f"run.dt = {dt:.3g} s gives omega dt = {lim.omega_max * dt:.2f} in the stiffest mode of this "
                   f"aggregate (around {lim.where(lim.omega_primary)}): accurate runs keep it below "
                   f"{ACCURATE_OMEGA_DT:g}; accurate dt <= {lim.dt_accurate:.3g} s (stable below {lim.dt_stable:.3g} s)")
    if policy == "error" and out:
        raise DeckError(out[0], file=file, key="run.dt", fix=f"use dt <= {lim.dt_accurate:.3g} s")
    return out
