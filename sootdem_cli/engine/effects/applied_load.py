"""A constant force pushing two primaries apart (deform). Packed by the scene from the mode's choice of
primaries (``place``) and switched on by the run once the aggregate has relaxed (Simulation.switch_on).
Its kernel, applied_force, is called by engine/forces.py."""

import math

from numba import njit

from sootdem_cli.engine import params as p
from sootdem_cli.engine.jit import KERNEL

TABLE = None
BIT_NAMES = {p.EFF_APPLIED: "applied force"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("applied_force",)
ENERGIES = ()
# The slots that hold a primary's index (engine/ordering.py renumbers them with the primaries).
PRIMARY_INDEX = (("IP", p.APPLIED_I), ("IP", p.APPLIED_J))


def place(P, IP, force: float, i: int, j: int) -> None:
    P[p.APPLIED_F] = float(force)
    IP[p.APPLIED_I], IP[p.APPLIED_J] = int(i), int(j)


@njit(**KERNEL)
def applied_force(x, vp, P, IP, f, acc, cnt):
    """Constant force pushing two chosen primaries apart along their line of centres (model.md §9.5)."""
    i = IP[p.APPLIED_I]
    j = IP[p.APPLIED_J]
    dx = x[i, 0] - x[j, 0]
    dy = x[i, 1] - x[j, 1]
    dz = x[i, 2] - x[j, 2]
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d == 0.0:
        return
    F = P[p.APPLIED_F] / d
    f[i, 0] += F * dx
    f[i, 1] += F * dy
    f[i, 2] += F * dz
    f[j, 0] -= F * dx
    f[j, 1] -= F * dy
    f[j, 2] -= F * dz
    acc[p.A_WORK] += F * (dx * (vp[i, 0] - vp[j, 0]) + dy * (vp[i, 1] - vp[j, 1]) + dz * (vp[i, 2] - vp[j, 2]))
    cnt[p.C_APPLIED] += 1
