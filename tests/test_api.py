"""The Python API: the README's example runs as written, and reads back what `sootdem run` writes."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from sootdem_cli import api
from sootdem_cli.errors import DeckError

REPO = Path(__file__).resolve().parents[1]
MARK = "<!-- api-example: tests/test_api.py runs this block -->"


def readme_example() -> str:
    text = (REPO / "README.md").read_text()
    start = text.index("```python\n", text.index(MARK)) + len("```python\n")
    return text[start:text.index("```", start)]


def test_readme_example_runs(tmp_path, monkeypatch):
    (tmp_path / "inputs" / "data").mkdir(parents=True)
    shutil.copy(REPO / "inputs" / "restructure_example.toml", tmp_path / "inputs")
    shutil.copy(REPO / "inputs" / "data" / "example_aggregate_150.txt", tmp_path / "inputs" / "data")
    monkeypatch.chdir(tmp_path)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(readme_example(), "README.md", "exec"), {})
    lines = printed.getvalue().splitlines()
    steps = [line for line in lines if line.startswith("step ")]
    assert steps and steps[-1] == "step 100 of 100"  # 5e-12 s / 5e-14 s, reported to the end
    rest = [line for line in lines if not line.startswith("step ")]
    assert float(rest[0]) == pytest.approx(0.8, abs=0.01)  # floor(n * 0.8) of n inserted necks
    assert rest[1] == "(6, 150, 3)"
    rg, fraction = map(float, rest[2].split())
    assert 1e-8 < rg < 1e-6 and fraction == pytest.approx(float(rest[0]))
    out = tmp_path / "out" / "api_example"
    # The same folder `sootdem run` writes.
    for name in ("deck.toml", "trajectory.h5", "frames.pvd", "summary.json", "state_final.h5", "final.vtk",
                 "necks_final.vtk"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_steps"] == 100 and summary["units"]["t_end"] == "s"

    run = api.open_run(out)
    traj = run.trajectory()
    assert traj["time"].shape == (6,) and traj["radius"].shape == (6, 150)
    assert np.allclose(traj["radius"], 14e-9)
    assert len(traj["necks"]) == 6 and traj["necks"][0].shape[1] == 2
    obs = run.observables()
    assert obs["kinetic"]["value"].shape == (6,) and run.units()["kinetic"] == "J"
    assert run.units()["neck_count"] == ""
    assert run.frame(-1)["positions"] == pytest.approx(traj["positions"][-1])


def test_overrides_as_strings_and_errors(tmp_path):
    deck = api.load_deck(REPO / "inputs" / "restructure_example.toml", ["neck.frac_necks=0.5"])
    assert deck.get("neck", "frac_necks") == 0.5
    deck = api.load_deck(REPO / "inputs" / "restructure_example.toml", {"neck.remove_gaps": False})
    assert deck.get("neck", "remove_gaps") is False
    with pytest.raises(DeckError):
        api.load_deck(REPO / "inputs" / "restructure_example.toml", {"run.dt": -1.0})
    with pytest.raises(ValueError, match="overrides"):
        api.run(deck, tmp_path / "x", overrides={"run.dt": 1e-14})
    with pytest.raises(DeckError, match="summary.json"):
        api.open_run(tmp_path)
    assert os.listdir(tmp_path) == []
