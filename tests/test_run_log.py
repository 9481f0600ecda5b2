"""A run that talks (driver.RunLog), summary timings, and trajectories batched between flushes (io/h5md.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import tomli_w
from click.testing import CliRunner

from sootdem_cli.cli import main
from sootdem_cli.io.h5md import TrajectoryReader, TrajectoryWriter
from sootdem_cli.modes import driver


def small_run(aggregates, tmp_path, t_tot=2e-11, n_dumps=4):
    agg = aggregates.write("row", aggregates.chain(6))
    deck = tmp_path / "deck.toml"
    deck.write_text(tomli_w.dumps({"mode": "restructure", "run": {"dt": 5e-14, "t_tot": t_tot, "n_dumps": n_dumps},
                                   "aggregate": {"path": agg}, "contact": {}, "neck": {}}))
    return deck


def test_progress_lines_on_stderr_and_in_run_log_outside_a_terminal(aggregates, tmp_path, monkeypatch):
    """Outside a terminal (CliRunner) progress is a line every LINE_EVERY_S on stderr, with steps, simulated
    time, steps/s, ETA and energy balance; the same lines go to OUTDIR/run.log."""
    monkeypatch.setattr(driver.RunLog, "LINE_EVERY_S", 0.0)
    deck = small_run(aggregates, tmp_path)
    result = CliRunner().invoke(main, ["run", str(deck), "-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("step ")]
    assert lines and lines[-1].startswith("step 400/400 (100 %)")
    for field in ("t = ", "steps/s", "ETA", "energy balance"):
        assert field in lines[-1]
    log = (tmp_path / "out" / "run.log").read_text()
    assert all(line in log for line in lines) and "done: 400 steps; stepping" in log
    assert "\r" not in result.stderr


def test_quiet_run_is_silent_but_logs(aggregates, tmp_path, monkeypatch):
    monkeypatch.setattr(driver.RunLog, "LINE_EVERY_S", 0.0)
    deck = small_run(aggregates, tmp_path)
    result = CliRunner().invoke(main, ["run", str(deck), "-o", str(tmp_path / "out"), "--quiet"])
    assert result.exit_code == 0 and result.stderr == ""
    assert "step 400/400" in (tmp_path / "out" / "run.log").read_text()


def test_cold_cache_says_it_compiles_and_how_long(aggregates, tmp_path, monkeypatch):
    really_warm = driver.engine_cache_is_warm
    monkeypatch.setattr(driver, "engine_cache_is_warm", lambda: False)
    deck = small_run(aggregates, tmp_path)
    result = CliRunner().invoke(main, ["run", str(deck), "-o", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "compiling the engine once for this machine, about a minute" in result.stderr
    assert "compiled in" in result.stderr
    assert really_warm()  # this session's engine is compiled, and its cache found


def test_summary_splits_the_time_and_counts_stepping_only(aggregates, tmp_path):
    deck = small_run(aggregates, tmp_path)
    result = CliRunner().invoke(main, ["run", str(deck), "-o", str(tmp_path / "out"), "--quiet"])
    assert result.exit_code == 0, result.output
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    t = s["timings"]
    assert set(t) == {"setup_s", "compile_s", "stepping_s", "analysis_s", "dumps_s", "final_s", "dumps"}
    assert t["dumps"] == 5 and all(t[k] >= 0 for k in t)
    assert t["stepping_s"] == s["wall_time_s"]
    assert s["particle_steps_per_s"] == s["n_particles"] * s["steps_done"] / t["stepping_s"]


CRASHING_WRITER = """
import os, sys
import numpy as np
from sootdem_cli.io.h5md import TrajectoryWriter
w = TrajectoryWriter(sys.argv[1], 3, parameters_toml="", version="0", seed=0, command_line="", flush_every_s=1e9)
x = np.zeros((3, 3))
for step in range(3):
    w.append_frame(step, 1e-12 * step, x + step, observables={"e": float(step)}, necks=[[0, 1]])
w.flush()   # the driver flushes before it reports progress: these three are reported
for step in range(3, 6):
    w.append_frame(step, 1e-12 * step, x + step, observables={"e": float(step)}, necks=[[0, 1]])
os._exit(1)  # a crash: no close, no flush
"""


def test_a_crash_leaves_every_flushed_frame_readable(tmp_path):
    path = tmp_path / "t.h5"
    proc = subprocess.run([sys.executable, "-c", CRASHING_WRITER, str(path)])
    assert proc.returncode == 1
    with TrajectoryReader(path) as r:
        assert r.n_frames == 3 and r.steps.tolist() == [0, 1, 2]
        # Positions are stored in nm and read back in m: equal to round-off (docs/outputs.md).
        np.testing.assert_allclose(r.frame(2)["positions"], 2.0, rtol=1e-15, atol=0.0)
        assert r.observable("e")[2].tolist() == [0.0, 1.0, 2.0]


def test_batched_frames_equal_frames_written_one_by_one(tmp_path):
    x = np.arange(12.0).reshape(4, 3)
    files = []
    for every in (0.0, 1e9):
        path = tmp_path / f"t{every}.h5"
        with TrajectoryWriter(path, 4, parameters_toml="", version="0", seed=0, command_line="",
                              flush_every_s=every) as w:
            for step in range(5):
                necks = [[0, 1], [1, 2], [2, 3]][: 3 - step % 2 + (step == 4)]
                w.append_frame(step, step * 1e-12, x * step, x, x, np.ones(4), np.arange(4), necks=necks,
                               neck_data={"strength": np.arange(len(necks), dtype=float)},
                               observables={"e": float(step), "v": np.ones(2) * step})
        files.append(path)
    with TrajectoryReader(files[0]) as a, TrajectoryReader(files[1]) as b:
        assert a.n_frames == b.n_frames == 5
        for k in range(5):
            fa, fb = a.frame(k), b.frame(k)
            assert np.array_equal(fa["positions"], fb["positions"]) and np.array_equal(fa["necks"], fb["necks"])
            assert np.array_equal(fa["neck_data"]["strength"], fb["neck_data"]["strength"])
        for name in ("e", "v"):
            assert all(np.array_equal(p, q) for p, q in zip(a.observable(name), b.observable(name)))
