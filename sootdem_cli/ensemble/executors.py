"""Running the runs of a sweep: a local process pool or a Dask distributed cluster.

Both executors call the same top-level function, ``execute_run(deck_path, outdir, runner)``, which never
raises: a failed run returns its error (and leaves OUTDIR/error.txt) so that the other runs go on. A run
whose OUTDIR/summary.json exists is finished and skipped, which is what makes a rerun resume a sweep.

The runner is ``sootdem_cli.modes.run_deck`` unless one is named (``runner=`` or the environment variable
SOOTDEM_SWEEP_RUNNER): "package.module:function" or "/path/to/file.py:function", called like run_deck.
It travels to the workers as that text, so a Dask worker needs only the same file system, not the
caller's sys.path.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import importlib
import importlib.util
import json
import multiprocessing
import os
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, TextIO

from sootdem_cli.ensemble.worker_env import init_worker, worker_threads
from sootdem_cli.errors import DeckError
from sootdem_cli.io.run_folder import SWEEP_MARKER, RunFolder, run_files_consistent

__all__ = ["execute_run", "run_sweep", "SweepResult", "resolve_runner", "RUNNER_ENV", "default_jobs"]

RUNNER_ENV = "SOOTDEM_SWEEP_RUNNER"
SUMMARY = "summary.json"
ERROR = "error.txt"
# Present while a run executes; one left behind after a pool broke names the runs its workers were on.
MARKER = SWEEP_MARKER


def default_jobs() -> int:
    if hasattr(os, "process_cpu_count"):
        n = os.process_cpu_count()
    elif hasattr(os, "sched_getaffinity"):
        n = len(os.sched_getaffinity(0))
    else:
        n = os.cpu_count()
    return max(1, n or 1)


def read_summary(outdir: str | os.PathLike) -> dict | None:
    try:
        data = json.loads((Path(outdir) / SUMMARY).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None  # absent, or half written by a killed process
    return data if isinstance(data, dict) else None


def summary_finished(summary: dict | None) -> bool:
    """Whether a summary is a run's last word.

    The modes rewrite summary.json while they run ("running") and when they fail or are interrupted
    ("failed", "interrupted"), so its mere presence does not mean the run is done: only "completed",
    "stopped: <reason>", or a summary without a status (a runner that writes it once, at the end).
    """
    if summary is None:
        return False
    status = summary.get("status")
    return status is None or status == "completed" or (isinstance(status, str) and status.startswith("stopped"))


def finished(outdir: str | os.PathLike) -> bool:
    """A finished run whose folder holds its own files only (a mixed folder is rerun, not skipped)."""
    return Path(outdir).is_dir() and run_files_consistent(Path(outdir))


_RUNNERS: dict[str, Callable] = {}


def resolve_runner(spec: str | Callable | None) -> Callable:
    """The function that runs one deck: run_deck, a callable, or a "module:function" / "file.py:function"."""
    if callable(spec):
        return spec
    if not spec:
        from sootdem_cli.modes import run_deck

        return run_deck
    if spec in _RUNNERS:
        return _RUNNERS[spec]
    target, sep, name = spec.rpartition(":")
    if not sep or not target or not name:
        raise DeckError(f"runner must be MODULE:FUNCTION or FILE.py:FUNCTION, got {spec!r}", key=RUNNER_ENV)
    try:
        if target.endswith(".py"):
            file = os.path.abspath(target)
            mod_name = "_sootdem_sweep_runner_" + str(abs(hash(file)))
            module = sys.modules.get(mod_name)
            if module is None:
                loader_spec = importlib.util.spec_from_file_location(mod_name, file)
                if loader_spec is None or loader_spec.loader is None:
                    raise ImportError(f"cannot load {file}")
                module = importlib.util.module_from_spec(loader_spec)
                sys.modules[mod_name] = module
                loader_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(target)
        fn = getattr(module, name)
    except (ImportError, OSError, AttributeError) as exc:
        raise DeckError(f"cannot load the runner {spec!r}: {exc}", key=RUNNER_ENV) from None
    _RUNNERS[spec] = fn
    return fn


def _write_text(path: Path, text: str) -> None:
    from sootdem_cli.io.atomic import atomic_write_text

    atomic_write_text(path, text)


def execute_run(deck_path: str | os.PathLike, outdir: str | os.PathLike,
                runner: str | Callable | None = None) -> dict:
    """Run one deck into OUTDIR; return {"id", "status": ok | failed | skipped, "error", "duration_s", ...}.

    Never raises for a failing run: the error (type, message, traceback) goes to OUTDIR/error.txt and its
    one-line form into the returned dict.
    """
    outdir = Path(outdir)
    result: dict[str, Any] = {"id": outdir.name, "status": "ok", "error": None, "duration_s": 0.0,
                              "run_status": None, "pid": os.getpid()}
    if finished(outdir):
        result["status"] = "skipped"
        return result
    t0 = time.perf_counter()
    marker = outdir / MARKER
    folder = None
    try:
        # The folder's lock for the whole run; the files of an earlier try (a failed run, a mixed folder)
        # go before the run starts, the prepared deck is written back.
        deck_text = Path(deck_path).read_text(encoding="utf-8")
        folder = RunFolder(outdir, overwrite=True, deck_text=deck_text).acquire()
        folder.begin()
        marker.write_text(f"{os.getpid()}\n", encoding="utf-8")
        from sootdem_cli.deck.load import load_deck

        fn = resolve_runner(runner)
        deck = load_deck(deck_path)
        returned = fn(deck, outdir, quiet=True)
        written = read_summary(outdir)
        if written is None:
            # The summary is the mark of a finished run; a runner that only returns it still gets one.
            if not isinstance(returned, dict):
                raise RuntimeError("the run returned no summary and wrote no summary.json")
            _write_text(outdir / SUMMARY, json.dumps(returned, indent=1, default=str) + "\n")
            written = returned
        result["run_status"] = written.get("status")
        if not summary_finished(written):
            raise RuntimeError(f"the run ended with status {written.get('status')!r}: "
                               f"{written.get('message') or 'no message'}")
    except (Exception, SystemExit) as exc:
        message = " ".join(f"{type(exc).__name__}: {exc}".split())
        # Compiler errors run to pages; the progress line gets the start, error.txt keeps all of it.
        result.update(status="failed", error=message if len(message) <= 400 else message[:397] + "...")
        try:
            _write_text(outdir / ERROR, message + "\n\n" + traceback.format_exc())
        except OSError:
            pass
    finally:
        result["duration_s"] = time.perf_counter() - t0
        try:
            marker.unlink(missing_ok=True)
        except OSError:
            pass
        if folder is not None:
            folder.release()
    return result


# --- progress -------------------------------------------------------------------------------------------

def _clock(seconds: float) -> str:
    seconds = int(round(max(seconds, 0.0)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """One line on stderr for the whole sweep: done, failed, skipped, elapsed and the time left.

    The time left is (runs left) x (mean duration of the runs executed so far) / (parallel workers).
    """

    LOG_PERIOD_S = 5.0

    def __init__(self, total: int, skipped: int, workers: int, stream: TextIO | None, quiet: bool):
        self.total, self.skipped, self.workers = total, skipped, max(1, workers)
        self.done = self.failed = 0
        self.durations: list[float] = []
        self.stream = stream if stream is not None else sys.stderr
        self.quiet = quiet
        self.t0 = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_line = -float("inf")

    def line(self) -> str:
        elapsed = time.perf_counter() - self.t0
        finished = self.done + self.failed + self.skipped
        left = self.total - finished
        if self.durations and left:
            eta = left * (sum(self.durations) / len(self.durations)) / min(self.workers, left)
            eta_text = f"~{_clock(eta)} left"
        else:
            eta_text = "" if not left else "time left unknown"
        text = (f"sweep: {finished}/{self.total} runs ({self.done} done, {self.failed} failed, "
                f"{self.skipped} skipped), elapsed {_clock(elapsed)}")
        return text + (f", {eta_text}" if eta_text else "")

    def show(self, force: bool = False) -> None:
        if self.quiet:
            return
        if self.tty:
            self.stream.write("\r\033[K" + self.line())
        else:
            # A log file gets at most a line every few seconds, and always the first and the last.
            now = time.perf_counter()
            last = self.done + self.failed + self.skipped >= self.total
            if not (force or last or now - self._last_line >= self.LOG_PERIOD_S):
                return
            self._last_line = now
            self.stream.write(self.line() + "\n")
        self.stream.flush()

    def update(self, result: dict) -> None:
        status = result.get("status")
        if status == "ok":
            self.done += 1
        elif status == "skipped":
            self.skipped += 1
        else:
            self.failed += 1
            self.note(f"{result.get('id')} failed: {result.get('error')}")
        if status != "skipped" and result.get("duration_s") is not None:
            self.durations.append(float(result["duration_s"]))
        self.show()

    def note(self, text: str) -> None:
        # Failures are reported even when quiet: a batch script must still learn which run broke.
        if self.tty and not self.quiet:
            self.stream.write("\r\033[K")
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and not self.quiet:
            self.stream.write("\n")
            self.stream.flush()


# --- the sweep ------------------------------------------------------------------------------------------

@dataclass
class SweepResult:
    results: list[dict] = field(default_factory=list)
    executor: str = ""
    wall_s: float = 0.0

    def count(self, status: str) -> int:
        return sum(1 for r in self.results if r["status"] == status)

    @property
    def failed(self) -> list[dict]:
        return [r for r in self.results if r["status"] == "failed"]


def run_sweep(sweep, *, jobs: int | None = None, scheduler: str | None = None,
              runner: str | Callable | None = None, quiet: bool = False, stream: TextIO | None = None,
              scheduler_source: str = "--scheduler", connect_timeout: float = 20.0) -> SweepResult:
    """Execute the runs of a prepared sweep (see sweep.prepare) that are not finished yet.

    ``scheduler`` (or the sweep file's [sweep] scheduler) selects Dask; otherwise a local pool of
    ``jobs`` processes (default [sweep] jobs, else the number of cores).
    """
    spec = sweep.spec
    if scheduler is None and spec.scheduler:
        scheduler, scheduler_source = spec.scheduler, f"{spec.path}: sweep.scheduler"
    if jobs is None:
        jobs = spec.jobs or default_jobs()
    if runner is None:
        runner = os.environ.get(RUNNER_ENV) or None
    if runner is not None:
        resolve_runner(runner)  # a bad runner name is one error here, not one per run in the workers

    todo, results = [], []
    for run in sweep.runs:
        if finished(run.outdir):
            results.append({"id": run.id, "status": "skipped", "error": None, "duration_s": None})
        else:
            (run.outdir / MARKER).unlink(missing_ok=True)
            todo.append(run)
    t0 = time.perf_counter()
    if not todo:
        # Nothing left: no pool to start and no cluster to reach (a finished sweep reruns anywhere).
        return SweepResult(results, "nothing to run", 0.0)
    if scheduler:
        outcome = _run_dask(todo, scheduler, scheduler_source, runner, results, quiet, stream, len(sweep.runs),
                            connect_timeout)
        name = f"dask {scheduler}"
    else:
        outcome = _run_local(todo, jobs, runner, results, quiet, stream, len(sweep.runs))
        name = f"local pool of {min(jobs, max(len(todo), 1))}"
    order = {run.id: i for i, run in enumerate(sweep.runs)}
    outcome.sort(key=lambda r: order.get(r["id"], len(order)))
    return SweepResult(outcome, name, time.perf_counter() - t0)


def _died(run, why: str) -> dict:
    message = f"the worker process running it died ({why})"
    try:
        _write_text(run.outdir / ERROR, message + "\n")
    except OSError:
        pass
    return {"id": run.id, "status": "failed", "error": message, "duration_s": None}


def _run_local(todo, jobs, runner, results, quiet, stream, total) -> list[dict]:
    skipped = len(results)
    progress = Progress(total, skipped, min(jobs, max(len(todo), 1)), stream, quiet)
    progress.show(force=True)
    ctx = multiprocessing.get_context("spawn")
    # N processes each using every core would oversubscribe the machine.
    threads = worker_threads(default_jobs(), min(jobs, len(todo) or 1))
    pending = list(todo)
    suspects = []
    try:
        while pending:
            workers = min(jobs, len(pending))
            broken = False
            pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker,
                                          initargs=(threads,))
            try:
                futures = {pool.submit(execute_run, str(r.deck), str(r.outdir), runner): r for r in pending}
                remaining = []
                for fut in cf.as_completed(futures):
                    run = futures[fut]
                    try:
                        res = fut.result()
                    except cf.process.BrokenProcessPool:
                        broken = True
                        remaining.append(run)
                        continue
                    res["id"] = run.id
                    results.append(res)
                    progress.update(res)
            finally:
                # On Ctrl-C the queued runs must not start (a plain `with` would wait for all of them).
                pool.shutdown(wait=True, cancel_futures=True)
            if not broken:
                break
            # A worker died (a crash in compiled code, the OOM killer, os._exit): the pool takes every
            # unfinished run down with it. The runs that had started are the suspects; each reruns alone
            # afterwards, so that a crash is blamed on the run that caused it and the rest go on.
            for r in [r for r in remaining if finished(r.outdir)]:
                # It finished before the pool broke; only its reply was lost.
                remaining.remove(r)
                res = {"id": r.id, "status": "ok", "error": None, "duration_s": None}
                results.append(res)
                progress.update(res)
            started = [r for r in remaining if (r.outdir / MARKER).exists()]
            suspects.extend(started)
            pending = [r for r in remaining if r not in started]
            for r in started:
                (r.outdir / MARKER).unlink(missing_ok=True)
            if not started and pending:
                suspects.extend(pending)
                pending = []
        for run in suspects:
            with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=init_worker,
                                        initargs=(default_jobs(),)) as pool:
                try:
                    res = pool.submit(execute_run, str(run.deck), str(run.outdir), runner).result()
                    res["id"] = run.id
                except cf.process.BrokenProcessPool as exc:
                    res = _died(run, str(exc) or "killed")
            results.append(res)
            progress.update(res)
    finally:
        progress.close()
    return results


def _run_dask(todo, address, source, runner, results, quiet, stream, total, timeout) -> list[dict]:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise DeckError("running on a Dask cluster needs dask.distributed", key=source,
                        fix="pip install 'sootdem[dask]', or drop the scheduler to use the local pool") from None
    if not isinstance(runner, (str, type(None))):
        # A callable would be pickled by reference and need the caller's modules on every worker.
        runner = f"{runner.__module__}:{runner.__qualname__}"
    try:
        client = Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise DeckError(f"cannot reach the Dask scheduler at {address}: {exc}", key=source,
                        fix="start one (dask scheduler; dask worker ADDRESS) or correct the address") from None
    try:
        workers = sum(client.nthreads().values()) or 1
        progress = Progress(total, len(results), workers, stream, quiet)
        progress.show(force=True)
        try:
            # pure=False: the same deck path run twice (a rerun) must execute again, not hit a cache.
            futures = {client.submit(execute_run, str(r.deck), str(r.outdir), runner, pure=False,
                                     key=f"sootdem-{r.id}-{os.getpid()}-{time.time_ns()}"): r for r in todo}
            for fut in as_completed(list(futures)):
                run = futures[fut]
                try:
                    res = fut.result()
                    res["id"] = run.id
                except (Exception, asyncio.CancelledError) as exc:  # KilledWorker, lost worker or scheduler
                    res = _died(run, " ".join(f"{type(exc).__name__}: {exc}".split()))
                results.append(res)
                progress.update(res)
        finally:
            progress.close()
    finally:
        client.close()
    return results
