"""An interrupted run, resumed from its checkpoint, writes the trajectory an uninterrupted run writes: bit for bit."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from sootdem_cli.deck.load import load_deck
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


@pytest.mark.physics
def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, monkeypatch):
    agg = chain_with_branch(tmp_path)
    deck_path = tmp_path / "deck.toml"
    deck_path.write_text(DECK.format(agg=agg))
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
    assert final["results"]["morphology_final"] == json.loads((whole / "summary.json").read_text())["results"][
        "morphology_final"]


def test_resume_without_checkpoint_is_a_clear_error(tmp_path):
    from sootdem_cli.errors import DeckError

    with pytest.raises(DeckError, match="deck.toml"):
        resume(tmp_path)
