"""The bundled studies' statistics (inputs/studies/): deform, generate and the restructure time series.

Called by ``collect`` for the runs a sweep holds; each writes a CSV, a Markdown table (the text
``sootdem collect`` prints) and, with plots, PNG figures under ``plots/``:

* deform: per aggregate, the load-caused tensile and shear neck energies (summed), how concentrated each
  is (share of the largest and of the two largest necks, the fewest necks holding half), and over the
  ensemble their mean, standard deviation and median. ``deform_statistics.csv``, ``deform_table.md``,
  ``plots/deform_neck_energy_histograms.png`` (per-neck energies pooled over the aggregates, the AFM
  paper's histograms) and ``plots/deform_cumulative_share.png``.
* generate (DEM aggregation): per run the largest cluster, its Rg and its Df for k0 = 1.3, whether the
  run coagulated to one aggregate within t_tot; the Df distribution against 1.78. ``generate_statistics.csv``,
  ``generate_table.md``, ``plots/generate_df.png``.
* restructure: coordination number, 3-D convexity and the 2-D convexity of each projection (xy, xz, yz),
  initial and final, and against time from the trajectories. ``restructure_projections.csv``,
  ``restructure_table.md``, ``plots/restructure_vs_time.png``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from sootdem_cli.io.atomic import atomic_path, atomic_write_text

DF_FRESH_SOOT = 1.78   # afm_paper_targets.md: the fractal law the AFM paper checks its DEM aggregates against
K0_FRESH_SOOT = 1.3


def _results(run) -> dict:
    return ((run.summary or {}).get("results") or {})


def _mean_std_median(values) -> tuple[float, float, float]:
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if not x.size:
        return math.nan, math.nan, math.nan
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else math.nan, float(np.median(x))


def _write_csv(path: Path, rows: list[dict], columns: list[str]) -> None:
    def cell(v):
        if v is None or (isinstance(v, float) and not math.isfinite(v)):
            return ""
        return f"{v:.6g}" if isinstance(v, float) else str(v)

    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(columns)
            for row in rows:
                writer.writerow([cell(row.get(c)) for c in columns])


def _g(v, fmt=".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, fmt)


def _aggregate_name(run) -> str:
    value = run.values.get("aggregate.path")
    return Path(str(value)).stem if value else run.id


# --- deform -----------------------------------------------------------------------------------------------

DEFORM_COLUMNS = ("n_necks", "load_tensile_total_J", "load_shear_total_J", "shear_to_tensile",
                  "tensile_top1_share", "tensile_top2_share", "shear_top1_share", "shear_top2_share",
                  "necks_for_half_tensile", "necks_for_half_shear", "necks_broken", "twin_neck_elastic_J",
                  "twin_kinetic_J")


def is_deform(run) -> bool:
    return "load_method" in _results(run)


def read_neck_energies(outdir: Path) -> dict[str, np.ndarray]:
    """neck_energies.csv of a deform run as columns (alive necks only)."""
    with open(outdir / "neck_energies.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    cols = {k: np.array([float(r[k]) for r in rows]) for k in (rows[0].keys() if rows else ())}
    if "alive" in cols:
        keep = cols["alive"] > 0
        cols = {k: v[keep] for k, v in cols.items()}
    return cols


def _group_of(run, keys: list[str]) -> str:
    """The run's group: its values of the varied keys other than seed and aggregate ("all" when none)."""
    from sootdem_cli.ensemble.sweep import short_value

    return ", ".join(f"{k}={short_value(run.values.get(k))}" for k in keys) or "all"


def deform_statistics(runs: list, keys: list[str], folder: Path, plots: bool,
                      files: list[Path]) -> tuple[list[dict], str]:
    ok = [r for r in runs if r.status == "ok" and is_deform(r) and (r.outdir / "neck_energies.csv").is_file()]
    rows: list[dict] = []
    pooled: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for run in ok:
        res = _results(run)
        necks = read_neck_energies(run.outdir)
        n_initial = (res.get("necks") or {}).get("necks")
        final = (res.get("necks") or {}).get("final")
        group = _group_of(run, keys)
        row: dict[str, Any] = {"group": group, "run_id": run.id, "aggregate": _aggregate_name(run),
                               "n_necks": len(necks.get("load_tensile_J", ())),
                               "necks_broken": (n_initial - final) if isinstance(n_initial, int)
                               and isinstance(final, int) else None}
        for key in DEFORM_COLUMNS:
            if key not in row:
                row[key] = res.get(key)
        rows.append(row)
        pooled.setdefault(group, []).append((necks["load_tensile_J"], necks["load_shear_J"]))
    summary_rows = []
    for group in pooled:
        members = [r for r in rows if r["group"] == group]
        for stat, pick in (("mean", 0), ("std", 1), ("median", 2)):
            srow: dict[str, Any] = {"group": group, "run_id": stat, "aggregate": f"{len(members)} aggregates"}
            for key in DEFORM_COLUMNS:
                vals = [r[key] for r in members if isinstance(r[key], (int, float))]
                srow[key] = _mean_std_median(vals)[pick]
            summary_rows.append(srow)
    columns = ["group", "run_id", "aggregate", *DEFORM_COLUMNS]
    _write_csv(folder / "deform_statistics.csv", rows + summary_rows, columns)

    lines = []
    for group in pooled:
        lines += [f"### deform: load-caused neck energies (against the unloaded twin), {group}",
                  "| aggregate | necks | tensile (J) | shear (J) | shear / tensile | tensile top-1 / top-2 share "
                  "| shear top-1 / top-2 share | necks for half the tensile | necks for half the shear | broken |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in [r for r in rows + summary_rows if r["group"] == group]:
            name = r["aggregate"] if r["run_id"] not in ("mean", "std", "median") else f"**{r['run_id']}**"
            lines.append(f"| {name} | {_g(r['n_necks'])} | {_g(r['load_tensile_total_J'])} | "
                         f"{_g(r['load_shear_total_J'])} | {_g(r['shear_to_tensile'])} | "
                         f"{_g(r['tensile_top1_share'], '.2f')} / {_g(r['tensile_top2_share'], '.2f')} | "
                         f"{_g(r['shear_top1_share'], '.2f')} / {_g(r['shear_top2_share'], '.2f')} | "
                         f"{_g(r['necks_for_half_tensile'])} | {_g(r['necks_for_half_shear'])} | "
                         f"{_g(r['necks_broken'])} |")
        lines.append("")
    lines += ["The AFM paper (DEM study): shear concentrates in one or two necks, tension spreads along the "
              "chain (no numbers are given; afm_paper_targets.md).", ""]
    text = "\n".join(lines)
    atomic_write_text(folder / "deform_table.md", text)
    files += [folder / "deform_statistics.csv", folder / "deform_table.md"]
    if plots and rows:
        path = folder / "plots" / "deform_neck_energy_histograms.png"
        _plot_deform_histograms(path, pooled)
        files.append(path)
        path = folder / "plots" / "deform_cumulative_share.png"
        _plot_deform_shares(path, pooled)
        files.append(path)
    return rows + summary_rows, text


def _plot_deform_histograms(path: Path, pooled: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.0), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    every = [v for runs in pooled.values() for pair in runs for v in pair]
    positive = np.concatenate([v[v > 0] for v in every]) if every else np.zeros(0)
    bins = 10
    if positive.size:
        lo, hi = np.log10(positive.min()), np.log10(positive.max())
        if hi > lo:
            bins = np.logspace(lo, hi + 1e-9, 31)
    for m, (ax, title) in enumerate(((axes[0], "tensile (normal spring)"),
                                     (axes[1], "shear (tangential + rolling + torsional)"))):
        for i, (group, runs) in enumerate(pooled.items()):
            values = np.concatenate([pair[m] for pair in runs])
            v = values[values > 0]
            if v.size:
                ax.hist(v, bins=bins, histtype="step", lw=1.5, color=f"C{i % 10}",
                        label=f"{group}: {len(values)} necks of {len(runs)} aggregates")
        if positive.size:
            ax.set_xscale("log")
        ax.set_xlabel("load-caused neck energy (J)")
        ax.set_title(title)
        ax.legend(fontsize=7, frameon=False)
    axes[0].set_ylabel("necks")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


def _plot_deform_shares(path: Path, pooled: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.0), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for i, (group, runs) in enumerate(pooled.items()):
        for k, pair in enumerate(runs):
            for m, ax in enumerate(axes):
                pos = np.sort(np.clip(pair[m], 0, None))[::-1]
                if pos.sum() > 0:
                    ax.plot(np.arange(1, len(pos) + 1), np.cumsum(pos) / pos.sum(), color=f"C{i % 10}", alpha=0.6,
                            lw=1, label=group if k == 0 else None)
    for ax, title in ((axes[0], "tensile"), (axes[1], "shear")):
        ax.axhline(0.5, color="k", lw=0.6, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel("necks, largest first")
        ax.set_title(f"{title}: cumulative share of the load-caused energy")
        ax.legend(fontsize=7, frameon=False)
    axes[0].set_ylabel("share of the total")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


# --- generate ---------------------------------------------------------------------------------------------

def is_dem_generate(run) -> bool:
    return "df_largest_cluster_for_k0_1.3" in _results(run)


def generate_statistics(runs: list, folder: Path, plots: bool, files: list[Path]) -> tuple[list[dict], str]:
    """Every run that measured its largest cluster counts, coagulated or not (a run that ran out of t_tot
    ends as failed with status "incomplete" in its summary, and is reported as such)."""
    measured = [r for r in runs if is_dem_generate(r)]
    rows = []
    for run in measured:
        res = _results(run)
        summary = run.summary or {}
        rows.append({"run_id": run.id, "rng_seed": summary.get("rng_seed"),
                     "outcome": "one aggregate" if res.get("n_clusters") == 1 else "incomplete",
                     "n_particles": summary.get("n_particles"), "n_clusters": res.get("n_clusters"),
                     "largest_cluster": res.get("largest_cluster"),
                     "rg_largest_m": res.get("largest_cluster_radius_of_gyration_m"),
                     "df_k0_1.3": res.get("df_largest_cluster_for_k0_1.3"), "t_end_s": summary.get("t_end"),
                     "wall_time_s": summary.get("wall_time_s")})
    whole = [r for r in rows if r["outcome"] == "one aggregate"]
    stats = {}
    for label, members in (("all runs (largest cluster)", rows), ("coagulated runs", whole)):
        # A largest cluster of one or two primaries has no Df (Rg <= a; None in its summary).
        df = [r["df_k0_1.3"] for r in members if isinstance(r["df_k0_1.3"], (int, float))]
        m, s, med = _mean_std_median(df)
        lo, hi = (min(df), max(df)) if df else (math.nan, math.nan)
        stats[label] = {"n": len(members), "mean": m, "std": s, "median": med, "min": lo, "max": hi}
    columns = ["run_id", "rng_seed", "outcome", "n_particles", "n_clusters", "largest_cluster", "rg_largest_m",
               "df_k0_1.3", "t_end_s", "wall_time_s"]
    _write_csv(folder / "generate_statistics.csv", rows, columns)
    n_inc = len(rows) - len(whole)
    lines = ["### generate (DEM aggregation): Df of the largest cluster for k0 = 1.3",
             "| run | seed | outcome | clusters | largest | Rg (nm) | Df (k0 = 1.3) | t_end (us) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        rg = r["rg_largest_m"] * 1e9 if isinstance(r["rg_largest_m"], float) else None
        t = r["t_end_s"] * 1e6 if isinstance(r["t_end_s"], float) else None
        lines.append(f"| {r['run_id']} | {r['rng_seed']} | {r['outcome']} | {r['n_clusters']} | "
                     f"{r['largest_cluster']} | {_g(rg)} | {_g(r['df_k0_1.3'], '.3f')} | {_g(t)} |")
    lines += ["", "| ensemble | runs | Df mean ± std | median | range | fresh soot (paper) |", "|---|---|---|---|---|---|"]
    for label, st in stats.items():
        lines.append(f"| {label} | {st['n']} | {_g(st['mean'], '.3f')} ± {_g(st['std'], '.2f')} | "
                     f"{_g(st['median'], '.3f')} | {_g(st['min'], '.3f')} - {_g(st['max'], '.3f')} | "
                     f"{DF_FRESH_SOOT} (k0 = {K0_FRESH_SOOT}) |")
    lines += ["", f"{n_inc} of {len(rows)} runs were still several clusters at t_tot (their largest cluster is "
                  "reported).", ""]
    text = "\n".join(lines)
    atomic_write_text(folder / "generate_table.md", text)
    files += [folder / "generate_statistics.csv", folder / "generate_table.md"]
    if plots and rows:
        path = folder / "plots" / "generate_df.png"
        _plot_generate(path, rows)
        files.append(path)
    return rows, text


def _plot_generate(path: Path, rows: list[dict]) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10.0, 4.0), layout="constrained")
    ax_h, ax_law = fig.subplots(1, 2)
    done = [r["df_k0_1.3"] for r in rows if r["outcome"] == "one aggregate" and isinstance(r["df_k0_1.3"], float)]
    inc = [r["df_k0_1.3"] for r in rows if r["outcome"] != "one aggregate" and isinstance(r["df_k0_1.3"], float)]
    values = [v for v in done + inc if math.isfinite(v)]
    bins = np.linspace(min(values + [1.5]) - 0.05, max(values + [2.2]) + 0.05, 16)
    ax_h.hist([done, inc], bins=bins, stacked=True, color=["C0", "C1"],
              label=["one aggregate", "incomplete (largest cluster)"])
    ax_h.axvline(DF_FRESH_SOOT, color="k", ls="--", label=f"fresh soot, Df = {DF_FRESH_SOOT}")
    ax_h.set_xlabel(f"Df for k0 = {K0_FRESH_SOOT}")
    ax_h.set_ylabel("runs")
    ax_h.legend(fontsize=7, frameon=False)
    r_part = 14e-9
    for r in rows:
        if r["rg_largest_m"]:
            ax_law.plot(r["rg_largest_m"] / r_part, r["largest_cluster"], "o",
                        color="C0" if r["outcome"] == "one aggregate" else "C1")
    g = np.linspace(1.5, 10, 50)
    ax_law.plot(g, K0_FRESH_SOOT * g ** DF_FRESH_SOOT, "k--", label="N = 1.3 (Rg/a)^1.78")
    ax_law.set_xscale("log")
    ax_law.set_yscale("log")
    ax_law.set_xlabel("Rg / a (a = 14 nm)")
    ax_law.set_ylabel("primaries in the largest cluster")
    ax_law.legend(fontsize=7, frameon=False)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


# --- restructure: projections and time series -------------------------------------------------------------

PROJECTIONS = ("coordination_number", "convexity_3d", "convexity_2d_xy", "convexity_2d_xz", "convexity_2d_yz",
               "convexity_2d_mean")


def _trajectory_series(outdir: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    import h5py

    out = {}
    path = outdir / "trajectory.h5"
    if not path.is_file():
        return out
    with h5py.File(path, "r") as h5:
        group = h5.get("observables")
        if group is None:
            return out
        for name in PROJECTIONS:
            if name in group:
                out[name] = (group[name]["time"][()], group[name]["value"][()])
    return out


def restructure_projections(runs: list, frac_of, folder: Path, plots: bool,
                            files: list[Path]) -> tuple[list[dict], str]:
    """Initial and final morphology per necking fraction, each projection apart, and the time series."""
    ok = [r for r in runs if r.status == "ok" and isinstance(_results(r).get("morphology_final"), dict)]
    if not ok:
        return [], ""
    by_frac: dict[float, list] = {}
    for run in ok:
        by_frac.setdefault(frac_of(run), []).append(run)
    rows = []
    series = {}
    for frac in sorted(by_frac, key=lambda f: (math.isnan(f), f)):
        group = by_frac[frac]
        row: dict[str, Any] = {"frac_necks": frac, "n": len(group)}
        for name in PROJECTIONS:
            for when in ("initial", "final"):
                vals = [(_results(r).get(f"morphology_{when}") or {}).get(name) for r in group]
                m, s, _ = _mean_std_median([float(v) for v in vals if isinstance(v, (int, float))])
                row[f"{name}_{when}_mean"], row[f"{name}_{when}_std"] = m, s
        # How far the runs were from done: the change of each quantity over the last sixth of the run.
        late = []
        for run in group:
            ts = _trajectory_series(run.outdir)
            if "coordination_number" in ts:
                t, v = ts["coordination_number"]
                cut = t[-1] - (t[-1] - t[0]) / 6
                late.append(float(v[-1] - v[t <= cut][-1]))
            for name, (t, v) in ts.items():
                series.setdefault((frac, name), []).append((t, v))
        row["coordination_change_last_sixth"] = _mean_std_median(late)[0]
        rows.append(row)
    cols = ["frac_necks", "n"] + [f"{n}_{w}_{s}" for n in PROJECTIONS for w in ("initial", "final")
                                  for s in ("mean", "std")] + ["coordination_change_last_sixth"]
    _write_csv(folder / "restructure_projections.csv", rows, cols)

    def pm(row, key):
        m, s = row[f"{key}_mean"], row[f"{key}_std"]
        return "-" if not math.isfinite(m) else (f"{m:.3f} ± {s:.3f}" if math.isfinite(s) else f"{m:.3f}")

    lines = ["### restructure: morphology before and after compaction against the necking fraction "
             "(mean ± std over aggregates)",
             "| frac_necks | runs | coordination initial -> final | convexity 3-D | convexity 2-D xy | 2-D xz "
             "| 2-D yz | 2-D mean | CN change, last sixth of the run |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        cells = [f"{pm(row, n + '_initial')} -> {pm(row, n + '_final')}" if n == "coordination_number"
                 else f"{pm(row, n + '_initial')} -> {pm(row, n + '_final')}" for n in PROJECTIONS]
        lines.append(f"| {row['frac_necks']:.3g} | {row['n']} | " + " | ".join(cells)
                     + f" | {_g(row['coordination_change_last_sixth'], '+.3f')} |")
    lines += ["", "TEM/SEM 2-D convexity of restructured soot: no literature value could be sourced for this "
                  "comparison (see docs/validation.md).", ""]
    text = "\n".join(lines)
    atomic_write_text(folder / "restructure_table.md", text)
    files += [folder / "restructure_projections.csv", folder / "restructure_table.md"]
    if plots and series:
        path = folder / "plots" / "restructure_vs_time.png"
        _plot_restructure_time(path, series, sorted(by_frac, key=lambda f: (math.isnan(f), f)))
        files.append(path)
    return rows, text


def _plot_restructure_time(path: Path, series: dict, fracs: list[float]) -> None:
    from matplotlib.figure import Figure

    panels = (("coordination_number", "coordination number"), ("convexity_3d", "convexity 3-D"),
              ("convexity_2d_xy", "convexity 2-D, xy"), ("convexity_2d_xz", "convexity 2-D, xz"),
              ("convexity_2d_yz", "convexity 2-D, yz"), ("convexity_2d_mean", "convexity 2-D, mean"))
    fig = Figure(figsize=(12.0, 7.0), layout="constrained")
    axes = fig.subplots(2, 3).ravel()
    for ax, (name, title) in zip(axes, panels):
        for i, frac in enumerate(fracs):
            for k, (t, v) in enumerate(series.get((frac, name), [])):
                ax.plot(t * 1e9, v, color=f"C{i % 10}", lw=0.8, alpha=0.7,
                        label=f"frac_necks = {frac:g}" if k == 0 else None)
        ax.set_xlabel("time (ns)")
        ax.set_title(title)
    axes[0].legend(fontsize=7, frameon=False)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
