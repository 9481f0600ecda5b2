"""The square substrate in the plane z = 0: frictional contact and sphere-plane van der Waals attraction
(model.md §8). Kernels: engine/kernels/facets.py (closest points, spring_surface, surface_hamaker_force),
engine/forces.py (body_range)."""

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import fill_friction, friction_params, value
from sootdem_cli.spec import GE0, GT0, make_table, real_key

TABLE = "substrate"
SCHEMA = make_table(TABLE, "square substrate in the plane z = 0, centred at the origin", [
    real_key(TABLE, "size", "m", 7e-7, "side length of the square", GT0),
    *friction_params(TABLE, "particle-substrate"),
    real_key(TABLE, "A", "J", 1e-19, "particle-substrate Hamaker constant", GE0),
    real_key(TABLE, "h0", "m", 1e-9, "particle-substrate saturation distance", GT0),
], effect=True, modes=("deposit", "afm", "restructure"))
BIT_NAMES = {p.EFF_SUBSTRATE: "substrate", p.SUBSTRATE_VDW: "substrate van der Waals"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("substrate",)
ENERGIES = ("substrate_elastic", "substrate_vdw_potential")
SPRINGS = (p.SUBSTRATE, "wall")  # the time-step check's springs: every primary against an immovable wall


def pack(tables, P, IP, r_part, cutoff) -> int:
    fill_friction(P, p.SUBSTRATE, tables, SCHEMA)
    P[p.SUB_A] = float(value(tables, SCHEMA, "A"))
    P[p.SUB_H0] = float(value(tables, SCHEMA, "h0"))
    return p.EFF_SUBSTRATE | (p.SUBSTRATE_VDW if P[p.SUB_A] > 0.0 else 0)
