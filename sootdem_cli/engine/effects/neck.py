"""Sintered necks: bonded normal, sliding, rolling and torsion springs with dashpots, breaking by per-mode
thresholds or per-neck strengths (model.md §5-6). Kernels: engine/kernels/pair.py (spring_pair, bonded),
engine/forces.py (neck_range), breaking in engine/loop.py."""

import numpy as np

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import MOTION, value
from sootdem_cli.spec import GE0, GT0, UNIT_INTERVAL, bool_key, int_key, make_table, path_key, real_key, str_key

TABLE = "neck"
# The bonded springs and dashpots: the contact block without Coulomb limits (necks have no mu or phi).
BOND_KEYS = ("k_n", "gamma_n", "k_t", "gamma_t", "k_r", "gamma_r", "k_o", "gamma_o")
BOND_NAMES = tuple(f"{k}_bond" for k in BOND_KEYS)  # their deck keys
_BOND_DEFAULTS = dict(zip(BOND_KEYS, (1e5, 1.25e-7, 1e5, 2.5e-8, 1e5, 6.25e-9, 1e5, 6.25e-9)))
SCHEMA = make_table(TABLE, "necks (solid bonds) between primaries: springs, placement, removal, breaking", [
    *[real_key(TABLE, f"{n}_bond", "N/m" if n.startswith("k_") else "kg/s", _BOND_DEFAULTS[n],
               f"neck {MOTION[n.split('_')[1]]} {'stiffness' if n.startswith('k_') else 'damping coefficient'}",
               GE0) for n in BOND_KEYS],
    real_key(TABLE, "d_crit", "m", 1e-9, "a neck is placed where |gap| < d_crit", GE0),
    real_key(TABLE, "frac_necks", "", None, "fraction of the placed necks that is kept (random removal)",
             UNIT_INTERVAL),
    path_key(TABLE, "necks_path", None, "neck VTK file that replaces the placed necks"),
    int_key(TABLE, "break_n_necks", None, "remove this many random necks (only with necks_path)", GE0),
    str_key(TABLE, "cycles", "prevent", "skip necks that would close a loop (reference since 2024-11)",
            ("prevent", "allow")),
    bool_key(TABLE, "remove_gaps", False, "move necked pairs to exact contact before the run"),
    str_key(TABLE, "strengths", "none", "per-neck breaking strengths: none, normal radii, normal energies, "
            "or the file's strengths field", ("none", "radius", "energy", "file")),
    real_key(TABLE, "mean_neck_radius", "m", None, "mean neck radius (strengths = radius)", GT0),
    real_key(TABLE, "std_neck_radius", "m", None, "standard deviation of the neck radius (strengths = radius)",
             GE0),
    real_key(TABLE, "neck_strength_constant", "J/m2", None,
             "strength = constant * radius^2 (strengths = radius)", GE0),
    real_key(TABLE, "e_mean", "J", None, "mean neck strength (strengths = energy)"),
    real_key(TABLE, "e_stdev", "J", None, "standard deviation of the neck strength (strengths = energy)", GE0),
    *[real_key(TABLE, f"psi_{m}", "J", None,
               f"break a neck when the energy of its {MOTION[m]} spring (see energy_convention) exceeds this",
               GE0) for m in "ntro"],
    str_key(TABLE, "energy_convention", None, "energy compared with psi_* and strengths: the true elastic "
            "energy k xi^2 / 2, or the reference's k xi^2 (converted XML decks; §6.3); default \"reference\" "
            "under model.physics = \"reference\", else \"true\"", ("true", "reference")),
], effect=True, modes=("neck", "deposit", "deform", "afm", "restructure"))
BIT_NAMES = {p.EFF_NECK: "necks", p.BREAK_PSI: "neck breaking (per-mode thresholds)",
             p.BREAK_STRENGTH: "neck breaking (per-neck strengths)"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("necks", "necks_broken")
ENERGIES = ("neck_elastic", "dissipated_fracture")
SPRINGS = (p.BOND, "necks")  # the time-step check's springs (see contact.py)


def energy_convention(tables: dict) -> str:
    """neck.energy_convention, else "reference" under model.physics = "reference", else "true"."""
    convention = (tables.get(TABLE) or {}).get("energy_convention")
    if convention is None:
        convention = "reference" if (tables.get("model") or {}).get("physics") == "reference" else "true"
    return convention


def pack(tables, P, IP, r_part, cutoff) -> int:
    neck = tables[TABLE]
    for k, key in enumerate(p.FRICTION_KEYS):
        if key in BOND_KEYS:
            P[p.BOND + k] = float(value(tables, SCHEMA, key + "_bond"))
    flags = p.EFF_NECK
    P[p.BREAK_ENERGY_FACTOR] = 1.0 if energy_convention(tables) == "reference" else 0.5
    if any(neck.get(k) is not None for k in ("psi_n", "psi_t", "psi_r", "psi_o")):
        flags |= p.BREAK_PSI
        for idx, key in ((p.PSI_N, "psi_n"), (p.PSI_T, "psi_t"), (p.PSI_R, "psi_r"), (p.PSI_O, "psi_o")):
            P[idx] = float(neck[key]) if neck.get(key) is not None else np.inf
    if neck.get("strengths", "none") not in (None, "none"):
        flags |= p.BREAK_STRENGTH
    return flags
