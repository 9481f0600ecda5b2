"""The energy ledger: stored energies of every mechanism, computed at output time from the state.

Together with the dissipation and external work the loop accumulates (params.LEDGER_NAMES), the sum
kinetic + stored + dissipated - work is conserved up to the integrator's error; every run reports it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import literal_unroll, njit

from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects import FIELD_BITS, FIELD_ENERGIES, FIELD_HOOKS
from sootdem_cli.engine.effects.coating import coating_antiderivative, coating_energy
from sootdem_cli.engine.effects.neck import neck_terms
from sootdem_cli.engine.effects.vdw import hamaker_energy
from sootdem_cli.engine.kernels.facets import closest_point_body, closest_point_facet, surface_hamaker_energy
from sootdem_cli.engine.kernels.shear import spring_energy
from sootdem_cli.engine.neighbors import BONDED

# The built-in effects' stored energies, then those of the registry's field effects.
STORED_NAMES = ("kinetic_translational", "kinetic_rotational", "contact_elastic", "neck_elastic",
                "vdw_potential", "coating_potential", "substrate_elastic", "substrate_vdw_potential",
                "tip_elastic", "tip_vdw_potential", "substrate_coating_potential") + FIELD_ENERGIES
(E_KT, E_KR, E_CONTACT, E_NECK, E_VDW, E_COAT, E_SUB, E_SUB_VDW, E_TIP, E_TIP_VDW, E_SUB_COAT) = range(11)
E_FIELD = len(STORED_NAMES) - len(FIELD_ENERGIES)  # the first field effect's energy


@njit(**KERNEL)
def _body_energy(x, radius, tris, oz, hist, P, base, A, h0, use_vdw, fmax, dc, rate, use_coat, flags):
    elastic = 0.0
    vdw = 0.0
    coat = 0.0
    area_test = (flags & p.REF_TRIANGLE) != 0
    # The reference's per-facet soft forces have per-facet potentials (model.facet_vdw).
    n_soft = tris.shape[0] if (flags & p.REF_FACET_VDW) != 0 else 0
    for i in range(x.shape[0]):
        _, _, _, dist = closest_point_body(x[i, 0], x[i, 1], x[i, 2], tris, 0.0, 0.0, oz, area_test)
        r = radius[i]
        delta = r - dist
        if delta > 0.0:
            elastic += 0.5 * P[base + p.K_N] * delta * delta
            elastic += spring_energy(hist, i, P[base + p.K_T], P[base + p.K_R], P[base + p.K_O])
        for t in range(max(n_soft, 1)):
            if n_soft > 0:
                cx_, cy_, cz_ = closest_point_facet(x[i, 0], x[i, 1], x[i, 2], tris, t, 0.0, 0.0, oz, area_test)
                dist = math.sqrt((x[i, 0] - cx_) ** 2 + (x[i, 1] - cy_) ** 2 + (x[i, 2] - cz_) ** 2)
            if use_vdw:
                vdw += surface_hamaker_energy(dist - r, r, A, h0)
            if use_coat:
                # The substrate's coating force has no cutoff: its potential is taken to vanish far away.
                far = 0.5 * fmax * (dc + math.log(2.0) / rate)
                coat += -(far - coating_antiderivative(dist, fmax, dc, rate))
    return elastic, vdw, coat


@njit(**KERNEL)
def stored_energies(particles, pairs, necks, bodies, params):
    x, v, w, radius, mass, inertia = particles.x, particles.v, particles.w, particles.radius, particles.mass, \
        particles.inertia
    row_start, nbr, hist, hslot, pstate = pairs.row_start, pairs.nbr, pairs.hist, pairs.hslot, pairs.pstate
    neck_ij, neck_hist, neck_alive = necks.ij, necks.hist, necks.alive
    sub_tris, tip_tris, body_hist, tip_state = bodies.sub_tris, bodies.tip_tris, bodies.hist, bodies.tip_state
    P = params.P
    IP = params.IP
    out = np.zeros(len(STORED_NAMES))
    n = x.shape[0]
    flags = IP[p.FLAGS]
    for i in range(n):
        out[E_KT] += 0.5 * mass[i] * (v[i, 0] ** 2 + v[i, 1] ** 2 + v[i, 2] ** 2)
        out[E_KR] += 0.5 * inertia[i] * (w[i, 0] ** 2 + w[i, 1] ** 2 + w[i, 2] ** 2)
    use_vdw = (flags & p.EFF_VDW) != 0
    use_coat = (flags & p.EFF_COAT_PAIR) != 0
    use_contact = (flags & p.EFF_CONTACT) != 0
    for i in range(n):
        for s in range(row_start[i], row_start[i + 1]):
            j = nbr[s]
            d = math.sqrt((x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2 + (x[i, 2] - x[j, 2]) ** 2)
            if use_contact and (pstate[s] & BONDED) == 0:
                delta = radius[i] + radius[j] - d
                if delta > 0.0:
                    out[E_CONTACT] += 0.5 * P[p.CONTACT + p.K_N] * delta * delta
                    if hslot[s] >= 0:
                        out[E_CONTACT] += spring_energy(hist, hslot[s], P[p.CONTACT + p.K_T],
                                                        P[p.CONTACT + p.K_R], P[p.CONTACT + p.K_O])
            if use_vdw and d < P[p.VDW_RC]:
                out[E_VDW] += hamaker_energy(d, radius[i], radius[j], P[p.VDW_A], P[p.VDW_H0], P[p.VDW_RC])
            if use_coat and d < P[p.COAT_RC]:
                out[E_COAT] += coating_energy(d, P[p.COAT_FMAX], P[p.COAT_CUT], P[p.COAT_RATE], P[p.COAT_RC])
    if (flags & p.EFF_NECK) != 0:
        for k in range(neck_ij.shape[0]):
            if neck_alive[k]:
                _, e_n, e_t, e_r, e_o = neck_terms(k, x, radius, neck_ij, neck_hist, P)
                out[E_NECK] += e_n + e_t + e_r + e_o
    if (flags & p.EFF_SUBSTRATE) != 0:
        e, u, c = _body_energy(x, radius, sub_tris, 0.0, body_hist[0], P, p.SUBSTRATE, P[p.SUB_A], P[p.SUB_H0],
                               (flags & p.SUBSTRATE_VDW) != 0, P[p.SCOAT_FMAX], P[p.SCOAT_CUT], P[p.SCOAT_RATE],
                               (flags & p.EFF_SURF_COAT) != 0, flags)
        out[E_SUB] = e
        out[E_SUB_VDW] = u
        out[E_SUB_COAT] = c
    if (flags & p.EFF_TIP) != 0:
        e, u, _ = _body_energy(x, radius, tip_tris, tip_state[p.TS_OFFSET], body_hist[1], P, p.TIP, P[p.TIP_A],
                               P[p.TIP_H0], (flags & p.TIP_VDW) != 0, 0.0, 0.0, 1.0, False, flags)
        out[E_TIP] = e
        out[E_TIP_VDW] = u
    if (flags & FIELD_BITS) != 0:
        for hook in literal_unroll(FIELD_HOOKS):
            if flags & hook[0]:
                out[E_FIELD + hook[2]] = hook[4](x, radius, P)
    return out

