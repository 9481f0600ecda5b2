"""The physical effects, one module each, and their ordered registry.

Each module declares what the effect is on the Python side: the deck table whose presence switches it on,
the effect bits it owns in IP[FLAGS], the kernel counters and energy-ledger names it books, and how it packs
its own slice of the parameter vectors (``pack``). scene/build.py packs a deck by dispatching over
``EFFECTS`` in this order; tests/test_effects.py checks that the registry and the engine agree (every bit,
counter and energy name owned by exactly one effect) and that each effect's table is an effect table of
the schema. The effects the modes add beyond their deck (deform's applied load, generate's walls) are
placed by ``place`` from the scene's arguments.

Still outside these modules (docs/architecture.md, "Adding an effect"): the compiled kernels
(engine/kernels/, dispatched in engine/forces.py), the stored energies (engine/energy.py), the spring tables
of the deck-level report (deck/derived.py, which lies below this package) and the H5MD units table
(io/h5md.py). Each spring effect's ``SPRINGS`` (first parameter slot, and where its springs act) is what
scene/checks.py assembles the time-step check from.
"""

from __future__ import annotations

from sootdem_cli.engine.effects import applied_load, coating, contact, neck, substrate, tip, vdw, walls

# In this order the scene packs them and the time-step check assembles their springs.
EFFECTS = (contact, neck, vdw, coating, substrate, tip, applied_load, walls)

# Energies every moving body books whatever the effect (kinetic) and that several effects add to (their
# dashpots and friction; the applied load and the shrinking coating sphere both do external work).
SHARED_ENERGIES = ("kinetic_translational", "kinetic_rotational", "dissipated_damping", "dissipated_friction",
                   "work_external")
# Counters of the time loop itself, not of an effect.
LOOP_COUNTERS = ("neighbor_rebuilds", "steps")


def pack_effects(tables: dict, P, IP, r_part: float, cutoff: float) -> int:
    """Every effect whose deck table is present packs its slice; returns their effect bits."""
    flags = 0
    for effect in EFFECTS:
        if effect.TABLE is not None and tables.get(effect.TABLE) is not None:
            flags |= effect.pack(tables, P, IP, r_part, cutoff)
    return flags
