"""`sootdem study`: table, CSV, JSON and plot of a small restructure deck, and a suggestion that holds up."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from sootdem_cli.ensemble.study import PERTURB, run_study
from sootdem_cli.ensemble.study_command import study_cmd

T_TOT = 2e-10

DECK = """mode = "restructure"
[run]
dt = 5e-14
t_tot = 1e-9
n_dumps = 10
r_verlet = 70e-9
[material]
rho = 1700.0
r_part = 14e-9
[aggregate]
path = "{agg}"
[contact]
[neck]
frac_necks = 0.6
[vdw]
[coating]
f_coat_max = 1e-11
f_coat_cutoff = 56e-9
f_coat_drop_rate = 178571429.0
"""

# A short ladder: one cheaper dt and one beyond the stability limit, one period, one cutoff.
KNOBS = {"dt": [0.1, 1.5], "dashpot": ["lagged"], "skin": [], "period": [50], "cutoff": [4.0],
         "combined": True, "deck": False}


R_PART = 14e-9


def _write_aggregate(path, x) -> str:
    from sootdem_cli.io.aggregates import Aggregate, write_aggregate

    write_aggregate(path, Aggregate(positions=x, radii=np.full(len(x), R_PART)), type="h5", r_part=R_PART)
    return str(path)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from sootdem_cli.scene.tunable import tunable_aggregate

    folder = tmp_path_factory.mktemp("study")
    x, _, _ = tunable_aggregate(30, 1.78, 1.3, R_PART, rng=3)
    agg = _write_aggregate(folder / "agg30.h5", x)
    deck = folder / "deck.toml"
    deck.write_text(DECK.format(agg=agg), encoding="utf-8")
    out = folder / "out"
    result = run_study(deck, out, t_tot=T_TOT, tol=0.05, n_noise=2, knobs=KNOBS, quiet=True)
    return deck, out, result


def _strict_json(text):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")
    return json.loads(text, parse_constant=refuse)


def test_files_are_written_and_well_formed(study):
    _, out, result = study
    data = _strict_json((out / "study.json").read_text())
    assert data["mode"] == "restructure" and data["t_tot"] == pytest.approx(T_TOT)
    assert [o["label"] for o in data["observables"]] == ["Rg", "CN", "conv3d", "conv2d"]
    names = [s["name"] for s in data["settings"]]
    with open(out / "study.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["setting"] for r in rows] == names
    for col in ("wall_s", "speedup", "max_error", "energy_balance_error", "error_Rg", "noise_Rg", "overrides"):
        assert col in rows[0]
    png = (out / "study.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    from matplotlib.image import imread

    assert imread(out / "study.png").shape[0] > 100
    assert "reference" in result["table"] and "speed-up" in result["table"]
    assert (out / "study.txt").read_text().strip() == result["table"].strip()


def test_reference_row_and_noise_floor(study):
    _, out, result = study
    ref = result["settings"][0]
    assert ref["name"] == "reference" and ref["status"] == "ok"
    assert ref["speedup"] == 1.0 and ref["max_error"] == 0.0 and ref["n_runs"] == 2
    rows = {r["setting"]: r for r in csv.DictReader(open(out / "study.csv", newline=""))}
    assert float(rows["reference"]["speedup"]) == 1.0
    # The reference is the tight end: a quarter of the deck's dt, predicted dashpots, a wide cutoff.
    assert result["reference"]["dt"] == pytest.approx(0.25 * 5e-14)
    assert result["reference"]["dashpot"] == "predicted"
    assert result["reference"]["cutoff"] >= 8 * 14e-9
    for label, n in result["noise"].items():
        assert n["threshold"] >= 1e-12 and n["threshold"] >= 2 * n["spread"]
    # Perturbed starts really differ: the spread of the radius of gyration is not zero.
    assert result["noise"]["Rg"]["std"] > 0


def test_refused_settings_are_reported(study):
    _, out, result = study
    refused = [s for s in result["settings"] if s["status"] == "refused"]
    assert [s["name"] for s in refused] == ["dt 1.5 dt_c lagged"]
    assert "stability limit" in refused[0]["reason"] and refused[0]["n_runs"] == 0
    assert "refused" in result["table"]
    rows = {r["setting"]: r for r in csv.DictReader(open(out / "study.csv", newline=""))}
    assert rows["dt 1.5 dt_c lagged"]["status"] == "refused"


def test_ladder_covers_the_knobs(study):
    _, _, result = study
    knobs = {s["knob"] for s in result["settings"]}
    assert {"reference", "dashpot", "dt", "period", "cutoff"} <= knobs
    ok = [s for s in result["settings"] if s["status"] == "ok"]
    for s in ok:
        assert s["wall_s"] > 0 and math.isfinite(s["max_error"])
        assert set(s["errors"]) == {"Rg", "CN", "conv3d", "conv2d"}
    assert any(s["pareto"] for s in ok)


def test_split_ladder_rows_carry_their_gap(study):
    """Every soft interval of the ladder runs at each split gap of the split ladder (in r_part), the soft ladder
    at the default gap, and each row's overrides name its gap, so that the printed --set lines reproduce it."""
    from sootdem_cli.ensemble.study import DEFAULT_KNOBS
    from sootdem_cli.scene.build import SOFT_SPLIT_R

    _, out, result = study
    rows = [s for s in result["settings"] if s["knob"] in ("soft", "split")]
    split = {(s["soft_interval"], s["soft_split_r"]) for s in rows if s["knob"] == "split"}
    assert split == {(k, g) for k in DEFAULT_KNOBS["soft"] for g in DEFAULT_KNOBS["split"]}
    for s in rows:
        if s["knob"] == "soft":
            assert s["soft_split_r"] == pytest.approx(SOFT_SPLIT_R)
        assert f"run.soft_split={s['soft_split']!r}" in s["overrides"]
    # Every row names its list, so that its options reproduce it on the user's own deck (0: the skin test).
    for s in result["settings"]:
        if s["status"] == "ok" and s["name"] not in ("reference", "deck (as given)"):
            assert f"run.neighbor_update_period={s['neighbor_update_period'] or 0}" in s["overrides"]
    with open(out / "study.csv", newline="", encoding="utf-8") as fh:
        assert "soft_split_m" in next(csv.reader(fh))


def test_suggestion_rerun_is_within_tolerance(study):
    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.modes import run_deck

    deck, out, result = study
    sug = result["suggestion"]
    assert sug is not None and sug["max_error"] <= 0.05
    assert sum(s["suggested"] for s in result["settings"]) == 1
    keys = {"Rg": "radius_of_gyration", "CN": "coordination_number", "conv3d": "convexity_3d",
            "conv2d": "convexity_2d_mean"}
    values = {k: [] for k in keys}
    for seed in range(1, result["n_noise"] + 1):
        d = load_deck(deck, list(sug["overrides"]) + [f"run.t_tot={T_TOT!r}", "output.vtu=false",
                                                      "output.h5=false", f"run.perturb={PERTURB!r}",
                                                      f"run.perturb_seed={seed}"])
        summary = run_deck(d, out / "rerun" / f"seed{seed}", quiet=True)
        assert abs(summary["energy_balance_error"]) <= result["tol"]
        for k, key in keys.items():
            values[k].append(summary["results"]["morphology_final"][key])
    for k in keys:
        ref = result["noise"][k]
        err = abs(np.mean(values[k]) - ref["mean"]) / abs(ref["mean"])
        assert err <= max(result["tol"], ref["threshold"])


def test_command_help_and_refusal(tmp_path):
    runner = CliRunner()
    help_text = runner.invoke(study_cmd, ["--help"]).output
    for word in ("--t-tot", "--tol", "--noise", "--set", "Example", "Pareto"):
        assert word in help_text
    chain = np.zeros((4, 3))
    chain[:, 0] = 2.0 * R_PART * np.arange(4)
    agg = _write_aggregate(tmp_path / "chain.h5", chain)
    deck = tmp_path / "neck.toml"
    deck.write_text(f'mode = "neck"\n[run]\ndt = 1e-14\nt_tot = 1e-12\n[aggregate]\npath = "{agg}"\n[neck]\n',
                    encoding="utf-8")
    res = runner.invoke(study_cmd, [str(deck), "-o", str(tmp_path / "out")])
    assert res.exit_code == 2 and "nothing to study" in res.output
