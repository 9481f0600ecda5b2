"""What several modes share: the aggregate of a deck, its necks, and the tables that pack into a scene."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sootdem_cli.analysis.morphology import pairs_within_gap
from sootdem_cli.errors import DeckError
from sootdem_cli.io.aggregates import Aggregate, read_aggregate, read_neck_vtk
from sootdem_cli.scene import necks as neck_rules


def deck_tables(deck) -> dict:
    """The deck's tables as plain dicts (what scene.build.pack_parameters reads)."""
    return {name: dict(values) for name, values in deck.tables.items()}


def load_aggregate(deck) -> Aggregate:
    from sootdem_cli.scene.checks import check_start_overlaps

    path = deck.get("aggregate", "path")
    agg = read_aggregate(path, type=deck.get("aggregate", "type"), units=deck.get("aggregate", "units"),
                         r_part=float(deck.get("material", "r_part")))
    perturb = float(deck.get("run", "perturb", 0.0) or 0.0)
    if perturb > 0.0:
        # A tiny random displacement of the start: how `sootdem study` measures the chaotic noise floor.
        u = np.random.default_rng(int(deck.get("run", "perturb_seed", 0) or 0)).normal(size=agg.positions.shape)
        agg.positions = agg.positions + perturb * u / np.linalg.norm(u, axis=1, keepdims=True)
    check_start_overlaps(agg.positions, agg.radii, file=path)
    return agg


@dataclass
class NeckSetup:
    necks: np.ndarray
    strengths: np.ndarray
    x: np.ndarray
    report: dict = field(default_factory=dict)


def setup_necks(deck, agg: Aggregate, rng: np.random.Generator, *, insert_if_absent: bool = True) -> NeckSetup:
    """Necks of a scene from its [neck] table, in the reference's order of operations (§6.2, §6.4).

    Optional gap removal first (the paper era's n_overlap_iter). Source: ``necks_path`` if given, else the
    necks the aggregate file carries (a state written by ``sootdem neck`` or any run), else inserted by
    d_crit (with or without cycle prevention). Then ``frac_necks`` or ``break_n_necks``, then strengths.
    """
    x = agg.positions.copy()
    r = agg.radii
    if not deck.has("neck"):
        return NeckSetup(np.zeros((0, 2), np.int64), np.zeros(0), x, {"necks": 0})
    neck = deck.tables["neck"]
    report: dict = {}
    file_strengths = None
    if neck.get("remove_gaps"):
        # As the paper-era reference: close the gaps first, then place the necks on the moved positions.
        x, gap_report = neck_rules.remove_gaps(x, r, float(neck["d_crit"]))
        report["gap_removal"] = gap_report
    if neck.get("necks_path"):
        necks, file_strengths = read_neck_vtk(neck["necks_path"], agg.n)
        report["source"] = f"file {neck['necks_path']}"
    elif agg.necks is not None and len(agg.necks):
        # Row-major order, as inserted necks are: frac_necks and the strengths are aligned with it.
        order = np.lexsort((agg.necks[:, 1], agg.necks[:, 0]))
        necks = agg.necks[order]
        file_strengths = None if agg.neck_strengths is None else np.asarray(agg.neck_strengths)[order]
        report["source"] = "aggregate file"
    elif insert_if_absent:
        placement = neck_rules.insert_necks(x, r, float(neck["d_crit"]), neck.get("cycles", "prevent"))
        necks = placement.necks
        report.update(source="inserted (|gap| < d_crit)", candidates=placement.n_candidates,
                      cycles_prevented=placement.n_cycles_prevented, components=placement.n_components)
    else:
        necks = np.zeros((0, 2), np.int64)
        report["source"] = "none"
    n_initial = len(necks)
    keep_index = np.arange(n_initial)
    if neck.get("frac_necks") is not None:
        kept = neck_rules.keep_fraction(necks, float(neck["frac_necks"]), rng)
        keep_index = _rows_of(necks, kept)
        necks = kept
    elif neck.get("break_n_necks"):
        kept = neck_rules.break_n(necks, int(neck["break_n_necks"]), rng)
        keep_index = _rows_of(necks, kept)
        necks = kept
    method = neck.get("strengths", "none") or "none"
    if method == "file":
        if file_strengths is None:
            raise DeckError("neck.strengths = \"file\" but the neck source has no strengths", key="neck.strengths",
                            fix="use a neck file with a `strengths` field, or strengths = \"radius\" / \"energy\"")
        strengths = np.asarray(file_strengths, np.float64)[keep_index]
    elif method in ("radius", "energy"):
        strengths, s_report = neck_rules.neck_strengths(
            len(necks), method, rng, mean_neck_radius=neck.get("mean_neck_radius"),
            std_neck_radius=neck.get("std_neck_radius"), neck_strength_constant=neck.get("neck_strength_constant"),
            e_mean=neck.get("e_mean"), e_stdev=neck.get("e_stdev"))
        report["strengths"] = s_report
    else:
        strengths = np.full(len(necks), np.inf)
    report.update(necks_initial=n_initial, necks=len(necks))
    return NeckSetup(np.ascontiguousarray(necks, np.int64).reshape(-1, 2), strengths, x, report)


def _rows_of(necks: np.ndarray, subset: np.ndarray) -> np.ndarray:
    """Indices in ``necks`` of the rows of ``subset`` (both sorted row-major)."""
    if len(subset) == 0:
        return np.zeros(0, np.int64)
    n = int(max(necks.max(), subset.max())) + 1
    keys = necks[:, 0].astype(np.int64) * n + necks[:, 1]
    sub = subset[:, 0].astype(np.int64) * n + subset[:, 1]
    return np.searchsorted(keys, sub)


def gap_diagnostics(x: np.ndarray, r: np.ndarray, necks: np.ndarray) -> dict:
    """Largest gap and overlap across the necks, and the largest overlap of any pair (reported by neck)."""
    out = {"max_neck_gap": 0.0, "max_neck_overlap": 0.0, "max_overlap": 0.0}
    if len(necks):
        d = np.linalg.norm(x[necks[:, 0]] - x[necks[:, 1]], axis=1) - r[necks[:, 0]] - r[necks[:, 1]]
        out["max_neck_gap"] = float(max(d.max(), 0.0))
        out["max_neck_overlap"] = float(max(-d.min(), 0.0))
    if len(x) > 1:
        _, overlaps = pairs_within_gap(x, r, 0.0, return_gaps=True)
        if len(overlaps):
            out["max_overlap"] = float(max(-overlaps.min(), 0.0))
    return out
