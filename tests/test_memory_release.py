"""A large run hands the memory its set-up and its dumps freed back to the system (driver.release_freed_memory,
from RELEASE_MIN_PARTICLES primaries on): the run writes the same bits as without it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from sootdem_cli.deck.load import load_deck
from sootdem_cli.modes import driver, run_deck
from tests.test_resume import _datasets

ROOT = Path(__file__).resolve().parents[1]
SHORT = ("run.threads=1", "run.t_tot=2e-10", "run.n_dumps=4")


def test_released_memory_changes_no_output(tmp_path, monkeypatch):
    inputs = tmp_path / "inputs"
    shutil.copytree(ROOT / "inputs", inputs, ignore=shutil.ignore_patterns("studies", "*_example"))
    calls = []
    release = driver.release_freed_memory

    def counted():
        calls.append(1)
        release()

    monkeypatch.setattr(driver, "release_freed_memory", counted)
    outputs = {}
    for name, threshold in (("kept", 10 ** 12), ("released", 1)):
        monkeypatch.setattr(driver, "RELEASE_MIN_PARTICLES", threshold)
        outputs[name] = tmp_path / name
        run_deck(load_deck(inputs / "deposit_example.toml", SHORT), outputs[name], quiet=True)
        if name == "kept":
            assert not calls
    # After the set-up, after the simulation's, and in each of the 5 frames (frame 0 and 4 dumps) after the
    # analysis, after the trajectory's write and after the VTU write.
    assert len(calls) == 17
    a, b = (_datasets(outputs[k] / "trajectory.h5") for k in ("kept", "released"))
    assert a.keys() == b.keys() and any(k.startswith("particles/") for k in a)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    sa, sb = (_datasets(outputs[k] / "state_final.h5") for k in ("kept", "released"))
    for key in sa:
        np.testing.assert_array_equal(sa[key], sb[key], err_msg=key)
    ja, jb = (json.loads((outputs[k] / "summary.json").read_text()) for k in ("kept", "released"))
    for key in ("energies", "counters", "results", "steps_done"):
        assert ja[key] == jb[key], key
