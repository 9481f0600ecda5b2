"""The bundled studies (inputs/studies/): their sweep files expand to the runs their READMEs promise, and a
smoke version of each (two short runs of the study's own base deck, then collect and plot) gives its tables
and figures."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from sootdem_cli.cli import main
from sootdem_cli.deck.load import load_deck
from sootdem_cli.ensemble.sweep import expand, load_sweep

STUDIES = Path(__file__).resolve().parents[1] / "inputs" / "studies"


@pytest.mark.parametrize("study, n_runs, mode", [("deform", 20, "deform"), ("restructure", 20, "restructure"),
                                                 ("generate", 10, "generate")])
def test_study_sweep_expands_to_the_full_study(study, n_runs, mode):
    spec = load_sweep(STUDIES / study / "sweep.toml")
    runs = expand(spec)
    assert len(runs) == n_runs
    assert load_deck(spec.base).mode == mode
    assert (STUDIES / study / "README.md").is_file()
    if study == "deform":
        assert sorted({r.values["model.torsion"] for r in runs}) == ["corrected", "reference"]
    if study == "restructure":
        assert sorted({r.values["neck.frac_necks"] for r in runs}) == [0.0, 0.25, 0.5, 0.75, 1.0]
        assert len({r.values["aggregate.path"] for r in runs}) == 4
    for run in runs:
        path = run.values.get("aggregate.path")
        assert path is None or Path(path).is_file()


def test_generate_study_base_deck_is_the_papers_protocol():
    deck = load_deck(STUDIES / "generate" / "base.toml")
    assert deck.get("generate", "n_part") == 50
    assert deck.get("generate", "box_size") == pytest.approx(3e-7)
    assert deck.get("generate", "v0_part") == pytest.approx(1.0)
    assert deck.get("run", "dt") == pytest.approx(5e-13)
    assert deck.get("material", "r_part") == pytest.approx(14e-9)


SMOKE = {
    "deform": ('[vary]\naggregates = ["../aggregates/tunable_50_seed01.h5", "../aggregates/tunable_50_seed02.h5"]\n'
               '"run.t_tot" = [3e-10]\n"deform.relax_time" = [5e-11]\n"run.n_dumps" = [4]\n'),
    "restructure": ('[vary]\n"neck.frac_necks" = [0.0, 1.0]\n"run.t_tot" = [2e-10]\n"run.n_dumps" = [4]\n'),
    "generate": '[sweep]\nseeds = [1, 2]\n[vary]\n"run.t_tot" = [2e-10]\n"run.n_dumps" = [4]\n',
}


def run_smoke(tmp_path, study):
    root = tmp_path / "studies"
    shutil.copytree(STUDIES, root, ignore=shutil.ignore_patterns("sweep", "results"))
    sweep = root / study / "smoke.toml"
    sweep.write_text('base = "base.toml"\n' + SMOKE[study])
    runner = CliRunner()
    result = runner.invoke(main, ["sweep", str(sweep), "--jobs", "1", "--quiet"])
    folder = root / study / "smoke"
    collected = runner.invoke(main, ["collect", str(folder), "--no-plots"])
    assert collected.exit_code == 0, collected.output
    plotted = runner.invoke(main, ["plot", str(folder)])
    assert plotted.exit_code == 0, plotted.output
    return result, collected.output, plotted.output, folder


def test_deform_study_smoke(tmp_path):
    result, text, plotted, folder = run_smoke(tmp_path, "deform")
    assert result.exit_code == 0, result.output
    assert "load-caused neck energies" in text and "**median**" in text
    with open(folder / "deform_statistics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    per_run = [r for r in rows if r["run_id"].startswith("run_")]
    assert len({r["group"] for r in rows}) == 1  # one group: the smoke sweep varies no key with two values
    assert len(per_run) == 2
    for row in per_run:
        assert float(row["load_tensile_total_J"]) > 0 and float(row["load_shear_total_J"]) > 0
        assert 0 < float(row["shear_top1_share"]) <= float(row["shear_top2_share"]) <= 1
        assert int(row["necks_for_half_shear"]) >= 1
    for name in ("deform_neck_energy_histograms.png", "deform_cumulative_share.png"):
        assert (folder / "plots" / name).stat().st_size > 1000
        assert name in plotted


def test_restructure_study_smoke(tmp_path):
    result, text, plotted, folder = run_smoke(tmp_path, "restructure")
    assert result.exit_code == 0, result.output
    assert "convexity 2-D xy" in text
    with open(folder / "restructure_projections.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [float(r["frac_necks"]) for r in rows] == [0.0, 1.0]
    for row in rows:
        for plane in ("xy", "xz", "yz"):
            assert 0 < float(row[f"convexity_2d_{plane}_final_mean"]) <= 1
    for name in ("restructure_vs_time.png", "restructure_vs_frac_necks.png"):
        assert (folder / "plots" / name).stat().st_size > 1000
        assert name in plotted


def test_generate_study_smoke_counts_runs_that_did_not_coagulate(tmp_path):
    """200 ps is far too short for 50 primaries to meet: both runs end with several clusters, fail as
    incomplete, and the study still reports their largest cluster and counts them."""
    result, text, plotted, folder = run_smoke(tmp_path, "generate")
    assert result.exit_code == 1  # incomplete runs are failures of the sweep
    assert "2 of 2 runs were still several clusters at t_tot" in text
    with open(folder / "generate_statistics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["outcome"] for r in rows] == ["incomplete", "incomplete"]
    for row in rows:
        assert 1 <= int(row["largest_cluster"]) < 50 and int(row["n_clusters"]) > 1
    assert (folder / "plots" / "generate_df.png").stat().st_size > 1000
