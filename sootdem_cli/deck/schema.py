"""Every deck parameter sootdem knows: table, name, type, SI unit, default, range, one-line doc, modes.

This module is the single source of truth. The loader validates against it, ``sootdem params`` and
docs/parameters.md render it, the XML converter maps the published ids onto it. Names follow the published SOOT-DEM
decks so that a user of the XML decks recognises every key (``k_n_substrate`` becomes ``[substrate] k_n``).
"""

from __future__ import annotations

MODES = ("generate", "neck", "deposit", "deform", "afm", "restructure")

# Reference simulation types (CLI `<simulation type>` and GUI signatures) -> (mode, variant).
# The variant keeps the reference name so that a mode can reproduce that driver's choices.
MODE_ALIASES: dict[str, tuple[str, str]] = {
    "aggregation": ("generate", "aggregation"),
    "gui_aggregation": ("generate", "gui_aggregation"),
    "tensile_deformation": ("neck", "tensile_deformation"),
    "deposition": ("deposit", "deposition"),
    "gui_deposition": ("deposit", "gui_deposition"),
    "mechanics_testing": ("deform", "mechanics_testing"),
    "afm_necking_fraction": ("afm", "afm_necking_fraction"),
    "afm_breaking_necks": ("afm", "afm_breaking_necks"),
    "restructuring": ("restructure", "restructuring"),
    "restructuring_breaking_necks": ("restructure", "restructuring_breaking_necks"),
    "restructuring_breaking_necks_sphere_force": ("restructure", "restructuring_breaking_necks_sphere_force"),
    # The anchored sphere-force executable declares the non-anchored type string (a copy-paste upstream),
    # so an XML deck can only be recognised as anchored by its substrate keys; the name is accepted in TOML.
    "anchored_restructuring_breaking_necks_sphere_force":
        ("restructure", "anchored_restructuring_breaking_necks_sphere_force"),
    "restructuring_breaking_necks_fa_force": ("restructure", "restructuring_breaking_necks_fa_force"),
    "anchored_restructuring": ("restructure", "anchored_restructuring"),
    "gui_restructuring": ("restructure", "gui_restructuring"),
    "gui_restructuring_breaking": ("restructure", "gui_restructuring_breaking"),
    "gui_anchored_restructuring": ("restructure", "gui_anchored_restructuring"),
}

from sootdem_cli.engine.effects import EFFECTS
from sootdem_cli.spec import (GE0, GT0, REQUIRED, SEED, Param, Range, Table, bool_key, int_key, make_table,
                              path_key, real_key, str_key)

_ALL_BUT_GENERATE = ("neck", "deposit", "deform", "afm", "restructure")

# --- the tables -----------------------------------------------------------------------------------------

_RUN = make_table("run", "time integration, dumps, neighbour lists", [
    real_key("run", "dt", "s", REQUIRED, "integration time step", GT0),
    real_key("run", "t_tot", "s", REQUIRED, "simulated duration; n_steps = floor(t_tot/dt)", GT0),
    int_key("run", "n_dumps", 100, "number of output frames (frame 0 is the initial state)", Range(1)),
    int_key("run", "dump_period", None,
         "dump every k steps instead of n_dumps (GUI decks); converted to n_dumps at load", Range(1),
         unit="steps"),
    int_key("run", "rng_seed", 0, "seed of the random generator (neck removal, targets, placement)", SEED),
    real_key("run", "perturb", "m", 0.0, "displace each primary's start by this distance in a random direction "
          "(chaos and noise-floor studies)", GE0, modes=_ALL_BUT_GENERATE),
    int_key("run", "perturb_seed", 0, "seed of the random directions of run.perturb", SEED, modes=_ALL_BUT_GENERATE),
    real_key("run", "r_verlet", "m", None, "centre-distance cutoff of all pair forces, as in the reference", GT0),
    int_key("run", "neighbor_update_period", None,
         "rebuild the neighbour list every k steps instead of the skin test (0: the skin test, as when unset)",
         Range(0), unit="steps"),
    real_key("run", "skin", "m", None, "neighbour-list skin (default 0.2 r_part)", GE0),
    int_key("run", "threads", 0, "worker threads (0 = automatic)", GE0),
    str_key("run", "dt_check", "warn", "what to do when dt is too large for the stiffest spring",
         ("warn", "error", "off")),
    real_key("run", "max_speed", "m/s", 1e4, "a primary faster than this stops the run with a diagnostic "
          "(0 = no limit)", GE0),
    int_key("run", "soft_table", 0, "tabulate the van der Waals + coating pair force at this many points of d^2 "
         "(0 = exact; 65536 gives 9e-7 relative error; equal radii only)", GE0),
    int_key("run", "soft_interval", 1, "multiple time stepping: evaluate the soft forces (van der Waals and coating, "
         "pair and surface) every k steps as k-fold impulses, the contacts and necks every step (impulse "
         "r-RESPA; 1 = every step, plain velocity Verlet). The error it costs is measured by `sootdem study` "
         "(docs/accuracy.md)", Range(1), unit="steps"),
    real_key("run", "soft_split", "m", None, "with soft_interval > 1: surface gap below which the soft forces act "
          "at every step, switched smoothly to the impulses beyond it, so that the steep van der Waals force near "
          "contact and the forces on touching and necked pairs do not jolt the stiff springs (default 0.1 r_part; "
          "0 = every soft force as an impulse)", GE0),
    str_key("run", "dashpot", "lagged", "velocity the dashpots act on: the half-step one (the reference's "
         "leapfrog, first order, stable for nu dt < 2) or the one predicted at the end of the step "
         "(second order, stable for nu dt < 1)", ("lagged", "predicted")),
], required_in=MODES)

_MATERIAL = make_table("material", "primary particles", [
    real_key("material", "rho", "kg/m3", 1700.0, "material density", GT0),
    real_key("material", "r_part", "m", 14e-9, "primary particle radius (also the unit of r_part coordinates)",
          GT0),
], required_in=MODES)

_AGGREGATE = make_table("aggregate", "the aggregate file to load", [
    path_key("aggregate", "path", REQUIRED, "aggregate file, relative to the deck that declares it"),
    str_key("aggregate", "type", None, "file format (default from the suffix)",
         ("vtk", "mackowski", "table", "h5", "flage")),
    str_key("aggregate", "units", None, "coordinate unit (default r_part for vtk/mackowski/flage, m otherwise)",
         ("r_part", "m")),
], required_in=_ALL_BUT_GENERATE, modes=_ALL_BUT_GENERATE)

_GENERATE = make_table("generate", "make an aggregate", [
    str_key("generate", "method", "dem", "ballistic coagulation in a box (dem) or tunable Df/k0 growth",
         ("dem", "tunable")),
    int_key("generate", "n_part", REQUIRED, "number of primaries", Range(1)),
    real_key("generate", "box_size", "m", None, "side of the closed box (required for method = dem)", GT0),
    real_key("generate", "v0_part", "m/s", 1.0, "initial speed of every primary", GE0),
    real_key("generate", "d_crit", "m", 1e-9, "gap below which two primaries count as one cluster", GE0),
    int_key("generate", "check_every", 0, "steps between single-cluster checks (0 = automatic)", GE0,
         unit="steps"),
    real_key("generate", "df", "", 1.78, "target fractal dimension", Range(1.0, 3.0)),
    real_key("generate", "k0", "", 1.3, "target fractal prefactor", GT0),
    real_key("generate", "sigma_g", "", 1.0, "geometric standard deviation of radii (1 = monodisperse)",
          Range(1.0)),
    real_key("generate", "overlap_tol", "", 1e-6, "relative overlap allowed between primaries", GE0),
], required_in=("generate",), modes=("generate",), mode_table=True)

_DEPOSIT = make_table("deposit", "drop an aggregate onto the substrate", [
    real_key("deposit", "vz0", "m/s", 1.0, "initial speed toward the substrate (-z)", GE0),
    real_key("deposit", "rot_x", "deg", 0.0, "rotation about x (applied last)"),
    real_key("deposit", "rot_y", "deg", 0.0, "rotation about y"),
    real_key("deposit", "rot_z", "deg", 0.0, "rotation about z (applied first)"),
    str_key("deposit", "orientation", "given", "given: as in the file, turned by rot_x, rot_y, rot_z; stable: turned "
         "so that the face of its convex hull nearest its centre of mass faces the substrate (a resting "
         "orientation of a rigid body), then by rot_z about the vertical", ("given", "stable")),
    real_key("deposit", "lift", "r_part", 1.1, "height of the lowest centre above the substrate", GT0),
    real_key("deposit", "ke_stop", "J", None, "stop when the kinetic energy falls below this", GE0),
], required_in=("deposit",), modes=("deposit",), mode_table=True)

_DEFORM = make_table("deform", "pull two primaries apart with a constant force", [
    real_key("deform", "applied_force_magnitude", "N", 2e-9, "force on each pulled primary", GE0),
    int_key("deform", "applied_particle_i", None, "first pulled primary (default: the two farthest apart)", GE0),
    int_key("deform", "applied_particle_j", None, "second pulled primary", GE0),
    real_key("deform", "relax_time", "s", None, "relax without load for this long first", GE0),
    real_key("deform", "ke_rest", "J", None, "kinetic energy below which the aggregate is at rest", GE0),
], required_in=("deform",), modes=("deform",), mode_table=True)

_AFM = make_table("afm", "AFM indentation and retraction (tip motion keys are in [tip])", [
    int_key("afm", "target", None, "primary under the tip (default: a random unhindered one)", GE0),
    real_key("afm", "min_drop", "N", None, "smallest force drop of the filtered curve that counts as a sawtooth "
          "peak (default: the noise rule of analysis/afm_features.py)", GT0),
    real_key("afm", "detach_gap", "m", None, "stop the run once, after the reversal, no chain of primaries whose "
          "surfaces are within this of each other joins the tip to the substrate (the tip let go, or carries "
          "off a piece that touches nothing else) and the cantilever has settled (10 / omega_trans later); "
          "default: run to t_tot", GT0),
], required_in=("afm",), modes=("afm",), mode_table=True)

_RESTRUCTURE = make_table("restructure", "restructuring by capillary forces", [
    real_key("restructure", "coordination_gap", "m", None, "gap counted as contact (default r_part/10)", GE0),
    real_key("restructure", "steady_window", "s", None, "stop once the aggregate has been steady this long", GT0),
    real_key("restructure", "steady_tol", "", 1e-3, "relative change of Rg that counts as steady", GT0),
], required_in=("restructure",), modes=("restructure",), mode_table=True)

_OUTPUT = make_table("output", "what is written", [
    bool_key("output", "vtu", True, "VTU frames and a .pvd collection for ParaView"),
    bool_key("output", "h5", True, "H5MD trajectory"),
    real_key("output", "checkpoint_every", "s", None, "simulated time between exact checkpoints", GT0),
    int_key("output", "frames", 1, "write a VTU frame every k-th dump", Range(1)),
], required_in=MODES)

# Every behaviour in which sootdem departs from the published code (docs/differences.md), each switchable
# back to the published one. A switch left out of the deck follows model.physics.
PHYSICS_CHOICES = ("corrected", "reference")
MODEL_SWITCHES: dict[str, str] = {
    "torsion": "torsion springs of contacts, necks and facets: kept on the contact normal (corrected), or "
               "projected onto the tangent plane and rescaled every step, so that they bend the contact and "
               "only grow (reference, model.md §3.4 Q1)",
    "coulomb_limit": "Coulomb limit of contacts and facets: mu max(f_n, 0) (corrected), or mu f_n, so that a "
                     "negative normal load reverses friction (reference, §3.4 Q2)",
    "rolling_arm": "rolling torque arm: r' = r - delta/2 as for the rolling velocity (corrected), or the "
                   "radius r (reference, §17 item 3)",
    "spring_order": "tangential, rolling and torsional springs advance by v dt before the force is evaluated "
                    "(corrected), or after it, so the force lags one step (reference, §3.2 step 7)",
    "triangle_test": "closest point on a substrate or tip facet: Ericson's region test (corrected), or the "
                     "area-sum inside test without tolerance that sends ~17 % of interior points to an edge "
                     "(reference, §8.1)",
    "facet_vdw": "van der Waals (and wet-substrate coating) force of the substrate and tip: one per body from "
                 "its closest point (corrected), or one per facet, so two from the substrate and three near "
                 "the tip's apex (reference, §8.2); contacts stay one per body",
    "first_step": "start of the integration: one force evaluation that advances no spring (corrected), or "
                  "the leapfrog's start, two extra evaluations at x_0 that each advance the springs and "
                  "shift the velocity by -a_0 dt/2 (reference, §10)",
    "neck_reach": "necks act at any distance (corrected), or only while the centre distance is below "
                  "run.r_verlet, beyond which the reference's neighbour list drops them (reference, §11)",
}

_MODEL = make_table("model", "which physics: sootdem's corrected model, or the published code's behaviour", [
    str_key("model", "physics", "corrected", "default of every switch below: sootdem's corrected physics, or the "
         "published C++ code's behaviour (docs/differences.md lists each difference)", PHYSICS_CHOICES),
    *[str_key("model", name, None, doc + "; default model.physics", PHYSICS_CHOICES)
      for name, doc in MODEL_SWITCHES.items()],
], required_in=MODES)


def model_behaviour(tables: dict, switch: str) -> str:
    """"corrected" or "reference": the deck's model.<switch>, else its model.physics, else corrected."""
    model = tables.get("model") or {}
    value = model.get(switch)
    if value is None:
        value = model.get("physics") or "corrected"
    return value


# The effects' own tables (engine/effects/, each declared in its module) follow the settings of every run.
TABLES: dict[str, Table] = {t.name: t for t in (
    _RUN, _MATERIAL, _AGGREGATE, *(effect.SCHEMA for effect in EFFECTS if effect.TABLE is not None),
    _GENERATE, _DEPOSIT, _DEFORM, _AFM, _RESTRUCTURE, _OUTPUT, _MODEL)}

EFFECT_TABLES = tuple(name for name, t in TABLES.items() if t.effect)
TOP_LEVEL_KEYS = ("mode", "variant", "include")


def param(table: str, name: str) -> Param:
    return TABLES[table].params[name]


def all_params() -> list[Param]:
    return [p for t in TABLES.values() for p in t.params.values()]


def canonical_mode(name: str) -> tuple[str, str | None] | None:
    """(mode, variant) for a canonical mode or a reference alias, None when unknown."""
    if name in MODES:
        return name, None
    return MODE_ALIASES.get(name)


def tables_for(mode: str) -> list[Table]:
    return [t for t in TABLES.values() if t.used_in(mode)]


def params_table(mode: str) -> list[Param]:
    """Every parameter a deck of `mode` can set (aliases accepted), in table order."""
    resolved = canonical_mode(mode)
    if resolved is None:
        raise KeyError(mode)
    mode = resolved[0]
    return [p for t in tables_for(mode) for p in t.params.values() if p.used_in(mode)]


def render_markdown(mode: str | None = None) -> str:
    """A Markdown table per deck table (of one mode, or of all), for docs/parameters.md and `sootdem params`."""
    if mode is None:
        tables = list(TABLES.values())
        head = "# sootdem deck parameters (all modes)\n"
        chosen = None
    else:
        chosen = canonical_mode(mode)
        if chosen is None:
            raise KeyError(mode)
        tables = tables_for(chosen[0])
        head = f"# sootdem deck parameters for mode `{chosen[0]}`\n"
    lines = [head, "Top-level keys: `mode = \"...\"` (one of " + ", ".join(MODES) + ", or a reference type "
             "name such as `afm_breaking_necks`), optional `variant` (a reference type name of that mode) and "
             "`include = [\"common.toml\"]`. A table marked *effect* switches its physics on by being "
             "present, and its absence means the scene has no such effect (no [vdw]: no van der Waals, no "
             "[contact]: no contact forces); write the bare header, e.g. `[vdw]`, to switch it on with its "
             "defaults. Effect tables are never created for you. An *always present* table (run, material, "
             "aggregate, output, the mode's own table) holds settings, not physics, and is created with its "
             "defaults when the deck omits it. SI units throughout.\n"]
    for t in tables:
        notes = []
        if t.effect:
            notes.append("effect")
        need = [m for m in t.required_in if chosen is None or m == chosen[0]]
        if need:
            notes.append("always present" if set(need) == set(MODES) or chosen else
                         "needed by " + ", ".join(need))
        suffix = f" ({'; '.join(notes)})" if notes else ""
        lines.append(f"## [{t.name}]: {t.doc}{suffix}\n")
        lines.append("| key | type | unit | default | allowed | meaning |")
        lines.append("|---|---|---|---|---|---|")
        for p in t.params.values():
            if chosen is not None and not p.used_in(chosen[0]):
                continue
            lines.append(f"| `{p.name}` | {p.type} | {p.unit} | {p.default_text()} | {p.constraint_text()} "
                         f"| {p.doc} |")
        lines.append("")
    return "\n".join(lines)
