"""The time loop, compiled: many steps between two outputs with no Python in between.

Integration is velocity Verlet (kick-drift-kick). Its positions are exactly those of the reference's
leapfrog (model.md §10); velocity-dependent forces see the half-step velocity, as in the reference, while the
stored velocity is the full-step one, so kinetic energy is not lagged. Time is t = step * dt, advanced
properly (the reference integrator never advances it, quirk 9), and each step evaluates the forces once.

With run.soft_interval = k > 1 the soft pair forces act as k-fold impulses every k-th step (soft_weight_at).

Step order (fixed): kick + drift -> tip moves to t + dt -> neighbour-list rebuild test -> forces ->
kick -> walls -> non-finite check -> neck breaking -> tip force filter and record.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from sootdem_cli.engine.jit import BOOKS, KERNEL
from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.neck import break_necks, break_range
from sootdem_cli.engine.forces import forces_chunked, forces_serial, pair_phase, primary_phase
from sootdem_cli.engine.kernels.pair import log_cosh
from sootdem_cli.engine.neighbors import align_neck_chunks, build
from sootdem_cli.engine.records import Pairs
from sootdem_cli.engine.sync import SYNC_VERDICT, VERDICT_ALONE, atomic_load, barrier, join_team, reset_sync

# A primary pressed into a rigid body (substrate, tip) by more than this fraction of its radius stops the run.
MAX_BODY_OVERLAP = 0.5


@njit(**KERNEL)
def tip_offset(P, t):
    """Apex displacement along z at time t for v_z = v_afm tanh(s (t - t_rev)), integrated exactly."""
    v = P[p.V_AFM]
    s = P[p.SHARPNESS]
    tr = P[p.T_REV]
    return (v / s) * (log_cosh(s * (t - tr)) - log_cosh(-s * tr))


@njit(**KERNEL)
def tip_velocity(P, t):
    return P[p.V_AFM] * math.tanh(P[p.SHARPNESS] * (t - P[p.T_REV]))


@njit(**KERNEL)
def contact_reach(P, IP):
    """Surface gap within which a pair may touch before the next rebuild (neighbors.NEAR): the skin under
    the skin test (no primary moves more than half of it in between), any gap under a fixed period."""
    return P[p.SKIN] if IP[p.REBUILD_PERIOD] <= 0 else np.inf


@njit(**KERNEL)
def split_reach(P, IP):
    """Surface gap within which a pair may come inside run.soft_split before the next rebuild
    (neighbors.SPLIT_NEAR); -1 when the soft forces are not split."""
    return contact_reach(P, IP) + P[p.SOFT_SPLIT] if P[p.SOFT_SPLIT] > 0.0 else -1.0


@njit(**KERNEL)
def soft_cutoff(P, IP):
    """Centre-distance cutoff of the soft pair forces the scene has (0 without any): with the contact
    distance r_i + r_j, the reach of a pair's forces (neighbors.build)."""
    flags = IP[p.FLAGS]
    cut = 0.0
    if (flags & p.EFF_VDW) != 0:
        cut = max(cut, P[p.VDW_RC])
    if (flags & p.EFF_COAT_PAIR) != 0:
        cut = max(cut, P[p.COAT_RC])
    return cut


@njit(**KERNEL)
def rebuild_lists(particles, pairs, necks, params, scratch):
    """New neighbour list (history carried) from the current positions, which become the reference of the
    skin test, split into a chunk per force buffer of scratch; the necks' chunks follow its rows where they
    can (neighbors.align_neck_chunks)."""
    x = particles.x
    P = params.P
    row_start, nbr, hist, hslot, pstate, chunk_rows = build(
        x, particles.radius, P[p.LIST_RADIUS], soft_cutoff(P, params.IP), P[p.SKIN], contact_reach(P, params.IP),
        split_reach(P, params.IP), pairs.row_start, pairs.nbr, pairs.hist, pairs.hslot, pairs.pstate, necks.ij,
        necks.alive, scratch.fbuf.shape[0])
    particles.x_ref[:, :] = x
    scratch.aligned[0] = align_neck_chunks(necks.ij, chunk_rows, necks.chunks)
    return Pairs(row_start, nbr, hist, hslot, pstate, chunk_rows)


@njit(**KERNEL)
def soft_weight_at(step, interval):
    """Weight of the soft pair forces in the evaluation at time step * dt (multiple time stepping).

    Impulse r-RESPA: the soft forces act only at every ``interval``-th evaluation, multiplied by the interval,
    so the two half-kicks around it are the outer half-kicks (interval * dt / 2 each) of the slow force; the
    stiff forces are integrated with dt in between. With interval 1 this is plain velocity Verlet.
    """
    if interval <= 1:
        return 1.0
    return float(interval) if step % interval == 0 else 0.0


@njit(**KERNEL, inline="always")
def step_forces(chunked, particles, pairs, necks, bodies, params, books, scratch, vp, wp, t, dt, soft_weight, weight):
    """Forces at the current state (``chunked``: of a state split into chunks, forces.forces_chunked), the
    dashpots seeing the velocities vp, wp; ``dt`` advances the springs
    (0 for the evaluation before the first step), ``soft_weight`` multiplies the soft pair forces (see
    soft_weight_at). Inlined into the time loop (forces.forces_serial says why); ``evaluate_forces`` is the
    same as a compiled call. Returns the largest overlap with a rigid body (relative) and its primary."""
    scratch.acc[:, :] = 0.0
    scratch.cnt[:, :] = 0
    if chunked:
        forces_chunked(particles, pairs, necks, bodies, params, scratch, vp, wp, t, dt, soft_weight)
    else:
        forces_serial(particles, pairs, necks, bodies, params, scratch, vp, wp, t, dt, soft_weight)
    book_evaluation(scratch.acc, scratch.cnt, books.ledger, books.counters, bodies.tip_state, params.P, soft_weight,
                    weight)
    return body_overlap(scratch.acc)


@njit(**BOOKS)
def book_evaluation(acc, cnt, ledger, counters, tip_state, P, soft_weight, weight):
    """Every chunk's accumulators and counters of an evaluation into the ledger, the counters and the tip's force.

    Powers (damping, external work) are integrated with the trapezoid rule that velocity Verlet implies:
    a force acts through two half-kicks, so its power counts dt/2 at the first evaluation (weight 0.5) and dt
    at every step, and the output subtracts the half-kick still to come (params.L_*_POWER).
    """
    tip_fz = 0.0
    tip_soft_fz = 0.0
    damping = 0.0
    work = 0.0
    tip_work = 0.0
    for c in range(acc.shape[0]):
        damping += acc[c, p.A_DAMP]
        ledger[p.L_FRICTION] += acc[c, p.A_FRIC]
        work += acc[c, p.A_WORK]
        tip_work += acc[c, p.A_TIP_WORK]
        tip_fz += acc[c, p.A_TIP_FZ]
        tip_soft_fz += acc[c, p.A_TIP_FZ_SOFT]
        for k in range(cnt.shape[1]):
            counters[k] += cnt[c, k]
    step_dt = weight * P[p.DT]
    ledger[p.L_DAMPING] += damping * step_dt
    ledger[p.L_WORK] += work * step_dt
    ledger[p.L_TIP_WORK] += tip_work * step_dt
    ledger[p.L_DAMPING_POWER] = damping
    ledger[p.L_WORK_POWER] = work
    ledger[p.L_TIP_POWER] = tip_work
    # The force the primaries exert on the tip: tension (adhesion pulling the tip down) is negative. Its soft
    # part is that of the last soft evaluation, not the impulse (run.soft_interval): the force curve and its
    # filter see the force, not the integrator's schedule.
    if soft_weight != 0.0:
        tip_state[p.TS_SOFT_FZ] = tip_soft_fz
    tip_state[p.TS_F_RAW] = -(tip_fz + tip_state[p.TS_SOFT_FZ])


@njit(**KERNEL, inline="always")
def break_chunks(step, x, radius, pairs, necks, params, acc, ledger):
    """break_necks chunk by chunk, each chunk's fracture energy summed in its accumulator and then booked in
    chunk order: team_steps' arithmetic on one thread. Returns how many necks broke."""
    n_broken = 0
    for c in range(acc.shape[0]):
        acc[c, p.A_FRACTURE] = 0.0
        n_broken += break_range(necks.chunks[c], necks.chunks[c + 1], step, x, radius, pairs.row_start, pairs.nbr,
                                pairs.hist, pairs.hslot, pairs.pstate, necks.ij, necks.hist, necks.alive, necks.strength,
                                necks.break_step, necks.break_mode, params.P, params.IP[p.FLAGS], acc[c], p.A_FRACTURE)
    book_fracture(acc, ledger)
    return n_broken


@njit(**KERNEL, inline="always")
def book_fracture(acc, ledger):
    for c in range(acc.shape[0]):
        ledger[p.L_FRACTURE] += acc[c, p.A_FRACTURE]


@njit(**KERNEL, inline="always")
def body_overlap(acc):
    """The largest overlap of a primary with a rigid body (relative to its radius) over the chunks, and that
    primary (-1: none)."""
    overlap = 0.0
    overlap_i = -1
    for c in range(acc.shape[0]):
        if acc[c, p.A_BODY_OVERLAP] > overlap:
            overlap = acc[c, p.A_BODY_OVERLAP]
            overlap_i = int(acc[c, p.A_BODY_OVERLAP_I])
    return overlap, overlap_i


@njit(**KERNEL)
def evaluate_forces(chunked, particles, pairs, necks, bodies, params, books, scratch, vp, wp, t, dt, soft_weight,
                    weight):
    """step_forces as a compiled call: the evaluation before the first step and the one after necks break
    (rare, so one compiled copy serves them instead of a second inlined one)."""
    return step_forces(chunked, particles, pairs, necks, bodies, params, books, scratch, vp, wp, t, dt,
                       soft_weight, weight)


@njit(**KERNEL, inline="always")
def kick_drift(lo, hi, x, v, w, vp, wp, f, fs, tq, inv_mass, inv_inertia, x_ref, dt, soft_change):
    """First half-kick and drift of primaries lo..hi-1; returns their largest squared displacement since the
    last rebuild. Fixed primaries have zero inverse mass and inertia (EngineState): their kicks vanish.

    ``soft_change`` = the soft weight of the coming evaluation minus that of the last one: the predicted
    end-of-step velocity gets the soft impulse that is coming instead of the one that has been (multiple time
    stepping; 0 otherwise)."""
    moved2 = 0.0
    for i in range(lo, hi):
        im = inv_mass[i]
        ii = inv_inertia[i]
        m2 = 0.0
        for d in range(3):
            dv = 0.5 * dt * f[i, d] * im
            dw = 0.5 * dt * tq[i, d] * ii
            vh = v[i, d] + dv
            wh = w[i, d] + dw
            v[i, d] = vh
            w[i, d] = wh
            xn = x[i, d] + vh * dt
            x[i, d] = xn
            # The velocity predicted at the end of the step: the dashpots' power (and, unless they are
            # lagged, their force) uses it.
            vp[i, d] = vh + dv + 0.5 * dt * soft_change * fs[i, d] * im
            wp[i, d] = wh + dw
            dd = xn - x_ref[i, d]
            m2 += dd * dd
        moved2 = max(moved2, m2)
    return moved2


@njit(**KERNEL, inline="always")
def kick_check(lo, hi, x, v, w, f, tq, radius, inv_mass, inv_inertia, dt, use_walls, box, max_speed2):
    """Second half-kick of primaries lo..hi-1, box walls, and the state check. Returns (first primary whose
    state is not finite or that ran away, or -1; its status code; wall bounces)."""
    bad = -1
    code = p.ST_OK
    walls = 0
    for i in range(lo, hi):
        im = inv_mass[i]
        ii = inv_inertia[i]
        for d in range(3):
            v[i, d] += 0.5 * dt * f[i, d] * im
            w[i, d] += 0.5 * dt * tq[i, d] * ii
        if use_walls:
            for d in range(3):
                lim = box - radius[i]
                if (x[i, d] > lim and v[i, d] > 0.0) or (x[i, d] < -lim and v[i, d] < 0.0):
                    v[i, d] = -v[i, d]
                    walls += 1
        total = (x[i, 0] + x[i, 1] + x[i, 2] + v[i, 0] + v[i, 1] + v[i, 2] + w[i, 0] + w[i, 1] + w[i, 2])
        speed2 = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        # One rarely taken branch: a non-finite sum, or a speed beyond the runaway limit (NaN fails <=).
        if not (math.isfinite(total) and speed2 <= max_speed2) and bad < 0:
            bad = i
            code = p.ST_NONFINITE if not math.isfinite(total) else p.ST_RUNAWAY
    return bad, code, walls


@njit(**BOOKS)
def filter_tip(P, tip_state, dt):
    """One step of the cantilever's second-order force filter (model.md §9.4)."""
    w_f = P[p.OMEGA_TRANS]
    tip_state[p.TS_F_APP] += tip_state[p.TS_DF_APP] * dt
    tip_state[p.TS_DF_APP] += w_f * w_f * (tip_state[p.TS_F_RAW] - tip_state[p.TS_F_APP]
                                           - (2.0 / w_f) * tip_state[p.TS_DF_APP]) * dt


@njit(**BOOKS)
def record_tip(P, tip_state, record, record_n, t_new, record_period, dt):
    """The force curve's next row (the caller has checked that the buffer has room)."""
    k = record_n[0]
    vz = tip_velocity(P, t_new)
    tip_state[p.TS_CANTILEVER_WORK] += tip_state[p.TS_F_APP] * vz * record_period * dt
    record[k, 0] = t_new
    record[k, 1] = P[p.TIP_Z0] + tip_state[p.TS_OFFSET]
    record[k, 2] = tip_state[p.TS_F_RAW]
    record[k, 3] = tip_state[p.TS_F_APP]
    record_n[0] = k + 1


@njit(**KERNEL)
def advance(n_steps, step0, use_team, particles, pairs, necks, bodies, params, books, scratch):
    """Run ``n_steps`` steps from step ``step0``, on the threads of one persistent parallel region when
    ``use_team`` (team_steps), else on this thread (serial_steps). Returns the (possibly rebuilt) neighbour
    list.

    ``scratch.status`` receives (code, steps done, particle, step) — code ST_OK, or ST_NONFINITE with the first
    particle whose state is not finite, or ST_RECORD_FULL when the force-curve buffer is full. When the threads
    of a region turn out not to run at the same time, scratch.sync's verdict says so (sync.VERDICT_ALONE) and
    the remaining steps run serially.
    """
    status = scratch.status
    status[0] = p.ST_OK
    status[1] = 0
    status[2] = -1
    status[3] = -1
    if not use_team:
        return serial_steps(n_steps, step0, True, particles, pairs, necks, bodies, params, books, scratch)
    drift_first = True
    while True:
        reset_sync(scratch.sync)
        team_steps(n_steps, step0, drift_first, particles, pairs, necks, bodies, params, books, scratch)
        if status[0] == p.ST_REBUILD:
            # The region stopped after the drift of step status[1] for the list to be rebuilt (it reallocates,
            # which the threads of a region cannot share), and goes on from there.
            status[0] = p.ST_OK
            pairs = rebuild_lists(particles, pairs, necks, params, scratch)
            books.counters[p.C_REBUILDS] += 1
            drift_first = False
        elif scratch.sync[SYNC_VERDICT] == VERDICT_ALONE:
            return serial_steps(n_steps, step0, drift_first, particles, pairs, necks, bodies, params, books, scratch)
        else:
            return pairs


@njit(**KERNEL, inline="always")
def move_tip(P, tip_state, t_new, dt):
    """The tip's apex at the end of the step, and the velocity its dashpots see: the half-step one, as the
    primaries' is."""
    tip_state[p.TS_OFFSET] = tip_offset(P, t_new)
    tip_state[p.TS_VZ] = tip_velocity(P, t_new - 0.5 * dt)


@njit(**KERNEL, inline="always")
def rebuild_due(step, period, moved2, half_skin2):
    """Whether the list is rebuilt after the drift of ``step``: every ``period`` steps, or (period 0) once a
    primary has moved half the skin since the last rebuild."""
    return (step + 1) % period == 0 if period > 0 else moved2 > half_skin2


@njit(**KERNEL, inline="always")
def stop_code(bad, code, overlap, overlap_i):
    """The primary that stops the run and why: a non-finite or runaway state first, else a primary pressed into
    a rigid body by more than MAX_BODY_OVERLAP of its radius; (-1, ST_OK) when the run goes on."""
    if bad < 0 and overlap > MAX_BODY_OVERLAP:
        return overlap_i, p.ST_CRUSHED
    return bad, code


@njit(**KERNEL, inline="always")
def loop_settings(P, IP):
    """What the time loop reads once from the parameters: dt, the rebuild period (0: the skin test) and half the
    skin squared, whether the tip, the walls and neck breaking are on, the force record's period, the soft
    interval, the box half-side and the squared runaway speed."""
    flags = IP[p.FLAGS]
    return (P[p.DT], IP[p.REBUILD_PERIOD], (0.5 * P[p.SKIN]) ** 2, (flags & p.EFF_TIP) != 0,
            (flags & p.EFF_WALLS) != 0, (flags & (p.BREAK_PSI | p.BREAK_STRENGTH)) != 0, IP[p.RECORD_PERIOD],
            IP[p.SOFT_INTERVAL], P[p.BOX_HALF], P[p.MAX_SPEED] ** 2 if P[p.MAX_SPEED] > 0.0 else np.inf)


@njit(**KERNEL)
def serial_steps(n_steps, step0, drift_first, particles, pairs, necks, bodies, params, books, scratch):
    """Steps status[1]..n_steps-1 of advance without the persistent region; the first of them without its kick,
    drift and rebuild test unless ``drift_first`` (a region stopped after them). A state split into several
    chunks (scratch's buffers) is evaluated one chunk after the other (forces.forces_chunked), with
    team_steps' arithmetic bit for bit."""
    x, v, w, vp, wp, f, fs, tq = particles.x, particles.v, particles.w, particles.vp, particles.wp, particles.f, \
        particles.fs, particles.tq
    radius, inv_mass, inv_inertia, x_ref = particles.radius, particles.inv_mass, particles.inv_inertia, particles.x_ref
    P = params.P
    IP = params.IP
    tip_state = bodies.tip_state
    record = bodies.record
    record_n = bodies.record_n
    ledger = books.ledger
    counters = books.counters
    status = scratch.status
    n = x.shape[0]
    dt, period, half_skin2, use_tip, use_walls, breaking, record_period, soft_interval, box, max_speed2 = \
        loop_settings(P, IP)
    n_chunks = scratch.fbuf.shape[0]
    chunked = n_chunks > 1
    s_first = status[1]
    for s in range(s_first, n_steps):
        step = step0 + s
        t_new = (step + 1) * dt
        soft_weight = soft_weight_at(step + 1, soft_interval)
        if drift_first or s > s_first:
            soft_change = soft_weight - soft_weight_at(step, soft_interval)
            moved2 = kick_drift(0, n, x, v, w, vp, wp, f, fs, tq, inv_mass, inv_inertia, x_ref, dt, soft_change)
            if use_tip:
                move_tip(P, tip_state, t_new, dt)
            if rebuild_due(step, period, moved2, half_skin2):
                pairs = rebuild_lists(particles, pairs, necks, params, scratch)
                counters[p.C_REBUILDS] += 1
        overlap, overlap_i = step_forces(chunked, particles, pairs, necks, bodies, params, books, scratch, vp, wp,
                                         t_new, dt, soft_weight, 1.0)
        bad, code, walls = kick_check(0, n, x, v, w, f, tq, radius, inv_mass, inv_inertia, dt, use_walls, box,
                                      max_speed2)
        counters[p.C_WALLS] += walls
        counters[p.C_STEPS] += 1
        bad, code = stop_code(bad, code, overlap, overlap_i)
        if bad >= 0:
            status[0] = code
            status[1] = s + 1
            status[2] = bad
            status[3] = step
            return pairs
        if breaking:
            if chunked:
                n_broken = break_chunks(step + 1, x, radius, pairs, necks, params, scratch.acc, ledger)
            else:
                n_broken = break_necks(step + 1, x, radius, pairs, necks, params, ledger)
            if n_broken > 0:
                counters[p.C_BREAKS] += n_broken
                # The forces just computed still hold the broken necks: recompute them (at the full-step
                # velocity, springs not advanced) so that no broken neck acts in the next half-kick, and
                # book the powers for the half-kick the new forces get instead of the old ones.
                old_damp = ledger[p.L_DAMPING_POWER]
                old_work = ledger[p.L_WORK_POWER]
                old_tip = ledger[p.L_TIP_POWER]
                evaluate_forces(chunked, particles, pairs, necks, bodies, params, books, scratch, v, w, t_new, 0.0,
                                soft_weight, 0.0)
                book_power_change(ledger, old_damp, old_work, old_tip, dt)
        if use_tip:
            filter_tip(P, tip_state, dt)
            if record_period > 0 and (step + 1) % record_period == 0:
                if record_n[0] >= record.shape[0]:
                    status[0] = p.ST_RECORD_FULL
                    status[1] = s + 1
                    return pairs
                record_tip(P, tip_state, record, record_n, t_new, record_period, dt)
    status[1] = n_steps
    return pairs


@njit(**BOOKS)
def book_power_change(ledger, old_damp, old_work, old_tip, dt):
    """The half-kick still to come goes with the forces recomputed after necks broke, not with the old ones."""
    half = 0.5 * dt
    ledger[p.L_DAMPING] += half * (ledger[p.L_DAMPING_POWER] - old_damp)
    ledger[p.L_WORK] += half * (ledger[p.L_WORK_POWER] - old_work)
    ledger[p.L_TIP_WORK] += half * (ledger[p.L_TIP_POWER] - old_tip)


@njit(**KERNEL, parallel=True)
def team_steps(n_steps, step0, drift_first, particles, pairs, necks, bodies, params, books, scratch):
    """serial_steps on the threads of one parallel region, each owning a chunk: a range of primaries for the
    kicks, the drift and the effects on each primary alone, a share of the pairs and of the necks for the
    pair forces (forces.pair_phase/primary_phase). Three barriers a step (after the drift, after the pair forces,
    after the kicks); every thread takes the same decisions from what all posted (scratch.team), and thread 0
    alone writes the books, the tip's filter and record and the status. The region returns for a list rebuild
    (ST_REBUILD) and when the steps are done or something stops them.

    The arithmetic does not depend on the timing of the threads: each buffer has one writer and the sums run
    in chunk order, so a run is reproducible bit for bit, and equal to serial_steps' on the same chunks.
    """
    x, v, w, vp, wp, f, fs, tq = particles.x, particles.v, particles.w, particles.vp, particles.wp, particles.f, \
        particles.fs, particles.tq
    radius, inv_mass, inv_inertia, x_ref = particles.radius, particles.inv_mass, particles.inv_inertia, particles.x_ref
    row_start, nbr, hist, hslot, pstate, chunk_rows = pairs
    neck_ij, neck_hist, neck_alive, neck_chunks = necks.ij, necks.hist, necks.alive, necks.chunks
    neck_strength, neck_break_step, neck_break_mode = necks.strength, necks.break_step, necks.break_mode
    fbuf, tqbuf, fsbuf, acc, cnt = scratch.fbuf, scratch.tqbuf, scratch.fsbuf, scratch.acc, scratch.cnt
    status, sync, team = scratch.status, scratch.sync, scratch.team
    # (Set at the rebuilds, which the region leaves for.)
    aligned = scratch.aligned[0] != 0
    ledger, counters = books.ledger, books.counters
    tip_state, record, record_n = bodies.tip_state, bodies.record, bodies.record_n
    P = params.P
    IP = params.IP
    n_threads = fbuf.shape[0]
    flags = IP[p.FLAGS]
    dt, period, half_skin2, use_tip, use_walls, breaking, record_period, soft_interval, box, max_speed2 = \
        loop_settings(P, IP)
    record_capacity = record.shape[0]
    s_first = status[1]
    for c in prange(n_threads):
        if join_team(sync, n_threads):
            lo = chunk_rows[c]
            hi = chunk_rows[c + 1]
            mine = team[c]
            s = s_first
            drift = drift_first
            while s < n_steps:
                step = step0 + s
                t_new = (step + 1) * dt
                soft_weight = soft_weight_at(step + 1, soft_interval)
                if drift:
                    if c == 0 and use_tip:
                        move_tip(P, tip_state, t_new, dt)
                    mine[p.TM_MOVED2] = kick_drift(lo, hi, x, v, w, vp, wp, f, fs, tq, inv_mass, inv_inertia, x_ref,
                                                   dt, soft_weight - soft_weight_at(step, soft_interval))
                    barrier(sync, n_threads)
                    moved2 = 0.0
                    for q in range(n_threads):
                        moved2 = max(moved2, team[q, p.TM_MOVED2])
                    if rebuild_due(step, period, moved2, half_skin2):
                        if c == 0:
                            status[0] = p.ST_REBUILD
                            status[1] = s
                        break
                drift = True
                pair_phase(c, x, v, w, vp, wp, radius, row_start, nbr, hist, hslot, pstate, chunk_rows, neck_ij, neck_hist,
                           neck_alive, neck_chunks, aligned, P, IP, dt, soft_weight, f, fs, tq, fbuf, tqbuf, fsbuf, acc,
                           cnt)
                barrier(sync, n_threads)
                primary_phase(c, x, v, w, vp, wp, radius, f, fs, tq, chunk_rows, aligned, bodies, params, t_new, dt,
                              soft_weight, fbuf, tqbuf, fsbuf, acc, cnt)
                bad, code, walls = kick_check(lo, hi, x, v, w, f, tq, radius, inv_mass, inv_inertia, dt, use_walls,
                                              box, max_speed2)
                mine[p.TM_BAD] = bad
                mine[p.TM_CODE] = code
                mine[p.TM_WALLS] = walls
                # (A thread whose own primaries went bad breaks nothing; one whose partner's did may: that step
                # ends the run with an error.)
                mine[p.TM_BROKEN] = 0.0
                if breaking and bad < 0:
                    mine[p.TM_BROKEN] = break_range(neck_chunks[c], neck_chunks[c + 1], step + 1, x, radius,
                                                    row_start, nbr, hist, hslot, pstate, neck_ij, neck_hist, neck_alive,
                                                    neck_strength, neck_break_step, neck_break_mode, P, flags, acc[c],
                                                    p.A_FRACTURE)
                # Thread 0 writes the count in this step's tail, after the barrier below. Read through a call:
                # numba's parfor pass hoists a plain record_n[0] out of the region's loop (the array is written
                # only inside record_tip, which it does not look into), and the region then wrote rows past
                # the record's end on any piece longer than the record had room for.
                records_before = atomic_load(record_n, 0)
                barrier(sync, n_threads)
                bad = -1
                code = p.ST_OK
                walls = 0
                broken = 0
                for q in range(n_threads):
                    walls += int(team[q, p.TM_WALLS])
                    broken += int(team[q, p.TM_BROKEN])
                    if bad < 0 and team[q, p.TM_BAD] >= 0:
                        bad = int(team[q, p.TM_BAD])
                        code = int(team[q, p.TM_CODE])
                overlap, overlap_i = body_overlap(acc)
                bad, code = stop_code(bad, code, overlap, overlap_i)
                if c == 0:
                    book_evaluation(acc, cnt, ledger, counters, tip_state, P, soft_weight, 1.0)
                    book_fracture(acc, ledger)
                    counters[p.C_WALLS] += walls
                    counters[p.C_STEPS] += 1
                    counters[p.C_BREAKS] += broken
                    if bad >= 0:
                        status[0] = code
                        status[1] = s + 1
                        status[2] = bad
                        status[3] = step
                if bad >= 0:
                    break
                if broken > 0:
                    # Rare: as in serial_steps, the forces again without the broken necks. The first barrier
                    # keeps the accumulators until thread 0 has booked them.
                    barrier(sync, n_threads)
                    pair_phase(c, x, v, w, v, w, radius, row_start, nbr, hist, hslot, pstate, chunk_rows, neck_ij,
                               neck_hist, neck_alive, neck_chunks, aligned, P, IP, 0.0, soft_weight, f, fs, tq, fbuf,
                               tqbuf, fsbuf, acc, cnt)
                    barrier(sync, n_threads)
                    primary_phase(c, x, v, w, v, w, radius, f, fs, tq, chunk_rows, aligned, bodies, params, t_new, 0.0,
                                  soft_weight, fbuf, tqbuf, fsbuf, acc, cnt)
                    barrier(sync, n_threads)
                    if c == 0:
                        old_damp = ledger[p.L_DAMPING_POWER]
                        old_work = ledger[p.L_WORK_POWER]
                        old_tip = ledger[p.L_TIP_POWER]
                        book_evaluation(acc, cnt, ledger, counters, tip_state, P, soft_weight, 0.0)
                        book_power_change(ledger, old_damp, old_work, old_tip, dt)
                s += 1
                if use_tip:
                    due = record_period > 0 and (step + 1) % record_period == 0
                    full = due and records_before >= record_capacity
                    if c == 0:
                        filter_tip(P, tip_state, dt)
                        if due and not full:
                            record_tip(P, tip_state, record, record_n, t_new, record_period, dt)
                    if full:
                        if c == 0:
                            status[0] = p.ST_RECORD_FULL
                            status[1] = s
                        break
            if c == 0 and s == n_steps:
                status[1] = n_steps
