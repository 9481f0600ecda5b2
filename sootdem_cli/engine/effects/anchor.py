"""A linear spring tying one primary to a fixed point: F = -k (x_i - a), U = k |x_i - a|^2 / 2.

It holds an aggregate in place softly (an optical trap, a primary glued to a probe) where `fixed` would
hold it rigidly, and it is the worked example of an effect that plugs into the engine through the registry
alone (docs/architecture.md, "Adding an effect"): this file and its line in engine/effects/__init__.py are
all it took. A field effect acts on each primary by itself, so the engine calls ``field_force`` on every
thread's range of primaries and ``field_energy`` for the ledger, wherever its bit is set.
"""

import numpy as np
from numba import njit

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import value
from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.errors import DeckError
from sootdem_cli.spec import GE0, REQUIRED, int_key, make_table, real_key

TABLE = "anchor"
SCHEMA = make_table(TABLE, "a linear spring tying one primary to a fixed point", [
    int_key(TABLE, "primary", REQUIRED, "index of the tied primary in the aggregate file (from 0)", GE0),
    real_key(TABLE, "k", "N/m", REQUIRED, "stiffness of the spring", GE0),
    *[real_key(TABLE, f"point_{c}", "m", None, f"{c} of the anchor point (default: where the primary starts)")
      for c in "xyz"],
], effect=True)
BIT_NAMES = {p.EXTENSION_BITS[0]: "anchor spring"}
BITS = tuple(BIT_NAMES)
COUNTERS = ("anchor",)
ENERGIES = ("anchor_elastic",)
# Its parameter slots (the first free ones of params.EXTENSION_SLOTS).
K, POINT, PRIMARY = p.EXTENSION_SLOTS[0], p.EXTENSION_SLOTS[1], p.EXTENSION_SLOTS[4]
SLOTS = range(K, PRIMARY + 1)
# The slots that hold a primary's index (engine/ordering.py renumbers them with the primaries).
PRIMARY_INDEX = (("P", PRIMARY),)


def pack(tables, P, IP, r_part, cutoff) -> int:
    P[K] = float(value(tables, SCHEMA, "k"))
    P[PRIMARY] = int(value(tables, SCHEMA, "primary"))
    for c, axis in enumerate("xyz"):
        point = value(tables, SCHEMA, f"point_{axis}")
        P[POINT + c] = np.nan if point is None else float(point)
    return BITS[0]


def start(tables, P, IP, x, radius) -> None:
    """The anchor point defaults to where the primary starts; an index beyond the aggregate is a deck error."""
    i = int(P[PRIMARY])
    if i >= len(x):
        raise DeckError(f"there is no primary {i}: the aggregate has {len(x)} (0 to {len(x) - 1})",
                        key="anchor.primary", fix=f"choose a primary between 0 and {len(x) - 1}")
    for c in range(3):
        if np.isnan(P[POINT + c]):
            P[POINT + c] = x[i, c]


def point_springs(P):
    """(primaries, stiffness) of its springs to immovable points, for the time-step check."""
    return np.array([int(P[PRIMARY])]), float(P[K])


@njit(**KERNEL)
def field_force(lo, hi, x, radius, P, f):
    """The spring's force on the tied primary if it lies in lo..hi-1; returns the evaluations (0 or 1)."""
    i = int(P[PRIMARY])
    if i < lo or i >= hi:
        return 0
    k = P[K]
    for c in range(3):
        f[i, c] -= k * (x[i, c] - P[POINT + c])
    return 1


@njit(**KERNEL)
def field_energy(x, radius, P):
    i = int(P[PRIMARY])
    e = 0.0
    for c in range(3):
        e += (x[i, c] - P[POINT + c]) ** 2
    return 0.5 * P[K] * e
