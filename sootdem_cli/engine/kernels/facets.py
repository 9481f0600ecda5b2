"""Rigid triangulated bodies (substrate, AFM tip): closest point, contact, Hamaker and coating (model.md §4, §7.4, §8, §9.2).

A body is a set of triangles that acts on a primary through the single closest point of the whole body:
one contact, one Hamaker force and one coating force per primary and body. The reference evaluates every
facet on its own, which counts the van der Waals pull of the substrate twice near the shared diagonal and
lets edge points of a neighbouring facet pull sideways (§8.2); the closest point on the body removes both.
The closest point on a triangle uses the region test of Ericson (Real-Time Collision Detection, §5.1.5),
which needs no area sums and so has none of the reference's 17 % misclassification (§8.1).
"""

from __future__ import annotations

import math

from numba import njit

from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.engine.kernels.shear import shear_mode
from sootdem_cli.engine import params as p


@njit(**KERNEL, inline="always")
def closest_point_triangle(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    abx = bx - ax
    aby = by - ay
    abz = bz - az
    acx = cx - ax
    acy = cy - ay
    acz = cz - az
    apx = px - ax
    apy = py - ay
    apz = pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx = px - bx
    bpy = py - by
    bpz = pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return ax + t * abx, ay + t * aby, az + t * abz
    cpx = px - cx
    cpy = py - cy
    cpz = pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return ax + t * acx, ay + t * acy, az + t * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
    denom = 1.0 / (va + vb + vc)
    s = vb * denom
    t = vc * denom
    return ax + abx * s + acx * t, ay + aby * s + acy * t, az + abz * s + acz * t


@njit(**KERNEL, inline="always")
def closest_point_body(px, py, pz, tris, ox, oy, oz):
    """Closest point to (px, py, pz) over all triangles of a body translated by (ox, oy, oz); with its distance."""
    best = 1e300
    qx = 0.0
    qy = 0.0
    qz = 0.0
    for t in range(tris.shape[0]):
        cx_, cy_, cz_ = closest_point_triangle(
            px, py, pz,
            tris[t, 0, 0] + ox, tris[t, 0, 1] + oy, tris[t, 0, 2] + oz,
            tris[t, 1, 0] + ox, tris[t, 1, 1] + oy, tris[t, 1, 2] + oz,
            tris[t, 2, 0] + ox, tris[t, 2, 1] + oy, tris[t, 2, 2] + oz)
        dx = px - cx_
        dy = py - cy_
        dz = pz - cz_
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best:
            best = d2
            qx = cx_
            qy = cy_
            qz = cz_
    return qx, qy, qz, math.sqrt(best)


@njit(**KERNEL, inline="always")
def surface_hamaker_force(h, r, A, h0):
    """Sphere-half-space Hamaker attraction (2A/3) r^3 / (h^2 (h + 2r)^2), gap clamped at h0 (model.md §7.4)."""
    if h < h0:
        h = h0
    s = h * (h + 2.0 * r)
    return (2.0 / 3.0) * A * r * r * r / (s * s)


@njit(**KERNEL, inline="always")
def _surface_hamaker_energy_raw(h, r, A):
    return -(A / 6.0) * (r / h + r / (h + 2.0 * r) + math.log(h / (h + 2.0 * r)))


@njit(**KERNEL)
def surface_hamaker_energy(h, r, A, h0):
    if h >= h0:
        return _surface_hamaker_energy_raw(h, r, A)
    return _surface_hamaker_energy_raw(h0, r, A) - surface_hamaker_force(h0, r, A, h0) * (h0 - h)


@njit(**KERNEL, inline="always")
def _surface_velocities(i, nx, ny, nz, arm, r, v, w, vfz):
    dvx = v[i, 0]
    dvy = v[i, 1]
    dvz = v[i, 2] - vfz
    v_app = -(dvx * nx + dvy * ny + dvz * nz)
    wx = w[i, 0]
    wy = w[i, 1]
    wz = w[i, 2]
    cx = ny * wz - nz * wy
    cy = nz * wx - nx * wz
    cz = nx * wy - ny * wx
    vcx = dvx + arm * cx
    vcy = dvy + arm * cy
    vcz = dvz + arm * cz
    vcn = vcx * nx + vcy * ny + vcz * nz
    wn = wx * nx + wy * ny + wz * nz
    return (v_app, vcx - vcn * nx, vcy - vcn * ny, vcz - vcn * nz, -arm * cx, -arm * cy, -arm * cz,
            r * wn * nx, r * wn * ny, r * wn * nz)


@njit(**KERNEL, inline="always")
def spring_surface(i, nx, ny, nz, delta, v, w, vp, wp, radius, hist, P, base, vfz, flags, dt, tq_out):
    """Contact of primary i with a body point moving at (0, 0, vfz); the history slot is the primary's index.

    ``flags`` is IP[FLAGS] (dashpot velocity and behaviour bits, as for spring_pair).

    Returns (fx, fy, fz, damping power, friction loss): the force on i (torque goes into tq_out).
    """
    r = radius[i]
    arm = r - delta
    lagged = (flags & p.LAGGED_DASHPOTS) != 0
    torsion_on_normal = (flags & p.REF_TORSION) == 0
    (v_app, vtx, vty, vtz, vrx, vry, vrz, vox, voy, voz) = _surface_velocities(i, nx, ny, nz, arm, r, v, w, vfz)
    (w_app, wtx, wty, wtz, wrx, wry, wrz, wox, woy, woz) = _surface_velocities(i, nx, ny, nz, arm, r, vp, wp,
                                                                              vfz)
    if lagged:
        (u_app, utx, uty, utz, urx, ury, urz, uox, uoy, uoz) = (v_app, vtx, vty, vtz, vrx, vry, vrz, vox, voy, voz)
    else:
        (u_app, utx, uty, utz, urx, ury, urz, uox, uoy, uoz) = (w_app, wtx, wty, wtz, wrx, wry, wrz, wox, woy, woz)
    f_n = P[base + p.K_N] * delta + P[base + p.G_N] * u_app
    damping = P[base + p.G_N] * u_app * w_app
    ftx, fty, ftz, d_t, fr_t = shear_mode(hist, i, 0, nx, ny, nz, vtx, vty, vtz, utx, uty, utz, wtx, wty, wtz, P[base + p.K_T],
                                          P[base + p.G_T], P[base + p.MU_T], P[base + p.PHI_T], f_n, dt, False,
                                          True)
    frx, fry, frz, d_r, fr_r = shear_mode(hist, i, 1, nx, ny, nz, vrx, vry, vrz, urx, ury, urz, wrx, wry, wrz, P[base + p.K_R],
                                          P[base + p.G_R], P[base + p.MU_R], P[base + p.PHI_R], f_n, dt, False,
                                          True)
    fox, foy, foz, d_o, fr_o = shear_mode(hist, i, 2, nx, ny, nz, vox, voy, voz, uox, uoy, uoz, wox, woy, woz, P[base + p.K_O],
                                          P[base + p.G_O], P[base + p.MU_O], P[base + p.PHI_O], f_n, dt,
                                          torsion_on_normal, True)
    tq_out[i, 0] += -arm * (ny * ftz - nz * fty) + arm * (ny * frz - nz * fry) + r * fox
    tq_out[i, 1] += -arm * (nz * ftx - nx * ftz) + arm * (nz * frx - nx * frz) + r * foy
    tq_out[i, 2] += -arm * (nx * fty - ny * ftx) + arm * (nx * fry - ny * frx) + r * foz
    return (f_n * nx + ftx, f_n * ny + fty, f_n * nz + ftz, damping + d_t + d_r + d_o,
            fr_t + fr_r + fr_o)
