"""Capillary forces of a liquid coating: the pair force (model = "pair"), a shrinking sphere ("sphere",
"hemisphere" on a substrate) and the wetted substrate (model.md §9). Its kernels are here (coating_force
and coating_energy, the pair law; sphere_range and sphere_geometry, the sphere's drag); engine/forces.py
calls them (the pair law in its pair pass, and in body_range for the wetted substrate)."""

import math

import numpy as np
from numba import njit

from sootdem_cli.engine import params as p
from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.engine.kernels.pair import log_cosh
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


@njit(**KERNEL, inline="always")
def coating_force(d, fmax, dc, rate):
    """Attractive capillary pair force of the coating: fmax (1 - tanh(rate (d - dc)))/2 (model.md §9.1).

    Evaluated as fmax / (1 + exp(2 rate (d - dc))), the same function with one exp instead of a tanh
    (cheaper, and exact in the tails: exp overflows to inf and the force to 0).
    """
    return fmax / (1.0 + math.exp(2.0 * rate * (d - dc)))


@njit(**KERNEL, inline="always")
def coating_antiderivative(u, fmax, dc, rate):
    return 0.5 * fmax * (u - log_cosh(rate * (u - dc)) / rate)


@njit(**KERNEL)
def coating_energy(d, fmax, dc, rate, rc):
    """Potential of the coating force, zero at the cutoff rc: U(d) = -int_d^rc F."""
    if d >= rc:
        return 0.0
    return -(coating_antiderivative(rc, fmax, dc, rate) - coating_antiderivative(d, fmax, dc, rate))


@njit(**KERNEL)
def sphere_range(lo, hi, x, v, vp, radius, cx, cy, cz, R, P, lagged, f, acc, cnt):
    """Drag of the shrinking coating sphere on the primaries at its surface (model.md §9.3)."""
    u = P[p.SPHERE_U]
    c = P[p.DRAG_C]
    work = 0.0
    n_eval = 0
    for i in range(lo, hi):
        dx = cx - x[i, 0]
        dy = cy - x[i, 1]
        dz = cz - x[i, 2]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if abs(dist - R) >= radius[i] or dist == 0.0:
            continue
        ux = dx / dist
        uy = dy / dist
        uz = dz / dist
        vd = v if lagged else vp
        vr = vd[i, 0] * ux + vd[i, 1] * uy + vd[i, 2] * uz
        fx = c * (u - vr) * ux
        fy = c * (u - vr) * uy
        fz = c * (u - vr) * uz
        f[i, 0] += fx
        f[i, 1] += fy
        f[i, 2] += fz
        work += fx * vp[i, 0] + fy * vp[i, 1] + fz * vp[i, 2]
        n_eval += 1
    acc[p.A_WORK] += work
    cnt[p.C_SPHERE] += n_eval


@njit(**KERNEL)
def sphere_geometry(x, P, IP, t):
    """Centre and radius of the shrinking coating sphere at time t (the centre follows the centre of mass)."""
    n = x.shape[0]
    out = np.zeros(4)
    for i in range(n):
        out[0] += x[i, 0]
        out[1] += x[i, 1]
        out[2] += x[i, 2]
    out[0] /= n
    out[1] /= n
    out[2] /= n
    if IP[p.HEMISPHERE]:
        out[2] = 0.0
    out[3] = max(P[p.SPHERE_R0] - P[p.SPHERE_U] * t, 0.0)
    return out
