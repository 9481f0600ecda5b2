"""The blocked neck kernel (effects/neck.py neck_range: gathered into a buffer, computed in a vectorised loop,
scattered back) gives the bits of a neck-by-neck loop over kernels/pair.py's spring_pair, the routine that
contacts use, across block boundaries, dead necks, the reference's neck reach, either torsion convention and
either dashpot velocity (the damping power's last bit excepted under predicted dashpots)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numba import njit

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects import N_COUNTERS
from sootdem_cli.engine.effects.neck import BLOCK, neck_range
from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.engine.kernels.pair import spring_pair, unit_normal

R = 14e-9


@njit(**KERNEL)
def neck_by_neck(x, v, w, vp, wp, radius, neck_ij, neck_hist, neck_alive, P, flags, dt, f_out, tq_out, acc, cnt):
    """The neck kernel as it was before the blocks: one neck after the other through spring_pair."""
    limit_reach = (flags & p.REF_NECK_REACH) != 0
    damp = 0.0
    n_eval = 0
    for k in range(neck_ij.shape[0]):
        if not neck_alive[k]:
            continue
        i = neck_ij[k, 0]
        j = neck_ij[k, 1]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if limit_reach and d >= P[p.NECK_REACH]:
            continue
        nx, ny, nz = unit_normal(dx, dy, dz, d)
        dmp, _ = spring_pair(i, j, nx, ny, nz, radius[i] + radius[j] - d, v, w, vp, wp, radius, neck_hist, k, P,
                             p.BOND, True, flags, dt, f_out, tq_out)
        damp += dmp
        n_eval += 1
    acc[p.A_DAMP] += damp
    cnt[p.C_NECK] += n_eval


def chain_state(n_necks: int, seed: int):
    """A random chain of slightly overlapping or stretched primaries of two sizes, bonded neighbour to
    neighbour, with random velocities and spins, a tenth of the necks broken, and wound-up springs."""
    rng = np.random.default_rng(seed)
    n = n_necks + 1
    radius = R * rng.choice([0.8, 1.0, 1.3], n)
    step = rng.normal(size=(n - 1, 3))
    step /= np.linalg.norm(step, axis=1)[:, None]
    gap = rng.uniform(-0.05, 0.05, n - 1) * R
    x = np.vstack([np.zeros(3), np.cumsum(step * (radius[:-1] + radius[1:] + gap)[:, None], axis=0)])
    ij = np.c_[np.arange(n - 1), np.arange(1, n)].astype(np.int64)
    ij[::2] = ij[::2, ::-1]                           # both orders of i and j
    ij = ij[rng.permutation(n - 1)]                   # necks not in primary order
    hist = rng.normal(0.0, 1e-11, (n - 1, 3, 3))
    alive = (rng.uniform(size=n - 1) > 0.1).astype(np.uint8)
    hist[alive == 0] = 0.0
    hist[rng.integers(0, n - 1, 3), 1] = 0.0          # some springs never wound: the zero-length branch
    v = rng.normal(0.0, 0.5, (n, 3))
    w = rng.normal(0.0, 3e7, (n, 3))
    P = np.zeros(p.N_P)
    P[p.BOND:p.BOND + 14] = (1e5, 1.25e-7, 1e5, 2.5e-8, 0.0, 0.0, 1e5, 6.25e-9, 0.0, 0.0, 1e5, 6.25e-9, 0.0, 0.0)
    P[p.NECK_REACH] = 2.0 * R                         # some pairs of larger primaries are beyond it
    return dict(x=x, v=v, w=w, vp=v + rng.normal(0.0, 1e-3, (n, 3)), wp=w + rng.normal(0.0, 1e5, (n, 3)),
                radius=radius, ij=ij, hist=hist, alive=alive, P=P)


@pytest.mark.parametrize("flags", [0, p.LAGGED_DASHPOTS, p.LAGGED_DASHPOTS | p.REF_TORSION,
                                   p.REF_NECK_REACH | p.REF_SPRING_ORDER | p.REF_ROLLING_ARM,
                                   p.LAGGED_DASHPOTS | p.REF_TORSION | p.REF_NECK_REACH])
@pytest.mark.parametrize("n_necks", [1, BLOCK - 1, 3 * BLOCK + 5])
def test_blocked_neck_kernel_is_bit_identical_to_the_neck_by_neck_loop(flags, n_necks):
    s = chain_state(n_necks, seed=n_necks)
    n = s["x"].shape[0]
    results = []
    for kernel in ("blocked", "neck by neck"):
        hist = s["hist"].copy()
        f = np.full((n, 3), 1e-12)       # forces of other effects already summed: the necks add to them
        tq = np.full((n, 3), 1e-21)
        acc = np.zeros(p.N_ACC)
        cnt = np.zeros(N_COUNTERS, np.int64)
        args = (s["x"], s["v"], s["w"], s["vp"], s["wp"], s["radius"], s["ij"], hist, s["alive"], s["P"], flags,
                1e-13, f, tq, acc, cnt)
        for _ in range(3):               # the springs as stored by the last call feed the next
            if kernel == "blocked":
                neck_range(0, n_necks, *args)
            else:
                neck_by_neck(*args)
        results.append((hist, f, tq, acc, cnt))
    (hist, f, tq, acc, cnt), (hist_1, f_1, tq_1, acc_1, cnt_1) = results
    assert np.array_equal(hist, hist_1)
    assert np.array_equal(f, f_1)
    assert np.array_equal(tq, tq_1)
    assert np.array_equal(cnt, cnt_1)
    if flags & p.LAGGED_DASHPOTS:
        assert np.array_equal(acc, acc_1)
    else:
        # With the predicted dashpot velocity (run.dashpot = "predicted"), the vectorised loop's damping power,
        # a ledger entry only, can differ from the neck-by-neck sum in its last bit (measured: 1 ulp of the
        # sum on some of these chains); the forces, torques and springs above are bit for bit.
        assert acc[p.A_DAMP] == pytest.approx(acc_1[p.A_DAMP], rel=4e-16)
        assert np.array_equal(np.delete(acc, p.A_DAMP), np.delete(acc_1, p.A_DAMP))
    evaluated = cnt[p.C_NECK]
    assert 0 < evaluated <= 3 * int(s["alive"].sum())
    if flags & p.REF_NECK_REACH and n_necks > BLOCK:
        assert evaluated < 3 * int(s["alive"].sum())   # the reach left some necks out
