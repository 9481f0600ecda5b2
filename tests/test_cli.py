"""The command line: exit codes, one-line errors, and each command's output."""

from __future__ import annotations

import tomllib

import pytest
from click.testing import CliRunner

import sootdem_cli.modes
from sootdem_cli import __version__
from sootdem_cli.cli import main
from sootdem_cli.errors import RunError

DECK = """\
mode = "restructure"

[run]
dt = 5e-14
t_tot = 5e-10
n_dumps = 10

[aggregate]
path = "agg.vtk"

[coating]
f_coat_max = 1e-11
f_coat_cutoff = 5.6e-8

# Effect tables are never implied: these two switch contact forces and necks on, with their defaults.
[contact]

[neck]
"""


@pytest.fixture
def runner():
    return CliRunner()


# Three touching primaries in a row (legacy VTK, units of r_part): `check` judges dt on the scene they make.
ROW_VTK = ("# vtk DataFile Version 3.0\nrow\nASCII\nDATASET POLYDATA\nPOINTS 3 double\n"
           "0 0 0\n2 0 0\n4 0 0\n")


@pytest.fixture
def deck(tmp_path):
    (tmp_path / "agg.vtk").write_text(ROW_VTK)
    path = tmp_path / "example.toml"
    path.write_text(DECK)
    return path


def test_version_and_help(runner):
    result = runner.invoke(main, ["--version"])
    assert result.exit_code == 0 and __version__ in result.output
    result = runner.invoke(main, ["--help"])
    assert result.exit_code == 0
    for name in ("run", "check", "convert", "params"):
        assert name in result.output
        sub = runner.invoke(main, [name, "--help"])
        assert sub.exit_code == 0, name
        assert "Example" in sub.output and f"sootdem {name}" in sub.output


def test_params_lists_keys_with_units(runner):
    result = runner.invoke(main, ["params", "restructure"])
    assert result.exit_code == 0
    assert "| `k_n` | real | N/m |" in result.output
    assert "f_coat_max" in result.output
    assert runner.invoke(main, ["params"]).exit_code == 0
    bad = runner.invoke(main, ["params", "restructur"])
    assert bad.exit_code == 2
    assert bad.stderr.startswith("error: ") and "restructure" in bad.stderr


def test_check_prints_tables_units_and_derived(runner, deck):
    result = runner.invoke(main, ["check", str(deck), "--set", "contact.k_n=2e4"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "mode: restructure" in out and "[contact] (effect on)" in out
    assert "k_n" in out and "N/m" in out and "--set" in out
    assert "particle mass" in out and "dt_c=2/omega" in out and "ok: the deck is valid" in out
    assert "effects: contact, neck, coating\n" in out
    assert "absent: vdw, substrate, anchor (no such effect in the scene" in out
    assert "[vdw]" not in out and "[neck] (effect on)" in out


def test_check_lists_only_the_effect_tables_present(runner, deck):
    bare = deck.parent / "bare.toml"
    bare.write_text(DECK.split("[coating]")[0])
    result = runner.invoke(main, ["check", str(bare)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "effects: none (the deck has no effect table)" in out
    assert "absent: contact, neck, vdw, coating, substrate, anchor (no such effect" in out   # [tip]: not afm
    assert "(effect on)" not in out and "springs: none" in out and "ok: the deck is valid" in out
    # --set on an absent effect table creates it, and so switches the effect on.
    result = runner.invoke(main, ["check", str(bare), "--set", "vdw.A=2e-19"])
    assert result.exit_code == 0, result.output
    assert "effects: vdw\n" in result.stdout and "[vdw] (effect on)" in result.stdout


@pytest.mark.parametrize("args, key", [
    (["--set", "contact.k_n=-1"], "contact.k_n"),
    (["--set", "contact.k_nn=1"], "contact.k_nn"),
    (["--set", "run.n_dumps=2.5"], "run.n_dumps"),
    (["--set", "contact.k_n"], None),
])
def test_bad_values_exit_2_with_one_line(runner, deck, args, key):
    for command in ("check", "run"):
        result = runner.invoke(main, [command, str(deck), *args])
        assert result.exit_code == 2, result.output
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ")
        if key:
            assert key in lines[0]
        assert "Traceback" not in result.output


def test_deck_errors_name_file_and_key(runner, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(DECK.replace("n_dumps = 10", "n_dumps = 10\nskinn = 1e-9"))
    (tmp_path / "agg.vtk").write_text("")
    result = runner.invoke(main, ["check", str(path)])
    assert result.exit_code == 2
    assert f"error: {path}:7: run.skinn: unknown key" in result.stderr and "run.skin" in result.stderr
    path.write_text("mode = \n")
    result = runner.invoke(main, ["check", str(path)])
    assert result.exit_code == 2 and f"{path}:1" in result.stderr and "malformed TOML" in result.stderr
    result = runner.invoke(main, ["check", str(tmp_path / "missing.toml")])
    assert result.exit_code == 2 and "deck not found" in result.stderr


def test_usage_errors_exit_2(runner):
    assert runner.invoke(main, ["run"]).exit_code == 2
    assert runner.invoke(main, ["frobnicate"]).exit_code == 2
    assert runner.invoke(main, ["check", "x.toml", "--bogus"]).exit_code == 2


def test_run_writes_resolved_deck_and_prints_summary(runner, deck, monkeypatch):
    seen = {}

    # The real run_deck writes d.to_toml() as OUTDIR/deck.toml once the run has passed its checks
    # (tests/test_run_folder.py); here the resolved deck is checked as it is handed over.
    def fake_run_deck(d, outdir, quiet=False, argv=None, overwrite=False):
        seen.update(deck=d, outdir=outdir, quiet=quiet, argv=argv, overwrite=overwrite)
        return {"mode": "restructure", "status": "completed", "n_particles": 10, "steps_done": 10000,
                "wall_time_s": 1.0, "particle_steps_per_s": 1e5, "threads": 1, "active_effects": ["contact"],
                "energy_balance_error": 1e-9, "results": {"rg_final": 1.5e-7, "necks": {"initial": 10, "final": 8}}}

    monkeypatch.setattr(sootdem_cli.modes, "run_deck", fake_run_deck)
    result = runner.invoke(main, ["run", str(deck), "--set", "neck.frac_necks=0.5"])
    assert result.exit_code == 0, result.output
    outdir = deck.parent / "example"
    assert seen["outdir"] == outdir and seen["quiet"] is False and isinstance(seen["argv"], list)
    assert seen["deck"].get("neck", "frac_necks") == 0.5
    resolved = tomllib.loads(seen["deck"].to_toml())
    assert resolved["neck"]["frac_necks"] == 0.5 and resolved["contact"]["k_n"] == 1e4
    assert resolved["neck"]["energy_convention"] == "true" and "vdw" not in resolved
    assert "rg_final: 1.5e-07" in result.stdout and "initial = 10" in result.stdout
    assert "10000 steps" in result.stdout and "effects: contact" in result.stdout

    other = deck.parent / "elsewhere" / "run1"
    result = runner.invoke(main, ["run", str(deck), "-o", str(other), "--quiet"])
    assert result.exit_code == 0 and seen["quiet"] is True and seen["outdir"] == other
    assert result.stdout == "" and seen["overwrite"] is False


def test_run_failures_exit_1_without_traceback(runner, deck, monkeypatch):
    def failing(exc):
        def run_deck(*_a, **_k):
            raise exc
        return run_deck

    monkeypatch.setattr(sootdem_cli.modes, "run_deck", failing(RunError("non-finite positions at step 12")))
    result = runner.invoke(main, ["run", str(deck)])
    assert result.exit_code == 1
    assert result.stderr.startswith("error: non-finite positions at step 12") and "hint:" in result.stderr
    assert "Traceback" not in result.output

    monkeypatch.setattr(sootdem_cli.modes, "run_deck", failing(ValueError("boom")))
    result = runner.invoke(main, ["run", str(deck)])
    assert result.exit_code == 1 and "error: ValueError: boom" in result.stderr
    assert "Traceback" not in result.output

    monkeypatch.setenv("SOOTDEM_DEBUG", "1")
    result = runner.invoke(main, ["run", str(deck)])
    assert result.exit_code == 1 and "Traceback" in result.stderr


def test_run_and_check_give_one_dt_verdict(runner, deck, tmp_path):
    """`check` and `run` judge dt by the same function on the same scene (a necked row of three): both
    refuse a dt beyond its stability limit with the same message, before any step; with dt_check = "error"
    both refuse a stable but inaccurate dt, which otherwise runs with a warning."""
    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.modes import run_scene
    from sootdem_cli.scene.checks import time_step_limits

    lim = time_step_limits(run_scene(load_deck(deck)))
    assert lim.dt_accurate < lim.dt_stable
    beyond, inaccurate = 1.05 * lim.dt_stable, 0.5 * (lim.dt_accurate + lim.dt_stable)
    said = []
    for command in ("check", "run"):
        out = ["-o", str(tmp_path / "out")] if command == "run" else []
        result = runner.invoke(main, [command, str(deck), *out, "--set", f"run.dt={beyond}"])
        assert result.exit_code == 2 and "beyond the stability limit of this aggregate" in result.stderr
        assert f"use dt <= {lim.dt_stable:.3g} s" in result.stderr
        said.append(result.stderr.split("error: ")[-1])
        result = runner.invoke(main, [command, str(deck), *out, "--set", f"run.dt={inaccurate}",
                                      "--set", "run.dt_check=error"])
        assert result.exit_code == 2 and "run.dt" in result.stderr
    assert said[0] == said[1]
    assert not (tmp_path / "out" / "trajectory.h5").exists()
    result = runner.invoke(main, ["check", str(deck), "--set", f"run.dt={inaccurate}"])
    assert result.exit_code == 0 and "warning: run.dt" in result.output and "accurate dt <=" in result.output


def test_convert(runner, tmp_path):
    (tmp_path / "agg.vtk").write_text("")
    src = tmp_path / "deck.xml"
    src.write_text('<simulation type="restructuring">\n'
                   '<let id="dt" type="real">5e-14</let><let id="t_tot" type="real">5e-10</let>\n'
                   '<let id="n_dumps" type="integer">10</let><let id="aggregate_path" type="path">agg.vtk</let>\n'
                   '<let id="f_coat_max" type="real">1e-11</let><let id="f_coat_cutoff" type="real">5.6e-8</let>\n'
                   '<let id="e_crit" type="real">1</let>\n</simulation>\n')
    out = tmp_path / "out" / "deck.toml"
    out.parent.mkdir()
    result = runner.invoke(main, ["convert", str(src), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert "note: e_crit" in result.stderr and "warning" not in result.stderr
    parsed = tomllib.loads(out.read_text())
    assert parsed["aggregate"]["path"] == "../agg.vtk" and parsed["mode"] == "restructure"
    result = runner.invoke(main, ["convert", str(src)])
    assert result.exit_code == 0 and (tmp_path / "deck.toml").is_file()
    assert runner.invoke(main, ["convert", str(out)]).exit_code == 2
    gui = tmp_path / "gui.xml"
    gui.write_text('<simulation type="gui_restructuring"><let id="dt" type="real">5e-14</let>'
                   '<let id="dump_period" type="integer">100</let></simulation>')
    result = runner.invoke(main, ["convert", str(gui)])
    assert result.exit_code == 0 and "does not validate yet" in result.stderr and "run.t_tot" in result.stderr


def test_sootdem_process_ends_a_finished_run_with_every_file_whole(tmp_path):
    """The `sootdem` process skips the interpreter's teardown after a finished run (cli.entry): the run's
    files are complete and readable by a fresh process, the exit status is 0; a refused rerun still exits 2
    with its message."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    import h5py

    from sootdem_cli.io.vtu import read_pvd

    deck = Path(__file__).resolve().parents[1] / "inputs" / "restructure_example.toml"
    out = tmp_path / "run"
    command = [sys.executable, "-m", "sootdem_cli", "run", str(deck), "-o", str(out), "--set", "run.t_tot=1e-11",
               "--set", "run.n_dumps=2"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "outputs" in done.stdout or str(out) in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed"
    with h5py.File(out / "trajectory.h5", "r") as h5:
        assert h5["particles/primaries/position/value"].shape[0] == 3
    assert len(read_pvd(out / "frames.pvd")) == 3
    assert " done: " in (out / "run.log").read_text().splitlines()[-1]
    again = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert again.returncode == 2 and "--overwrite" in again.stderr
    # Under a profiler the process exits normally, so that the profile gets written.
    profile = tmp_path / "run.prof"
    profiled = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(profile), *command[1:], "--overwrite"],
                              capture_output=True, text=True, timeout=600)
    assert profiled.returncode == 0, profiled.stderr
    assert profile.stat().st_size > 0


def test_numba_start_leaves_scipy_linalg_unimported_and_blas_working():
    """sootdem_cli loads scipy.linalg.cython_blas alone before numba's first compile (numba.np.arraymath
    imports it to check for a BLAS, and the whole scipy.linalg package came with it): a compiled np.dot still
    calls the BLAS, scipy.linalg imports later as usual and shares that module, and `sootdem --help`'s imports
    load no numpy."""
    import subprocess
    import sys

    code = """
import sys
import sootdem_cli.cli
assert "numpy" not in sys.modules and "scipy" not in sys.modules
import numpy as np
from numba import njit

@njit
def dot(a, b):
    return np.dot(a, b)

assert dot(np.ones(3), np.arange(3.0)) == 3.0
assert "numba.np.arraymath" in sys.modules
print("scipy.linalg" in sys.modules)
import scipy.linalg
from scipy.linalg import cython_blas
print(cython_blas is sys.modules["scipy.linalg.cython_blas"], float(scipy.linalg.eigh(np.diag([2.0, 1.0]))[0][0]))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True", "1.0"]
