"""Hamaker sphere-sphere van der Waals attraction, the gap clamped at h0 (model.md §7). Kernel:
engine/kernels/pair.py (hamaker_force)."""

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import value
from sootdem_cli.engine.kernels.pair import hamaker_energy, hamaker_force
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
