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
from sootdem_cli.engine.kernels.pair import spring_pair, unit_normal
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


@njit(**KERNEL)
def neck_range(k0, k1, x, v, w, vp, wp, radius, neck_ij, neck_hist, neck_alive, P, flags, dt, f_out, tq_out, acc,
               cnt):
    """Bonded necks, evaluated whatever the distance of the pair (a neck never leaves a list), or, as in the
    reference, only while the pair is closer than run.r_verlet (p.REF_NECK_REACH, model.md §11)."""
    # (Tested only when asked for: a diverging run's infinite distances must still reach the kernel, whose
    # non-finite force stops the run.)
    limit_reach = (flags & p.REF_NECK_REACH) != 0
    reach = P[p.NECK_REACH]
    damp = 0.0
    n_eval = 0
    for k in range(k0, k1):
        if not neck_alive[k]:
            continue
        i = neck_ij[k, 0]
        j = neck_ij[k, 1]
        dx = x[i, 0] - x[j, 0]
        dy = x[i, 1] - x[j, 1]
        dz = x[i, 2] - x[j, 2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if limit_reach and d >= reach:
            continue
        nx, ny, nz = unit_normal(dx, dy, dz, d)
        dmp, _ = spring_pair(i, j, nx, ny, nz, radius[i] + radius[j] - d, v, w, vp, wp, radius, neck_hist, k, P,
                             p.BOND, True, flags, dt, f_out, tq_out)
        damp += dmp
        n_eval += 1
    acc[p.A_DAMP] += damp
    cnt[p.C_NECK] += n_eval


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
    return break_range(0, necks.ij.shape[0], step, x, radius, pairs.row_start, pairs.nbr, pairs.hist, pairs.pstate,
                       necks.ij, necks.hist, necks.alive, necks.strength, necks.break_step, necks.break_mode,
                       params.P, params.IP[p.FLAGS], ledger, p.L_FRACTURE)


@njit(**KERNEL, inline="always")
def break_range(k0, k1, step, x, radius, row_start, nbr, hist, pstate, neck_ij, neck_hist, neck_alive, neck_strength,
                neck_break_step, neck_break_mode, P, flags, energy, slot):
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
            for m in range(3):
                for c in range(3):
                    hist[s, m, c] = 0.0
        n_broken += 1
    return n_broken
