"""The time-step check's mass-scaled stiffness and damping matrices of a large scene, applied without a matrix.

K~ = D (sum over springs of k J^T J) D and G~ likewise with the dashpots' g (D = M^-1/2, J the pair's 3 x 12
map of (v_i, v_j, w_i, w_j) to one mode's relative velocity; scene/checks.py, _pair_jacobians) are products
of a few numbers per pair: each product a K~ v + b G~ v recomputes them pair by pair, so the check holds the
scene and the eigen-solver's vectors and nothing per entry. The assembled sparse matrices (scipy, 6 x 6
blocks) took 4.7 KB a primary at 10^5 primaries, most of a dynamic mode's peak (benchmarks/memory.py).
Imported by the check only for scenes that go to ARPACK: a small scene's start does not compile these.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.sparse.linalg import LinearOperator

# Plain IEEE arithmetic (no contraction): the products stay as close as a loop allows to the matrices' sums.
_OPTIONS = {"cache": True, "error_model": "numpy"}


@njit(**_OPTIONS)
def _add_pair_springs(y, x, radius, pairs, c, out):
    """out += sum over ``pairs`` and modes (normal, sliding, rolling, torsion) of c[mode] J^T J y."""
    for p in range(pairs.shape[0]):
        i, j = pairs[p, 0], pairs[p, 1]
        n0, n1, n2 = x[j, 0] - x[i, 0], x[j, 1] - x[i, 1], x[j, 2] - x[i, 2]
        d = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        n0, n1, n2 = n0 / d, n1 / d, n2 / d
        ri, rj = radius[i], radius[j]
        reff = 2.0 * ri * rj / (ri + rj)
        a, b = 6 * i, 6 * j
        dv0, dv1, dv2 = y[a] - y[b], y[a + 1] - y[b + 1], y[a + 2] - y[b + 2]
        fv0 = fv1 = fv2 = 0.0                       # on v_i (v_j gets the opposite)
        fa0 = fa1 = fa2 = fb0 = fb1 = fb2 = 0.0     # on w_i, w_j
        if c[0] != 0.0:  # normal: n n^T (v_i - v_j)
            s = c[0] * (n0 * dv0 + n1 * dv1 + n2 * dv2)
            fv0 += s * n0
            fv1 += s * n1
            fv2 += s * n2
        if c[1] != 0.0:  # sliding: (I - n n^T)(v_i - v_j) + n x (r_i w_i + r_j w_j)
            u0 = ri * y[a + 3] + rj * y[b + 3]
            u1 = ri * y[a + 4] + rj * y[b + 4]
            u2 = ri * y[a + 5] + rj * y[b + 5]
            dn = n0 * dv0 + n1 * dv1 + n2 * dv2
            s0 = dv0 - dn * n0 + (n1 * u2 - n2 * u1)
            s1 = dv1 - dn * n1 + (n2 * u0 - n0 * u2)
            s2 = dv2 - dn * n2 + (n0 * u1 - n1 * u0)
            sn = n0 * s0 + n1 * s1 + n2 * s2
            fv0 += c[1] * (s0 - sn * n0)
            fv1 += c[1] * (s1 - sn * n1)
            fv2 += c[1] * (s2 - sn * n2)
            t0, t1, t2 = s1 * n2 - s2 * n1, s2 * n0 - s0 * n2, s0 * n1 - s1 * n0  # s x n = -[n]x s
            fa0 += c[1] * ri * t0
            fa1 += c[1] * ri * t1
            fa2 += c[1] * ri * t2
            fb0 += c[1] * rj * t0
            fb1 += c[1] * rj * t1
            fb2 += c[1] * rj * t2
        if c[2] != 0.0 or c[3] != 0.0:
            e0, e1, e2 = y[b + 3] - y[a + 3], y[b + 4] - y[a + 4], y[b + 5] - y[a + 5]  # w_j - w_i
            if c[2] != 0.0:  # rolling: r_eff n x (w_j - w_i)
                s0 = reff * (n1 * e2 - n2 * e1)
                s1 = reff * (n2 * e0 - n0 * e2)
                s2 = reff * (n0 * e1 - n1 * e0)
                q = c[2] * reff
                t0, t1, t2 = q * (n1 * s2 - n2 * s1), q * (n2 * s0 - n0 * s2), q * (n0 * s1 - n1 * s0)
                fa0 += t0
                fa1 += t1
                fa2 += t2
                fb0 -= t0
                fb1 -= t1
                fb2 -= t2
            if c[3] != 0.0:  # torsion: r_eff n n^T (w_i - w_j)
                s = -c[3] * reff * reff * (n0 * e0 + n1 * e1 + n2 * e2)
                fa0 += s * n0
                fa1 += s * n1
                fa2 += s * n2
                fb0 -= s * n0
                fb1 -= s * n1
                fb2 -= s * n2
        out[a] += fv0
        out[a + 1] += fv1
        out[a + 2] += fv2
        out[b] -= fv0
        out[b + 1] -= fv1
        out[b + 2] -= fv2
        out[a + 3] += fa0
        out[a + 4] += fa1
        out[a + 5] += fa2
        out[b + 3] += fb0
        out[b + 4] += fb1
        out[b + 5] += fb2


@njit(**_OPTIONS)
def _add_wall_springs(y, radius, primaries, c, out):
    """out += the springs of each of ``primaries`` against an immovable wall of normal z (the pairs' i side)."""
    for p in range(primaries.shape[0]):
        i = primaries[p]
        r = radius[i]
        a = 6 * i
        v0, v1, v2 = y[a], y[a + 1], y[a + 2]
        w0, w1, w2 = y[a + 3], y[a + 4], y[a + 5]
        if c[0] != 0.0:  # normal: v_z
            out[a + 2] += c[0] * v2
        if c[1] != 0.0:  # sliding: (v_x, v_y, 0) + r z x w = (v_x - r w_y, v_y + r w_x, 0)
            s0, s1 = v0 - r * w1, v1 + r * w0
            out[a] += c[1] * s0
            out[a + 1] += c[1] * s1
            out[a + 3] += c[1] * r * s1   # r s x z
            out[a + 4] -= c[1] * r * s0
        if c[2] != 0.0:  # rolling: -r z x w = (r w_y, -r w_x, 0); back through r z x
            s0, s1 = r * w1, -r * w0
            out[a + 3] -= c[2] * r * s1
            out[a + 4] += c[2] * r * s0
        if c[3] != 0.0:  # torsion: r w_z
            out[a + 5] += c[3] * r * r * w2


class SpringOperator:
    """The mass-scaled stiffness K~ and damping G~ of a scene's springs, as products.

    ``sets``: (pairs or primaries, is_wall, k[4], g[4]) per block of springs (modes normal, sliding, rolling,
    torsion); ``points``: (dofs, k) of springs to fixed points, on the translations' diagonal of K."""

    def __init__(self, x, radius, inv_sqrt, sets, points):
        self.dim = len(inv_sqrt)
        self.x = np.ascontiguousarray(x, dtype=np.float64)
        self.radius = np.ascontiguousarray(radius, dtype=np.float64)
        self.inv_sqrt = inv_sqrt
        self.sets = [(np.ascontiguousarray(where, dtype=np.int64), wall, np.asarray(k, np.float64),
                      np.asarray(g, np.float64)) for where, wall, k, g in sets if len(where)]
        self.points = [(np.asarray(dofs, np.int64), float(k)) for dofs, k in points if len(dofs)]

    def is_zero(self, a: float, b: float) -> bool:
        """Whether a K~ + b G~ has no spring at all (the assembled matrices had no entry)."""
        if not np.any(self.inv_sqrt):
            return True
        springs = any(np.any(a * k + b * g) for _, _, k, g in self.sets)
        return not (springs or (a != 0.0 and any(k != 0.0 for _, k in self.points)))

    def apply(self, v: np.ndarray, a: float, b: float) -> np.ndarray:
        """(a K~ + b G~) v."""
        y = self.inv_sqrt * v
        out = np.zeros(self.dim)
        for where, wall, k, g in self.sets:
            c = a * k + b * g
            if not np.any(c):
                continue
            if wall:
                _add_wall_springs(y, self.radius, where, c, out)
            else:
                _add_pair_springs(y, self.x, self.radius, where, c, out)
        if a != 0.0:
            for dofs, k in self.points:
                np.add.at(out, dofs, a * k * y[dofs])
        out *= self.inv_sqrt
        return out


class ScaledSprings(LinearOperator):
    """a K~ + b G~ of a SpringOperator, as the LinearOperator ARPACK multiplies by (symmetric)."""

    def __init__(self, springs: SpringOperator, a: float, b: float):
        super().__init__(np.dtype(np.float64), (springs.dim, springs.dim))
        self.springs, self.a, self.b = springs, float(a), float(b)
        self.is_zero = springs.is_zero(self.a, self.b)

    def _matvec(self, v):
        return self.springs.apply(np.ravel(v), self.a, self.b)

    _rmatvec = _matvec

    def combined(self, alpha: float, other: "ScaledSprings", beta: float) -> "ScaledSprings":
        """alpha self + beta other, of the same springs."""
        return ScaledSprings(self.springs, alpha * self.a + beta * other.a, alpha * self.b + beta * other.b)
