"""Hamaker sphere-sphere van der Waals attraction, the gap clamped at h0 (model.md §7). Its kernels are here
(hamaker_force, hamaker_energy); the pair pass of engine/forces.py (pair_rows), which it shares with contacts
and the coating, calls them, and engine/energy.py books the potential."""

import math

from numba import njit

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import value
from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.spec import GE0, GT0, make_table, real_key

TABLE = "vdw"
SCHEMA = make_table(TABLE, "Hamaker sphere-sphere van der Waals attraction", [
    real_key(TABLE, "A", "J", 1e-19, "Hamaker constant", GE0),
    real_key(TABLE, "h0", "m", 1e-9, "saturation distance (the surface gap is clamped at h0)", GT0),
    real_key(TABLE, "cutoff", "m", None, "centre-distance cutoff (default run.r_verlet)", GT0),
], effect=True)
BIT_NAMES = {p.EFF_VDW: "van der Waals"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("vdw",)
ENERGIES = ("vdw_potential",)


def pack(tables, P, IP, r_part, cutoff) -> int:
    P[p.VDW_A] = float(value(tables, SCHEMA, "A"))
    P[p.VDW_H0] = float(value(tables, SCHEMA, "h0"))
    P[p.VDW_RC] = cutoff
    # A zero Hamaker constant is no attraction: nothing to evaluate.
    return p.EFF_VDW if P[p.VDW_A] > 0.0 else 0


# The pair law as the kernels evaluate it (centre distance d, radii ri, rj, packed P): attractive magnitude,
# its potential, and the slot of the centre-distance cutoff beyond which the pair loop does not evaluate it.
CUTOFF_SLOT = p.VDW_RC


def pair_force(d, ri, rj, P) -> float:
    return hamaker_force(d, ri, rj, P[p.VDW_A], P[p.VDW_H0])


def pair_energy(d, ri, rj, P) -> float:
    return hamaker_energy(d, ri, rj, P[p.VDW_A], P[p.VDW_H0], P[p.VDW_RC])


@njit(**KERNEL, inline="always")
def hamaker_force(d, ri, rj, A, h0):
    """Magnitude of the attractive sphere-sphere Hamaker force at centre distance d (model.md §7.1).

    The exact result for spheres of radii ri, rj, F = (32 A / 3) d ri^3 rj^3 / ((d^2 - (ri+rj)^2)^2
    (d^2 - (ri-rj)^2)^2), written without the cancelling terms of the reference's sum; the surface
    gap is clamped at h0 (saturation), so overlapping pairs feel the force at h0.
    """
    d_min = ri + rj + h0
    if d < d_min:
        d = d_min
    d2 = d * d
    sp = ri + rj
    sm = ri - rj
    a = d2 - sp * sp
    b = d2 - sm * sm
    r3 = ri * rj
    r3 = r3 * r3 * r3
    return (32.0 / 3.0) * A * d * r3 / (a * a * b * b)


@njit(**KERNEL, inline="always")
def hamaker_energy_raw(d, ri, rj, A):
    two_p = 2.0 * ri * rj
    d2 = d * d
    sp = ri + rj
    sm = ri - rj
    a = d2 - sp * sp
    b = d2 - sm * sm
    # ln(a/b) = log1p((a - b)/b) keeps precision at large distances, where a ~ b.
    return -(A / 6.0) * (two_p / a + two_p / b + math.log1p(-2.0 * two_p / b))


@njit(**KERNEL)
def hamaker_energy(d, ri, rj, A, h0, rc):
    """Hamaker potential shifted to zero at the cutoff rc and continued linearly below the saturation gap."""
    d_min = ri + rj + h0
    shift = hamaker_energy_raw(rc, ri, rj, A) if rc > d_min else 0.0
    if d >= d_min:
        return hamaker_energy_raw(d, ri, rj, A) - shift
    return hamaker_energy_raw(d_min, ri, rj, A) - hamaker_force(d_min, ri, rj, A, h0) * (d_min - d) - shift
