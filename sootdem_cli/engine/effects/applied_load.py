"""A constant force pushing two primaries apart (deform). Packed by the scene from the mode's choice of
primaries (``place``) and switched on by the run once the aggregate has relaxed (Simulation.switch_on).
Kernel: engine/forces.py (applied_force)."""

from sootdem_cli.engine import params as p

TABLE = None
BIT_NAMES = {p.EFF_APPLIED: "applied force"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("applied_force",)
ENERGIES = ()


def place(P, IP, force: float, i: int, j: int) -> None:
    P[p.APPLIED_F] = float(force)
    IP[p.APPLIED_I], IP[p.APPLIED_J] = int(i), int(j)
