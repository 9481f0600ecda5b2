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
from sootdem_cli.engine.kernels.shear import shear_step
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
    return relative_motion(v[i, 0] - v[j, 0], v[i, 1] - v[j, 1], v[i, 2] - v[j, 2], w[i, 0], w[i, 1], w[i, 2],
                           w[j, 0], w[j, 1], w[j, 2], nx, ny, nz, a_i, a_j, a_roll, r_eff)


@njit(**KERNEL, inline="always")
def relative_motion(dvx, dvy, dvz, wix, wiy, wiz, wjx, wjy, wjz, nx, ny, nz, a_i, a_j, a_roll, r_eff):
    """relative_velocities from the velocity difference v_i - v_j and the two spins."""
    v_app = -(dvx * nx + dvy * ny + dvz * nz)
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
def spring_coefficients(P, base):
    """The spring-dashpot block ``base`` of P (p.CONTACT or p.BOND) in the order spring_terms takes it."""
    return (P[base + p.K_N], P[base + p.G_N], P[base + p.K_T], P[base + p.G_T], P[base + p.MU_T], P[base + p.PHI_T],
            P[base + p.K_R], P[base + p.G_R], P[base + p.MU_R], P[base + p.PHI_R], P[base + p.K_O], P[base + p.G_O],
            P[base + p.MU_O], P[base + p.PHI_O])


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
    (fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz, damping, friction, s0x, s0y, s0z, s1x, s1y, s1z, s2x, s2y,
     s2z) = spring_terms(
        nx, ny, nz, delta, radius[i], radius[j], (v[i, 0] - v[j, 0], v[i, 1] - v[j, 1], v[i, 2] - v[j, 2]),
        (w[i, 0], w[i, 1], w[i, 2]), (w[j, 0], w[j, 1], w[j, 2]),
        (vp[i, 0] - vp[j, 0], vp[i, 1] - vp[j, 1], vp[i, 2] - vp[j, 2]), (wp[i, 0], wp[i, 1], wp[i, 2]),
        (wp[j, 0], wp[j, 1], wp[j, 2]), (hist[slot, 0, 0], hist[slot, 0, 1], hist[slot, 0, 2]),
        (hist[slot, 1, 0], hist[slot, 1, 1], hist[slot, 1, 2]), (hist[slot, 2, 0], hist[slot, 2, 1], hist[slot, 2, 2]),
        spring_coefficients(P, base), bonded, flags, dt)
    hist[slot, 0, 0] = s0x
    hist[slot, 0, 1] = s0y
    hist[slot, 0, 2] = s0z
    hist[slot, 1, 0] = s1x
    hist[slot, 1, 1] = s1y
    hist[slot, 1, 2] = s1z
    hist[slot, 2, 0] = s2x
    hist[slot, 2, 1] = s2y
    hist[slot, 2, 2] = s2z
    add_pair_force(f_out, i, j, fx, fy, fz)
    tq_out[i, 0] += tix
    tq_out[i, 1] += tiy
    tq_out[i, 2] += tiz
    tq_out[j, 0] += tjx
    tq_out[j, 1] += tjy
    tq_out[j, 2] += tjz
    return damping, friction


@njit(**KERNEL, inline="always")
def spring_terms(nx, ny, nz, delta, ri, rj, dv, wi, wj, dp, pi, pj, s0, s1, s2, coef, bonded, flags, dt):
    """spring_pair on values instead of arrays, so that a loop over many pairs can run in vector registers
    (effects/neck.py): radii ri, rj; half-step velocity difference dv = v_i - v_j and spins w_i, w_j; the
    predicted ones dp, p_i, p_j; the three history springs s0 (sliding), s1 (rolling), s2 (torsion), each a
    3-tuple; ``coef`` from spring_coefficients. Returns the force on i (j receives the opposite), the torques
    on i and on j, the damping power, the friction loss and the three springs advanced, flat."""
    # (Tuples, not 37 arguments: CPython passes more than 30 as *args, which numba cannot inline.)
    dvx, dvy, dvz = dv
    wix, wiy, wiz = wi
    wjx, wjy, wjz = wj
    dpx, dpy, dpz = dp
    pix, piy, piz = pi
    pjx, pjy, pjz = pj
    s0x, s0y, s0z = s0
    s1x, s1y, s1z = s1
    s2x, s2y, s2z = s2
    (k_n, g_n, k_t, g_t, mu_t, phi_t, k_r, g_r, mu_r, phi_r, k_o, g_o, mu_o, phi_o) = coef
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
    (v_app, vtx, vty, vtz, vrx, vry, vrz, vox, voy, voz) = relative_motion(
        dvx, dvy, dvz, wix, wiy, wiz, wjx, wjy, wjz, nx, ny, nz, a_i, a_j, a_roll, r_eff)
    (w_app, wtx, wty, wtz, wrx, wry, wrz, wox, woy, woz) = relative_motion(
        dpx, dpy, dpz, pix, piy, piz, pjx, pjy, pjz, nx, ny, nz, a_i, a_j, a_roll, r_eff)
    if lagged:
        (u_app, utx, uty, utz, urx, ury, urz, uox, uoy, uoz) = (v_app, vtx, vty, vtz, vrx, vry, vrz, vox, voy, voz)
    else:
        (u_app, utx, uty, utz, urx, ury, urz, uox, uoy, uoz) = (w_app, wtx, wty, wtz, wrx, wry, wrz, wox, woy, woz)
    f_n = k_n * delta + g_n * u_app
    damping = g_n * u_app * w_app

    limited = not bonded
    ftx, fty, ftz, d_t, fr_t, s0x, s0y, s0z = shear_step(
        s0x, s0y, s0z, nx, ny, nz, vtx, vty, vtz, utx, uty, utz, wtx, wty, wtz, k_t, g_t, mu_t, phi_t, f_n, dt, False,
        limited, spring_first, signed_load)
    frx, fry, frz, d_r, fr_r, s1x, s1y, s1z = shear_step(
        s1x, s1y, s1z, nx, ny, nz, vrx, vry, vrz, urx, ury, urz, wrx, wry, wrz, k_r, g_r, mu_r, phi_r, f_n, dt, False,
        limited, spring_first, signed_load)
    fox, foy, foz, d_o, fr_o, s2x, s2y, s2z = shear_step(
        s2x, s2y, s2z, nx, ny, nz, vox, voy, voz, uox, uoy, uoz, wox, woy, woz, k_o, g_o, mu_o, phi_o, f_n, dt,
        torsion_on_normal, limited, spring_first, signed_load)

    # sliding torque -a n x f_t on both; rolling a_roll n x f_r and torsion r_eff f_o, opposite on j
    sx = ny * ftz - nz * fty
    sy = nz * ftx - nx * ftz
    sz = nx * fty - ny * ftx
    rx = ny * frz - nz * fry
    ry = nz * frx - nx * frz
    rz = nx * fry - ny * frx
    return (f_n * nx + ftx, f_n * ny + fty, f_n * nz + ftz,
            -a_i * sx + roll_arm * rx + r_eff * fox, -a_i * sy + roll_arm * ry + r_eff * foy,
            -a_i * sz + roll_arm * rz + r_eff * foz,
            -a_j * sx - roll_arm * rx - r_eff * fox, -a_j * sy - roll_arm * ry - r_eff * foy,
            -a_j * sz - roll_arm * rz - r_eff * foz,
            damping + d_t + d_r + d_o, fr_t + fr_r + fr_o, s0x, s0y, s0z, s1x, s1y, s1z, s2x, s2y, s2z)
