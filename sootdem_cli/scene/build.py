"""Deck tables -> packed engine parameters and Scene: each effect packs its own slice (effects/), this module
the run-level slots and the scene's arrays."""

from __future__ import annotations

import numpy as np

from sootdem_cli.deck.schema import model_behaviour
from sootdem_cli.deck.schema import TABLES
from sootdem_cli.engine.effects import applied_load as applied_load_effect
from sootdem_cli.engine.effects import pack_effects, start_effects, tip, walls
from sootdem_cli.engine.effects.values import value
from sootdem_cli.engine import params as p
from sootdem_cli.engine.neighbors import list_radius
from sootdem_cli.scene.scene import Scene, new_parameter_vectors


# Default run.soft_split, in r_part (docs/accuracy.md, "Multiple time stepping split by distance").
SOFT_SPLIT_R = 0.1


def pair_cutoff(tables: dict, r_part: float) -> float:
    """Centre-distance cutoff of the soft pair forces: vdw.cutoff, else run.r_verlet (the reference), else 5 r."""
    run = tables.get("run", {})
    vdw = tables.get("vdw") or {}
    if vdw.get("cutoff") is not None:
        return float(vdw["cutoff"])
    if run.get("r_verlet") is not None:
        return float(run["r_verlet"])
    return 5.0 * r_part


def pack_parameters(tables: dict, r_part: float, max_radius: float | None = None):
    """Pack the physical tables of a deck into the engine's (P, IP) vectors.

    A table that is absent leaves its effect bit cleared: the engine never evaluates that effect.
    """
    P, IP = new_parameter_vectors()
    run = tables.get("run", {})
    P[p.DT] = float(run["dt"])
    cutoff = pair_cutoff(tables, r_part)
    flags = pack_effects(tables, P, IP, r_part, cutoff)
    P[p.MAX_SPEED] = float(value(tables, TABLES["run"], "max_speed") or 0.0)
    skin = run.get("skin")
    P[p.SKIN] = float(skin) if skin is not None else 0.2 * r_part
    P[p.LIST_RADIUS] = list_radius(cutoff if flags & (p.EFF_VDW | p.EFF_COAT_PAIR) else 0.0,
                                   max_radius if max_radius is not None else r_part, P[p.SKIN])
    period = run.get("neighbor_update_period")
    IP[p.REBUILD_PERIOD] = int(period) if period else 0
    IP[p.SOFT_INTERVAL] = int(value(tables, TABLES["run"], "soft_interval") or 1)
    if IP[p.SOFT_INTERVAL] > 1:
        split = run.get("soft_split")
        P[p.SOFT_SPLIT] = float(split) if split is not None else SOFT_SPLIT_R * r_part
    if run.get("dashpot", "lagged") != "predicted":
        flags |= p.LAGGED_DASHPOTS
    # How far the reference's necks reach: its neighbour-list radius (model.neck_reach).
    P[p.NECK_REACH] = float(run["r_verlet"]) if run.get("r_verlet") is not None else cutoff
    for switch, bit in REFERENCE_BITS.items():
        if model_behaviour(tables, switch) == "reference":
            flags |= bit
    IP[p.FLAGS] = flags
    return P, IP


# [model] switch -> the behaviour bit that brings back the published code's behaviour.
REFERENCE_BITS = {"torsion": p.REF_TORSION, "coulomb_limit": p.REF_COULOMB, "rolling_arm": p.REF_ROLLING_ARM,
                  "spring_order": p.REF_SPRING_ORDER, "triangle_test": p.REF_TRIANGLE,
                  "facet_vdw": p.REF_FACET_VDW, "first_step": p.REF_FIRST_STEP, "neck_reach": p.REF_NECK_REACH}


def make_scene(tables: dict, x, radius=None, *, r_part: float = 14e-9, rho: float = 1700.0, v=None, w=None,
               fixed=None, necks=None, neck_strength=None, substrate_tris=None, tip_tris=None,
               record_capacity: int = 0, info=None, box: float | None = None, tip_apex_z: float | None = None,
               record_period: int = 0, applied_load: tuple[float, int, int] | None = None) -> Scene:
    """A Scene from deck-like tables and arrays (used by the modes, the tests and the benchmarks).

    What a mode adds to its deck's tables comes in as arguments, so that the packed parameters have one
    writer: ``box`` (m, side of the closed box of generate: reflecting walls), ``tip_apex_z`` (m, where the
    AFM tip's apex starts) and ``record_period`` (steps between force-curve samples), ``applied_load``
    (force N, primary i, primary j: deform's pair pushed apart, switched on by the run when it is due). The
    effects that depend on where the primaries start (the coating sphere, the anchor point) set themselves.
    """
    x = np.asarray(x, np.float64).reshape(-1, 3)
    radius = np.full(len(x), r_part) if radius is None else np.asarray(radius, np.float64)
    P, IP = pack_parameters(tables, r_part, float(radius.max()) if len(radius) else r_part)
    if box is not None:
        IP[p.FLAGS] |= walls.place(P, IP, box)
    tip.place(P, IP, tip_apex_z, record_period)
    if applied_load is not None:
        applied_load_effect.place(P, IP, *applied_load)
    start_effects(tables, P, IP, x, radius)
    kwargs = {}
    if necks is not None:
        kwargs["necks"] = necks
    if substrate_tris is not None:
        kwargs["substrate_tris"] = substrate_tris
    if tip_tris is not None:
        kwargs["tip_tris"] = tip_tris
    points = int(tables.get("run", {}).get("soft_table", 0) or 0)
    if points > 0 and IP[p.FLAGS] & (p.EFF_VDW | p.EFF_COAT_PAIR):
        P = with_soft_table(P, IP, radius, points)
    return Scene(x=x, radius=radius, rho=rho, P=P, IP=IP, v=v, w=w, fixed=fixed, neck_strength=neck_strength,
                 record_capacity=record_capacity, info=info or {}, **kwargs)


def with_soft_table(P, IP, radius, points: int):
    """P extended by the table of the soft pair force F(d)/d (vdW + coating) on a uniform grid of d^2.

    The table starts where the exact kernels are still needed below it (contact, and the van der Waals
    saturation gap h0) and ends at the pair cutoff. Linear interpolation in d^2 avoids the square root and
    both divisions; its largest relative error in the 150-primary example's force law is 8.8e-7 at 65536
    points and falls as 1/points^2 (measured). Equal radii only: the law depends on the pair's radii.
    """
    from sootdem_cli.errors import DeckError

    from sootdem_cli.engine.effects.coating import coating_force
    from sootdem_cli.engine.effects.vdw import hamaker_force

    if np.ptp(radius) > 0:
        raise DeckError("run.soft_table needs primaries of equal radii (the force law depends on both radii)",
                        key="run.soft_table", fix="set run.soft_table = 0 for polydisperse aggregates")
    r = float(radius[0])
    use_vdw = bool(IP[p.FLAGS] & p.EFF_VDW)
    use_coat = bool(IP[p.FLAGS] & p.EFF_COAT_PAIR)
    rc = P[p.VDW_RC] if use_vdw else P[p.COAT_RC]
    d0 = 2.0 * r + (P[p.VDW_H0] if use_vdw else 0.0)
    s0, s1 = d0 * d0, rc * rc
    grid = np.linspace(s0, s1, points + 1)
    table = np.empty(points + 1)
    for k, s2 in enumerate(grid):
        d = float(np.sqrt(s2))
        force = 0.0
        if use_vdw:
            force += hamaker_force(d, r, r, P[p.VDW_A], P[p.VDW_H0])
        if use_coat:
            force += coating_force(d, P[p.COAT_FMAX], P[p.COAT_CUT], P[p.COAT_RATE])
        table[k] = force / d
    P = np.concatenate([P[: p.N_P], table])
    P[p.TABLE_N] = points + 1
    P[p.TABLE_S0] = s0
    P[p.TABLE_S1] = s1
    P[p.TABLE_INV_DS] = points / (s1 - s0)
    IP[p.FLAGS] |= p.SOFT_TABLE
    return P
