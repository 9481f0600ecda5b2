"""Sweeps: expansion, local and Dask execution, resume, failures, and collecting the statistics."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from sootdem_cli.ensemble.collect import AFM_FEATURES, collect, feature_unit, lognormal_fit
from sootdem_cli.ensemble.commands import collect_cmd, sweep_cmd
from sootdem_cli.ensemble.executors import RUNNER_ENV, execute_run, run_sweep
from sootdem_cli.ensemble.sweep import AGGREGATE_KEY, SEED_KEY, expand, load_sweep, prepare
from sootdem_cli.errors import DeckError

FAKE = f"{Path(__file__).with_name('ensemble_fake_runner.py')}:run"

DECK = """\
mode = "restructure"

[run]
dt = 5e-14
t_tot = 5e-10
n_dumps = 10

[aggregate]
path = "agg.vtk"

[contact]
k_n = 1e4

[coating]
f_coat_max = 1e-11
f_coat_cutoff = 5.6e-8
"""


@pytest.fixture
def project(tmp_path):
    """A folder with a base deck and three (empty) aggregate files; the fake runner never reads them."""
    (tmp_path / "aggs").mkdir()
    for name in ("agg.vtk", "aggs/a1.vtk", "aggs/a2.vtk", "aggs/a3.vtk"):
        (tmp_path / name).write_text("")
    (tmp_path / "base.toml").write_text(DECK)
    return tmp_path


def write_sweep(folder: Path, body: str, name: str = "sweep.toml") -> Path:
    path = folder / name
    path.write_text('base = "base.toml"\n' + body)
    return path


def values(runs, key):
    return [r.values[key] for r in runs]


# --- threads of the local pool's workers -------------------------------------------------------------

def test_worker_threads_share_the_cores():
    from sootdem_cli.ensemble.worker_env import worker_threads

    assert [worker_threads(2, j) for j in (1, 2, 3, 8)] == [2, 1, 1, 1]
    assert worker_threads(16, 3) == 5 and worker_threads(1, 1) == 1


def test_pool_workers_get_one_thread_each_when_jobs_fill_the_cores(project, monkeypatch):
    # jobs >= cores: every library that starts threads of its own (numba, OpenMP, OpenBLAS) gets one
    # thread per worker, set before the worker loads numpy (OpenBLAS sizes its pool then).
    from sootdem_cli.ensemble.executors import default_jobs
    from sootdem_cli.ensemble.worker_env import THREAD_VARIABLES

    for name in THREAD_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    sweep = prepare(load_sweep(write_sweep(project, "[sweep]\nn_seeds = 2\n")), project / "out")
    runner = f"{Path(__file__).with_name('ensemble_fake_runner.py')}:thread_runner"
    outcome = run_sweep(sweep, jobs=max(2, default_jobs()), runner=runner, quiet=True)
    assert outcome.count("ok") == 2
    for run in sweep.runs:
        report = json.loads((run.outdir / "summary.json").read_text())["threads_report"]
        assert report["numba_threads"] == 1
        assert all(report[name] == "1" for name in THREAD_VARIABLES)
        assert report["blas_threads"] in (None, [1])


# --- expansion ------------------------------------------------------------------------------------------

def test_grid_expansion_seeds_fastest(project):
    spec = load_sweep(write_sweep(project, """
[sweep]
mode = "grid"
n_seeds = 2
seed_start = 5
[vary]
"contact.k_n" = [1e4, 2e4]
"coating.f_coat_max" = [1e-11, 2e-11, 3e-11]
"""))
    runs = expand(spec)
    assert len(runs) == 12
    assert [r.id for r in runs] == [f"run_{i:04d}" for i in range(12)]
    assert values(runs, SEED_KEY) == [5, 6] * 6
    assert values(runs, "coating.f_coat_max")[:6] == [1e-11, 1e-11, 2e-11, 2e-11, 3e-11, 3e-11]
    assert values(runs, "contact.k_n") == [1e4] * 6 + [2e4] * 6
    assert list(runs[0].values) == ["contact.k_n", "coating.f_coat_max", SEED_KEY]
    assert spec.group_keys == ["contact.k_n", "coating.f_coat_max"]
    assert runs[3].overrides() == ["contact.k_n=10000.0", "coating.f_coat_max=2e-11", "run.rng_seed=6"]


def test_zip_expansion_crosses_seeds_and_named_keys(project):
    spec = load_sweep(write_sweep(project, """
[sweep]
mode = "zip"
seeds = [3, 7]
cross = ["aggregates"]
[vary]
"contact.k_n" = [1e4, 2e4, 3e4]
"coating.f_coat_max" = [1e-11, 2e-11, 3e-11]
aggregates = ["aggs/a1.vtk", "aggs/a2.vtk"]
"""))
    runs = expand(spec)
    assert len(runs) == 3 * 2 * 2
    pairs = {(r.values["contact.k_n"], r.values["coating.f_coat_max"]) for r in runs}
    assert pairs == {(1e4, 1e-11), (2e4, 2e-11), (3e4, 3e-11)}
    assert values(runs, SEED_KEY)[:4] == [3, 7, 3, 7]
    assert [Path(p).name for p in values(runs, AGGREGATE_KEY)[:4]] == ["a1.vtk", "a1.vtk", "a2.vtk", "a2.vtk"]
    assert all(Path(p).is_absolute() for p in values(runs, AGGREGATE_KEY))
    assert spec.group_keys == ["contact.k_n", "coating.f_coat_max"]


def test_zip_of_seed_list_written_in_vary(project):
    spec = load_sweep(write_sweep(project, """
[sweep]
mode = "zip"
[vary]
"contact.k_n" = [1e4, 2e4]
"run.rng_seed" = [11, 12]
"""))
    runs = expand(spec)
    assert [(r.values["contact.k_n"], r.values[SEED_KEY]) for r in runs] == [(1e4, 11), (2e4, 12)]


def test_ranges_and_aggregate_glob(project):
    spec = load_sweep(write_sweep(project, """
[vary]
"neck.frac_necks" = { start = 0.0, stop = 1.0, step = 0.25 }
"contact.k_n" = { start = 1e3, stop = 1e5, num = 3, log = true }
"coating.f_coat_max" = { start = 1e-11, stop = 3e-11, num = 3 }
"run.n_dumps" = { start = 10, stop = 30, step = 10 }
aggregates = "aggs/*.vtk"
"""))
    assert spec.vary["neck.frac_necks"] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert spec.vary["contact.k_n"] == [1e3, 1e4, 1e5]
    assert spec.vary["coating.f_coat_max"] == [1e-11, 2e-11, 3e-11]
    assert spec.vary["run.n_dumps"] == [10, 20, 30]
    assert [Path(p).name for p in spec.vary[AGGREGATE_KEY]] == ["a1.vtk", "a2.vtk", "a3.vtk"]
    assert len(expand(spec)) == 5 * 3 * 3 * 3 * 3
    assert spec.seed_key is None and expand(spec)[0].values.get(SEED_KEY) is None


def test_no_vary_is_one_run_of_the_base_deck(project):
    runs = expand(load_sweep(write_sweep(project, "")))
    assert len(runs) == 1 and runs[0].values == {} and runs[0].overrides() == []


@pytest.mark.parametrize("body, where, what", [
    ('[vary]\n"contact.kn" = [1]\n', 'vary."contact.kn"', "contact.k_n"),
    ('[vary]\n"contakt.k_n" = [1]\n', 'vary."contakt.k_n"', "unknown table"),
    ('[vary]\n"contact.k_n" = []\n', 'vary."contact.k_n"', "empty"),
    ('[vary]\n"contact.k_n" = { start = 1, stop = 2 }\n', 'vary."contact.k_n"', "one of num and step"),
    ('[vary]\n"contact.k_n" = { start = 1, stop = 2, step = -1 }\n', 'vary."contact.k_n"', "flip"),
    ('[vary]\naggregates = ["missing.vtk"]\n', "vary.aggregates", "not found"),
    ('[vary]\naggregates = "none/*.vtk"\n', "vary.aggregates", "no file matches"),
    ('[sweep]\nmode = "cartesian"\n', "sweep.mode", "grid"),
    ('[sweep]\nn_seeds = 0\n', "sweep.n_seeds", ">= 1"),
    ('[sweep]\nseeds = [1, 1]\n', "sweep.seeds", "repeat"),
    ('[sweep]\nseeds = [1]\nn_seeds = 2\n', "sweep.n_seeds", "not both"),
    ('[sweep]\nseeds = [1]\n[vary]\n"run.rng_seed" = [1, 2]\n', "sweep.seeds", "both"),
    ('[sweep]\nmode = "zip"\n[vary]\n"contact.k_n" = [1, 2]\n"contact.k_t" = [1, 2, 3]\n', "sweep.mode",
     "one length"),
    ('[sweep]\ncross = ["contact.k_n"]\n[vary]\n"contact.k_n" = [1, 2]\n', "sweep.cross", "zip"),
    ('[sweep]\njobs = 0\n', "sweep.jobs", ">= 1"),
    ('[sweep]\nn_seed = 3\n', "sweep.n_seed", "n_seeds"),
    ('n_seeds = 3\n', "n_seeds", "[sweep]"),
])
def test_bad_sweep_files_name_file_and_key(project, body, where, what):
    path = write_sweep(project, body)
    with pytest.raises(DeckError) as info:
        load_sweep(path)
    text = str(info.value)
    assert str(path) in text and where in text and what in text, text


def test_missing_base_deck(project):
    path = project / "s.toml"
    path.write_text('base = "nope.toml"\n')
    with pytest.raises(DeckError, match="base deck not found"):
        load_sweep(path)
    path.write_text('[vary]\n"contact.k_n" = [1]\n')
    with pytest.raises(DeckError, match="needs `base`"):
        load_sweep(path)


def test_a_bad_value_is_the_sweep_files_fault(project):
    path = write_sweep(project, '[vary]\n"contact.k_n" = [1e4, -5.0]\n')
    with pytest.raises(DeckError) as info:
        prepare(load_sweep(path), project / "out")
    text = str(info.value)
    assert str(path) in text and "run_0001" in text and "contact.k_n" in text and ":3" in text, text


# --- the sweep folder -----------------------------------------------------------------------------------

def test_prepare_writes_resolved_decks_and_manifest(project):
    spec = load_sweep(write_sweep(project, """
[sweep]
n_seeds = 2
[vary]
"contact.k_n" = [1e4, 2e4]
aggregates = ["aggs/a1.vtk"]
"""))
    sweep = prepare(spec, project / "out")
    assert sweep.deck_mode == "restructure" and len(sweep.runs) == 4
    manifest = json.loads((project / "out" / "sweep.json").read_text())
    assert manifest["keys"] == ["contact.k_n", AGGREGATE_KEY, SEED_KEY]
    assert manifest["group_keys"] == ["contact.k_n"]
    assert [r["id"] for r in manifest["runs"]] == ["run_0000", "run_0001", "run_0002", "run_0003"]
    deck = tomllib.loads((project / "out" / "runs" / "run_0003" / "deck.toml").read_text())
    assert deck["contact"]["k_n"] == 2e4 and deck["run"]["rng_seed"] == 1
    assert deck["aggregate"]["path"] == str(project / "aggs" / "a1.vtk")
    assert deck["coating"]["f_coat_max"] == 1e-11  # untouched base values stay


def test_growing_a_sweep_keeps_ids_and_refuses_a_changed_base(project):
    write_sweep(project, '[sweep]\nn_seeds = 2\n[vary]\n"contact.k_n" = [1e4, 2e4]\n')
    first = prepare(load_sweep(project / "sweep.toml"), project / "out")
    ids = {(r.values["contact.k_n"], r.values[SEED_KEY]): r.id for r in first.runs}
    write_sweep(project, '[sweep]\nn_seeds = 3\n[vary]\n"contact.k_n" = [1e4, 2e4]\n')
    second = prepare(load_sweep(project / "sweep.toml"), project / "out")
    for run in second.runs:
        key = (run.values["contact.k_n"], run.values[SEED_KEY])
        if key in ids:
            assert run.id == ids[key]
        else:
            assert run.id in ("run_0004", "run_0005")
    assert len({r.id for r in second.runs}) == 6

    (second.runs[0].outdir / "summary.json").write_text("{}")
    (project / "base.toml").write_text(DECK.replace("n_dumps = 10", "n_dumps = 20"))
    with pytest.raises(DeckError, match="different deck"):
        prepare(load_sweep(project / "sweep.toml"), project / "out")


# --- execution ------------------------------------------------------------------------------------------

EXEC_SWEEP = """
[sweep]
n_seeds = 2
[vary]
"contact.k_n" = [1e4, 2e4]
"contact.mu_t" = [1.0, 0.5]
aggregates = ["aggs/a1.vtk"]
"""


def summaries(folder: Path) -> dict[str, dict]:
    return {p.parent.name: json.loads(p.read_text()) for p in sorted((folder / "runs").glob("*/summary.json"))}


def test_local_pool_and_dask_give_identical_results(project):
    distributed = pytest.importorskip("distributed")
    spec = load_sweep(write_sweep(project, EXEC_SWEEP))
    local = run_sweep(prepare(spec, project / "local"), jobs=2, runner=FAKE, quiet=True)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        remote = run_sweep(prepare(spec, project / "dask"), scheduler=cluster.scheduler_address, runner=FAKE,
                           quiet=True)
    assert remote.executor.startswith("dask")
    for outcome in (local, remote):
        assert [r["id"] for r in outcome.results] == [f"run_{i:04d}" for i in range(8)]
        # mu_t = 0.5 fails on purpose: every such run is reported, every other one finishes.
        assert [r["status"] for r in outcome.results] == ["ok", "ok", "failed", "failed"] * 2
        assert all("synthetic failure" in r["error"] for r in outcome.failed)
    a, b = summaries(project / "local"), summaries(project / "dask")
    assert sorted(a) == sorted(b) == ["run_0000", "run_0001", "run_0004", "run_0005"]
    assert a == b
    assert a["run_0000"]["rng_seed"] == 0 and a["run_0001"]["rng_seed"] == 1
    assert a["run_0000"] != a["run_0001"]


def test_failing_run_is_reported_and_others_finish(project):
    path = write_sweep(project, EXEC_SWEEP)
    result = CliRunner().invoke(sweep_cmd, [str(path), "-o", str(project / "out"), "--jobs", "2"],
                                env={RUNNER_ENV: FAKE})
    assert result.exit_code == 1, result.output
    assert "4 of 8 runs failed" in result.output
    assert "run_0002" in result.output and "synthetic failure" in result.output
    err = (project / "out" / "runs" / "run_0002" / "error.txt").read_text()
    assert err.startswith("RuntimeError: synthetic failure") and "Traceback" in err
    assert sorted(summaries(project / "out")) == ["run_0000", "run_0001", "run_0004", "run_0005"]
    # A rerun retries only the failed runs (they fail again; the finished ones are not touched).
    before = (project / "out" / "runs" / "run_0000" / "calls.txt").read_text()
    again = run_sweep(prepare(load_sweep(path), project / "out"), jobs=2, runner=FAKE, quiet=True)
    assert again.count("skipped") == 4 and again.count("failed") == 4
    assert (project / "out" / "runs" / "run_0000" / "calls.txt").read_text() == before
    # The retry starts from a clean folder: the failed try's files (its calls.txt line) are gone.
    assert len((project / "out" / "runs" / "run_0002" / "calls.txt").read_text().split()) == 1
    assert (project / "out" / "runs" / "run_0002" / "error.txt").exists()


def test_execute_run_skips_only_finished_summaries(project):
    spec = load_sweep(write_sweep(project, '[sweep]\nn_seeds = 4\n'))
    sweep = prepare(spec, project / "out")
    first, second, third, fourth = sweep.runs
    assert execute_run(first.deck, first.outdir, FAKE)["status"] == "ok"
    assert execute_run(first.deck, first.outdir, FAKE)["status"] == "skipped"
    (second.outdir / "summary.json").write_text('{"mode": "restr')  # a run killed while writing
    (third.outdir / "summary.json").write_text('{"status": "running"}')  # killed while running
    (fourth.outdir / "summary.json").write_text('{"status": "stopped: steady"}')
    outcome = run_sweep(sweep, jobs=2, runner=FAKE, quiet=True)
    assert [r["status"] for r in outcome.results] == ["skipped", "ok", "ok", "skipped"]
    assert json.loads((second.outdir / "summary.json").read_text())["rng_seed"] == 1
    assert json.loads((third.outdir / "summary.json").read_text())["status"] == "completed"
    assert len((first.outdir / "calls.txt").read_text().split()) == 1


def test_a_crashing_worker_is_blamed_on_its_run_only(project):
    path = write_sweep(project, '[sweep]\nn_seeds = 3\n[vary]\n"contact.mu_t" = [1.0, 0.75]\n')
    outcome = run_sweep(prepare(load_sweep(path), project / "out"), jobs=2, runner=FAKE, quiet=True)
    assert [r["status"] for r in outcome.results] == ["ok"] * 3 + ["failed"] * 3
    assert all("worker process" in r["error"] for r in outcome.failed)
    assert (project / "out" / "runs" / "run_0004" / "error.txt").read_text().startswith("the worker process")


def test_a_run_that_leaves_a_failed_summary_is_failed_not_finished(project):
    sweep = prepare(load_sweep(write_sweep(project, '[vary]\n"contact.mu_t" = [1.0, 0.25]\n')), project / "out")
    outcome = run_sweep(sweep, jobs=1, runner=FAKE, quiet=True)
    assert [r["status"] for r in outcome.results] == ["ok", "failed"]
    assert "non-finite state" in outcome.results[1]["error"]
    again = run_sweep(sweep, jobs=1, runner=FAKE, quiet=True)
    assert [r["status"] for r in again.results] == ["skipped", "failed"]
    rows = collect(project / "out", plots=False).rows
    assert [r["status"] for r in rows] == ["ok", "failed"]
    assert rows[1]["error"].startswith("RuntimeError: non-finite state")
    assert rows[1]["summary.status"] == "failed"


def test_resume_after_a_killed_sweep(project):
    path = write_sweep(project, '[sweep]\nn_seeds = 6\n')
    out = project / "out"
    env = dict(os.environ, **{RUNNER_ENV: FAKE, "FAKE_RUNNER_SLEEP": "0.3"})
    code = "import sys; from sootdem_cli.ensemble.commands import sweep_cmd; sweep_cmd(sys.argv[1:])"
    proc = subprocess.Popen([sys.executable, "-c", code, str(path), "-o", str(out), "--jobs", "1", "--quiet"],
                            env=env, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(summaries(out) if (out / "runs").exists() else {}) < 2:
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its pool worker, as a killed batch job
        proc.wait()
    done = set(summaries(out))
    assert 2 <= len(done) < 6, done
    sweep = prepare(load_sweep(path), out)
    outcome = run_sweep(sweep, jobs=2, runner=FAKE, quiet=True)
    status = {r["id"]: r["status"] for r in outcome.results}
    assert {i for i, s in status.items() if s == "skipped"} == done
    assert {i for i, s in status.items() if s == "ok"} == {r.id for r in sweep.runs} - done
    for run_id in done:
        assert len((out / "runs" / run_id / "calls.txt").read_text().split()) == 1
    assert len(summaries(out)) == 6


# --- collecting -----------------------------------------------------------------------------------------

TRUE = {  # per group: feature -> (mode in the paper's unit, sigma), near the paper's bare and coated rows
    1e-11: {"F_max": (0.74, 0.38), "dF": (0.28, 0.64), "dF_final": (0.25, 0.72), "dx_initial": (0.18, 0.38),
            "dx": (0.05, 0.65), "dx_final": (0.08, 0.83), "E_total": (0.27, 0.38), "dE_initial": (0.07, 0.65),
            "dE": (0.03, 0.73), "dE_final": (0.04, 0.68)},
    2e-11: {"F_max": (1.16, 0.16), "dF": (0.58, 0.24), "dF_final": (0.52, 0.28), "dx_initial": (0.31, 0.23),
            "dx": (0.07, 0.39), "dx_final": (0.13, 0.74), "E_total": (0.52, 0.23), "dE_initial": (0.22, 0.35),
            "dE": (0.08, 0.39), "dE_final": (0.10, 1.49)},
}
LIST_FEATURES = ("dF", "dx", "dE")


def draw(rng, feature, mode, sigma, size=None):
    _unit, factor = feature_unit(feature)
    mu = math.log(mode / factor) + sigma ** 2  # mode = exp(mu - sigma^2), in SI
    return rng.lognormal(mu, sigma, size)


def test_lognormal_fit_recovers_the_papers_parameters():
    rng = np.random.default_rng(7)
    for truth in TRUE.values():
        for feature, (mode, sigma) in truth.items():
            fit = lognormal_fit(draw(rng, feature, mode, sigma, 2000))
            assert fit["sigma"] == pytest.approx(sigma, rel=0.05)
            mode_se = sigma * math.sqrt((1 + 2 * sigma ** 2) / 2000)
            assert abs(math.log(fit["mode"] * feature_unit(feature)[1] / mode)) < max(0.05, 3 * mode_se)


def test_collect_recovers_known_lognormal_parameters(project):
    # Few runs with many intermediate peaks each: run folders are slow to create and delete on some
    # file systems, and the pooled lists still give 2000 samples per group.
    n_seeds, per_run = 50, 40
    spec = load_sweep(write_sweep(project, f"""
[sweep]
n_seeds = {n_seeds}
[vary]
"coating.f_coat_max" = [1e-11, 2e-11]
"""))
    sweep = prepare(spec, project / "out")
    rng = np.random.default_rng(2024)
    pooled: dict[tuple, list] = {}
    for i, run in enumerate(sweep.runs):
        group = run.values["coating.f_coat_max"]
        truth = TRUE[group]
        afm = {f: (draw(rng, f, *truth[f], per_run).tolist() if f in LIST_FEATURES else float(draw(rng, f, *truth[f])))
               for f in AFM_FEATURES}
        if i >= 2:
            for f, v in afm.items():
                pooled.setdefault((group, f), []).extend(v if isinstance(v, list) else [v])
        summary = {"mode": "afm", "status": "completed", "rng_seed": run.values[SEED_KEY], "results": {"afm": afm}}
        (run.outdir / "summary.json").write_text(json.dumps(summary))
    # One failed and one pending run: listed in the table, left out of the statistics.
    (sweep.runs[0].outdir / "summary.json").unlink()
    (sweep.runs[0].outdir / "error.txt").write_text("RuntimeError: boom\n\ntraceback")
    (sweep.runs[1].outdir / "summary.json").unlink()

    result = collect(project / "out")
    assert result.count("ok") == 2 * n_seeds - 2 and result.count("failed") == 1 and result.count("pending") == 1
    for row in result.afm:
        group, feature = row["coating.f_coat_max"], row["feature"]
        if feature == "n_peaks":  # these fake runs have no peak counts (tests/test_afm_study.py has them)
            assert row["n"] == 0
            continue
        mode, sigma = TRUE[group][feature]
        runs = n_seeds - (2 if group == 1e-11 else 0)
        assert row["n_runs"] == runs
        assert row["n"] == runs * (per_run if feature in LIST_FEATURES else 1)
        assert row["unit"] == feature_unit(feature)[0]
        # Exactly the fit of the pooled samples (closed form of the log-normal MLE with loc = 0) ...
        logs = np.log(pooled[(group, feature)])
        assert row["sigma"] == pytest.approx(logs.std(), rel=1e-6)
        assert row["mode"] == pytest.approx(math.exp(logs.mean() - logs.var()) * feature_unit(feature)[1], rel=1e-6)
        # ... and, for the pooled intermediate peaks (~2000 samples), the truth within a few %. The mode
        # exp(mu - sigma^2) spreads more as sigma grows: allow three standard errors when that is more.
        if feature in LIST_FEATURES:
            assert row["sigma"] == pytest.approx(sigma, rel=0.05), row
            mode_se = sigma * math.sqrt((1 + 2 * sigma ** 2) / row["n"])
            assert abs(math.log(row["mode"] / mode)) < max(0.05, 3 * mode_se), row

    text = result.text
    for title in ("Table 1: forces (nN)", "Table 2: displacements (um)", "Table 3: energies (fJ)"):
        assert title in text
    assert "| F_max | dF | dF_final |" in text and "coating.f_coat_max=1e-11" in text
    for feature in AFM_FEATURES:
        png = project / "out" / "plots" / f"afm_{feature}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    stats = (project / "out" / "afm_statistics.csv").read_text().splitlines()
    assert len(stats) == 1 + 2 * (len(AFM_FEATURES) + 1)  # and a peaks-per-curve row per group

    import h5py

    with h5py.File(project / "out" / "collected.h5") as fh:
        assert fh["run_id"].shape == (2 * n_seeds,)
        assert fh["status"][0].decode() == "failed" and fh["status"][2].decode() == "ok"
        assert fh["coating.f_coat_max"][-1] == 2e-11
        assert fh["results.afm.dF.count"][5] == per_run
        assert np.isnan(fh["results.afm.F_max"][1]) and fh["results.afm.F_max"][2] > 0
    header = (project / "out" / "collected.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["run_id", "status", "coating.f_coat_max", SEED_KEY, "error"]
    assert "results.afm.F_max" in header and "results.afm.dF.mean" in header


def test_lognormal_fit_matches_the_closed_form():
    x = np.random.default_rng(1).lognormal(-20.0, 0.5, 500)
    fit = lognormal_fit(x)
    sigma, mu = np.log(x).std(), np.log(x).mean()
    assert fit["sigma"] == pytest.approx(sigma, rel=1e-6)
    assert fit["mode"] == pytest.approx(math.exp(mu - sigma ** 2), rel=1e-6)
    assert math.isnan(lognormal_fit([1.0])["mode"])


def test_collect_restructure_against_frac_necks(project):
    spec = load_sweep(write_sweep(project, """
[sweep]
seeds = [1, 2, 3]
[vary]
"neck.frac_necks" = [0.2, 0.6, 1.0]
"""))
    sweep = prepare(spec, project / "out")
    for run in sweep.runs:
        f, s = run.values["neck.frac_necks"], run.values[SEED_KEY]
        morph = {"coordination_number": 2.0 + f + 0.1 * s, "convexity_3d": 0.3 + 0.1 * f,
                 "convexity_2d_mean": 0.5 + 0.01 * s, "radius_of_gyration": 1e-7}
        (run.outdir / "summary.json").write_text(json.dumps({"mode": "restructure", "status": "completed",
                                                             "results": {"morphology_final": morph}}))
    result = CliRunner().invoke(collect_cmd, [str(project / "out")])
    assert result.exit_code == 0, result.output
    assert "coordination number" in result.output and "9 ok" in result.output
    data = json.loads(CliRunner().invoke(collect_cmd, [str(project / "out"), "--json", "--no-plots"]).output)
    rows = data["restructure_statistics"]
    assert [r["frac_necks"] for r in rows] == [0.2, 0.6, 1.0]
    for row in rows:
        assert row["n"] == 3
        assert row["coordination_number_mean"] == pytest.approx(2.0 + row["frac_necks"] + 0.2)
        assert row["coordination_number_std"] == pytest.approx(0.1)
        assert row["convexity_3d_std"] == pytest.approx(0.0, abs=1e-12)
        assert row["convexity_2d_mean_mean"] == pytest.approx(0.52)
    assert (project / "out" / "plots" / "restructure_vs_frac_necks.png").exists()
    assert (project / "out" / "restructure_statistics.csv").read_text().count("\n") == 4


def test_frac_necks_from_the_deck_when_not_varied(project):
    (project / "base.toml").write_text(DECK + "\n[neck]\nfrac_necks = 0.4\n")
    sweep = prepare(load_sweep(write_sweep(project, "[sweep]\nn_seeds = 2\n")), project / "out")
    for run in sweep.runs:
        (run.outdir / "summary.json").write_text(json.dumps(
            {"results": {"morphology_final": {"coordination_number": 3.0}}}))
    rows = collect(project / "out", plots=False).restructure
    assert len(rows) == 1 and rows[0]["frac_necks"] == 0.4 and rows[0]["n"] == 2


def test_collect_needs_a_sweep_folder(tmp_path):
    result = CliRunner().invoke(collect_cmd, [str(tmp_path)])
    assert result.exit_code == 2 and "no sweep.json" in result.output


# --- command line ---------------------------------------------------------------------------------------

def test_help_has_examples():
    for cmd, name in ((sweep_cmd, "sweep"), (collect_cmd, "collect")):
        result = CliRunner().invoke(cmd, ["--help"])
        assert result.exit_code == 0 and "Example" in result.output and f"sootdem {name}" in result.output


def test_sweep_command_default_folder_dry_run_and_bad_file(project):
    path = write_sweep(project, '[sweep]\nn_seeds = 2\n[vary]\n"contact.k_n" = [1e4, 2e4]\n', "frac.toml")
    result = CliRunner().invoke(sweep_cmd, [str(path), "--dry-run"])
    assert result.exit_code == 0, result.output
    assert "4 runs of restructure" in result.output and "run_0003" in result.output
    assert (project / "frac" / "sweep.json").exists()
    assert not (project / "frac" / "runs" / "run_0000" / "summary.json").exists()

    result = CliRunner().invoke(sweep_cmd, [str(path), "--quiet"], env={RUNNER_ENV: FAKE})
    assert result.exit_code == 0, result.output
    assert len(summaries(project / "frac")) == 4

    bad = write_sweep(project, '[vary]\n"contact.k_n" = "many"\n', "bad.toml")
    result = CliRunner().invoke(sweep_cmd, [str(bad)])
    assert result.exit_code == 2 and "bad.toml" in result.output and "contact.k_n" in result.output


def test_unreachable_scheduler_is_a_deck_error(project):
    pytest.importorskip("distributed")
    sweep = prepare(load_sweep(write_sweep(project, "")), project / "out")
    with pytest.raises(DeckError, match="cannot reach the Dask scheduler"):
        run_sweep(sweep, scheduler="tcp://127.0.0.1:1", runner=FAKE, quiet=True, connect_timeout=2.0)


REAL_DECK = """
mode = "restructure"
[run]
dt = 5e-14
t_tot = 5e-12
n_dumps = 2
r_verlet = 70e-9
[aggregate]
path = "agg.h5"
[contact]
[neck]
[vdw]
[output]
vtu = false
"""


@pytest.mark.physics
def test_real_runs_identical_on_a_local_pool_and_on_dask(tmp_path):
    """The real engine behind both executors: a 4-run sweep (frac_necks x seeds) of a tiny restructure deck
    gives the same final state, run by run, on the process pool and on a Dask LocalCluster on loopback."""
    import numpy as np

    from sootdem_cli.io.aggregates import Aggregate, write_aggregate

    distributed = pytest.importorskip("distributed")
    r = 14e-9
    x = np.array([[2 * r * i, 0.0, 0.0] for i in range(5)] + [[4 * r, 2 * r, 0.0]])
    write_aggregate(tmp_path / "agg.h5", Aggregate(positions=x, radii=np.full(len(x), r)), type="h5")
    (tmp_path / "base.toml").write_text(REAL_DECK)
    sweep = write_sweep(tmp_path, '[sweep]\nmode = "grid"\nn_seeds = 2\n[vary]\n"neck.frac_necks" = [0.5, 1.0]\n')
    spec = load_sweep(sweep)
    local = run_sweep(prepare(spec, tmp_path / "local"), jobs=2, quiet=True)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        remote = run_sweep(prepare(spec, tmp_path / "dask"), scheduler=cluster.scheduler_address, quiet=True)
    for outcome in (local, remote):
        assert [r["status"] for r in outcome.results] == ["ok"] * 4, outcome.failed
    import h5py

    for run in ("run_0000", "run_0001", "run_0002", "run_0003"):
        finals = []
        for where in ("local", "dask"):
            with h5py.File(tmp_path / where / "runs" / run / "state_final.h5", "r") as h5:
                finals.append((h5["positions"][()], h5["necks"][()] if "necks" in h5 else None))
        np.testing.assert_array_equal(finals[0][0], finals[1][0])
        np.testing.assert_array_equal(finals[0][1], finals[1][1])
    necks = [json.loads((tmp_path / "local" / "runs" / rid / "summary.json").read_text())["results"]["necks"]["necks"]
             for rid in ("run_0000", "run_0002")]
    assert necks == [2, 5]  # floor(5 x 0.5) and all 5
