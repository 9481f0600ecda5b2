"""The spring-dashpot with history shared by every tangential, rolling and torsional mode (model.md §3.2 step 7).

One routine serves frictional contacts (Coulomb-limited), necks (no limit) and facets. Deliberate
differences from the reference (docs/differences.md):

- the torsion spring is kept along the contact normal (the reference projects it onto the tangent plane,
  quirk Q1), so torsion stays torsion;
- the Coulomb limit uses the non-negative normal load max(f_n, 0) (quirk Q2);
- the spring is advanced by v dt *before* the force is evaluated, so the spring and the normal overlap
  describe the same configuration. The reference's lagged spring injects energy at O(dt) per period.

Each can be switched back (model.torsion, model.coulomb_limit, model.spring_order): see shear_mode.
"""

from __future__ import annotations

import math

from numba import njit

from sootdem_cli.engine.jit import KERNEL


@njit(**KERNEL, inline="always")
def shear_mode(hist, slot, m, nx, ny, nz, vx, vy, vz, ux, uy, uz, wx, wy, wz, k, g, mu, phi, f_load, dt, torsion,
               limited, spring_first, signed_load):
    """Advance spring ``hist[slot, m]``; return (f, damping power, friction loss over this step): shear_step
    on the stored spring, stored back."""
    fx, fy, fz, damping, friction, sx, sy, sz = shear_step(
        hist[slot, m, 0], hist[slot, m, 1], hist[slot, m, 2], nx, ny, nz, vx, vy, vz, ux, uy, uz, wx, wy, wz, k, g,
        mu, phi, f_load, dt, torsion, limited, spring_first, signed_load)
    hist[slot, m, 0] = sx
    hist[slot, m, 1] = sy
    hist[slot, m, 2] = sz
    return fx, fy, fz, damping, friction


@njit(**KERNEL, inline="always")
def shear_step(sx, sy, sz, nx, ny, nz, vx, vy, vz, ux, uy, uz, wx, wy, wz, k, g, mu, phi, f_load, dt, torsion,
               limited, spring_first, signed_load):
    """Advance spring (sx, sy, sz); return (f, damping power, friction loss over this step, the new spring).

    The damping power is -f_damping . w with w the relative velocity predicted at the end of the step:
    the rate at which the dashpot takes energy out of the particles (the ledger integrates it).

    The spring moves with the half-step relative velocity v (exactly the displacement of the last step);
    the dashpot acts on u: the same half-step velocity (the reference's scheme, first order: 2.8 % error in
    the restitution coefficient at dt = 1e-13 s), or the velocity predicted at the end of the step
    (run.dashpot = "predicted": second order, 0.05 % there, but stable only for a summed damping rate
    nu dt < 1 instead of 2). ``f`` acts on particle i.

    The published code's behaviours, each one flag (model.md §3.2 step 7): ``torsion`` False projects a
    torsion spring like the others (Q1); ``spring_first`` False evaluates the force from the spring before
    this step's increment, which a stick step then adds (the reference's explicit update); ``signed_load``
    uses the unclamped normal force as Coulomb load, so a negative load reverses friction (Q2).
    """
    length2 = sx * sx + sy * sy + sz * sz
    if length2 > 0.0:
        proj = sx * nx + sy * ny + sz * nz
        if torsion:
            # A torsion spring lives on the normal: follow the normal and keep its signed length.
            length = math.sqrt(length2)
            signed = length if proj >= 0.0 else -length
            sx = signed * nx
            sy = signed * ny
            sz = signed * nz
        else:
            # Rotate with the contact plane, keeping the stored length (rigid rotation of the spring).
            px = sx - proj * nx
            py = sy - proj * ny
            pz = sz - proj * nz
            plen2 = px * px + py * py + pz * pz
            if plen2 > 0.0:
                scale = math.sqrt(length2 / plen2)
                sx = px * scale
                sy = py * scale
                sz = pz * scale
            else:
                sx = 0.0
                sy = 0.0
                sz = 0.0
    e_before = 0.5 * k * length2
    # The spring the force sees: after this step's increment, or before it (the reference's order). One
    # expression for both, so that the default path compiles to the same arithmetic as without the switch.
    bx = sx
    by = sy
    bz = sz
    sx += vx * dt
    sy += vy * dt
    sz += vz * dt
    ex = sx if spring_first else bx
    ey = sy if spring_first else by
    ez = sz if spring_first else bz
    fx = -k * ex - g * ux
    fy = -k * ey - g * uy
    fz = -k * ez - g * uz
    damping = g * (ux * wx + uy * wy + uz * wz)
    friction = 0.0
    if limited:
        f_static = mu * (f_load if (f_load > 0.0 or signed_load) else 0.0)
        fmag = math.sqrt(fx * fx + fy * fy + fz * fz)
        if fmag > f_static:
            # Slip: the force drops to the dynamic limit and the spring is set to match it.
            f_dyn = phi * f_static
            if fmag > 0.0:
                scale = f_dyn / fmag
            else:
                scale = 0.0
            fx *= scale
            fy *= scale
            fz *= scale
            if k > 0.0:
                sx = -(fx + g * ux) / k
                sy = -(fy + g * uy) / k
                sz = -(fz + g * uz) / k
            else:
                sx = 0.0
                sy = 0.0
                sz = 0.0
            e_after = 0.5 * k * (sx * sx + sy * sy + sz * sz)
            # Energy taken from the relative motion that the spring does not keep is heat.
            friction = -(fx * vx + fy * vy + fz * vz) * dt + e_before - e_after
            damping = 0.0
    return fx, fy, fz, damping, friction, sx, sy, sz


@njit(**KERNEL, inline="always")
def mode_energy(hist, slot, m, k):
    """Elastic energy 1/2 k |xi|^2 of history spring m of ``slot``."""
    return 0.5 * k * (hist[slot, m, 0] ** 2 + hist[slot, m, 1] ** 2 + hist[slot, m, 2] ** 2)


@njit(**KERNEL, inline="always")
def spring_energy(hist, slot, k_t, k_r, k_o):
    """Elastic energy 1/2 k |xi|^2 summed over the three history springs of ``slot``."""
    return mode_energy(hist, slot, 0, k_t) + mode_energy(hist, slot, 1, k_r) + mode_energy(hist, slot, 2, k_o)


@njit(**KERNEL, inline="always")
def release_springs(hist, slot, k_t, k_r, k_o):
    """Zero the three history springs of ``slot`` (a contact that opened); return the energy they held."""
    e = spring_energy(hist, slot, k_t, k_r, k_o)
    for m in range(3):
        hist[slot, m, 0] = 0.0
        hist[slot, m, 1] = 0.0
        hist[slot, m, 2] = 0.0
    return e
