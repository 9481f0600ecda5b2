"""An interrupted run, resumed from its checkpoint, writes the trajectory an uninterrupted run writes: bit for bit."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from sootdem_cli.deck.load import load_deck
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.errors import RunError
from sootdem_cli.io.aggregates import Aggregate, write_aggregate
from sootdem_cli.modes import driver, resume, run_deck

R = 14e-9


def chain_with_branch(tmp_path):
    x = [[2 * R * i, 0.0, 0.0] for i in range(6)] + [[4 * R, 2 * R, 0.0], [4 * R, 4 * R, 0.0]]
    path = tmp_path / "agg.h5"
    write_aggregate(path, Aggregate(positions=np.array(x), radii=np.full(len(x), R)), type="h5")
    return path


DECK = """
mode = "restructure"
[run]
dt = 5e-14
t_tot = 2e-10
n_dumps = 8
r_verlet = 70e-9
rng_seed = 3
[aggregate]
path = "{agg}"
[contact]
[neck]
frac_necks = 0.5
[vdw]
[coating]
f_coat_max = 1e-10
f_coat_cutoff = 56e-9
f_coat_drop_rate = 178571429.0
"""


class _StopAfter:
    """Stands in for the SIGINT handler: reports a signal once the run has passed ``step``."""

    def __init__(self, sim_holder, step):
        self.sim_holder = sim_holder
        self.step = step
        self.caught = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _datasets(path):
    out = {}
    with h5py.File(path, "r") as h5:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and not name.startswith("parameters"):
                out[name] = obj[()]
        h5.visititems(visit)
    return out


AFM_DECK = """
mode = "afm"
[run]
dt = 5e-14
t_tot = 2e-10
n_dumps = 8
r_verlet = 42e-9
[aggregate]
path = "{agg}"
[contact]
[neck]
[vdw]
[substrate]
[tip]
t_reversal = 1e-10
n_force_pts = 400
[afm]
target = 2
"""


# The load comes at step 400, before the interruption: the checkpoint carries deform's unloaded twin.
DEFORM_DECK = """
mode = "deform"
[run]
dt = 5e-14
t_tot = 2e-10
n_dumps = 8
r_verlet = 70e-9
[aggregate]
path = "{agg}"
[contact]
[neck]
[vdw]
[deform]
applied_force_magnitude = 2e-9
relax_time = 2e-11
"""


def chain_on_substrate(tmp_path):
    """A row of six primaries resting 0.5 nm above the substrate."""
    x = [[2 * R * (i - 2.5), 0.0, R + 0.5e-9] for i in range(6)]
    path = tmp_path / "agg_on_substrate.h5"
    write_aggregate(path, Aggregate(positions=np.array(x), radii=np.full(len(x), R)), type="h5")
    return path


@pytest.mark.physics
@pytest.mark.parametrize("case", ["restructure", "afm", "deform"])
def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, monkeypatch, case):
    """... and for the AFM mode its finely sampled force curve too (observables written with the frames,
    the force-curve file, the sawtooth summary); for deform the load-caused neck energies, which need the
    unloaded twin back from the checkpoint."""
    agg = chain_on_substrate(tmp_path) if case == "afm" else chain_with_branch(tmp_path)
    deck_path = tmp_path / "deck.toml"
    deck_path.write_text({"restructure": DECK, "afm": AFM_DECK, "deform": DEFORM_DECK}[case].format(agg=agg))
    whole = tmp_path / "whole"
    run_deck(load_deck(deck_path), whole, quiet=True)

    # Interrupt the second run between two compiled chunks, away from any dump.
    part = tmp_path / "part"
    holder = {}
    original_run = driver.ModeRun.run

    def run_and_remember(self, resume=False):
        holder["run"] = self
        return original_run(self, resume=resume)

    class Interrupt(_StopAfter):
        @property
        def caught(self):
            run = holder.get("run")
            sim = getattr(run, "sim", None)
            return "SIGINT" if sim is not None and sim.step >= 1337 else None

        @caught.setter
        def caught(self, value):
            pass

    monkeypatch.setattr(driver.ModeRun, "run", run_and_remember)
    monkeypatch.setattr(driver, "_StopSignal", lambda: Interrupt(holder, 1337))
    monkeypatch.setattr(driver, "CHUNK_WALL_SECONDS", 1e-4)  # small chunks: the stop lands mid-interval
    with pytest.raises(RunError, match="interrupted"):
        run_deck(load_deck(deck_path), part, quiet=True)
    summary = json.loads((part / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert (part / "checkpoint.h5").exists()
    stopped_at = summary["steps_done"]
    assert 1337 <= stopped_at < 4000
    monkeypatch.undo()

    resume(part, quiet=True)
    assert not (part / "checkpoint.h5").exists()
    a, b = _datasets(whole / "trajectory.h5"), _datasets(part / "trajectory.h5")
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    for name in ("state_final.h5",):
        sa, sb = _datasets(whole / name), _datasets(part / name)
        for key in sa:
            np.testing.assert_array_equal(sa[key], sb[key], err_msg=key)
    final = json.loads((part / "summary.json").read_text())
    assert final["status"] == "completed"
    expected = json.loads((whole / "summary.json").read_text())["results"]
    if case == "restructure":
        assert final["results"]["morphology_final"] == expected["morphology_final"]
    else:
        if case == "afm":
            assert any("tip_force_curve" in name for name in a)
        else:
            assert expected["load_tensile_total_J"] > 0.0
        csvs = sorted(f.name for f in whole.glob("*.csv"))
        assert csvs and csvs == sorted(f.name for f in part.glob("*.csv"))
        for name in csvs:
            assert (whole / name).read_text() == (part / name).read_text(), name
        assert final["results"] == expected


def test_resume_without_checkpoint_is_a_clear_error(tmp_path):
    from sootdem_cli.errors import DeckError

    with pytest.raises(DeckError, match="deck.toml"):
        resume(tmp_path)


# --- real signals: SIGINT and SIGTERM through the run's own handler, SIGKILL of the process ---------------

SIGNAL_DECK = DECK.replace("t_tot = 2e-10", "t_tot = 1e-10").replace("n_dumps = 8", "n_dumps = 10") + """
[output]
checkpoint_every = 3e-11
"""


@pytest.fixture(scope="module")
def signal_case(tmp_path_factory):
    """The deck (2000 steps, a frame every 200, a checkpoint every 600) and its uninterrupted trajectory."""
    folder = tmp_path_factory.mktemp("signals")
    agg = chain_with_branch(folder)
    deck_path = folder / "deck.toml"
    deck_path.write_text(SIGNAL_DECK.format(agg=agg))
    whole = folder / "whole"
    run_deck(load_deck(deck_path), whole, quiet=True)
    return deck_path, whole


def _same_trajectory(whole, part):
    a, b = _datasets(whole / "trajectory.h5"), _datasets(part / "trajectory.h5")
    assert a.keys() == b.keys()
    steps = a["particles/primaries/position/step"]
    assert len(steps) == 11 and np.array_equal(steps, b["particles/primaries/position/step"])
    for name in a:  # every dataset, so every frame of each
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    frames = sorted(p.name for p in (part / "frames").iterdir())
    assert frames == sorted(p.name for p in (whole / "frames").iterdir()) and len(frames) == 11
    assert (part / "frames.pvd").read_text() == (whole / "frames.pvd").read_text()


@pytest.mark.parametrize("signum, at_dump", [(signal.SIGINT, True), (signal.SIGTERM, False)],
                         ids=["SIGINT-at-a-dump", "SIGTERM-between-dumps"])
def test_signal_then_resume_equals_uninterrupted_frame_by_frame(tmp_path, monkeypatch, signal_case, signum,
                                                                 at_dump):
    deck_path, whole = signal_case
    original = Simulation.run
    sent = []

    def run_then_signal(self, n):
        done = original(self, n)
        due = self.step == 1000 if at_dump else (self.step > 1000 and self.step % 200 != 0)
        if due and not sent:
            sent.append(self.step)
            os.kill(os.getpid(), signum)  # the driver's handler turns it into a stop between chunks
        return done

    monkeypatch.setattr(Simulation, "run", run_then_signal)
    monkeypatch.setattr(driver, "CHUNK_WALL_SECONDS", 1e-4)  # small chunks: the signal lands where asked
    part = tmp_path / "part"
    with pytest.raises(RunError, match=f"interrupted by {signal.Signals(signum).name}"):
        run_deck(load_deck(deck_path), part, quiet=True)
    monkeypatch.undo()
    assert sent and json.loads((part / "summary.json").read_text())["status"] == "interrupted"
    resume(part, quiet=True)
    _same_trajectory(whole, part)


def _killed_after_a_checkpoint(tmp_path, deck_path):
    """A run of ``deck_path`` killed (SIGKILL) at step 1100, after its checkpoint at 600; returns its folder."""
    part = tmp_path / "part"
    script = tmp_path / "killed.py"
    script.write_text(textwrap.dedent(f"""
        import os, signal, sys
        from sootdem_cli.engine.simulation import Simulation
        from sootdem_cli.modes import driver
        original = Simulation.run
        def run(self, n):
            done = original(self, n)
            if self.step >= 1100:  # after the checkpoint at 600 and the frames at 800 and 1000
                os.kill(os.getpid(), signal.SIGKILL)
            return done
        Simulation.run = run
        driver.CHUNK_WALL_SECONDS = 1e-4
        from sootdem_cli.cli import main
        main(["run", {str(deck_path)!r}, "-o", {str(part)!r}, "--quiet"])
    """))
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    return part


def test_sigkill_then_resume_from_the_periodic_checkpoint(tmp_path, signal_case):
    deck_path, whole = signal_case
    part = _killed_after_a_checkpoint(tmp_path, deck_path)
    with h5py.File(part / "checkpoint.h5", "r") as h5:
        assert int(h5["_step"][()]) == 600
    with h5py.File(part / "trajectory.h5", "r") as h5:  # frames past the checkpoint (if flushed) are dropped
        assert h5["particles/primaries/position/step"][-1] >= 600
    resume(part, quiet=True)
    _same_trajectory(whole, part)


def test_a_checkpoint_of_another_engine_version_is_a_clear_error(tmp_path, signal_case):
    """A checkpoint that lacks one of this engine's arrays (one written before Pairs.hslot existed) is
    refused with the file, the array and the fix, not restored in part."""
    from sootdem_cli.errors import DeckError

    deck_path, _ = signal_case
    part = _killed_after_a_checkpoint(tmp_path, deck_path)
    with h5py.File(part / "checkpoint.h5", "a") as h5:
        del h5["pairs.hslot"]
    with pytest.raises(DeckError, match=r"another version of sootdem's engine \(it has no pairs\.hslot\)") as err:
        resume(part, quiet=True)
    assert "checkpoint.h5" in str(err.value) and "--overwrite" in str(err.value)
