"""What the pair effects share: the unit normal, Newton's-third-law accumulation, the relative velocities and
the frictional spring-dashpot of a contact or a sintered neck (spring_pair). The soft pair laws are their
effects' own (engine/effects/vdw.py, coating.py).

All formulas are written for radii r_i, r_j; with equal radii they reduce to the reference equations of
model.md §3, §5.1, §7.1 and §9.1. Conventions: n = (x_i - x_j)/d points from j to i, the overlap is
delta = r_i + r_j - d, and every function returns the force on i (j receives the opposite force).
"""

from __future__ import annotations

import math

from numba import njit

from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.engine.kernels.shear import shear_mode
from sootdem_cli.engine import params as p


@njit(**KERNEL, inline="always")
def unit_normal(dx, dy, dz, d):
    """(dx, dy, dz) / d; +z for coincident centres, where no direction exists (the scene refuses such starts)."""
    if d > 0.0:
        inv = 1.0 / d
        return dx * inv, dy * inv, dz * inv
    return 0.0, 0.0, 1.0


@njit(**KERNEL, inline="always")
def add_pair_force(f_out, i, j, fx, fy, fz):
    """Force (fx, fy, fz) on i and its reaction on j (Newton's third law by construction)."""
    f_out[i, 0] += fx
    f_out[i, 1] += fy
    f_out[i, 2] += fz
    f_out[j, 0] -= fx
    f_out[j, 1] -= fy
    f_out[j, 2] -= fz


@njit(**KERNEL, inline="always")
def log_cosh(x):
    """ln cosh(x) without overflow for large |x|."""
    ax = abs(x)
    return ax + math.log1p(math.exp(-2.0 * ax)) - math.log(2.0)


@njit(**KERNEL, inline="always")
def relative_velocities(i, j, nx, ny, nz, a_i, a_j, a_roll, r_eff, v, w):
    """Approach speed and the sliding, rolling and torsional relative velocities of i with respect to j."""
    dvx = v[i, 0] - v[j, 0]
    dvy = v[i, 1] - v[j, 1]
    dvz = v[i, 2] - v[j, 2]
    v_app = -(dvx * nx + dvy * ny + dvz * nz)
    wix = w[i, 0]
    wiy = w[i, 1]
    wiz = w[i, 2]
    wjx = w[j, 0]
    wjy = w[j, 1]
    wjz = w[j, 2]
    cix = ny * wiz - nz * wiy
    ciy = nz * wix - nx * wiz
    ciz = nx * wiy - ny * wix
    cjx = ny * wjz - nz * wjy
    cjy = nz * wjx - nx * wjz
    cjz = nx * wjy - ny * wjx
    vcx = dvx + a_i * cix + a_j * cjx
    vcy = dvy + a_i * ciy + a_j * cjy
    vcz = dvz + a_i * ciz + a_j * cjz
    vcn = vcx * nx + vcy * ny + vcz * nz
    wn = (wix - wjx) * nx + (wiy - wjy) * ny + (wiz - wjz) * nz
    return (v_app, vcx - vcn * nx, vcy - vcn * ny, vcz - vcn * nz,
            -a_roll * (cix - cjx), -a_roll * (ciy - cjy), -a_roll * (ciz - cjz),
            r_eff * wn * nx, r_eff * wn * ny, r_eff * wn * nz)


@njit(**KERNEL, inline="always")
def spring_pair(i, j, nx, ny, nz, delta, v, w, vp, wp, radius, hist, slot, P, base, bonded, flags, dt, f_out,
                tq_out):
    """Normal + tangential + rolling + torsional spring-dashpots between i and j, accumulated into the outputs.

    ``v, w`` are the half-step velocities (they advance the springs), ``vp, wp`` the velocities predicted
    at the end of the step; the dashpots act on the first (p.LAGGED_DASHPOTS, the reference) or the second.
    ``flags`` is IP[FLAGS], whose behaviour bits (p.REF_*) choose the published code's behaviour. ``base``
    selects the parameter block (contact or bond). A bonded pair has no Coulomb limit and acts in tension
    too; a frictional contact exists only while delta > 0 (the caller checks).
    Returns (damping power, friction loss over this step).
    """
    ri = radius[i]
    rj = radius[j]
    a_i = ri - 0.5 * delta
    a_j = rj - 0.5 * delta
    r_eff = 2.0 * ri * rj / (ri + rj)
    lagged = (flags & p.LAGGED_DASHPOTS) != 0
    torsion_on_normal = (flags & p.REF_TORSION) == 0
    spring_first = (flags & p.REF_SPRING_ORDER) == 0
    signed_load = (flags & p.REF_COULOMB) != 0
    a_roll = r_eff - 0.5 * delta
    # The rolling torque's arm: r' like the rolling velocity's, or the reference's r (model.md §17 item 3).
    roll_arm = r_eff if (flags & p.REF_ROLLING_ARM) != 0 else a_roll
    (v_app, vtx, vty, vtz, vrx, vry, vrz, vox, voy, voz) = relative_velocities(
        i, j, nx, ny, nz, a_i, a_j, a_roll, r_eff, v, w)
    (w_app, wtx, wty, wtz, wrx, wry, wrz, wox, woy, woz) = relative_velocities(
        i, j, nx, ny, nz, a_i, a_j, a_roll, r_eff, vp, wp)
    if lagged:
        (u_app, utx, uty, utz, urx, ury, urz, uox, uoy, uoz) = (v_app, vtx, vty, vtz, vrx, vry, vrz, vox, voy, voz)
    else:
        (u_app, utx, uty, utz, urx, ury, urz, uox, uoy, uoz) = (w_app, wtx, wty, wtz, wrx, wry, wrz, wox, woy, woz)
    f_n = P[base + p.K_N] * delta + P[base + p.G_N] * u_app
    damping = P[base + p.G_N] * u_app * w_app

    limited = not bonded
    ftx, fty, ftz, d_t, fr_t = shear_mode(hist, slot, 0, nx, ny, nz, vtx, vty, vtz, utx, uty, utz, wtx, wty, wtz,
                                          P[base + p.K_T], P[base + p.G_T], P[base + p.MU_T], P[base + p.PHI_T],
                                          f_n, dt, False, limited, spring_first, signed_load)
    frx, fry, frz, d_r, fr_r = shear_mode(hist, slot, 1, nx, ny, nz, vrx, vry, vrz, urx, ury, urz, wrx, wry, wrz,
                                          P[base + p.K_R], P[base + p.G_R], P[base + p.MU_R], P[base + p.PHI_R],
                                          f_n, dt, False, limited, spring_first, signed_load)
    fox, foy, foz, d_o, fr_o = shear_mode(hist, slot, 2, nx, ny, nz, vox, voy, voz, uox, uoy, uoz, wox, woy, woz,
                                          P[base + p.K_O], P[base + p.G_O], P[base + p.MU_O], P[base + p.PHI_O],
                                          f_n, dt, torsion_on_normal, limited, spring_first, signed_load)

    add_pair_force(f_out, i, j, f_n * nx + ftx, f_n * ny + fty, f_n * nz + ftz)
    # sliding torque -a n x f_t on both; rolling a_roll n x f_r and torsion r_eff f_o, opposite on j
    sx = ny * ftz - nz * fty
    sy = nz * ftx - nx * ftz
    sz = nx * fty - ny * ftx
    rx = ny * frz - nz * fry
    ry = nz * frx - nx * frz
    rz = nx * fry - ny * frx
    tq_out[i, 0] += -a_i * sx + roll_arm * rx + r_eff * fox
    tq_out[i, 1] += -a_i * sy + roll_arm * ry + r_eff * foy
    tq_out[i, 2] += -a_i * sz + roll_arm * rz + r_eff * foz
    tq_out[j, 0] += -a_j * sx - roll_arm * rx - r_eff * fox
    tq_out[j, 1] += -a_j * sy - roll_arm * ry - r_eff * foy
    tq_out[j, 2] += -a_j * sz - roll_arm * rz - r_eff * foz
    return damping + d_t + d_r + d_o, fr_t + fr_r + fr_o
