"""Force evaluation: every active effect of a scene, accumulated into force and torque arrays.

Pair and neck work is split into chunks, one per thread; each chunk writes its own force buffer (no races,
no atomics) and the buffers are summed afterwards (the STUMPY pattern): pair_phase and primary_phase, which
the threads of loop.team_steps run between barriers and forces_chunked runs one chunk after the other. A
state of one chunk (one thread) uses forces_serial, which writes straight into the output.
Effects whose bit is not set in IP[FLAGS] are never evaluated; ``cnt`` counts every kernel call.
"""

from __future__ import annotations

import math

import numpy as np
from numba import literal_unroll, njit

from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects import FIELD_BITS, FIELD_HOOKS
from sootdem_cli.engine.effects.applied_load import applied_force
from sootdem_cli.engine.effects.coating import coating_force, sphere_geometry, sphere_range
from sootdem_cli.engine.effects.neck import neck_range
from sootdem_cli.engine.effects.vdw import hamaker_force
from sootdem_cli.engine.kernels.facets import (closest_point_body, closest_point_facet, spring_surface,
                                               surface_hamaker_force)
from sootdem_cli.engine.kernels.pair import add_pair_force, spring_pair, unit_normal
from sootdem_cli.engine.kernels.shear import release_springs
from sootdem_cli.engine.neighbors import BONDED, NEAR, SPLIT_NEAR, TOUCHING

# Per-primary state bit of each rigid body (EngineState.body_touch).
BODY_TOUCHING = np.uint8(1)
# Stands in for the sphere geometry when there is no sphere (a global array: no allocation per step).
_NO_SPHERE = np.zeros(4)


@njit(**KERNEL, inline="always")
def soft_split_weight(gap, split):
    """Share of a soft force that acts at every step when the soft forces are split by distance
    (run.soft_split): 1 up to contact, a quintic smoothstep down to 0 at the gap ``split``, 0 beyond.

    The far share (1 - weight) goes to the multiple-time-stepping impulses. Either share is a function of
    the centre distance alone along the line of centres, so each is conservative (the integrator stays
    symplectic), and the far share is smooth with a bounded stiffness: the 1/gap^2 growth of van der Waals near
    contact and the saturated forces of touching and necked pairs are in the every-step share."""
    if gap <= 0.0:
        return 1.0
    if gap >= split:
        return 0.0
    u = gap / split
    return 1.0 - u * u * u * (10.0 + u * (6.0 * u - 15.0))


@njit(**KERNEL)
def pair_rows(lo, hi, x, v, w, vp, wp, radius, row_start, nbr, hist, hslot, pstate, P, flags, dt, soft_weight, f_out,
              fs_out, tq_out, acc, cnt):
    """Contacts of rows lo..hi-1 into ``f_out``, and, unless ``soft_weight`` is 0 (a step between two
    multiple-time-stepping impulses), their soft pair forces into ``fs_out``, without the weight.

    With the soft forces split by distance (P[SOFT_SPLIT] > 0), the share of the soft force of a pair closer
    than the split gap (soft_split_weight) goes to ``f_out`` at every step instead, the rest to ``fs_out``."""
    use_contact = (flags & p.EFF_CONTACT) != 0
    has_vdw = (flags & p.EFF_VDW) != 0
    has_coat = (flags & p.EFF_COAT_PAIR) != 0
    soft = soft_weight != 0.0 and (has_vdw or has_coat)
    split = P[p.SOFT_SPLIT] if has_vdw or has_coat else 0.0
    A = P[p.VDW_A]
    h0 = P[p.VDW_H0]
    rc_vdw2 = P[p.VDW_RC] ** 2 if has_vdw else -1.0
    fmax = P[p.COAT_FMAX]
    dc = P[p.COAT_CUT]
    rate = P[p.COAT_RATE]
    rc_coat2 = P[p.COAT_RC] ** 2 if has_coat else -1.0
    cut2 = max(rc_vdw2, rc_coat2)
    use_table = soft and (flags & p.SOFT_TABLE) != 0
    t_s0 = P[p.TABLE_S0]
    t_inv = P[p.TABLE_INV_DS]
    t_last = int(P[p.TABLE_N]) - 1
    damp = 0.0
    fric = 0.0
    n_contact = 0
    n_vdw = 0
    n_coat = 0
    for i in range(lo, hi):
        xi0 = x[i, 0]
        xi1 = x[i, 1]
        xi2 = x[i, 2]
        ri = radius[i]
        for s in range(row_start[i], row_start[i + 1]):
            st = pstate[s]
            if not soft:
                # A step between two soft impulses, or no soft forces at all: pairs too far to touch (or, split,
                # to come inside the split gap) before the next rebuild, and necks (neck_range), are skipped
                # unread.
                if split > 0.0:
                    if (st & SPLIT_NEAR) == 0:
                        continue
                elif (st & (NEAR | BONDED)) != NEAR:
                    continue
            j = nbr[s]
            dx = xi0 - x[j, 0]
            dy = xi1 - x[j, 1]
            dz = xi2 - x[j, 2]
            d2 = dx * dx + dy * dy + dz * dz
            rsum = ri + radius[j]
            reach = rsum + split
            if soft:
                if d2 >= cut2 and d2 >= rsum * rsum and (st & TOUCHING) == 0:
                    continue
            elif d2 >= reach * reach and (st & TOUCHING) == 0:
                continue
            if use_table and d2 >= t_s0 and (st & TOUCHING) == 0 and d2 >= reach * reach:
                # Beyond contact, saturation and the split gap the soft forces are one smooth function of
                # d^2: no sqrt.
                u = (d2 - t_s0) * t_inv
                k = min(int(u), t_last - 1)
                fcd = P[p.N_P + k] + (u - k) * (P[p.N_P + k + 1] - P[p.N_P + k])
                add_pair_force(fs_out, i, j, -fcd * dx, -fcd * dy, -fcd * dz)
                if d2 < rc_vdw2:
                    n_vdw += 1
                if d2 < rc_coat2:
                    n_coat += 1
                continue
            d = math.sqrt(d2)
            nx, ny, nz = unit_normal(dx, dy, dz, d)
            if use_contact and (st & BONDED) == 0:
                delta = rsum - d
                if delta > 0.0:
                    h = hslot[s]
                    if h < 0:
                        # A pair that was too far to touch before this rebuild (neighbors.NEAR) touches: the
                        # rebuild came too late, which the skin test rules out. The run stops with a
                        # non-finite force on i rather than going on without the contact's springs.
                        f_out[i, 0] = np.nan
                        continue
                    dmp, frc = spring_pair(i, j, nx, ny, nz, delta, v, w, vp, wp, radius, hist, h, P, p.CONTACT,
                                           False, flags, dt, f_out, tq_out)
                    damp += dmp
                    fric += frc
                    pstate[s] = st | TOUCHING
                    n_contact += 1
                elif (st & TOUCHING) != 0:
                    # The contact opened: its shear springs relax, their energy is lost as heat.
                    fric += release_springs(hist, hslot[s], P[p.CONTACT + p.K_T], P[p.CONTACT + p.K_R],
                                            P[p.CONTACT + p.K_O])
                    pstate[s] = st & ~TOUCHING
            gap = d - rsum
            near = split > 0.0 and gap < split
            if not (soft or near):
                continue
            fc = 0.0
            if d2 < rc_vdw2:
                fc += hamaker_force(d, ri, radius[j], A, h0)
                n_vdw += 1
            if d2 < rc_coat2:
                fc += coating_force(d, fmax, dc, rate)
                n_coat += 1
            if near:
                fn = soft_split_weight(gap, split) * fc
                add_pair_force(f_out, i, j, -fn * nx, -fn * ny, -fn * nz)
                fc -= fn
            if soft and fc != 0.0:
                add_pair_force(fs_out, i, j, -fc * nx, -fc * ny, -fc * nz)
    acc[p.A_DAMP] += damp
    acc[p.A_FRIC] += fric
    cnt[p.C_CONTACT] += n_contact
    cnt[p.C_VDW] += n_vdw
    cnt[p.C_COAT] += n_coat


@njit(**KERNEL, inline="always")
def surface_soft_shares(dist, r, split, near, A, h0, use_vdw, coat_fmax, coat_cut, coat_rate, use_coat):
    """A body's soft attraction on a primary of radius r whose centre is ``dist`` from the body's point: (the
    share that acts at every step, the impulses' share); within the split gap (``near``) by soft_split_weight,
    else all of it in the second."""
    fa = 0.0
    if use_vdw:
        fa += surface_hamaker_force(dist - r, r, A, h0)
    if use_coat:
        fa += coating_force(dist, coat_fmax, coat_cut, coat_rate)
    if near:
        fn = soft_split_weight(dist - r, split) * fa
        return fn, fa - fn
    return 0.0, fa


@njit(**KERNEL)
def body_range(lo, hi, x, v, w, vp, wp, radius, tris, oz, vfz, hist, touch, P, base, A, h0, use_vdw, coat_fmax,
               coat_cut, coat_rate, use_coat, flags, dt, soft_weight, f, fs, tq, acc, cnt, is_tip):
    """One rigid body (translated by oz along z, moving at vfz) acting on primaries lo..hi-1.

    Its soft forces (van der Waals, wetted-substrate coating) go to ``fs`` like the pair ones, unless
    ``soft_weight`` is 0 (not evaluated), and, split by distance (P[SOFT_SPLIT] > 0), their share within the
    split gap of the surface to ``f`` at every step (soft_split_weight). A step without them needs only the
    contacts (and the split's near share): primaries farther than their radius (plus the split gap) from the
    body's bounding box, and not touching it, are skipped.
    """
    split = P[p.SOFT_SPLIT] if use_vdw or use_coat else 0.0
    full = soft_weight != 0.0 and (use_vdw or use_coat)
    skip_far = not full
    lo0 = lo1 = lo2 = np.inf
    hi0 = hi1 = hi2 = -np.inf
    if skip_far:
        for t in range(tris.shape[0]):
            for c in range(3):
                lo0 = min(lo0, tris[t, c, 0])
                hi0 = max(hi0, tris[t, c, 0])
                lo1 = min(lo1, tris[t, c, 1])
                hi1 = max(hi1, tris[t, c, 1])
                lo2 = min(lo2, tris[t, c, 2] + oz)
                hi2 = max(hi2, tris[t, c, 2] + oz)
    damp = 0.0
    fric = 0.0
    work = 0.0
    contact_fz = 0.0
    soft_fz = 0.0
    n_eval = 0
    area_test = (flags & p.REF_TRIANGLE) != 0
    per_facet = (flags & p.REF_FACET_VDW) != 0 and (full or split > 0.0)
    for i in range(lo, hi):
        if skip_far and (touch[i] & BODY_TOUCHING) == 0:
            ex = max(lo0 - x[i, 0], 0.0, x[i, 0] - hi0)
            ey = max(lo1 - x[i, 1], 0.0, x[i, 1] - hi1)
            ez = max(lo2 - x[i, 2], 0.0, x[i, 2] - hi2)
            reach = radius[i] + split
            if ex * ex + ey * ey + ez * ez >= reach * reach:
                continue
        qx, qy, qz, dist = closest_point_body(x[i, 0], x[i, 1], x[i, 2], tris, 0.0, 0.0, oz, area_test)
        r = radius[i]
        nx, ny, nz = unit_normal(x[i, 0] - qx, x[i, 1] - qy, x[i, 2] - qz, dist)
        fx = 0.0
        fy = 0.0
        fz = 0.0
        delta = r - dist
        if delta > acc[p.A_BODY_OVERLAP] * r:
            acc[p.A_BODY_OVERLAP] = delta / r
            acc[p.A_BODY_OVERLAP_I] = i
        if delta > 0.0:
            fx, fy, fz, dmp, frc = spring_surface(i, nx, ny, nz, delta, v, w, vp, wp, radius, hist, P, base,
                                                  vfz, flags, dt, tq)
            damp += dmp
            fric += frc
            touch[i] |= BODY_TOUCHING
        elif touch[i] & BODY_TOUCHING:
            fric += release_springs(hist, i, P[base + p.K_T], P[base + p.K_R], P[base + p.K_O])
            touch[i] &= ~BODY_TOUCHING
        if per_facet:
            gx = 0.0
            gy = 0.0
            gz = 0.0
            # The reference: every facet pulls on its own, from its own closest point (model.md §8.2).
            for t in range(tris.shape[0]):
                cx_, cy_, cz_ = closest_point_facet(x[i, 0], x[i, 1], x[i, 2], tris, t, 0.0, 0.0, oz, area_test)
                ex = x[i, 0] - cx_
                ey = x[i, 1] - cy_
                ez = x[i, 2] - cz_
                dist_t = math.sqrt(ex * ex + ey * ey + ez * ez)
                near = split > 0.0 and dist_t - r < split
                if not (full or near):
                    continue
                mx, my, mz = unit_normal(ex, ey, ez, dist_t)
                fn, fa = surface_soft_shares(dist_t, r, split, near, A, h0, use_vdw, coat_fmax, coat_cut, coat_rate,
                                             use_coat)
                if near:
                    fx -= fn * mx
                    fy -= fn * my
                    fz -= fn * mz
                gx -= fa * mx
                gy -= fa * my
                gz -= fa * mz
            if full:
                fs[i, 0] += gx
                fs[i, 1] += gy
                fs[i, 2] += gz
                soft_fz += gz
            work += (fz + soft_weight * gz) * vfz
        else:
            fa = 0.0
            near = split > 0.0 and dist - r < split
            if full or near:
                fn, fa = surface_soft_shares(dist, r, split, near, A, h0, use_vdw, coat_fmax, coat_cut, coat_rate,
                                             use_coat)
                if near:
                    fx -= fn * nx
                    fy -= fn * ny
                    fz -= fn * nz
                if full:
                    fs[i, 0] -= fa * nx
                    fs[i, 1] -= fa * ny
                    fs[i, 2] -= fa * nz
                    soft_fz -= fa * nz
                else:
                    fa = 0.0
            # A moving body does work on the system at the rate (force on the primaries) . (body velocity).
            work += (fz - soft_weight * fa * nz) * vfz
        f[i, 0] += fx
        f[i, 1] += fy
        f[i, 2] += fz
        contact_fz += fz
        n_eval += 1
    acc[p.A_DAMP] += damp
    acc[p.A_FRIC] += fric
    if is_tip:
        acc[p.A_TIP_WORK] += work
        acc[p.A_TIP_FZ] += contact_fz
        acc[p.A_TIP_FZ_SOFT] += soft_fz
        cnt[p.C_TIP] += n_eval
    else:
        cnt[p.C_SUBSTRATE] += n_eval


@njit(**KERNEL)
def unary_range(lo, hi, x, v, w, vp, wp, radius, bodies, params, sphere, dt, soft_weight, f, fs, tq, acc, cnt):
    """The effects that act on each primary alone (substrate, tip, coating sphere) on primaries lo..hi-1.
    (Arrays rather than the Particles record: a call increments the reference count of every array it passes.)"""
    P = params.P
    flags = params.IP[p.FLAGS]
    lagged = (flags & p.LAGGED_DASHPOTS) != 0
    if (flags & p.EFF_SUBSTRATE) != 0:
        body_range(lo, hi, x, v, w, vp, wp, radius, bodies.sub_tris, 0.0, 0.0, bodies.hist[0], bodies.touch[0], P,
                   p.SUBSTRATE, P[p.SUB_A], P[p.SUB_H0], (flags & p.SUBSTRATE_VDW) != 0, P[p.SCOAT_FMAX],
                   P[p.SCOAT_CUT], P[p.SCOAT_RATE], (flags & p.EFF_SURF_COAT) != 0, flags, dt, soft_weight, f, fs, tq,
                   acc, cnt, False)
        if (flags & p.EFF_SURF_COAT) != 0 and soft_weight != 0.0:
            cnt[p.C_SURF_COAT] += hi - lo
    if (flags & p.EFF_TIP) != 0:
        tip_state = bodies.tip_state
        body_range(lo, hi, x, v, w, vp, wp, radius, bodies.tip_tris, tip_state[p.TS_OFFSET], tip_state[p.TS_VZ],
                   bodies.hist[1], bodies.touch[1], P, p.TIP, P[p.TIP_A], P[p.TIP_H0], (flags & p.TIP_VDW) != 0,
                   0.0, 1.0, 1.0, False, flags, dt, soft_weight, f, fs, tq, acc, cnt, True)
    if (flags & p.EFF_SPHERE) != 0:
        sphere_range(lo, hi, x, v, vp, radius, sphere[0], sphere[1], sphere[2], sphere[3], P, lagged, f, acc, cnt)


@njit(**KERNEL)
def field_forces(lo, hi, x, radius, P, flags, f, cnt):
    """The field effects of the registry (engine/effects: each acts on every primary by itself) on primaries
    lo..hi-1, each where its bit is set."""
    for hook in literal_unroll(FIELD_HOOKS):
        if flags & hook[0]:
            cnt[hook[1]] += hook[3](lo, hi, x, radius, P, f)


@njit(**KERNEL, inline="always")
def add_soft_forces(lo, hi, soft_weight, f, fs):
    """The soft forces join the total as an impulse of weight ``soft_weight`` (0: this step has none)."""
    if soft_weight != 0.0:
        for i in range(lo, hi):
            for d in range(3):
                f[i, d] += soft_weight * fs[i, d]


# Inlined into the time loop: a call to a compiled function increments and decrements the reference count
# of every array it passes on (an atomic operation each); at 150 primaries the two call levels above the
# kernels cost 1.3 us a step, as much as integrating the primaries.
@njit(**KERNEL, inline="always")
def forces_serial(particles, pairs, necks, bodies, params, scratch, vp, wp, t, dt, soft_weight):
    """Every active effect into particles.f, .tq and (unless soft_weight is 0) .fs; the dashpots see the
    velocities vp, wp."""
    x, v, w, radius, f, fs, tq = particles.x, particles.v, particles.w, particles.radius, particles.f, particles.fs, \
        particles.tq
    P = params.P
    IP = params.IP
    n = x.shape[0]
    flags = IP[p.FLAGS]
    f[:, :] = 0.0
    tq[:, :] = 0.0
    if soft_weight != 0.0:
        fs[:, :] = 0.0
    acc0 = scratch.acc[0]
    cnt0 = scratch.cnt[0]
    pair_rows(0, n, x, v, w, vp, wp, radius, pairs.row_start, pairs.nbr, pairs.hist, pairs.hslot, pairs.pstate, P, flags,
              dt, soft_weight, f, fs, tq, acc0, cnt0)
    if (flags & p.EFF_NECK) != 0:
        neck_range(0, necks.ij.shape[0], x, v, w, vp, wp, radius, necks.ij, necks.hist, necks.alive, P, flags, dt, f,
                   tq, acc0, cnt0)
    if (flags & (p.EFF_SUBSTRATE | p.EFF_TIP | p.EFF_SPHERE)) != 0:
        sphere = sphere_geometry(x, P, IP, t) if (flags & p.EFF_SPHERE) != 0 else _NO_SPHERE
        unary_range(0, n, x, v, w, vp, wp, radius, bodies, params, sphere, dt, soft_weight, f, fs, tq, acc0, cnt0)
    if (flags & p.EFF_APPLIED) != 0:
        applied_force(x, vp, P, IP, f, acc0, cnt0)
    if (flags & FIELD_BITS) != 0:
        field_forces(0, n, x, radius, P, flags, f, cnt0)
    add_soft_forces(0, n, soft_weight, f, fs)


# The buffers' rows cleared and summed one buffer a loop, the chunk outermost, which LLVM turns into vector
# loads and stores (0.97 us against 1.72 us a step for the clearing and the sums of the 150-primary
# restructuring scene on two chunks, one thread, 2026-12-18).
@njit(**KERNEL, inline="always")
def clear_rows(buf, first):
    """Rows first.. of a force buffer set to zero."""
    for i in range(first, buf.shape[0]):
        for d in range(3):
            buf[i, d] = 0.0


@njit(**KERNEL, inline="always")
def sum_rows(out, buf, lo, hi, n_chunks):
    """out[lo:hi], which holds chunk 0's part (pair_phase), plus the buffers of chunks 1..n_chunks-1 in chunk
    order, from 0.0 (the same sums, bit for bit, as one running sum per entry)."""
    for i in range(lo, hi):
        for d in range(3):
            out[i, d] = 0.0 + out[i, d]
    for b in range(1, n_chunks):
        for i in range(lo, hi):
            for d in range(3):
                out[i, d] += buf[b, i, d]


@njit(**KERNEL, inline="always")
def pair_phase(c, x, v, w, vp, wp, radius, row_start, nbr, hist, hslot, pstate, chunk_rows, neck_ij, neck_hist,
               neck_alive, neck_chunks, aligned, P, IP, dt, soft_weight, f, fs, tq, fbuf, tqbuf, fsbuf, acc, cnt):
    """The first phase of a threaded evaluation: chunk c's pairs and necks into its own force buffers (no
    two chunks write one buffer), its accumulators and counters reset first. Chunk 0's buffers are the
    primaries' f, fs and tq themselves, which primary_phase adds the other chunks' to: at 10^6 primaries a
    buffer of 72 B a primary less is cleared and read every step (the other threads read f, fs and tq only
    in the kicks, outside this phase). With the necks ``aligned`` to the rows (neighbors.align_neck_chunks)
    a chunk writes no row before its first one, and clears only the rows from there (the others are never
    read: primary_phase)."""
    flags = IP[p.FLAGS]
    if c == 0:
        fb = f
        sb = fs
        tb = tq
    else:
        fb = fbuf[c]
        sb = fsbuf[c]
        tb = tqbuf[c]
    first = chunk_rows[c] if aligned else 0
    clear_rows(fb, first)
    clear_rows(tb, first)
    if soft_weight != 0.0:
        clear_rows(sb, first)
    acc[c][:] = 0.0
    cnt[c][:] = 0
    pair_rows(chunk_rows[c], chunk_rows[c + 1], x, v, w, vp, wp, radius, row_start, nbr, hist, hslot, pstate, P, flags,
              dt, soft_weight, fb, sb, tb, acc[c], cnt[c])
    if (flags & p.EFF_NECK) != 0:
        neck_range(neck_chunks[c], neck_chunks[c + 1], x, v, w, vp, wp, radius, neck_ij, neck_hist, neck_alive, P,
                   flags, dt, fb, tb, acc[c], cnt[c])
    if c == 0 and (flags & p.EFF_APPLIED) != 0:
        # Two primaries that may lie in two chunks' ranges: into the first chunk's buffer instead.
        applied_force(x, vp, P, IP, fb, acc[c], cnt[c])


@njit(**KERNEL, inline="always")
def primary_phase(c, x, v, w, vp, wp, radius, f, fs, tq, chunk_rows, aligned, bodies, params, t, dt, soft_weight, fbuf,
                  tqbuf, fsbuf, acc, cnt):
    """The second phase, once every chunk's first phase is done: the other chunks' buffers added to chunk 0's
    part of the forces on chunk c's primaries, and the effects that act on each primary alone, in the serial
    path's order. A chunk's primaries are the rows of its pairs (Pairs.chunk_rows), so its pair forces and its
    integration touch the same primaries: fewer cache lines cross from one core to the other (the 150-primary
    restructuring scene ran 1.53x one thread this way, 1.26x with ranges of equal primary counts; cycle counts,
    2026-12-18).
    With the necks ``aligned``, only the buffers of chunks 0..c can hold forces on chunk c's rows (a chunk
    writes no row before its first): the others are not read, and the sums are the same bit for bit (the
    skipped terms are zeros)."""
    P = params.P
    IP = params.IP
    flags = IP[p.FLAGS]
    n_chunks = c + 1 if aligned else fbuf.shape[0]
    soft = soft_weight != 0.0
    lo = chunk_rows[c]
    hi = chunk_rows[c + 1]
    sum_rows(f, fbuf, lo, hi, n_chunks)
    sum_rows(tq, tqbuf, lo, hi, n_chunks)
    if soft:
        sum_rows(fs, fsbuf, lo, hi, n_chunks)
    if (flags & (p.EFF_SUBSTRATE | p.EFF_TIP | p.EFF_SPHERE)) != 0:
        # Every chunk computes the sphere from all positions: the same result, no third phase.
        sphere = sphere_geometry(x, P, IP, t) if (flags & p.EFF_SPHERE) != 0 else _NO_SPHERE
        unary_range(lo, hi, x, v, w, vp, wp, radius, bodies, params, sphere, dt, soft_weight, f, fs, tq, acc[c],
                    cnt[c])
    if (flags & FIELD_BITS) != 0:
        field_forces(lo, hi, x, radius, P, flags, f, cnt[c])
    add_soft_forces(lo, hi, soft_weight, f, fs)


@njit(**KERNEL, inline="always")
def forces_chunked(particles, pairs, necks, bodies, params, scratch, vp, wp, t, dt, soft_weight):
    """forces_serial on a state split into chunks (one per thread of loop.team_steps), the chunks evaluated one
    after the other: the two phases that the region's threads run between barriers, with their arithmetic."""
    x, v, w, radius, f, fs, tq = particles.x, particles.v, particles.w, particles.radius, particles.f, particles.fs, \
        particles.tq
    row_start, nbr, hist, hslot, pstate, chunk_rows = pairs
    fbuf, tqbuf, fsbuf, acc, cnt = scratch.fbuf, scratch.tqbuf, scratch.fsbuf, scratch.acc, scratch.cnt
    aligned = scratch.aligned[0] != 0
    for c in range(fbuf.shape[0]):
        pair_phase(c, x, v, w, vp, wp, radius, row_start, nbr, hist, hslot, pstate, chunk_rows, necks.ij, necks.hist,
                   necks.alive, necks.chunks, aligned, params.P, params.IP, dt, soft_weight, f, fs, tq, fbuf, tqbuf,
                   fsbuf, acc, cnt)
    for c in range(fbuf.shape[0]):
        primary_phase(c, x, v, w, vp, wp, radius, f, fs, tq, chunk_rows, aligned, bodies, params, t, dt, soft_weight,
                      fbuf, tqbuf, fsbuf, acc, cnt)
