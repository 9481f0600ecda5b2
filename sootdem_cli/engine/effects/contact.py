"""Frictional contact between unbonded primaries: normal spring-dashpot, sliding, rolling and torsion springs
with Coulomb limits (model.md §3). Kernels: engine/kernels/pair.py (spring_pair), shear.py; evaluated in the
pair pass of engine/forces.py (pair_rows), which it shares with the soft pair forces."""

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import fill_friction, friction_params
from sootdem_cli.spec import make_table

TABLE = "contact"
SCHEMA = make_table(TABLE, "particle-particle frictional contact (unbonded pairs)",
                    friction_params(TABLE, "particle-particle"), effect=True)
BIT_NAMES = {p.EFF_CONTACT: "contact"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("contact",)
ENERGIES = ("contact_elastic",)
# Its springs in the time-step check (scene/checks.py): the slots they start at, between touching primaries.
SPRINGS = (p.CONTACT, "touching")


def pack(tables, P, IP, r_part, cutoff) -> int:
    fill_friction(P, p.CONTACT, tables, SCHEMA)
    return p.EFF_CONTACT
