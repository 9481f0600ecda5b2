"""The reflecting walls of generate's closed box (model.md §12.7). Packed by the scene from the box size
(``place``). Kernel: engine/loop.py (kick_check)."""

from sootdem_cli.engine import params as p

TABLE = None
BIT_NAMES = {p.EFF_WALLS: "box walls"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("walls",)
ENERGIES = ()


def place(P, IP, box: float) -> int:
    """Walls at +-box/2 on every axis; returns the effect bit."""
    P[p.BOX_HALF] = 0.5 * box
    return p.EFF_WALLS
