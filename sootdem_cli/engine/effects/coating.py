"""Capillary forces of a liquid coating: the pair force (model = "pair"), a shrinking sphere ("sphere",
"hemisphere" on a substrate) and the wetted substrate (model.md §9). Kernels: engine/kernels/pair.py
(coating_force), engine/forces.py (sphere_range, sphere_geometry; body_range for the wetted substrate)."""

import numpy as np

from sootdem_cli.engine import params as p
from sootdem_cli.engine.kernels.pair import coating_energy, coating_force
from sootdem_cli.spec import GE0, GT0, bool_key, make_table, real_key, str_key

TABLE = "coating"
SCHEMA = make_table(TABLE, "capillary forces of a liquid coating", [
    real_key(TABLE, "f_coat_max", "N", None, "largest capillary force (pair model and wet substrate)", GE0),
    real_key(TABLE, "f_coat_cutoff", "m", None, "centre distance where the force drops (pair model)", GT0),
    real_key(TABLE, "f_coat_drop_rate", "1/m", None, "steepness of the tanh drop (default 10/f_coat_cutoff)",
             GT0),
    str_key(TABLE, "model", "pair", "pair attraction, or a shrinking sphere / hemisphere that drags "
            "interface particles", ("pair", "sphere", "hemisphere")),
    real_key(TABLE, "drag_coefficient", "kg/s", None, "drag of the shrinking (hemi)sphere", GE0),
    bool_key(TABLE, "wet_substrate", True, "capillary pull toward the substrate too (with [substrate])"),
], effect=True, modes=("restructure",))
BIT_NAMES = {p.EFF_COAT_PAIR: "coating (pair)", p.EFF_SPHERE: "coating (shrinking sphere)",
             p.EFF_SURF_COAT: "coating (substrate)"}
BITS = tuple(BIT_NAMES)  # the first is the effect's own; the others refine it
COUNTERS = ("coating_pair", "coating_sphere", "coating_substrate")
ENERGIES = ("coating_potential", "substrate_coating_potential")


def pack(tables, P, IP, r_part, cutoff) -> int:
    coating = tables[TABLE]
    model = coating.get("model", "pair")
    if model == "pair":
        P[p.COAT_FMAX] = float(coating["f_coat_max"])
        P[p.COAT_CUT] = float(coating["f_coat_cutoff"])
        P[p.COAT_RATE] = float(coating["f_coat_drop_rate"])
        P[p.COAT_RC] = cutoff
        flags = p.EFF_COAT_PAIR
    else:
        P[p.DRAG_C] = float(coating["drag_coefficient"])
        flags = p.EFF_SPHERE
        IP[p.HEMISPHERE] = 1 if model == "hemisphere" else 0
    if coating.get("wet_substrate") and tables.get("substrate") is not None:
        P[p.SCOAT_FMAX] = float(coating["f_coat_max"])
        P[p.SCOAT_CUT] = float(coating["f_coat_cutoff"]) - r_part
        P[p.SCOAT_RATE] = float(coating["f_coat_drop_rate"])
        flags |= p.EFF_SURF_COAT
    return flags


def start(tables, P, IP, x, radius) -> None:
    """A shrinking sphere starts around the whole aggregate and reaches zero radius at run.t_tot."""
    t_tot = (tables.get("run") or {}).get("t_tot")
    if IP[p.FLAGS] & p.EFF_SPHERE and t_tot is not None and len(x):
        centre = x.mean(axis=0)
        if IP[p.HEMISPHERE]:
            centre[2] = 0.0
        r0 = float(np.linalg.norm(x - centre, axis=1).max())
        P[p.SPHERE_R0] = r0
        P[p.SPHERE_U] = r0 / float(t_tot)


# The pair law of model = "pair" as the kernels evaluate it (see vdw.py).
CUTOFF_SLOT = p.COAT_RC


def pair_force(d, ri, rj, P) -> float:
    return coating_force(d, P[p.COAT_FMAX], P[p.COAT_CUT], P[p.COAT_RATE])


def pair_energy(d, ri, rj, P) -> float:
    return coating_energy(d, P[p.COAT_FMAX], P[p.COAT_CUT], P[p.COAT_RATE], P[p.COAT_RC])
