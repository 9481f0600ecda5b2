"""Sintered necks: bonded normal, sliding, rolling and torsion springs with dashpots, breaking by per-mode
thresholds or per-neck strengths (model.md §5-6). Its kernels are here: the bonded pass (neck_range, called
by engine/forces.py), the breaking (break_necks, called by the time loop) and the per-neck energies; the
spring-dashpot itself is engine/kernels/pair.py's spring_pair, which contacts share."""

import math

import numpy as np
from numba import njit

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.values import MOTION, value
from sootdem_cli.engine.jit import KERNEL
from sootdem_cli.engine.kernels.pair import spring_coefficients, spring_terms, unit_normal
from sootdem_cli.engine.kernels.prefetch import prefetch_row
from sootdem_cli.engine.kernels.shear import mode_energy
from sootdem_cli.engine.neighbors import BONDED, TOUCHING, find_slot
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


# neck_range works in blocks of BLOCK necks through a (_ROWS, BLOCK) buffer, a row per quantity: gathered
# from the primaries (scalar loads, by index), computed in one loop over the block's columns that LLVM turns
# into vector instructions (four necks at once in AVX2 registers: the loop reads and writes only rows of one
# buffer of fixed shape, with no branch it cannot turn into a select), and scattered back (scalar, by index).
# The arithmetic of each neck is spring_pair's, so the results are those of a neck-by-neck loop.
BLOCK = 32
_D = 0        # x_i - x_j (3 rows)
_RI = 3       # radius i, radius j
_RJ = 4
_DV = 5       # v_i - v_j (3), w_i (3), w_j (3)
_WI = 8
_WJ = 11
_DP = 14      # the predicted velocities: vp_i - vp_j (3), wp_i (3), wp_j (3)
_PI = 17
_PJ = 20
_S = 23       # the three history springs (9 rows), read and written back
_F = 32       # force on i (3), torque on i (3), torque on j (3), damping power
_TI = 35
_TJ = 38
_DAMP = 41
_ROWS = 42


# From this many primaries (state beyond the caches) the bonded pass prefetches the rows of the neck
# NECK_PREFETCH_AHEAD places ahead. Measured on the restructuring scene, one thread, 2026-12-25 (ns a neck,
# four alternated rounds each, without against with): 10^3 primaries 45-48 against 50-52; 10^4 49-53 against
# 52-65; 10^5 60-66 against 55-57; 10^6 82-88 against 60-68. Prefetching the pair pass's partners the same
# way gained nothing at 10^6 (215-230 ns a primary against 218-235), so it does not.
NECK_PREFETCH_MIN_PRIMARIES = 50_000
NECK_PREFETCH_AHEAD = 16


@njit(**KERNEL)
def neck_range(k0, k1, x, v, w, vp, wp, radius, neck_ij, neck_hist, neck_alive, P, flags, dt, f_out, tq_out, acc,
               cnt):
    """Bonded necks, evaluated whatever the distance of the pair (a neck never leaves a list), or, as in the
    reference, only while the pair is closer than run.r_verlet (p.REF_NECK_REACH, model.md §11)."""
    # (Tested only when asked for: a diverging run's infinite distances must still reach the kernel, whose
    # non-finite force stops the run.)
    limit_reach = (flags & p.REF_NECK_REACH) != 0
    reach = P[p.NECK_REACH]
    coef = spring_coefficients(P, p.BOND)
    ahead = x.shape[0] >= NECK_PREFETCH_MIN_PRIMARIES
    buf = np.empty((_ROWS, BLOCK))
    slots = np.empty(BLOCK, np.int64)
    damp = 0.0
    n_eval = 0
    k = k0
    while k < k1:
        # Gather the next block of the necks that act.
        nb = 0
        while k < k1 and nb < BLOCK:
            if ahead and k + NECK_PREFETCH_AHEAD < k1:
                # The second primaries' rows, which no hardware prefetcher can guess (the first ones are the
                # necks' order, a stream); a hint only, the same bits.
                j_next = neck_ij[k + NECK_PREFETCH_AHEAD, 1]
                prefetch_row(x, j_next)
                prefetch_row(v, j_next)
                prefetch_row(w, j_next)
                prefetch_row(vp, j_next)
                prefetch_row(wp, j_next)
                prefetch_row(radius, j_next)
                prefetch_row(f_out, j_next)
                prefetch_row(tq_out, j_next)
                prefetch_row(neck_hist, k + NECK_PREFETCH_AHEAD)
            if neck_alive[k]:
                i = neck_ij[k, 0]
                j = neck_ij[k, 1]
                dx = x[i, 0] - x[j, 0]
                dy = x[i, 1] - x[j, 1]
                dz = x[i, 2] - x[j, 2]
                if not (limit_reach and math.sqrt(dx * dx + dy * dy + dz * dz) >= reach):
                    slots[nb] = k
                    buf[_D, nb] = dx
                    buf[_D + 1, nb] = dy
                    buf[_D + 2, nb] = dz
                    buf[_RI, nb] = radius[i]
                    buf[_RJ, nb] = radius[j]
                    for c in range(3):
                        buf[_DV + c, nb] = v[i, c] - v[j, c]
                        buf[_WI + c, nb] = w[i, c]
                        buf[_WJ + c, nb] = w[j, c]
                        buf[_DP + c, nb] = vp[i, c] - vp[j, c]
                        buf[_PI + c, nb] = wp[i, c]
                        buf[_PJ + c, nb] = wp[j, c]
                        for m in range(3):
                            buf[_S + 3 * m + c, nb] = neck_hist[k, m, c]
                    nb += 1
            k += 1
        # One copy of the block loop for each torsion convention: with the bit known, each compiles to its own
        # branch of shear_step only (a select in a vector loop computes both sides).
        if (flags & p.REF_TORSION) == 0:
            neck_block(buf, nb, coef, flags & ~p.REF_TORSION, dt)
        else:
            neck_block(buf, nb, coef, flags | p.REF_TORSION, dt)
        # Scatter, in the neck order of a neck-by-neck loop (the same sums, the same bits).
        for b in range(nb):
            kk = slots[b]
            i = neck_ij[kk, 0]
            j = neck_ij[kk, 1]
            for c in range(3):
                for m in range(3):
                    neck_hist[kk, m, c] = buf[_S + 3 * m + c, b]
            for c in range(3):
                f_out[i, c] += buf[_F + c, b]
                f_out[j, c] -= buf[_F + c, b]
                tq_out[i, c] += buf[_TI + c, b]
                tq_out[j, c] += buf[_TJ + c, b]
            damp += buf[_DAMP, b]
        n_eval += nb
    acc[p.A_DAMP] += damp
    cnt[p.C_NECK] += n_eval


@njit(**KERNEL, inline="always")
def neck_block(buf, nb, coef, flags, dt):
    """spring_pair on the first nb columns of a gathered block (the loop that is vectorised)."""
    for b in range(nb):
        dx = buf[_D, b]
        dy = buf[_D + 1, b]
        dz = buf[_D + 2, b]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        nx, ny, nz = unit_normal(dx, dy, dz, d)
        ri = buf[_RI, b]
        rj = buf[_RJ, b]
        (fx, fy, fz, tix, tiy, tiz, tjx, tjy, tjz, damping, _, s0x, s0y, s0z, s1x, s1y, s1z, s2x, s2y,
         s2z) = spring_terms(
            nx, ny, nz, ri + rj - d, ri, rj, (buf[_DV, b], buf[_DV + 1, b], buf[_DV + 2, b]),
            (buf[_WI, b], buf[_WI + 1, b], buf[_WI + 2, b]), (buf[_WJ, b], buf[_WJ + 1, b], buf[_WJ + 2, b]),
            (buf[_DP, b], buf[_DP + 1, b], buf[_DP + 2, b]), (buf[_PI, b], buf[_PI + 1, b], buf[_PI + 2, b]),
            (buf[_PJ, b], buf[_PJ + 1, b], buf[_PJ + 2, b]), (buf[_S, b], buf[_S + 1, b], buf[_S + 2, b]),
            (buf[_S + 3, b], buf[_S + 4, b], buf[_S + 5, b]), (buf[_S + 6, b], buf[_S + 7, b], buf[_S + 8, b]),
            coef, True, flags, dt)
        buf[_F, b] = fx
        buf[_F + 1, b] = fy
        buf[_F + 2, b] = fz
        buf[_TI, b] = tix
        buf[_TI + 1, b] = tiy
        buf[_TI + 2, b] = tiz
        buf[_TJ, b] = tjx
        buf[_TJ + 1, b] = tjy
        buf[_TJ + 2, b] = tjz
        buf[_DAMP, b] = damping
        buf[_S, b] = s0x
        buf[_S + 1, b] = s0y
        buf[_S + 2, b] = s0z
        buf[_S + 3, b] = s1x
        buf[_S + 4, b] = s1y
        buf[_S + 5, b] = s1z
        buf[_S + 6, b] = s2x
        buf[_S + 7, b] = s2y
        buf[_S + 8, b] = s2z


@njit(**KERNEL, inline="always")
def neck_terms(k, x, radius, neck_ij, neck_hist, P):
    """Neck k's extension (gap, > 0 in tension) and the elastic energies 1/2 k xi^2 of its four springs."""
    i = neck_ij[k, 0]
    j = neck_ij[k, 1]
    ext = math.sqrt((x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2 + (x[i, 2] - x[j, 2]) ** 2) - radius[i] \
        - radius[j]
    return (ext, 0.5 * P[p.BOND + p.K_N] * ext * ext, mode_energy(neck_hist, k, 0, P[p.BOND + p.K_T]),
            mode_energy(neck_hist, k, 1, P[p.BOND + p.K_R]), mode_energy(neck_hist, k, 2, P[p.BOND + p.K_O]))


@njit(**KERNEL)
def neck_energies(particles, necks, params):
    """Per-neck elastic energies (K, 5): tensile normal, compressive normal, tangential, rolling, torsional.

    True elastic energies 1/2 k xi^2 (the reference's dumps omit the 1/2, quirk 4). The normal spring is
    split by sign so that compression is reported instead of dropped (quirk 15).
    """
    x, radius, P = particles.x, particles.radius, params.P
    neck_ij, neck_hist, neck_alive = necks.ij, necks.hist, necks.alive
    K = neck_ij.shape[0]
    out = np.zeros((K, 5))
    for k in range(K):
        if not neck_alive[k]:
            continue
        ext, e_n, out[k, 2], out[k, 3], out[k, 4] = neck_terms(k, x, radius, neck_ij, neck_hist, P)
        out[k, 0 if ext > 0.0 else 1] = e_n
    return out


@njit(**KERNEL)
def break_necks(step, x, radius, pairs, necks, params, ledger):
    """Break the necks whose strain exceeds their threshold; the pair becomes an ordinary contact pair."""
    return break_range(0, necks.ij.shape[0], step, x, radius, pairs.row_start, pairs.nbr, pairs.hist, pairs.hslot,
                       pairs.pstate,
                       necks.ij, necks.hist, necks.alive, necks.strength, necks.break_step, necks.break_mode,
                       params.P, params.IP[p.FLAGS], ledger, p.L_FRACTURE)


@njit(**KERNEL, inline="always")
def break_range(k0, k1, step, x, radius, row_start, nbr, hist, hslot, pstate, neck_ij, neck_hist, neck_alive,
                neck_strength, neck_break_step, neck_break_mode, P, flags, energy, slot):
    """break_necks on necks k0..k1-1 (a thread's share, loop.team_steps: each neck owns its pair's slot, so
    the shares touch disjoint memory); their fracture energy is added to energy[slot]. Returns how many broke."""
    by_psi = (flags & p.BREAK_PSI) != 0
    by_strength = (flags & p.BREAK_STRENGTH) != 0
    # The criteria compare factor * k xi^2: the true energy (factor 1/2) or the reference's measure (factor 1).
    scale = 2.0 * P[p.BREAK_ENERGY_FACTOR]
    n_broken = 0
    for k in range(k0, k1):
        if not neck_alive[k]:
            continue
        i = neck_ij[k, 0]
        j = neck_ij[k, 1]
        ext, true_n, true_t, true_r, true_o = neck_terms(k, x, radius, neck_ij, neck_hist, P)
        e_n = scale * true_n if ext > 0.0 else 0.0
        e_t = scale * true_t
        e_r = scale * true_r
        e_o = scale * true_o
        mode = 0
        if by_psi:
            if e_n > P[p.PSI_N]:
                mode = 1
            elif e_t > P[p.PSI_T]:
                mode = 2
            elif e_r > P[p.PSI_R]:
                mode = 3
            elif e_o > P[p.PSI_O]:
                mode = 4
        if mode == 0 and by_strength and e_n + e_t + e_r + e_o >= neck_strength[k]:
            mode = 5
        if mode == 0:
            continue
        # The stored elastic energy of a broken neck is the fracture energy.
        energy[slot] += true_n + true_t + true_r + true_o
        neck_alive[k] = 0
        neck_break_step[k] = step
        neck_break_mode[k] = mode
        for m in range(3):
            for c in range(3):
                neck_hist[k, m, c] = 0.0
        s = find_slot(row_start, nbr, i, j)
        if s >= 0:
            pstate[s] = pstate[s] & ~(BONDED | TOUCHING)
            h = hslot[s]
            if h >= 0:
                for m in range(3):
                    for c in range(3):
                        hist[h, m, c] = 0.0
        n_broken += 1
    return n_broken
