"""The SI unit of every number sootdem prints or summarises, and how a number is shown to a person.

One table serves ``sootdem analyze``, ``summary.json`` (its ``units`` entry) and the summary printed after a
run, so the three never disagree. A unit of ``""`` means dimensionless (a count, a ratio); a name this
module does not know has no unit entry rather than a guessed one.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

__all__ = ["unit_of", "summary_units", "format_value", "format_quantity"]

# Names whose unit no suffix tells (keys of analyze rows, summaries, AFM features and neck reports).
_NAMED: dict[str, str] = {
    # analyze
    "time": "s", "rg_centres": "m", "rg_spheres": "m", "coordination_gap": "m", "bbox_min": "m", "bbox_max": "m",
    "bbox_extent": "m", "n": "", "df": "", "k0": "", "coordination": "", "n_necks": "", "neck_fraction": "",
    # summary
    "dt": "s", "t_end": "s", "n_particles": "", "n_steps": "", "steps_done": "", "threads": "", "steps_on_team": "",
    "particle_steps_per_s": "s-1", "memory_bytes_per_particle": "B", "rng_seed": "",
    # morphology dicts
    "radius_of_gyration": "m", "coordination_number": "", "neck_count": "", "n_clusters": "", "largest_cluster": "",
    # neck reports
    "necks_initial": "", "necks": "", "final": "", "broken": "", "candidates": "", "cycles_prevented": "",
    "components": "", "max_neck_gap": "m", "max_neck_overlap": "m", "max_overlap": "m", "tol_used": "",
    "neck": "", "primaries_touching_substrate": "", "target_primary": "", "pulled_primaries": "",
    "n_force_samples": "", "tensile_top2_share": "", "shear_top2_share": "",
    # AFM sawtooth features (analysis.afm_features)
    "n_peaks": "", "retraction_index": "", "index": "", "zero_z": "m", "noise": "N", "min_drop": "N",
    "F_max": "N", "dF": "N", "dF_final": "N", "dx_initial": "m", "dx": "m", "dx_final": "m", "slopes": "N m-1",
    "slope": "N m-1", "E_total": "J", "dE_initial": "J", "dE": "J", "dE_final": "J", "z": "m", "displacement": "m",
    "force": "N", "trough_force": "N", "drop": "N", "energy": "J",
    "energy_balance_error": "",
}
_SUFFIXES = (("_per_s", "s-1"), ("_s", "s"), ("_m", "m"), ("_J", "J"), ("_N", "N"), ("_Pa", "Pa"),
             ("_fraction", ""), ("_share", ""), ("_count", ""), ("_error", ""))
# A table inside these keys takes their unit for its plain statistics (min, mean, max, std).
_TABLE_UNITS = {"strength_J": "J", "energies": "J", "counters": ""}


def unit_of(name: str, parent: str | None = None) -> str | None:
    """The unit of the quantity ``name`` (in the table ``parent``), or None when sootdem does not know it."""
    from sootdem_cli.io.h5md import observable_unit

    if name in _NAMED:
        return _NAMED[name]
    if parent in _TABLE_UNITS:
        return _TABLE_UNITS[parent]
    if name.startswith("convexity") or name.startswith("df_for"):
        return ""
    for suffix, unit in _SUFFIXES:
        if name.endswith(suffix):
            return unit
    return observable_unit(name)


def summary_units(tree: Mapping[str, Any], prefix: str = "", parent: str | None = None) -> dict[str, str]:
    """Dotted key -> unit for every number in a summary (nested dicts; lists take the unit of their key)."""
    out: dict[str, str] = {}
    for key, value in tree.items():
        path = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(summary_units(value, path + ".", key))
            continue
        numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
        if isinstance(value, (list, tuple)):
            numeric = any(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            if value and all(isinstance(v, Mapping) for v in value):
                for v in value:
                    for sub, unit in summary_units(v, path + "[].", key).items():
                        out.setdefault(sub, unit)
                continue
        if numeric or value is None:
            unit = unit_of(str(key), parent)
            if unit is not None:
                out[path] = unit
    return out


def format_value(value: Any) -> str:
    """A value as a person reads it: no Python reprs (None is "n/a", booleans "yes"/"no")."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        return "inf" if value == math.inf else f"{value + 0.0:.6g}"  # + 0.0: no "-0"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


def format_quantity(value: Any, unit: str | None) -> str:
    """``format_value`` followed by the unit, when there is one and the value is a number."""
    text = format_value(value)
    if unit and value is not None and not isinstance(value, (bool, str)) and text != "n/a":
        return f"{text} {unit}"
    return text
