"""Golden trajectories: short runs of the example decks in inputs/ are bit-identical to files recorded earlier.

The guard of refactors that must not change a single bit of physics (issue 16): each example deck with time
steps runs for a few thousand steps (``SHORTENED``), and every number it writes that does not measure wall time
is compared exactly (no tolerance) with tests/data/golden/<deck>.npz and .json: every dataset of trajectory.h5
under particles/ and observables/ (positions, velocities, angular velocities, radii, necks, energy ledger,
per-neck energies of every frame), every dataset of state_final.h5, the mode's CSV files, and the summary's
counters, energies, steps and results. The chained decks run on what the decks before them wrote, as the
example chain does (neck -> deform, deposit -> afm). Scenes those runs do not build (the coating sphere and
hemisphere, the wetted substrate, breaking thresholds, the published physics, the tabulated soft force) are
guarded by their packed parameters and positions (tests/data/golden/scenes.npz).

The golden files were recorded from commit 8508e5c's code, on the 2-core x86-64 VM the project is developed
on, with one thread (run.threads = 1 below: the serial loop's arithmetic; tests/test_threads.py holds the
threaded loop to it). numba compiles without fast-math, so the
results hold across x86-64 CPUs; a different libm or numpy build may still move a last bit, in which case the
recording (not the code under test) has to be redone from the unchanged code:

    .venv/bin/python tests/test_golden.py --record          # rewrites tests/data/golden/ from the code it imports

A change that is meant to change the physics re-records them in the same commit and says so.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).resolve().parent / "data" / "golden"

# deck -> the --set overrides that shorten it to seconds (a few thousand steps; the deposit and AFM runs are
# long enough for the aggregate to touch the substrate, the deform run for the load to be applied).
SHORTENED: dict[str, dict] = {
    "neck_example": {"run.threads": 1},
    "generate_tunable_example": {"run.threads": 1},
    "generate_example": {"run.threads": 1, "run.t_tot": 3e-9, "run.n_dumps": 5},
    # (These two were pinned while their decks rebuilt the list every 20 steps, as the published decks do; the
    # decks now use the skin test, whose trajectory is the same: test_skin_test_gives_the_pinned_trajectory.)
    "deposit_example": {"run.threads": 1, "run.t_tot": 4e-9, "run.n_dumps": 5, "run.neighbor_update_period": 20},
    "afm_example": {"run.threads": 1, "run.t_tot": 6e-9, "run.n_dumps": 5, "tip.n_force_pts": 100,
                    "run.neighbor_update_period": 20},
    "deform_example": {"run.threads": 1, "run.t_tot": 4e-10, "run.n_dumps": 4, "deform.relax_time": 1e-10},
    "restructure_example": {"run.threads": 1, "run.t_tot": 2e-10, "run.n_dumps": 4},
}

# The summary's entries that are results of the physics (the rest are wall times, paths, versions).
SUMMARY_KEYS = ("n_particles", "n_steps", "steps_done", "dt", "t_end", "status", "stop_reason", "active_effects",
                "counters", "energies", "energy_balance_error", "results", "threads", "rng_seed")


def run_example(name: str, work: Path) -> Path:
    """Run the shortened example deck ``name`` from a copy of inputs/ under ``work``; its output folder."""
    from sootdem_cli.api import load_deck
    from sootdem_cli.errors import RunError
    from sootdem_cli.modes import run_deck

    inputs = work / "inputs"
    if not inputs.exists():
        shutil.copytree(ROOT / "inputs", inputs, ignore=shutil.ignore_patterns("studies"))
    deck = load_deck(inputs / f"{name}.toml", SHORTENED[name])
    outdir = inputs / name
    try:
        run_deck(deck, outdir, quiet=True)
    except RunError:
        # generate_example stops short of coagulation by design here: it says so and still writes its files.
        if name != "generate_example":
            raise
    return outdir


def _h5_arrays(path: Path, prefix: str, groups: tuple[str, ...] | None) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as h5:
        def visit(key, obj):
            if isinstance(obj, h5py.Dataset) and (groups is None or key.split("/")[0] in groups):
                value = obj[()]
                if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
                    out[f"{prefix}{key}"] = value
                elif np.isscalar(value) and not isinstance(value, (bytes, str)):
                    out[f"{prefix}{key}"] = np.asarray(value)
        h5.visititems(visit)
    return out


def observed(outdir: Path) -> tuple[dict[str, np.ndarray], dict]:
    """What a run wrote that the golden files hold: (arrays, JSON-able record)."""
    arrays: dict[str, np.ndarray] = {}
    if (outdir / "trajectory.h5").is_file():
        arrays.update(_h5_arrays(outdir / "trajectory.h5", "trajectory/", ("particles", "observables")))
    arrays.update(_h5_arrays(outdir / "state_final.h5", "state_final/", None))
    summary = json.loads((outdir / "summary.json").read_text())
    record = {"summary": {k: summary.get(k) for k in SUMMARY_KEYS},
              "csv": {f.name: f.read_text() for f in sorted(outdir.glob("*.csv"))}}
    return arrays, record


# Scenes the short runs above do not build, whose packed parameters must not change either: deck ->
# overrides of the example deck it starts from.
SCENES: dict[str, tuple[str, list[str]]] = {
    "sphere": ("restructure_example", ['coating.model="sphere"', "coating.drag_coefficient=1e-9"]),
    "hemisphere": ("restructure_example", ['coating.model="hemisphere"', "coating.drag_coefficient=1e-9",
                                           "substrate.size=7e-7"]),
    "wet_substrate": ("restructure_example", ["coating.wet_substrate=true", "substrate.size=7e-7"]),
    "breaking_thresholds": ("restructure_example", ["neck.psi_n=1e-16", "neck.psi_t=2e-16"]),
    # (Pinned while the deposition example rebuilt its list every 20 steps, as the published deck does.)
    "reference_physics": ("deposit_example", ['model.physics="reference"', "run.neighbor_update_period=20"]),
    # (Pinned before run.soft_split existed: its packed vector has no split gap.)
    "soft_table": ("restructure_example", ["run.soft_table=4096", "run.soft_interval=5", "run.soft_split=0.0"]),
}


# The golden P vectors hold the 96 named slots and then the soft table: the layout before the registry's
# extension slots (params.EXTENSION_SLOTS, 96-127), which no scene of SCENES uses.
GOLDEN_NAMED_SLOTS = 96


def scene_vectors() -> dict[str, np.ndarray]:
    """The packed parameters (P, IP) and positions of every scene of SCENES, as `sootdem run` builds them
    (P in the golden layout, GOLDEN_NAMED_SLOTS)."""
    from sootdem_cli.api import load_deck
    from sootdem_cli.engine import params as p
    from sootdem_cli.modes import run_scene

    out = {}
    for name, (deck, overrides) in SCENES.items():
        scene = run_scene(load_deck(ROOT / "inputs" / f"{deck}.toml", overrides))
        assert not scene.P[GOLDEN_NAMED_SLOTS:p.N_P].any(), name
        P = np.concatenate([scene.P[:GOLDEN_NAMED_SLOTS], scene.P[p.N_P:]])
        out.update({f"{name}/P": P, f"{name}/IP": scene.IP, f"{name}/x": scene.x})
    return out


def test_scene_packing_is_bit_identical():
    got = scene_vectors()
    with np.load(GOLDEN / "scenes.npz") as golden:
        assert sorted(golden.files) == sorted(got)
        differing = [k for k in golden.files if not np.array_equal(golden[k], got[k])]
    assert not differing, f"packed parameters differ from the golden files: {differing}"


def record() -> None:
    """Rewrite the golden files from this checkout's code (every deck: the chained ones need the others)."""
    import tempfile

    GOLDEN.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN / "scenes.npz", **scene_vectors())
    with tempfile.TemporaryDirectory() as tmp:
        for name in SHORTENED:
            arrays, rec = observed(run_example(name, Path(tmp)))
            np.savez_compressed(GOLDEN / f"{name}.npz", **arrays)
            (GOLDEN / f"{name}.json").write_text(json.dumps(rec, indent=1, sort_keys=True) + "\n")
            print(f"{name}: {len(arrays)} arrays, {sum(a.size for a in arrays.values())} numbers")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("golden")


# In chain order: a deck runs after the one whose output it loads.
@pytest.mark.parametrize("name", list(SHORTENED))
def test_example_deck_is_bit_identical(name, work):
    arrays, rec = observed(run_example(name, work))
    with np.load(GOLDEN / f"{name}.npz") as golden:
        expected = {k: golden[k] for k in golden.files}
    assert sorted(arrays) == sorted(expected), set(arrays) ^ set(expected)
    differing = []
    for key, want in expected.items():
        got = arrays[key]
        if got.dtype != want.dtype or got.shape != want.shape or not np.array_equal(got, want, equal_nan=True):
            differing.append(key)
    assert not differing, f"{name}: not bit-identical to the golden files: {differing}"
    want = json.loads((GOLDEN / f"{name}.json").read_text())
    # Through JSON both ways, so that tuples and lists compare alike.
    got = json.loads(json.dumps(rec, sort_keys=True))
    for part in ("summary", "csv"):
        for key in sorted(set(want[part]) | set(got[part])):
            assert got[part].get(key) == want[part].get(key), f"{name}: {part} {key} differs from the golden file"


def test_skin_test_gives_the_pinned_trajectory(work):
    """The deposition example as shipped (the skin-tested list) writes the trajectory that its golden run with
    the published rebuild period of 20 steps wrote, bit for bit: only the count of rebuilds differs."""
    from sootdem_cli.api import load_deck
    from sootdem_cli.modes import run_deck

    if not (work / "inputs").exists():
        shutil.copytree(ROOT / "inputs", work / "inputs", ignore=shutil.ignore_patterns("studies"))
    shortened = {k: v for k, v in SHORTENED["deposit_example"].items() if k != "run.neighbor_update_period"}
    deck = load_deck(work / "inputs" / "deposit_example.toml", shortened)
    assert deck.get("run", "neighbor_update_period") is None
    outdir = work / "deposit_skin_test"
    run_deck(deck, outdir, quiet=True)
    arrays, rec = observed(outdir)
    with np.load(GOLDEN / "deposit_example.npz") as golden:
        differing = [k for k in golden.files if not np.array_equal(arrays[k], golden[k], equal_nan=True)]
    assert not differing and sorted(arrays) == sorted(golden.files), differing
    want = json.loads((GOLDEN / "deposit_example.json").read_text())["summary"]
    got = json.loads(json.dumps(rec, sort_keys=True))["summary"]
    assert got["counters"].pop("neighbor_rebuilds") < want["counters"].pop("neighbor_rebuilds")
    assert got == want


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        sys.exit("usage: python tests/test_golden.py --record")
    record()
