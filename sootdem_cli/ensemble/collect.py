"""Collecting a sweep: one table of every run, and the statistics the papers report.

* ``collected.csv`` / ``collected.h5``: one row per run: run_id, status (ok | failed | pending), the varied
  parameters (columns named ``table.key``), the error of a failed run, and the run's summary flattened
  (nested keys joined with "."; a list becomes ``name`` as JSON text, ``name.count`` and, for numbers,
  ``name.mean``).
* afm runs: for each feature of the AFM paper the log-normal fit (scipy, location fixed at 0) per group of
  runs, a group being one combination of the varied parameters other than the seed and the aggregate.
  Every intermediate dF, dx and dE of every run in the group is one sample. Written as
  ``afm_statistics.csv`` and ``afm_tables.md`` (the layout of the paper's Tables 1-3, in nN, um and fJ, with
  the paper's own rows beside them, and the peaks per curve; ensemble/afm_paper.py) and
  ``plots/afm_<feature>.png`` (histograms with the fitted densities over the experiment's) and
  ``plots/afm_example_curves.png`` (example force curves with their detected peaks).
* restructure runs: final coordination number, convexity (3-D and mean 2-D) and radius of gyration
  against neck.frac_necks, mean and sample standard deviation over the runs of each point (seeds,
  aggregates), as ``restructure_statistics.csv`` and ``plots/restructure_vs_frac_necks.png``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sootdem_cli.ensemble.executors import read_summary, summary_finished
from sootdem_cli.ensemble.sweep import AGGREGATE_KEY, SEED_KEY, read_manifest, run_dir, short_value

__all__ = ["collect", "Collection", "lognormal_fit", "AFM_FEATURES", "AFM_TABLES", "feature_unit"]

AFM_FEATURES = ("F_max", "dF", "dF_final", "dx_initial", "dx", "dx_final", "E_total", "dE_initial", "dE",
                "dE_final")
AFM_TABLES = (
    ("Table 1: forces (nN), mode / sigma", ("F_max", "dF", "dF_final")),
    ("Table 2: displacements (um), mode / sigma", ("dx_initial", "dx", "dx_final")),
    ("Table 3: energies (fJ), mode / sigma", ("E_total", "dE_initial", "dE", "dE_final")),
)
FRAC_KEY = "neck.frac_necks"
MORPHOLOGY = ("coordination_number", "convexity_3d", "convexity_2d_mean", "radius_of_gyration")
_OWN_COLUMNS = ("run_id", "status", "error")


def feature_unit(feature: str) -> tuple[str, float]:
    """The paper's unit of a feature and the factor from SI to it."""
    if feature.startswith(("F", "dF")):
        return "nN", 1e9
    if feature.startswith(("dx",)):
        return "um", 1e6
    return "fJ", 1e15


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def lognormal_fit(samples) -> dict:
    """Maximum-likelihood log-normal fit with the location fixed at 0 (scipy.stats.lognorm.fit).

    Returns n, sigma (the shape), median (= scale = exp(mu)) and mode = exp(mu - sigma^2), the peak of
    the density, which is what the paper's tables give. Fewer than two samples give NaN.
    """
    from scipy.stats import lognorm

    x = np.asarray(samples, dtype=np.float64)
    n = int(x.size)
    if n < 2:
        return {"n": n, "sigma": math.nan, "median": math.nan, "mode": math.nan}
    sigma, _loc, scale = lognorm.fit(x, floc=0)
    return {"n": n, "sigma": float(sigma), "median": float(scale), "mode": float(scale * math.exp(-sigma ** 2))}


@dataclass
class Collection:
    folder: Path
    manifest: dict
    rows: list[dict]
    columns: list[str]
    files: list[Path] = field(default_factory=list)
    afm: list[dict] | None = None
    restructure: list[dict] | None = None
    studies: dict = field(default_factory=dict)   # the bundled studies' tables (ensemble/studies.py), by name
    text: str = ""
    notes: list[str] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(1 for r in self.rows if r["status"] == status)

    def to_json(self) -> dict:
        def clean(obj):
            if isinstance(obj, float) and not math.isfinite(obj):
                return None
            if isinstance(obj, dict):
                return {k: clean(v) for k, v in obj.items()}
            if isinstance(obj, list):
                return [clean(v) for v in obj]
            return obj

        return clean({
            "folder": str(self.folder), "mode": self.manifest.get("mode"), "runs": len(self.rows),
            "ok": self.count("ok"), "failed": self.count("failed"), "pending": self.count("pending"),
            "failed_runs": [{"id": r["run_id"], "error": r.get("error")} for r in self.rows
                            if r["status"] == "failed"],
            "files": [str(p) for p in self.files], "afm_statistics": self.afm,
            "restructure_statistics": self.restructure, "study_statistics": self.studies,
            "notes": self.notes,
        })


# --- reading the runs -----------------------------------------------------------------------------------

def _first_line(path: Path) -> str | None:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    if not text.strip():
        return "failed (empty error.txt)"
    line = text.strip().splitlines()[0]
    return line if len(line) <= 400 else line[:397] + "..."


def _flatten(prefix: str, obj: dict, out: dict) -> None:
    for key, value in obj.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            _flatten(name + ".", value, out)
        elif isinstance(value, (list, tuple)):
            out[name] = json.dumps(list(value), default=str)
            out[name + ".count"] = len(value)
            if value and all(_number(v) for v in value):
                out[name + ".mean"] = float(np.mean(value))
        elif value is None or isinstance(value, (bool, int, float, str)):
            out[name] = value
        else:
            out[name] = str(value)


def _summary_columns(summary: dict) -> dict:
    out: dict[str, Any] = {}
    for key, value in summary.items():
        if key in ("outputs", "units") or (key == "deck" and isinstance(value, dict)):
            continue  # file names, units and the deck itself are in the run folder; as columns they are noise
        name = f"summary.{key}" if key in _OWN_COLUMNS else key
        if isinstance(value, dict):
            _flatten(name + ".", value, out)
        else:
            _flatten("", {name: value}, out)
    return out


@dataclass
class _RunData:
    id: str
    values: dict
    status: str
    summary: dict | None
    error: str | None
    outdir: Path


def _read_runs(folder: Path, manifest: dict) -> list[_RunData]:
    runs = []
    for entry in manifest["runs"]:
        outdir = run_dir(folder, entry["id"])
        summary = read_summary(outdir)
        error = None
        if summary_finished(summary):
            status = "ok"
        elif (outdir / "error.txt").exists():
            status, error = "failed", _first_line(outdir / "error.txt")
        elif summary is not None and summary.get("status") == "failed":
            status, error = "failed", summary.get("message") or "failed"
        else:
            status = "pending"  # never started, still running, or interrupted (a rerun finishes it)
        runs.append(_RunData(entry["id"], dict(entry["values"]), status, summary, error, outdir))
    return runs


# --- the table ------------------------------------------------------------------------------------------

def _table(runs: list[_RunData], keys: list[str]) -> tuple[list[dict], list[str]]:
    rows, columns = [], ["run_id", "status", *keys, "error"]
    seen = set(columns)
    for run in runs:
        row: dict[str, Any] = {"run_id": run.id, "status": run.status, "error": run.error}
        row.update({k: run.values.get(k) for k in keys})
        if run.summary is not None:
            for name, value in _summary_columns(run.summary).items():
                row[name] = value
                if name not in seen:
                    seen.add(name)
                    columns.append(name)
        rows.append(row)
    return rows, columns


def _column_array(values: list) -> np.ndarray:
    present = [v for v in values if v is not None]
    complete = len(present) == len(values)
    if present and complete and all(isinstance(v, bool) for v in present):
        return np.array(values, dtype=bool)
    if present and all(_number(v) or isinstance(v, bool) for v in present):
        if complete and all(isinstance(v, int) for v in present):
            return np.array(values, dtype=np.int64)
        return np.array([math.nan if v is None else float(v) for v in values], dtype=np.float64)
    return np.array(["" if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values],
                    dtype=object)


def _csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return str(value)


def _write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    from sootdem_cli.io.atomic import atomic_write_text

    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_csv_cell(row.get(c)) for c in columns])
    atomic_write_text(path, buf.getvalue())


def _write_h5(path: Path, rows: list[dict], columns: list[str], manifest: dict) -> None:
    import h5py

    from sootdem_cli.io.atomic import atomic_path

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as fh:
        fh.attrs["columns"] = json.dumps(columns)
        fh.attrs["manifest"] = json.dumps(manifest)
        for name in columns:
            data = _column_array([row.get(name) for row in rows])
            # "/" would make h5py create nested groups; the original name is kept as an attribute.
            key = name.replace("/", "|")
            if data.dtype == object:
                ds = fh.create_dataset(key, data=data.astype(str).tolist(), dtype=h5py.string_dtype("utf-8"))
            else:
                ds = fh.create_dataset(key, data=data)
            ds.attrs["column"] = name


# --- groups ---------------------------------------------------------------------------------------------

def _group_label(keys: list[str], values: tuple) -> str:
    return ", ".join(f"{k}={short_value(v)}" for k, v in zip(keys, values)) or "all runs"


def _groups(runs: list[_RunData], keys: list[str]) -> dict[str, tuple[tuple, list[_RunData]]]:
    out: dict[str, tuple[tuple, list[_RunData]]] = {}
    for run in runs:
        values = tuple(run.values.get(k) for k in keys)
        ident = json.dumps(values, default=str)
        out.setdefault(ident, (values, []))[1].append(run)
    return out


# --- afm ------------------------------------------------------------------------------------------------

def _afm_samples(runs: list[_RunData], feature: str) -> tuple[np.ndarray, int]:
    """Every positive finite value of a feature over the runs (lists pooled) and how many were dropped."""
    values, dropped = [], 0
    for run in runs:
        afm = ((run.summary or {}).get("results") or {}).get("afm") or {}
        raw = afm.get(feature)
        items = raw if isinstance(raw, (list, tuple)) else ([] if raw is None else [raw])
        for v in items:
            if _number(v) and math.isfinite(v) and v > 0:
                values.append(float(v))
            else:
                dropped += 1
    return np.asarray(values, dtype=np.float64), dropped


def _afm_statistics(runs: list[_RunData], keys: list[str], folder: Path, plots: bool,
                    files: list[Path], notes: list[str]) -> tuple[list[dict], str]:
    from sootdem_cli.ensemble import afm_paper

    ok = [r for r in runs if r.status == "ok"]
    groups = _groups(ok, keys)
    rows: list[dict] = []
    peak_rows: dict[str, dict] = {}
    samples: dict[str, list[tuple[str, np.ndarray, dict]]] = {f: [] for f in AFM_FEATURES}
    for values, members in groups.values():
        label = _group_label(keys, values)
        for feature in AFM_FEATURES:
            unit, factor = feature_unit(feature)
            x, dropped = _afm_samples(members, feature)
            fit = lognormal_fit(x)
            row = {"group": label, **dict(zip(keys, values)), "feature": feature, "unit": unit,
                   "n": fit["n"], "n_runs": len(members), "n_dropped": dropped,
                   "mode": fit["mode"] * factor, "sigma": fit["sigma"], "median": fit["median"] * factor,
                   "mode_si": fit["mode"], "median_si": fit["median"],
                   **_sample_range(x * factor), **afm_paper.paper_columns(feature, fit["mode"] * factor)}
            rows.append(row)
            samples[feature].append((label, x * factor, row))
            if dropped:
                notes.append(f"{label}: {feature}: {dropped} missing or non-positive values left out of the fit")
        peaks = afm_paper.peak_count_row(afm_paper.peak_counts([r.summary for r in members]))
        peak_rows[label] = peaks
        rows.append({"group": label, **dict(zip(keys, values)), "feature": "n_peaks", "unit": "per curve",
                     "n": peaks["n"], "n_runs": len(members), "n_dropped": 0, "mode": peaks["mode"],
                     "median": peaks["median"], "mean": peaks["mean"], "min": peaks["min"], "max": peaks["max"],
                     "share_in_paper_range": peaks["share_in_paper_range"], "histogram": peaks["histogram"],
                     "paper_bare_range": "%d-%d" % afm_paper.PAPER_PEAKS["bare"],
                     "paper_thinly_range": "%d-%d" % afm_paper.PAPER_PEAKS["thinly coated"]})

    fits_by_group = []
    for values, members in groups.values():
        label = _group_label(keys, values)
        fits_by_group.append((label, len(members), {r["feature"]: r for r in rows if r["group"] == label}))
    text = afm_paper.comparison_text(AFM_TABLES, fits_by_group, peak_rows)

    from sootdem_cli.io.atomic import atomic_write_text

    cols = ["group", *keys, "feature", "unit", "n", "n_runs", "n_dropped", "mode", "sigma", "median",
            "mode_si", "median_si", "mean", "min", "max", "paper_bare_mode", "paper_bare_sigma",
            "paper_thinly_mode", "paper_thinly_sigma", "mode_over_paper_bare", "share_in_paper_range",
            "histogram", "paper_bare_range", "paper_thinly_range"]
    _write_csv(folder / "afm_statistics.csv", rows, cols)
    atomic_write_text(folder / "afm_tables.md", text)
    files += [folder / "afm_statistics.csv", folder / "afm_tables.md"]
    if plots:
        for feature in AFM_FEATURES:
            if not any(x.size for _label, x, _row in samples[feature]):
                notes.append(f"{feature}: no values, no histogram")
                continue
            path = folder / "plots" / f"afm_{feature}.png"
            _plot_histograms(path, feature, samples[feature])
            files.append(path)
        examples = afm_paper.example_runs({_group_label(keys, v): m for v, m in groups.values()})
        path = folder / "plots" / "afm_example_curves.png"
        if afm_paper.plot_example_curves(path, examples):
            files.append(path)
    return rows, text


def _sample_range(x: np.ndarray) -> dict:
    if not x.size:
        return {"mean": math.nan, "min": math.nan, "max": math.nan}
    return {"mean": float(x.mean()), "min": float(x.min()), "max": float(x.max())}


def _plot_histograms(path: Path, feature: str, groups: list[tuple[str, np.ndarray, dict]]) -> None:
    from matplotlib.figure import Figure
    from scipy.stats import lognorm

    from sootdem_cli.io.atomic import atomic_path

    unit, _factor = feature_unit(feature)
    fig = Figure(figsize=(6.0, 4.2), layout="constrained")
    ax = fig.subplots()
    pooled = np.concatenate([x for _l, x, _r in groups if x.size])
    edges = np.histogram_bin_edges(pooled, bins="auto")
    if edges.size > 41:
        edges = np.linspace(pooled.min(), pooled.max(), 41)
    from sootdem_cli.ensemble.afm_paper import PAPER_FITS, paper_density

    paper_modes = [m for m, _s in PAPER_FITS.get(feature, {}).values()]
    # Wide enough for the paper's densities too, whose modes may lie far from sootdem's samples.
    top = max([edges[-1]] + [3.0 * m for m in paper_modes])
    grid = np.linspace(0.0, top, 600)[1:]
    for i, (label, x, row) in enumerate(groups):
        if not x.size:
            continue
        color = f"C{i % 10}"
        ax.hist(x, bins=edges, density=True, alpha=0.35, color=color, edgecolor=color)
        text = f"{label}: n={x.size}"
        if math.isfinite(row["sigma"]) and row["median"] > 0:
            ax.plot(grid, lognorm.pdf(grid, row["sigma"], scale=row["median"]), color=color, lw=1.8)
            text += f", mode {row['mode']:.3g} {unit}, sigma {row['sigma']:.2f}"
        ax.plot([], [], color=color, lw=6, alpha=0.5, label=text)
    for sample, style in (("bare", "-"), ("thinly coated", ":")):
        dens = paper_density(feature, sample, grid)
        if dens is not None:
            mode, sigma = PAPER_FITS[feature][sample]
            ax.plot(grid, dens, color="k", ls=style, lw=1.3,
                    label=f"experiment, {sample}: mode {mode:.3g} {unit}, sigma {sigma:.2f}")
    ax.set_xlabel(f"{feature} ({unit})")
    ax.set_ylabel(f"probability density (1/{unit})")
    ax.set_title(f"{feature}: sootdem histogram and log-normal fit, experiment's fits (black)", fontsize=9)
    ax.legend(fontsize=7, frameon=False)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


# --- restructure ----------------------------------------------------------------------------------------

def _frac_necks(run: _RunData) -> float:
    """The run's necking fraction: the varied value, else the resolved deck's.

    No [neck] table means no necks (0); a [neck] table without frac_necks keeps every placed neck (1);
    necks read from a file have no fraction (NaN).
    """
    value = run.values.get(FRAC_KEY)
    if _number(value):
        return float(value)
    try:
        deck = tomllib.loads((run.outdir / "deck.toml").read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return math.nan
    neck = deck.get("neck")
    if not isinstance(neck, dict):
        return 0.0
    if _number(neck.get("frac_necks")):
        return float(neck["frac_necks"])
    return math.nan if neck.get("necks_path") else 1.0


def _mean_std(values: list[float]) -> tuple[float, float]:
    x = np.asarray([v for v in values if math.isfinite(v)], dtype=np.float64)
    if not x.size:
        return math.nan, math.nan
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else math.nan


def _restructure_statistics(runs: list[_RunData], keys: list[str], folder: Path, plots: bool,
                            files: list[Path]) -> tuple[list[dict], str]:
    others = [k for k in keys if k != FRAC_KEY]
    ok = [r for r in runs if r.status == "ok"
          and isinstance(((r.summary or {}).get("results") or {}).get("morphology_final"), dict)]
    rows: list[dict] = []
    series: list[tuple[str, list[dict]]] = []
    for values, members in _groups(ok, others).values():
        label = _group_label(others, values)
        by_frac: dict[float, list[_RunData]] = {}
        for run in members:
            by_frac.setdefault(_frac_necks(run), []).append(run)
        points = []
        for frac in sorted(by_frac, key=lambda f: (math.isnan(f), f)):
            group = by_frac[frac]
            row: dict[str, Any] = {"group": label, **dict(zip(others, values)), "frac_necks": frac,
                                   "n": len(group)}
            for name in MORPHOLOGY:
                vals = []
                for run in group:
                    v = run.summary["results"]["morphology_final"].get(name)
                    vals.append(float(v) if _number(v) else math.nan)
                row[f"{name}_mean"], row[f"{name}_std"] = _mean_std(vals)
            rows.append(row)
            points.append(row)
        series.append((label, points))

    def pm(row, name):
        m, s = row[f"{name}_mean"], row[f"{name}_std"]
        if not math.isfinite(m):
            return "-"
        return f"{m:.4g} ± {s:.2g}" if math.isfinite(s) else f"{m:.4g}"

    lines = ["### restructure: final morphology against neck.frac_necks (mean ± std over seeds)",
             "| group | frac_necks | runs | coordination number | convexity 3-D | convexity 2-D mean | Rg (m) |",
             "|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['group']} | {row['frac_necks']:.4g} | {row['n']} | {pm(row, 'coordination_number')} "
                     f"| {pm(row, 'convexity_3d')} | {pm(row, 'convexity_2d_mean')} | "
                     f"{pm(row, 'radius_of_gyration')} |")
    text = "\n".join(lines) + "\n"
    cols = ["group", *others, "frac_necks", "n"] + [f"{n}_{s}" for n in MORPHOLOGY for s in ("mean", "std")]
    _write_csv(folder / "restructure_statistics.csv", rows, cols)
    files.append(folder / "restructure_statistics.csv")
    if plots and rows:
        path = folder / "plots" / "restructure_vs_frac_necks.png"
        _plot_restructure(path, series)
        files.append(path)
    return rows, text


def _plot_restructure(path: Path, series: list[tuple[str, list[dict]]]) -> None:
    from matplotlib.figure import Figure

    from sootdem_cli.io.atomic import atomic_path

    panels = (("coordination_number", "coordination number"), ("convexity_3d", "convexity 3-D"),
              ("convexity_2d_mean", "convexity 2-D (mean of xy, xz, yz)"))
    fig = Figure(figsize=(12.0, 3.8), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, (name, title) in zip(axes, panels):
        for i, (label, points) in enumerate(series):
            x = np.array([p["frac_necks"] for p in points])
            y = np.array([p[f"{name}_mean"] for p in points])
            e = np.nan_to_num(np.array([p[f"{name}_std"] for p in points]))
            ax.errorbar(x, y, yerr=e, marker="o", capsize=3, color=f"C{i % 10}", label=label)
        ax.set_xlabel("necking fraction (neck.frac_necks)")
        ax.set_title(title)
    axes[0].legend(fontsize=7, frameon=False)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


# --- the bundled studies (inputs/studies/) ---------------------------------------------------------------

def _study_statistics(runs: list[_RunData], keys: list[str], is_restructure: bool, folder: Path, plots: bool,
                      result: Collection) -> list[str]:
    from sootdem_cli.ensemble import studies

    texts = []
    if any(studies.is_deform(r) for r in runs):
        result.studies["deform"], text = studies.deform_statistics(runs, keys, folder, plots, result.files)
        texts.append(text)
    if any(studies.is_dem_generate(r) for r in runs):
        result.studies["generate"], text = studies.generate_statistics(runs, folder, plots, result.files)
        texts.append(text)
    if is_restructure:
        result.studies["restructure"], text = studies.restructure_projections(runs, _frac_necks, folder, plots,
                                                                               result.files)
        texts.append(text)
    return texts


# --- entry point ----------------------------------------------------------------------------------------

def collect(sweepdir: str | os.PathLike, *, plots: bool = True, min_drop: float | None = None) -> Collection:
    """Gather a sweep folder's runs into collected.csv/.h5 and, by what the runs hold, the statistics.

    AFM runs' features are re-derived from their force curves (ensemble/afm_paper.reanalyse), at
    ``min_drop`` (N) when given (remembered in the folder for later calls), else at the folder's remembered
    one, else at each run deck's afm.min_drop."""
    from sootdem_cli.ensemble.afm_paper import reanalyse, sweep_min_drop

    folder = Path(os.path.abspath(sweepdir))
    manifest = read_manifest(folder)
    keys = list(manifest.get("keys") or [])
    group_keys = [k for k in (manifest.get("group_keys") or keys) if k not in (SEED_KEY, AGGREGATE_KEY)]
    runs = _read_runs(folder, manifest)
    if any(((r.summary or {}).get("results") or {}).get("afm") is not None for r in runs):
        reanalyse(runs, sweep_min_drop(folder, min_drop))
    rows, columns = _table(runs, keys)
    _write_csv(folder / "collected.csv", rows, columns)
    _write_h5(folder / "collected.h5", rows, columns, manifest)
    result = Collection(folder, manifest, rows, columns, [folder / "collected.csv", folder / "collected.h5"])

    texts = []
    results_of = [((r.summary or {}).get("results") or {}) for r in runs if r.status == "ok"]
    is_afm = manifest.get("mode") == "afm" or any(isinstance(x.get("afm"), dict) for x in results_of)
    is_restructure = (manifest.get("mode") == "restructure"
                      or any(isinstance(x.get("morphology_final"), dict) for x in results_of))
    if is_afm:
        result.afm, text = _afm_statistics(runs, group_keys, folder, plots, result.files, result.notes)
        texts.append(text)
    if is_restructure:
        result.restructure, text = _restructure_statistics(runs, group_keys, folder, plots, result.files)
        texts.append(text)
    texts += _study_statistics(runs, group_keys, is_restructure, folder, plots, result)
    result.text = "\n".join(texts)
    return result
