"""`sootdem study DECK`: what each accuracy/cost knob of a deck buys, measured against a tight reference.

The scene of the deck (optionally shortened with ``t_tot``) is run at a reference setting and at a ladder
of cheaper ones. Because the scenes are chaotic (round-off alone grows to a sizeable fraction of the
displacements), no single trajectory is compared with another: every setting is run from the same
``n_noise`` starts, each displaced by ``PERTURB`` (1e-15 m) in random directions (``run.perturb``; for
generate, which has no start to perturb, by ``run.rng_seed``), and the mean of each reported observable is
compared with the mean over the reference runs. The spread of the reference runs is the noise floor: a
setting whose error stays within twice that spread cannot be told from the reference.

Reference: dt = 1/4 of min(deck dt, safe dt) (safe dt from ``stability_report``), dashpot "predicted" where
stable (nu dt < 1), else "lagged", a generous pair cutoff (at least ``REF_CUTOFF_R`` r_part), and the
skin-tested neighbour list (exact: no pair can be missed) with the deck's skin.

Ladders (``knobs`` overrides each; an empty list skips one):
  dt       fractions of the critical step dt_c = 2/omega of the stiffest spring, crossed with both
           dashpots; beyond the stability limit a setting is refused (with the reason) rather than run;
  skin     skin of the skin-tested list, in r_part (a cost knob only: that list is exact);
  period   fixed rebuild period in steps (with the reference skin): pairs that close in by more than the
           skin between rebuilds are missed, the reference's accuracy/cost trade;
  cutoff   centre-distance cutoff of the van der Waals and coating pair forces, in r_part;
  soft     run.soft_interval: the soft pair forces evaluated every k steps as k-fold impulses (multiple
           time stepping, impulse r-RESPA), with the reference cutoff and the default run.soft_split;
  split    run.soft_split, in r_part, crossed with the soft intervals: the surface gap below which the soft
           forces act at every step instead (0: every soft force as an impulse);
  combined the cheapest dt within tol with the cheapest neighbour list, cutoff and soft interval within tol, since dt
           and a period in steps interact (a longer step covers more distance per rebuild).
The skin, period, cutoff and soft ladders run at the deck's own dt and dashpot (``knob_dt = "deck"``, about 4x
cheaper than the reference dt; their baseline is the row "dt deck") or, when that setting cannot run or
``knob_dt = "reference"``, at the reference dt.

Error of observable k: |mean_setting - mean_ref| / |mean_ref|; noise threshold max(2 std_ref / |mean_ref|,
1e-12). A setting is *accurate* when every error is within its threshold. The suggestion is the cheapest
(whole-run wall time) setting whose every error is <= max(tol, its threshold) -- an observable noisier
than tol cannot be asked to be more exact than the reference itself -- and whose energy-ledger balance
error |energy_balance_error| is <= tol in every run.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from sootdem_cli.deck.derived import step_count
from sootdem_cli.errors import DeckError, RunError

__all__ = ["run_study", "DEFAULT_KNOBS", "PERTURB", "observables_of", "format_table"]

PERTURB = 1e-15          # m: displacement of the perturbed starts (round-off scale of a 1e-7 m aggregate)
REF_DT_FACTOR = 0.25     # reference dt = this x min(deck dt, safe dt)
REF_CUTOFF_R = 8.0       # r_part: the reference pair cutoff is at least this
STUDY_DUMPS = 10         # dumps per study run: only the final state is compared, dumps only cost time
NOISE_FACTOR = 2.0
NOISE_FLOOR = 1e-12

DEFAULT_KNOBS: dict[str, Any] = {
    "dt": (0.05, 0.1, 0.2, 0.3, 0.5, 0.7),
    "dashpot": ("lagged", "predicted"),
    "skin": (0.05, 0.1, 0.5, 1.0),
    "period": (1, 5, 20, 100, 500),
    "cutoff": (3.0, 4.0, 5.0, 7.0),
    "soft": (2, 5, 10, 20),
    "split": (0.0, 0.25),
    "combined": True,
    "deck": True,
    "knob_dt": "deck",
}


# --- observables ----------------------------------------------------------------------------------------

def _final_rg(summary: dict, outdir: Path) -> float:
    from sootdem_cli.analysis.morphology import radius_of_gyration
    from sootdem_cli.io.aggregates import read_aggregate

    agg = read_aggregate(outdir / "state_final.h5", type="h5")
    return float(radius_of_gyration(agg.positions))


def _res(*keys: str) -> Callable[[dict, Path], Any]:
    def get(summary: dict, outdir: Path) -> Any:
        value: Any = summary.get("results", {})
        for k in keys:
            if not isinstance(value, dict):
                return None
            value = value.get(k)
        return value
    return get


def _energy(name: str) -> Callable[[dict, Path], Any]:
    return lambda summary, outdir: (summary.get("energies") or {}).get(name)


# (short label, description, extractor): what users report for each mode.
_OBSERVABLES: dict[str, list[tuple[str, str, Callable[[dict, Path], Any]]]] = {
    "restructure": [
        ("Rg", "final radius of gyration (m)", _res("morphology_final", "radius_of_gyration")),
        ("CN", "final coordination number", _res("morphology_final", "coordination_number")),
        ("conv3d", "final 3-D convexity", _res("morphology_final", "convexity_3d")),
        ("conv2d", "final mean 2-D convexity", _res("morphology_final", "convexity_2d_mean")),
    ],
    "afm": [
        ("n_peaks", "number of force-curve peaks", _res("afm", "n_peaks")),
        ("F_max", "first peak force (N)", _res("afm", "F_max")),
        ("dF_final", "last drop (N)", _res("afm", "dF_final")),
        ("dx_initial", "displacement to the first peak (m)", _res("afm", "dx_initial")),
        ("E_total", "retraction work (J)", _res("afm", "E_total")),
    ],
    "deposit": [
        ("touching", "primaries touching the substrate", _res("primaries_touching_substrate")),
        ("gap", "lowest gap (m)", _res("lowest_gap_m")),
        ("height", "deposit height (m)", _res("height_m")),
        ("Rg", "final radius of gyration (m)", _final_rg),
        ("E_neck", "final neck elastic energy (J)", _energy("neck_elastic")),
        ("KE", "final kinetic energy (J)", _res("kinetic_energy_final_J")),
    ],
    "deform": [
        ("tensile", "tensile neck energy taken by the load (J)", _res("load_tensile_total_J")),
        ("shear", "shear neck energy taken by the load (J)", _res("load_shear_total_J")),
        ("tens_top2", "tensile share of the top-2 necks", _res("tensile_top2_share")),
        ("shear_top2", "shear share of the top-2 necks", _res("shear_top2_share")),
        ("Rg", "final radius of gyration (m)", _final_rg),
        ("E_neck", "final neck elastic energy (J)", _energy("neck_elastic")),
    ],
    "generate": [
        ("Rg", "radius of gyration (m)", _res("radius_of_gyration_m")),
        ("clusters", "number of clusters", _res("n_clusters")),
    ],
}


def observables_of(mode: str) -> list[tuple[str, str]]:
    """(label, description) of the observables compared for a mode."""
    return [(label, text) for label, text, _ in _OBSERVABLES.get(mode, [])]


# --- settings -------------------------------------------------------------------------------------------

def _round(x: float) -> float:
    return float(f"{float(x):.12g}")


@dataclass
class Setting:
    name: str
    knob: str
    dt: float
    dashpot: str
    skin: float
    period: int | None
    cutoff: float | None
    soft_interval: int = 1
    soft_split: float | None = None  # m; None: the deck's (or its default)
    status: str = "pending"         # ok | refused | failed
    reason: str = ""
    runs: list = field(default_factory=list)

    def __post_init__(self):
        # Twelve digits: the --set overrides printed for a setting then reproduce its runs exactly.
        self.dt = _round(self.dt)
        self.skin = _round(self.skin)
        self.cutoff = _round(self.cutoff) if self.cutoff is not None else None
        self.soft_split = _round(self.soft_split) if self.soft_split is not None else None

    def key(self) -> tuple:
        return (self.dt, self.dashpot, self.skin, self.period, self.cutoff, self.soft_interval, self.soft_split)

    def knob_overrides(self, cutoff_key: str | None) -> list[str]:
        out = [f"run.dt={self.dt!r}", f'run.dashpot="{self.dashpot}"', f"run.skin={self.skin!r}",
               f"run.soft_interval={int(self.soft_interval)}"]
        # 0 asks for the skin test, so that the options also undo a fixed period of the user's own deck.
        out.append(f"run.neighbor_update_period={self.period or 0}")
        if cutoff_key is not None and self.cutoff is not None:
            out.append(f"{cutoff_key}={self.cutoff!r}")
        if self.soft_split is not None:
            out.append(f"run.soft_split={self.soft_split!r}")
        return out


class _Ladder:
    """Settings in run order, without duplicates (two knobs can land on the same parameters)."""

    def __init__(self):
        self.items: list[Setting] = []
        self._keys: dict[tuple, Setting] = {}

    def add(self, s: Setting) -> Setting:
        found = self._keys.get(s.key())
        if found is not None:
            return found
        self._keys[s.key()] = s
        self.items.append(s)
        return s


def _knobs(knobs: dict | None) -> dict:
    out = dict(DEFAULT_KNOBS)
    for k, v in (knobs or {}).items():
        if k not in DEFAULT_KNOBS:
            raise DeckError(f"unknown study knob '{k}'", fix="use one of: " + ", ".join(DEFAULT_KNOBS))
        out[k] = v
    if out["knob_dt"] not in ("deck", "reference"):
        raise DeckError(f"knob_dt = {out['knob_dt']!r}", fix='use "deck" or "reference"')
    for d in out["dashpot"]:
        if d not in ("lagged", "predicted"):
            raise DeckError(f"unknown dashpot '{d}' in the study ladder", fix='use "lagged" or "predicted"')
    return out


def _fmt_r(x: float) -> str:
    return f"{x:g}"


# --- running --------------------------------------------------------------------------------------------

def _seed_overrides(mode: str, k: int, seed0: int) -> list[str]:
    if mode == "generate":
        return [f"run.rng_seed={seed0 + k}"]
    return [f"run.perturb={PERTURB!r}", f"run.perturb_seed={k}"]


def _slug(index: int, name: str) -> str:
    return f"s{index:02d}_" + re.sub(r"[^A-Za-z0-9.]+", "-", name).strip("-")


def _n_dumps_override(base_dumps: int, t_tot: float, dt: float) -> list[str]:
    steps = step_count(t_tot, dt)
    return [f"run.n_dumps={max(steps, 1)}"] if 0 < steps < base_dumps else []


def _run_one(base_path: Path, overrides: list[str], outdir: Path, obs) -> dict:
    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.modes import run_deck

    if outdir.exists():
        shutil.rmtree(outdir)
    t0 = time.perf_counter()
    deck = load_deck(base_path, overrides)
    summary = run_deck(deck, outdir, quiet=True)
    wall = time.perf_counter() - t0
    values = {}
    for label, _, get in obs:
        v = get(summary, outdir)
        values[label] = float(v) if v is not None else None
    return {"wall_s": wall, "engine_s": float(summary.get("wall_time_s") or 0.0),
            "energy_balance_error": float(summary.get("energy_balance_error") or 0.0),
            "steps": int(summary.get("steps_done") or 0), "status": summary.get("status"), "values": values}


# --- statistics -----------------------------------------------------------------------------------------

def _mean_std(xs: list[float]) -> tuple[float, float]:
    a = np.asarray(xs, np.float64)
    return float(a.mean()), float(a.std(ddof=1)) if len(a) > 1 else 0.0


def _rel(delta: float, scale: float) -> float:
    if scale == 0.0:
        return 0.0 if delta == 0.0 else math.inf
    return abs(delta) / abs(scale)


def _finite_or_none(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _clean(obj):
    """JSON without NaN/Infinity (strict parsers reject them): non-finite numbers become null."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating,)):
        obj = float(obj)
    return _finite_or_none(obj)


def _pareto(rows: list[dict]) -> set[str]:
    """Names of the settings no other one beats in both wall time and max error."""
    ok = sorted((r for r in rows if r["status"] == "ok"), key=lambda r: (r["wall_s"], r["max_error"]))
    front, best = set(), math.inf
    for r in ok:
        if r["max_error"] < best:
            front.add(r["name"])
            best = r["max_error"]
    return front


# --- the study ------------------------------------------------------------------------------------------

def run_study(deck_path, outdir, *, t_tot: float | None = None, tol: float = 0.05, n_noise: int = 3,
              knobs: dict | None = None, quiet: bool = False, overrides=()) -> dict:
    """Run the study of ``deck_path`` into ``outdir``; returns what study.json holds (plus "table").

    ``overrides``: ``table.key=value`` changes to the deck before anything else (as ``--set``).
    """
    import tomli_w

    from sootdem_cli.deck.derived import stability_report
    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.deck.resolved import resolved_dict

    if n_noise < 2:
        raise DeckError(f"n_noise = {n_noise}: the noise floor needs at least 2 perturbed runs", key="--noise")
    if not tol > 0:
        raise DeckError(f"tol = {tol}: the tolerance must be positive", key="--tol")
    kn = _knobs(knobs)
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)

    def say(text: str) -> None:
        if not quiet:
            print(text, file=sys.stderr, flush=True)

    extra = list(overrides) + ([f"run.t_tot={float(t_tot)!r}"] if t_tot is not None else [])
    deck = load_deck(deck_path, extra)
    mode = deck.mode
    if mode not in _OBSERVABLES or (mode == "generate" and deck.get("generate", "method") == "tunable"):
        raise DeckError(f"mode '{mode}'" + (" (method tunable)" if mode == "generate" else "")
                        + " has no time integration: there is nothing to study", file=deck.path, key="mode")
    obs = _OBSERVABLES[mode]
    r = float(deck.get("material", "r_part"))
    T = float(deck.get("run", "t_tot"))
    rep = stability_report(deck)
    dt_deck = float(deck.get("run", "dt"))
    dt_c = rep["dt_crit_min"]
    # Without springs dt has no critical step: the ladder is then in units of the deck's own dt.
    dt_unit, unit_name = (dt_c, "dt_c") if math.isfinite(dt_c) else (dt_deck, "dt_deck")
    nu_max = rep["nu_max"]

    has_pair = deck.has("vdw") or (deck.has("coating") and deck.get("coating", "model", "pair") == "pair")
    cutoff_key = ("vdw.cutoff" if deck.has("vdw") else "run.r_verlet") if has_pair else None
    if has_pair:
        from sootdem_cli.scene.build import pair_cutoff
        from sootdem_cli.modes.common import deck_tables
        cutoff_deck = pair_cutoff(deck_tables(deck), r)
    else:
        cutoff_deck = None
    skin_deck = float(deck.get("run", "skin") if deck.get("run", "skin") is not None else 0.2 * r)
    period_deck = deck.get("run", "neighbor_update_period") or None
    dashpot_deck = deck.get("run", "dashpot", "lagged")
    soft_deck = int(deck.get("run", "soft_interval", 1) or 1)
    split_deck = deck.get("run", "soft_split")
    # The soft ladder runs at the deck's split gap (or the default one), the split ladder at its own.
    from sootdem_cli.scene.build import SOFT_SPLIT_R
    split_soft = float(split_deck) if split_deck is not None else SOFT_SPLIT_R * r

    dt_ref = REF_DT_FACTOR * min(dt_deck, rep["safe_dt"])
    dashpot_ref = "predicted" if nu_max * dt_ref < 1.0 else "lagged"
    cutoff_ref = max(cutoff_deck, REF_CUTOFF_R * r) if has_pair else None

    # The study's own deck: the user's, resolved, at the reference setting, summaries only.
    base = resolved_dict(deck)
    run_t = base["run"]
    run_t.pop("neighbor_update_period", None)
    run_t.update(dt=dt_ref, dashpot=dashpot_ref, skin=skin_deck, dt_check="warn", soft_interval=1,
                 n_dumps=min(int(run_t.get("n_dumps", 100)), STUDY_DUMPS))
    out_t = base.setdefault("output", {})
    out_t.update(vtu=False, h5=False)
    out_t.pop("checkpoint_every", None)
    if cutoff_key == "vdw.cutoff":
        base["vdw"]["cutoff"] = cutoff_ref
    elif cutoff_key == "run.r_verlet":
        run_t["r_verlet"] = cutoff_ref
    base_path = outdir / "study_deck.toml"
    base_path.write_text(f"# sootdem study: the reference setting of {deck.path}\n" + tomli_w.dumps(base),
                         encoding="utf-8")
    base_dumps = int(run_t["n_dumps"])
    seed0 = int(deck.get("run", "rng_seed", 0) or 0)

    # --- the ladder ---
    lad = _Ladder()
    ref = lad.add(Setting("reference", "reference", dt_ref, dashpot_ref, skin_deck, None, cutoff_ref))
    knob_base = None
    if kn["knob_dt"] == "deck" and dt_deck > dt_ref:
        # The deck's own dt and dashpot, with the reference list and cutoff: the baseline of the knob ladders.
        knob_base = Setting("dt deck", "dt", dt_deck, dashpot_deck, skin_deck, None, cutoff_ref)
    if kn["deck"]:
        lad.add(Setting("deck (as given)", "deck", dt_deck, dashpot_deck, skin_deck,
                        int(period_deck) if period_deck else None, cutoff_deck, soft_deck,
                        float(split_deck) if split_deck is not None else None))
    for dash in kn["dashpot"]:
        if dash != dashpot_ref:
            lad.add(Setting(f"dt ref {dash}", "dashpot", dt_ref, dash, skin_deck, None, cutoff_ref))
    if knob_base is not None:
        knob_base = lad.add(knob_base)
    for frac in kn["dt"]:
        dt = float(frac) * dt_unit
        if dt <= dt_ref:
            continue
        for dash in kn["dashpot"]:
            lad.add(Setting(f"dt {frac:g} {unit_name} {dash}", "dt", dt, dash, skin_deck, None, cutoff_ref))

    def knob_ladders(dt: float, dash: str) -> list[Setting]:
        out = []
        for s_r in kn["skin"]:
            out.append(Setting(f"skin {_fmt_r(s_r)} r", "skin", dt, dash, float(s_r) * r, None, cutoff_ref))
        for per in kn["period"]:
            out.append(Setting(f"period {int(per)}", "period", dt, dash, skin_deck, int(per), cutoff_ref))
        if has_pair:
            for c_r in kn["cutoff"]:
                if float(c_r) * r < cutoff_ref:
                    out.append(Setting(f"cutoff {_fmt_r(c_r)} r", "cutoff", dt, dash, skin_deck, None,
                                       float(c_r) * r))
            for k in kn["soft"]:
                if int(k) > 1:
                    out.append(Setting(f"soft every {int(k)}", "soft", dt, dash, skin_deck, None, cutoff_ref,
                                       int(k), split_soft))
            for k in kn["soft"]:
                for g_r in kn["split"]:
                    if int(k) > 1:
                        out.append(Setting(f"soft every {int(k)}, split {_fmt_r(g_r)} r", "split", dt, dash,
                                           skin_deck, None, cutoff_ref, int(k), float(g_r) * r))
        return out

    notes = []
    if not has_pair and kn["cutoff"]:
        notes.append("no van der Waals or pair coating force: the cutoff ladder does not apply")
    if not has_pair and kn["soft"]:
        notes.append("no van der Waals or pair coating force: the soft-interval ladder does not apply")

    say(f"study of {deck.path} ({mode}, t_tot = {T:.3g} s): reference dt = {dt_ref:.3g} s "
        f"({dt_ref / dt_unit:.3g} {unit_name}), dashpot {dashpot_ref}"
        + (f", cutoff {cutoff_ref / r:.3g} r" if has_pair else "") + f"; {n_noise} perturbed starts per setting")

    # Compile (or load from the cache) before anything is timed.
    warm = outdir / "runs" / "warmup"
    try:
        steps_w = max(2, min(50, step_count(T, dt_ref)))
        _run_one(base_path, [f"run.t_tot={steps_w * dt_ref!r}", "run.n_dumps=1"], warm, obs)
    finally:
        shutil.rmtree(warm, ignore_errors=True)

    def execute(s: Setting, index: int) -> None:
        ov = s.knob_overrides(cutoff_key) + _n_dumps_override(base_dumps, T, s.dt)
        for k in range(1, n_noise + 1):
            try:
                s.runs.append(_run_one(base_path, ov + _seed_overrides(mode, k, seed0),
                                       outdir / "runs" / _slug(index, s.name) / f"seed{k}", obs))
            except (RunError, DeckError) as exc:
                text = str(exc).splitlines()[0]
                if isinstance(exc, DeckError):
                    # Refused before any step: a bad value, or the run's own time-step check on its scene
                    # (scene/checks.py, each primary's necks and contacts), the one every run passes.
                    why = text[text.index("run.dt ="):] if "run.dt =" in text else exc.detail + (
                        f" ({exc.fix})" if exc.fix else "")
                    s.status, s.reason = "refused", why
                    say(f"  [{index:2d}] {s.name:<28} refused: {_short(why)}")
                    return
                s.status, s.reason = "failed", text.split(". ")[0]
                say(f"  [{index:2d}] {s.name:<28} failed: {_short(s.reason)}")
                return
        s.status = "ok"
        walls = [run["wall_s"] for run in s.runs]
        say(f"  [{index:2d}] {s.name:<28} {np.mean(walls):8.2f} s")

    for i, s in enumerate(lad.items):
        execute(s, i)
    if ref.status != "ok":
        raise RunError(f"the reference setting did not run: {ref.reason}")
    knob_dt, knob_dashpot = dt_ref, dashpot_ref
    if knob_base is not None:
        if knob_base.status == "ok":
            knob_dt, knob_dashpot = knob_base.dt, knob_base.dashpot
        else:
            notes.append(f"the deck's dt and dashpot ({knob_base.status}) cannot carry the knob ladders: "
                         "they ran at the reference dt")
    start = len(lad.items)
    for s in knob_ladders(knob_dt, knob_dashpot):
        lad.add(s)
    for i in range(start, len(lad.items)):
        execute(lad.items[i], i)

    # Reference statistics: the noise floor.
    dropped = [label for label, _, _ in obs if any(run["values"][label] is None for run in ref.runs)]
    labels = [label for label, _, _ in obs if label not in dropped]
    noise = {}
    for label in labels:
        m, sd = _mean_std([run["values"][label] for run in ref.runs])
        spread = _rel(sd, m)
        noise[label] = {"mean": m, "std": sd, "spread": spread,
                        "threshold": max(NOISE_FACTOR * spread, NOISE_FLOOR)}
    ref_wall = float(np.mean([run["wall_s"] for run in ref.runs]))

    def evaluate(s: Setting) -> dict:
        row: dict[str, Any] = {"name": s.name, "knob": s.knob, "dt": s.dt, "dt_fraction": s.dt / dt_unit,
                               "dashpot": s.dashpot, "skin": s.skin, "skin_r": s.skin / r,
                               "neighbor_update_period": s.period, "cutoff": s.cutoff,
                               "cutoff_r": s.cutoff / r if s.cutoff is not None else None,
                               "soft_interval": s.soft_interval, "soft_split": s.soft_split,
                               "soft_split_r": s.soft_split / r if s.soft_split is not None else None,
                               "overrides": s.knob_overrides(cutoff_key), "status": s.status,
                               "reason": s.reason, "n_runs": len(s.runs), "runs": s.runs}
        if s.status != "ok":
            return row
        walls = [run["wall_s"] for run in s.runs]
        row["wall_s"] = float(np.mean(walls))
        row["wall_std_s"] = float(np.std(walls, ddof=1)) if len(walls) > 1 else 0.0
        row["engine_s"] = float(np.mean([run["engine_s"] for run in s.runs]))
        row["speedup"] = ref_wall / row["wall_s"] if s is not ref else 1.0
        row["energy_balance_error"] = float(max(abs(run["energy_balance_error"]) for run in s.runs))
        errors, means = {}, {}
        for label in labels:
            vals = [run["values"][label] for run in s.runs]
            if any(v is None or not math.isfinite(v) for v in vals):
                errors[label], means[label] = math.inf, None
                continue
            m, _ = _mean_std(vals)
            means[label] = m
            errors[label] = 0.0 if s is ref else _rel(m - noise[label]["mean"], noise[label]["mean"])
        row["means"], row["errors"] = means, errors
        row["max_error"] = max(errors.values(), default=0.0)
        row["noise_ratio"] = max((errors[k] / noise[k]["threshold"] for k in labels), default=0.0)
        row["accurate"] = all(errors[k] <= noise[k]["threshold"] for k in labels)
        row["within_tol"] = (all(errors[k] <= max(tol, noise[k]["threshold"]) for k in labels)
                             and row["energy_balance_error"] <= tol)
        return row

    rows = [evaluate(s) for s in lad.items]

    if kn["combined"]:
        combos = _combined(rows, lad, ref, cutoff_ref, skin_deck)
        start = len(lad.items)
        for j, s in enumerate(combos):
            execute(s, start + j)
            rows.append(evaluate(s))

    front = _pareto(rows)
    for row in rows:
        row["pareto"] = row["name"] in front
    ok_rows = [row for row in rows if row["status"] == "ok" and row["within_tol"]]
    best = min(ok_rows, key=lambda row: row["wall_s"]) if ok_rows else None
    suggestion = None
    if best is not None:
        suggestion = {"name": best["name"], "overrides": best["overrides"], "wall_s": best["wall_s"],
                      "speedup": best["speedup"], "max_error": best["max_error"],
                      "energy_balance_error": best["energy_balance_error"], "accurate": best["accurate"],
                      "notes": []}
        if best["dt"] > rep["max_fraction"] * dt_c:
            suggestion["notes"].append(f"dt is above {rep['max_fraction']:g} dt_c: `sootdem check` will warn "
                                       f"(run.dt_check = \"error\" would refuse it)")
        suggestion["notes"].append(f"measured over t_tot = {T:.3g} s; errors grow with time in chaotic scenes")
    for row in rows:
        row["suggested"] = best is not None and row["name"] == best["name"]

    result = {
        "deck": str(deck.path), "mode": mode, "t_tot": T, "tol": tol, "n_noise": n_noise,
        "perturb_m": PERTURB if mode != "generate" else None,
        "noise_by": "rng_seed" if mode == "generate" else "run.perturb",
        "stability": {"dt_crit": dt_c, "stiffest": rep["stiffest"], "nu_max": nu_max,
                      "strongest_damper": rep["strongest_damper"], "safe_dt": rep["safe_dt"],
                      "dt_unit": unit_name, "dt_unit_s": dt_unit},
        "reference": {"dt": dt_ref, "dt_fraction": dt_ref / dt_unit, "dashpot": dashpot_ref, "skin": skin_deck,
                      "neighbor_update_period": None, "cutoff": cutoff_ref, "wall_s": ref_wall},
        "deck_setting": {"dt": dt_deck, "dashpot": dashpot_deck, "skin": skin_deck,
                         "neighbor_update_period": period_deck, "cutoff": cutoff_deck},
        "cutoff_key": cutoff_key, "knobs": {k: list(v) if isinstance(v, tuple) else v for k, v in kn.items()},
        "observables": [{"label": label, "description": text} for label, text, _ in obs if label in labels],
        "dropped_observables": dropped, "noise": noise, "settings": rows, "suggestion": suggestion,
        "notes": notes,
    }
    table = format_table(result)
    result["table"] = table
    (outdir / "study.txt").write_text(table + "\n", encoding="utf-8")
    (outdir / "study.json").write_text(json.dumps(_clean(result), indent=1), encoding="utf-8")
    _write_csv(outdir / "study.csv", result)
    _plot(outdir / "study.png", result)
    return result


def _combined(rows: list[dict], lad: _Ladder, ref: Setting, cutoff_ref, skin_ref) -> list[Setting]:
    """Cheapest value of each knob within tol, put together: dt (with its dashpot), neighbour list, cutoff,
    soft interval.

    Within tol rather than within the noise: at short t_tot the noise floor can be far below any change of
    dt, and the combination is what the suggestion is chosen from.
    """
    def fastest(knobs: tuple[str, ...]):
        cands = [r for r in rows if r["knob"] in knobs and r["status"] == "ok" and r["within_tol"]]
        return min(cands, key=lambda r: r["wall_s"]) if cands else None

    dt_row = fastest(("dt", "dashpot"))
    parts = {"dt": dt_row} if dt_row is not None and dt_row["dt"] > ref.dt else {}
    for part, knobs in (("list", ("skin", "period")), ("cutoff", ("cutoff",)), ("soft", ("soft", "split"))):
        row = fastest(knobs)
        if row is not None:
            parts[part] = row

    def build(use: tuple[str, ...]) -> Setting:
        dt, dash = (parts["dt"]["dt"], parts["dt"]["dashpot"]) if "dt" in use else (ref.dt, ref.dashpot)
        if "dt" not in use:
            # The knob ladders ran at their own dt: keep it, so that only the knobs combine.
            src = parts[use[0]]
            dt, dash = src["dt"], src["dashpot"]
        skin, period = ((parts["list"]["skin"], parts["list"]["neighbor_update_period"]) if "list" in use
                        else (skin_ref, None))
        cutoff = parts["cutoff"]["cutoff"] if "cutoff" in use else cutoff_ref
        soft = parts["soft"]["soft_interval"] if "soft" in use else 1
        split = parts["soft"]["soft_split"] if "soft" in use else None
        name = "combined: " + " + ".join(parts[u]["name"] for u in use)
        return Setting(name, "combined", dt, dash, skin, period, cutoff, soft, split)

    out = []
    others = [u for u in ("list", "cutoff", "soft") if u in parts]
    wanted: list[tuple[str, ...]] = []
    if "dt" in parts:
        wanted += [("dt", u) for u in others]
        if len(others) >= 2:
            wanted.append(("dt", *others))
    elif len(others) >= 2:
        wanted.append(tuple(others))
    for use in wanted:
        s = build(use)
        if s.key() not in lad._keys:
            out.append(lad.add(s))
    return out


# --- output ---------------------------------------------------------------------------------------------

def _e(x) -> str:
    if x is None:
        return "-"
    if x == 0:
        return "0"
    if not math.isfinite(x):
        return "inf"
    return f"{x:.1e}"


def _short(text: str, n: int = 90) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def _nlist(row: dict) -> str:
    if row["neighbor_update_period"] is not None:
        return f"every {row['neighbor_update_period']}"
    return f"skin {row['skin_r']:.3g}r"


def _split(row: dict) -> str:
    """The split gap of a row, in r_part ("-": no multiple time stepping; "deck": the deck's own)."""
    if row.get("soft_interval", 1) <= 1:
        return "-"
    return f"{row['soft_split_r']:.3g}" if row.get("soft_split_r") is not None else "deck"


def format_table(result: dict) -> str:
    """The study as a plain-text table (what `sootdem study` prints and writes to study.txt)."""
    labels = [o["label"] for o in result["observables"]]
    unit = result["stability"]["dt_unit"]
    w = max([len(r["name"]) for r in result["settings"]] + [18])
    head = (f"{'setting':<{w}} {'dt/' + unit:>9} {'dashpot':<9} {'nlist':<11} {'rc/r':>5} {'soft':>4} {'gap/r':>5} "
            f"{'wall s':>8} "
            f"{'speed-up':>8} {'max err':>8} " + " ".join(f"{lab:>9}" for lab in labels)
            + f" {'E-bal':>8}  verdict")
    lines = [f"sootdem study: {result['deck']} ({result['mode']}, t_tot = {result['t_tot']:.3g} s, "
             f"{result['n_noise']} perturbed starts per setting, tol = {result['tol']:g})",
             f"critical step dt_c = {result['stability']['dt_crit']:.3g} s ({result['stability']['stiffest']}), "
             f"safe dt = {result['stability']['safe_dt']:.3g} s", "", head, "-" * len(head)]
    noise = result["noise"]
    lines.append(f"{'noise (2 spread)':<{w}} {'':>9} {'':<9} {'':<11} {'':>5} {'':>4} {'':>5} {'':>8} {'':>8} {'':>8} "
                 + " ".join(f"{_e(noise[lab]['threshold']):>9}" for lab in labels))
    for row in result["settings"]:
        rc = f"{row['cutoff_r']:.3g}" if row["cutoff_r"] is not None else "-"
        lead = (f"{row['name']:<{w}} {row['dt_fraction']:>9.3g} {row['dashpot']:<9} {_nlist(row):<11} "
                f"{rc:>5} {row.get('soft_interval', 1):>4} {_split(row):>5}")
        if row["status"] != "ok":
            lines.append(f"{lead} {'':>8} {'':>8} {'':>8} " + " ".join(f"{'':>9}" for _ in labels)
                         + f" {'':>8}  {row['status']}: {_short(row['reason'])}")
            continue
        errs = []
        for lab in labels:
            e = row["errors"][lab]
            mark = "!" if e > noise[lab]["threshold"] else " "
            errs.append(f"{_e(e) + mark:>9}")
        if row["knob"] == "reference":
            verdict = "reference"
        elif row["accurate"]:
            verdict = "accurate"
        elif row["within_tol"]:
            verdict = "within tol"
        else:
            verdict = "inaccurate" if row["energy_balance_error"] <= result["tol"] else "energy ledger off"
        if row["pareto"]:
            verdict += ", Pareto"
        if row["suggested"]:
            verdict += "  <- suggested"
        lines.append(f"{lead} {row['wall_s']:>8.2f} {row['speedup']:>8.2f} {_e(row['max_error']):>8} "
                     + " ".join(errs) + f" {_e(row['energy_balance_error']):>8}  {verdict}")
    lines.append("")
    lines.append("errors: |mean - mean_ref| / |mean_ref| over the perturbed starts; '!' beyond the noise "
                 "(2 x the reference spread); E-bal: largest |energy_balance_error| of the runs")
    sug = result["suggestion"]
    if sug is None:
        lines.append(f"no setting is within tol = {result['tol']:g} (not even the reference's energy ledger)")
    else:
        lines.append(f"cheapest setting within tol = {result['tol']:g}: {sug['name']} "
                     f"(x{sug['speedup']:.2f}, max error {_e(sug['max_error'])})")
        lines.append("  " + " ".join(f"--set {o}" for o in sug["overrides"]))
        for note in sug["notes"]:
            lines.append(f"  note: {note}")
    for note in result.get("notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


def _write_csv(path: Path, result: dict) -> None:
    labels = [o["label"] for o in result["observables"]]
    cols = ["setting", "knob", "status", "reason", "dt_s", "dt_fraction", "dashpot", "skin_m",
            "neighbor_update_period", "cutoff_m", "soft_interval", "soft_split_m", "n_runs", "wall_s", "wall_std_s", "engine_s", "speedup",
            "max_error", "accurate", "within_tol", "pareto", "suggested", "energy_balance_error"]
    cols += [f"{k}_{lab}" for lab in labels for k in ("mean", "error", "noise")]
    cols.append("overrides")
    with open(path, "w", newline="", encoding="utf-8") as fh:
        wr = csv.writer(fh)
        wr.writerow(cols)
        for row in result["settings"]:
            ok = row["status"] == "ok"
            line = [row["name"], row["knob"], row["status"], row["reason"], row["dt"], row["dt_fraction"],
                    row["dashpot"], row["skin"], row["neighbor_update_period"] or "", row["cutoff"] or "",
                    row.get("soft_interval", 1), row.get("soft_split"), row["n_runs"]]
            line += [row[k] if ok else "" for k in ("wall_s", "wall_std_s", "engine_s", "speedup", "max_error",
                                                     "accurate", "within_tol")]
            line += [row.get("pareto", False), row.get("suggested", False),
                     row["energy_balance_error"] if ok else ""]
            for lab in labels:
                line += [row["means"].get(lab) if ok else "", row["errors"].get(lab) if ok else "",
                         result["noise"][lab]["threshold"]]
            line.append(" ".join(row["overrides"]))
            wr.writerow(["" if v is None else v for v in line])


def _plot(path: Path, result: dict) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = [r for r in result["settings"] if r["status"] == "ok"]
    positive = [r["max_error"] for r in rows if 0 < r["max_error"] < math.inf]
    thresholds = [n["threshold"] for n in result["noise"].values()]
    low = min(positive + [t for t in thresholds if t > NOISE_FLOOR] + [result["tol"]]) / 10.0
    # Zero error (the reference) cannot sit on a log axis: it is drawn at the floor and labelled.
    ys = {r["name"]: (r["max_error"] if r["max_error"] > 0 else low) for r in rows}
    top = max([y for y in ys.values() if math.isfinite(y)] + [result["tol"]]) * 10.0
    ys = {k: (v if math.isfinite(v) else top) for k, v in ys.items()}

    fig = Figure(figsize=(8.5, 5.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    markers = {"reference": ("k", "s"), "deck": ("tab:purple", "D"), "dt": ("tab:blue", "o"),
               "dashpot": ("tab:cyan", "o"), "skin": ("tab:green", "^"), "period": ("tab:orange", "v"),
               "cutoff": ("tab:red", "<"), "soft": ("tab:pink", ">"), "split": ("tab:olive", "v"),
               "combined": ("tab:brown", "P")}
    for knob, (color, marker) in markers.items():
        sel = [r for r in rows if r["knob"] == knob]
        if sel:
            ax.scatter([r["wall_s"] for r in sel], [ys[r["name"]] for r in sel], c=color, marker=marker, s=40,
                       label=knob, zorder=3)
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["wall_s"])
    if front:
        ax.step([r["wall_s"] for r in front], [ys[r["name"]] for r in front], where="post", color="0.3", lw=1.2,
                zorder=2, label="Pareto front")
        ax.scatter([r["wall_s"] for r in front], [ys[r["name"]] for r in front], s=160, facecolors="none",
                   edgecolors="0.2", zorder=4)
    # Only the front is named: the other points are told apart by their knob's marker, names would pile up.
    for r in front:
        ax.annotate(r["name"], (r["wall_s"], ys[r["name"]]), textcoords="offset points", xytext=(5, 4),
                    fontsize=6.5, color="0.2")
    sug = next((r for r in rows if r["suggested"]), None)
    if sug is not None:
        ax.scatter([sug["wall_s"]], [ys[sug["name"]]], marker="*", s=320, c="gold", edgecolors="k", zorder=5,
                   label="suggested")
    ax.axhline(result["tol"], color="tab:red", ls="--", lw=1, label=f"tol = {result['tol']:g}")
    if thresholds:
        ax.axhline(max(thresholds), color="0.5", ls=":", lw=1, label="noise floor (largest 2 x spread)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(low / 2.0, top * 2.0)
    ax.set_xlabel("wall time per run [s]")
    ax.set_ylabel("largest relative error of the observables")
    skipped = sum(r["status"] != "ok" for r in result["settings"])
    ax.set_title(f"sootdem study: {Path(result['deck']).name} ({result['mode']}, t_tot = {result['t_tot']:.3g} s)"
                 f"\nreference at the bottom edge (error 0); {skipped} settings refused or failed (not drawn)",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path)
