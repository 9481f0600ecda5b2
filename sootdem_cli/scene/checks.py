"""Checks a scene must pass before the engine starts: a start that can only blow up is refused at once."""

from __future__ import annotations

import numpy as np

from sootdem_cli.errors import DeckError

# Largest initial overlap accepted, relative to the smaller radius. A contact overlapping by 10 % of
# r = 14 nm stores k delta^2 / 2 = 1e-14 J at k = 1e4 N/m: enough to throw the pair apart at ~1 km/s.
MAX_START_OVERLAP = 0.10


def check_start_overlaps(x: np.ndarray, radius: np.ndarray, limit: float = MAX_START_OVERLAP, file=None):
    """Refuse primaries that start overlapping by more than ``limit`` of the smaller radius (naming them)."""
    if len(x) < 2:
        return
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(2.0 * float(radius.max()), output_type="ndarray")
    if len(pairs) == 0:
        return
    d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    rel = (radius[pairs[:, 0]] + radius[pairs[:, 1]] - d) / np.minimum(radius[pairs[:, 0]], radius[pairs[:, 1]])
    bad = np.nonzero(rel > limit)[0]
    if len(bad) == 0:
        return
    worst = bad[np.argsort(rel[bad])[::-1][:3]]
    listed = ", ".join(f"{pairs[k, 0]} and {pairs[k, 1]} ({100 * rel[k]:.1f} %)" for k in worst)
    raise DeckError(f"{len(bad)} pair(s) of primaries overlap by more than {100 * limit:.0f} % of the smaller radius "
                    f"at the start, e.g. {listed}: the contact springs would throw them apart at km/s",
                    file=file, key="aggregate.path",
                    fix="separate them in the aggregate file (neck.remove_gaps = true only closes gaps and overlaps "
                        "below neck.d_crit)")


# Frequency factors c in omega^2 = c k / m of a two-body spring (pair) and of a wall spring, per mode:
# normal, sliding (with the rotation it drives), rolling and torsion (as in deck/derived.py).
_PAIR_FACTORS = (2.0, 7.0, 5.0, 5.0)
_WALL_FACTORS = (1.0, 3.5, 2.5, 2.5)


def _block_rates(P, base, factors, m):
    """Largest omega^2 and damping rate nu of one spring-dashpot block for a primary of mass m."""
    from sootdem_cli.engine import params as p

    ks = (P[base + p.K_N], P[base + p.K_T], P[base + p.K_R], P[base + p.K_O])
    gs = (P[base + p.G_N], P[base + p.G_T], P[base + p.G_R], P[base + p.G_O])
    return (max(c * k for c, k in zip(factors, ks)) / m, max(c * g for c, g in zip(factors, gs)) / m)


def check_time_step(scene, policy: str = "warn", file=None) -> list[str]:
    """Refuse a dt beyond the stability limit of this scene's stiffest primary; return milder warnings.

    A primary held by z springs of the same kind vibrates faster than a two-body pair: for a star of z
    springs the top mode has omega^2 = (z + 1)/2 times the pair's (exact for a row of three, sqrt(3/2)
    times the pair frequency), and the same holds for the damping rate. The deck-level check
    (deck/derived.py) cannot know z; this one counts each primary's necks and touching contacts.
    """
    from sootdem_cli.engine import params as p

    if policy == "off" or scene.n == 0:
        return []
    n = scene.n
    m = float(scene.mass.min())
    dt = scene.dt
    z_neck = np.bincount(scene.necks.ravel(), minlength=n) if len(scene.necks) else np.zeros(n, np.int64)
    z_contact = np.zeros(n, np.int64)
    if scene.has(p.EFF_CONTACT) and n > 1:
        from scipy.spatial import cKDTree

        pairs = cKDTree(scene.x).query_pairs(2.0 * float(scene.radius.max()) + 1e-9, output_type="ndarray")
        if len(pairs):
            gap = (np.linalg.norm(scene.x[pairs[:, 0]] - scene.x[pairs[:, 1]], axis=1)
                   - scene.radius[pairs[:, 0]] - scene.radius[pairs[:, 1]])
            touching = pairs[gap < 1e-9]
            z_contact = np.bincount(touching.ravel(), minlength=n)
    omega2 = np.zeros(n)
    nu = np.zeros(n)
    for z, on, base in ((z_neck, scene.has(p.EFF_NECK), p.BOND), (z_contact, scene.has(p.EFF_CONTACT), p.CONTACT)):
        if on:
            w2, g = _block_rates(scene.P, base, _PAIR_FACTORS, m)
            omega2 += np.where(z > 0, 0.5 * (z + 1) * w2, 0.0)
            nu += np.where(z > 0, 0.5 * (z + 1) * g, 0.0)
    for flag, base in ((p.EFF_SUBSTRATE, p.SUBSTRATE), (p.EFF_TIP, p.TIP)):
        if scene.has(flag):
            w2, g = _block_rates(scene.P, base, _WALL_FACTORS, m)
            omega2 += w2
            nu += g
    worst = int(np.argmax(omega2))
    damp_worst = int(np.argmax(nu))
    omega_max = float(np.sqrt(omega2[worst]))
    nu_max = float(nu[damp_worst])
    damping_limit = 2.0 if scene.IP[p.FLAGS] & p.LAGGED_DASHPOTS else 1.0
    safe = min(0.3 * 2.0 / omega_max if omega_max > 0 else np.inf, 1.0 / nu_max if nu_max > 0 else np.inf)
    where = (f"primary {worst} ({int(z_neck[worst])} necks, {int(z_contact[worst])} contacts)")
    if omega_max * dt > 2.0 or nu_max * dt >= damping_limit:
        what = (f"omega dt = {omega_max * dt:.2f} at {where} (stable below 2)" if omega_max * dt > 2.0 else
                f"nu dt = {nu_max * dt:.2f} at primary {damp_worst} (stable below {damping_limit:g})")
        raise DeckError(f"run.dt = {dt:.3g} s is beyond the stability limit of this aggregate: {what}",
                        file=file, key="run.dt", fix=f"use dt <= {safe:.3g} s (or run.dt_check = \"off\")")
    out = []
    if omega_max * dt > 0.6:
        out.append(f"run.dt = {dt:.3g} s gives omega dt = {omega_max * dt:.2f} at {where}: accurate runs keep it "
                   f"below 0.6; safe dt <= {safe:.3g} s")
    if policy == "error" and out:
        raise DeckError(out[0], file=file, key="run.dt", fix=f"use dt <= {safe:.3g} s")
    return out
