"""The physical effects, one module each, and their ordered registry.

Each module declares what the effect is: its deck table (``TABLE``, ``SCHEMA``: the deck's schema takes it
from here), the bits it owns in IP[FLAGS] (``BIT_NAMES``), the kernel counters and energy-ledger names it
books, how it packs its own slice of the parameter vectors (``pack``; ``start`` where it needs the scene's
starting positions, ``place`` where a mode adds it from its own arguments) and its springs for the
time-step check (``SPRINGS`` for a block of frictional springs, ``point_springs`` for springs to fixed
points; scene/checks.py assembles the check from them).

Two kinds of kernels. The built-in effects that share a pass over the engine's data keep their fused
kernels in engine/kernels/ and engine/forces.py: contacts, van der Waals and coating pairs share one pass
over the neighbour list (one distance per pair), substrate and tip share the facet kernels, and their
stored energies are in engine/energy.py. A *field* effect, which acts on each primary by itself, brings its
kernels in its own module (``field_force``, ``field_energy``) and plugs in through ``FIELD_HOOKS`` below:
the engine's force evaluation, energy ledger and counters dispatch over it, so adding one touches only its
module and this registry (anchor.py is the worked example, docs/architecture.md walks through it).
tests/test_effects.py checks that registry and engine agree and puts every effect through the same checks.
"""

from __future__ import annotations

import warnings

from numba.core.errors import NumbaExperimentalFeatureWarning

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects import anchor, applied_load, coating, contact, neck, substrate, tip, vdw, walls

# In this order the scene packs them, the schema lists their tables and the time-step check assembles
# their springs.
EFFECTS = (contact, neck, vdw, coating, substrate, tip, applied_load, walls, anchor)

# Every effect bit's name, in the order of the bits (as summaries list the active effects).
EFFECT_NAMES = dict(sorted((bit, name) for effect in EFFECTS for bit, name in effect.BIT_NAMES.items()))
# Energies every moving body books whatever the effect (kinetic) and that several effects add to (their
# dashpots and friction; the applied load and the shrinking coating sphere both do external work).
SHARED_ENERGIES = ("kinetic_translational", "kinetic_rotational", "dissipated_damping", "dissipated_friction",
                   "work_external")
# Counters of the time loop itself, not of an effect.
LOOP_COUNTERS = ("neighbor_rebuilds", "steps")

FIELD_EFFECTS = tuple(effect for effect in EFFECTS if hasattr(effect, "field_force"))
# Every kernel counter: the built-in ones (params.C_*), then one per field effect.
COUNTER_NAMES = p.COUNTER_NAMES + tuple(effect.COUNTERS[0] for effect in FIELD_EFFECTS)
N_COUNTERS = len(COUNTER_NAMES)
# The stored energy of each field effect, in this order after the built-in ones (engine/energy.py).
FIELD_ENERGIES = tuple(effect.ENERGIES[0] for effect in FIELD_EFFECTS)
# What the compiled dispatch reads (a tuple of constants and compiled functions, frozen at compile time):
# per field effect its bit, its counter, its position among FIELD_ENERGIES, its force and energy kernels.
# numba types compiled functions held in a tuple with its "first-class function" machinery and calls that
# experimental on every compile; this use is covered by tests/test_effects.py and the parallel-path test, so
# the warning would only alarm a user whose first run compiles the engine.
warnings.filterwarnings("ignore", message="First-class function type feature is experimental",
                        category=NumbaExperimentalFeatureWarning)
FIELD_HOOKS = tuple((effect.BITS[0], len(p.COUNTER_NAMES) + k, k, effect.field_force, effect.field_energy)
                    for k, effect in enumerate(FIELD_EFFECTS))
FIELD_BITS = sum(effect.BITS[0] for effect in FIELD_EFFECTS)  # distinct bits (one owner each): a sum is an or


def pack_effects(tables: dict, P, IP, r_part: float, cutoff: float) -> int:
    """Every effect whose deck table is present packs its slice; returns their effect bits."""
    flags = 0
    for effect in EFFECTS:
        if effect.TABLE is not None and tables.get(effect.TABLE) is not None:
            flags |= effect.pack(tables, P, IP, r_part, cutoff)
    return flags


def start_effects(tables: dict, P, IP, x, radius) -> None:
    """The effects of the deck whose parameters depend on where the primaries start set them."""
    for effect in EFFECTS:
        if hasattr(effect, "start") and tables.get(effect.TABLE) is not None:
            effect.start(tables, P, IP, x, radius)
