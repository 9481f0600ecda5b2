"""The run driver every dynamic mode shares: dumps, observables, progress, checkpoints, summary.

A mode subclasses ``ModeRun`` and provides the scene and its own observables, stop rule and results;
the driver owns the order of things (HOOMD-style: the engine advances exactly to the next output that is
due, then writers run):

    build scene -> frame 0 -> [advance to next dump / check / checkpoint -> write] ... -> final files

Interrupted runs (Ctrl-C, SIGTERM) write an exact checkpoint before they stop; ``sootdem resume OUTDIR``
continues from it and produces the trajectory an uninterrupted run would have written.
"""

from __future__ import annotations

import contextlib
import contextvars
import ctypes
import functools
import json
import math
import signal
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from sootdem_cli import __version__
from sootdem_cli.deck.derived import coordination_gap, n_steps
from sootdem_cli.analysis.morphology import (coordination_number, neck_fraction, pairs_per_primary, pairs_within_gap,
                                             radius_of_gyration)
from sootdem_cli.engine.energy import E_CONTACT, STORED_NAMES
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.engine.state import IncompleteState
from sootdem_cli.errors import DeckError, RunError
from sootdem_cli.io.aggregates import Aggregate, write_aggregate, write_neck_vtk
from sootdem_cli.io.atomic import atomic_write_text
from sootdem_cli.io.checkpoint import CHECKPOINT, UnreadableCheckpoint, read_checkpoint, write_checkpoint
from sootdem_cli.io.h5md import TrajectoryWriter, link_h5md_name
from sootdem_cli.io.run_folder import DiskGuard, begin_writing, deck_digest, disk_full, disk_full_message
from sootdem_cli.io.vtu import FrameSeries
from sootdem_cli.units import summary_units

# Longest stretch of compiled stepping between two looks at Ctrl-C and the progress bar.
CHUNK_WALL_SECONDS = 0.5


# A callable(step, total_steps, time_s) that the runs of this context report their progress to (the Python
# API's progress callback, sootdem_cli.api.run); a context variable, so that threads of a sweep keep theirs.
PROGRESS_CALLBACK: contextvars.ContextVar = contextvars.ContextVar("sootdem_progress_callback", default=None)

# From this many primaries a run hands the memory its set-up and each dump freed back to the system
# (release_freed_memory); smaller runs hold too little for it to matter and skip the call.
RELEASE_MIN_PARTICLES = 10_000


@functools.lru_cache(maxsize=1)
def _malloc_trim():
    try:
        return ctypes.CDLL(None).malloc_trim
    except (AttributeError, OSError):  # not glibc: nothing to call
        return None


def release_freed_memory() -> None:
    """Give the heap's free pages back to the system (glibc's malloc_trim; elsewhere nothing happens).

    glibc keeps a freed block below its mmap threshold in the heap, and that threshold rises to the size of
    the largest block freed so far, up to 32 MiB: at 10^5 to 10^6 primaries every per-primary array of the
    set-up and of a dump's analysis is such a block, and the heap's free pages stayed resident while the
    engine's state and each neighbour-list rebuild took fresh ones (benchmarks/memory_stages.py: the resident
    set rose dump by dump). Returning them changes no number a run computes, and lowers the peak of the
    whole process (measured in docs/performance.md, "Memory of the whole process")."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def energy_scale(e: dict) -> float:
    """What the energy balance error is relative to, from Simulation.energies(): the kinetic energy, every
    stored potential (the stored energies after the two kinetic ones) by its size, the dissipated energy and
    the size of the external work."""
    stored = e["kinetic"] + sum(abs(e.get(k, 0.0)) for k in STORED_NAMES[E_CONTACT:])
    return stored + (e["dissipated"] + abs(e["work"]))


class RunLog:
    """What a run says while it runs: on stderr a bar in a terminal, else a line every LINE_EVERY_S (a batch
    log); the same lines, every LINE_EVERY_S, in OUTDIR/run.log (appended, so a resumed run continues it);
    and, at every update, the context's PROGRESS_CALLBACK."""

    LINE_EVERY_S = 10.0
    BAR_EVERY_S = 0.5

    def __init__(self, quiet: bool, total_steps: int, dt: float, path: Path | None, before_line=None):
        self.before_line = before_line  # called before a progress line: what it reports is then on disk
        self.callback = PROGRESS_CALLBACK.get()
        self.quiet = quiet
        self.bar = not quiet and (sys.stderr.isatty() or _force_progress())
        self.total = total_steps
        self.dt = dt
        self.t0 = time.perf_counter()
        self.step0 = None
        self.last_bar = 0.0
        self.last_line = self.t0
        self.bar_open = False
        self.file = open(path, "a", encoding="utf-8") if path is not None else None
        self._held: list[str] | None = None

    def hold(self):
        """Keep log lines in memory until attach(): the run may still be refused and must write nothing."""
        self._held = []

    def attach(self, path: Path):
        """Open run.log (once the run owns its folder) and write the lines said so far."""
        self.file = open(path, "a", encoding="utf-8")
        for line in self._held or []:
            self.file.write(line)
        self.file.flush()
        self._held = None

    def say(self, text: str, stderr: bool = True):
        """One line to run.log (time-stamped) and, unless quiet, to stderr."""
        if stderr and not self.quiet:
            self._end_bar()
            sys.stderr.write(text + "\n")
            sys.stderr.flush()
        line = time.strftime("%Y-%m-%d %H:%M:%S ") + text + "\n"
        if self.file is not None:
            self.file.write(line)
            self.file.flush()
        elif self._held is not None:
            self._held.append(line)

    def status(self, step: int, energy_error: float | None) -> str:
        now = time.perf_counter()
        rate = (step - self.step0) / max(now - self.t0, 1e-9) if self.step0 is not None else 0.0
        left = (self.total - step) / rate if rate > 0 else math.inf
        eta = f"ETA {left:.0f} s" if math.isfinite(left) else "ETA ..."
        energy = f"energy balance {energy_error:.1e}" if energy_error is not None else "energy balance -"
        return (f"step {step}/{self.total} ({100.0 * step / max(self.total, 1):.0f} %), t = {step * self.dt:.3e} s, "
                f"{rate:.0f} steps/s, {eta}, {energy}")

    def update(self, step: int, energy_error: float | None = None, force: bool = False):
        if self.callback is not None:
            self.callback(int(step), int(self.total), step * self.dt)
        now = time.perf_counter()
        if self.step0 is None:
            self.step0 = step
            self.t0 = now
        if force or now - self.last_line >= self.LINE_EVERY_S:
            self.last_line = now
            if self.before_line is not None:
                self.before_line()
            self.say(self.status(step, energy_error), stderr=not self.bar)
        if self.bar and (force or now - self.last_bar >= self.BAR_EVERY_S):
            self.last_bar = now
            frac = step / max(self.total, 1)
            sys.stderr.write(f"\r[{'#' * int(30 * frac):<30}] {self.status(step, energy_error)}  ")
            sys.stderr.flush()
            self.bar_open = True

    def _end_bar(self):
        if self.bar_open:
            sys.stderr.write("\n")
            self.bar_open = False

    def close(self):
        self._end_bar()
        if self.file is not None:
            self.file.close()
            self.file = None


def _force_progress() -> bool:
    import os
    return os.environ.get("SOOTDEM_PROGRESS") == "1"


def engine_cache_is_warm() -> bool:
    """Whether numba's cache (sootdem/__init__.py) already holds the compiled time loop for this machine."""
    import os

    folder = os.environ.get("NUMBA_CACHE_DIR")
    return bool(folder) and any(Path(folder).rglob("loop.advance-*.nbi"))


class _StopSignal:
    """Turns SIGINT / SIGTERM into a flag the driver checks between compiled chunks."""

    def __init__(self):
        self.caught = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread (e.g. a worker of a sweep)
                pass
        return self

    def _handle(self, signum, frame):
        self.caught = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Cadence:
    """When the driver stops the compiled loop, in one place: periodic events (every k steps: frames, stop-rule
    checks, checkpoints) and one-time events at a step (deform's load). The engine advances exactly to the
    next step at which any is due; there the driver asks which are due and handles them in a fixed order."""

    def __init__(self):
        self.periods: dict[str, int] = {}
        self.once: dict[str, int] = {}

    def every(self, name: str, period: int) -> None:
        if period > 0:
            self.periods[name] = int(period)

    def at(self, name: str, step: int) -> None:
        self.once[name] = int(step)

    def next_stop(self, step: int, end: int) -> int:
        """The first step after ``step`` at which an event is due, at most ``end``."""
        due = [(step // k + 1) * k for k in self.periods.values()]
        due += [s for s in self.once.values() if s > step]
        return min([end, *due])

    def due(self, step: int) -> set[str]:
        return ({name for name, k in self.periods.items() if step % k == 0}
                | {name for name, s in self.once.items() if s == step})


class ModeRun:
    """Base of the dynamic modes. Subclasses implement ``build_scene`` and may override the hooks."""

    mode = "?"

    def __init__(self, deck, outdir: Path, quiet: bool = False, argv=None):
        self.deck = deck
        self.outdir = Path(outdir)
        self.quiet = quiet
        self.argv = list(argv or [])
        self.r_part = float(deck.get("material", "r_part"))
        self.rho = float(deck.get("material", "rho"))
        self.seed = int(deck.get("run", "rng_seed", 0) or 0)
        self.rng = np.random.default_rng(self.seed)
        self.dt = float(deck.get("run", "dt"))
        self.coordination_gap = coordination_gap(deck)
        self.n_steps = n_steps(deck)
        n_dumps = int(deck.get("run", "n_dumps", 100) or 100)
        self.dump_period = max(self.n_steps // max(n_dumps, 1), 1)
        self.vtu_every = int(deck.get("output", "frames", 1) or 1)
        every = deck.get("output", "checkpoint_every")
        self.checkpoint_period = max(int(round(float(every) / self.dt)), 1) if every else 0
        self.messages: list[str] = []
        self.status = "completed"
        self.stop_reason = None
        self.results: dict = {}
        self.n_frames = 0
        self.energy0 = None
        self.energy_scale = 0.0
        self.last_observables: dict = {}
        # Wall time of the run's parts in this process (summary.json "timings").
        self.timings = {"setup_s": 0.0, "compile_s": 0.0, "stepping_s": 0.0, "analysis_s": 0.0, "dumps_s": 0.0,
                        "final_s": 0.0, "dumps": 0}

    # -- hooks ---------------------------------------------------------------------------------------
    def build_scene(self):
        raise NotImplementedError

    def make_simulation(self, scene, threads: int) -> Simulation:
        """The simulation the driver steps (a mode that steps a companion with it returns a subclass)."""
        return Simulation(scene, threads=threads)

    def prepare(self, sim: Simulation):
        """Called once, after the simulation exists and before frame 0 (not on resume)."""

    def observables(self, sim: Simulation) -> dict:
        return {}

    def neck_data(self, sim: Simulation) -> dict:
        """Per-neck arrays of every frame, aligned with ``sim.alive_necks()`` (J)."""
        return neck_fields(sim)

    def meshes(self, sim: Simulation) -> dict:
        return {}

    def check_every(self) -> int:
        """Steps between stop-rule checks (0: only at dumps)."""
        return 0

    def schedule(self, cadence: Cadence) -> None:
        """Add the mode's one-time events (``cadence.at(name, step)``); each calls ``on_event`` when due, before
        the checks and the frame of that step."""

    def on_event(self, name: str, sim: Simulation) -> None:
        pass

    def should_stop(self, sim: Simulation) -> str | None:
        return None

    def finish(self, sim: Simulation):
        """Mode results and files once the run has ended; fills self.results."""

    def extra_state(self) -> dict:
        """Python-side state the mode needs to resume exactly (JSON-serialisable)."""
        return {}

    def restore_extra_state(self, state: dict):
        pass

    # -- the run -------------------------------------------------------------------------------------
    def run(self, resume: bool = False) -> dict:
        started = time.perf_counter()
        self.log = RunLog(self.quiet, self.n_steps, self.dt, None, before_line=self._flush_outputs)
        self.log.hold()
        try:
            return self._run(resume, started)
        except DeckError as err:
            self.log.say(f"refused: {err}", stderr=False)
            raise
        finally:
            self.log.close()

    def _run(self, resume: bool, started: float) -> dict:
        log = self.log
        log.say(f"sootdem {__version__} {self.mode}: {' '.join(self.argv) if self.argv else self.deck.path}",
                stderr=False)
        scene = self.build_scene()
        from sootdem_cli.deck.derived import mts_warnings
        from sootdem_cli.scene.checks import check_time_step

        policy = self.deck.get("run", "dt_check", "warn")
        warnings = check_time_step(scene, policy, file=self.deck.source("run", "dt") or self.deck.path)
        warnings += mts_warnings(self.deck) if policy != "off" else []
        for line in warnings:
            log.say(f"warning: {line}")
        self.messages.extend(warnings)
        large = scene.n >= RELEASE_MIN_PARTICLES
        if large:  # the scene's build and the time-step check, before the engine's state is allocated
            release_freed_memory()
        threads = int(self.deck.get("run", "threads", 0) or 0)
        cold = not engine_cache_is_warm()
        if cold:
            log.say("compiling the engine once for this machine, about a minute")
        self.timings["setup_s"] += time.perf_counter() - started
        t0 = time.perf_counter()
        self.sim = sim = self.make_simulation(scene, threads)
        self.timings["compile_s"] = sim.load_time_loop() + (time.perf_counter() - t0 if cold else 0.0)
        if cold:
            log.say(f"compiled in {time.perf_counter() - t0:.0f} s (cached for the next runs)")
        else:
            # Loading the cached machine code and building the neighbour list: part of the set-up.
            self.timings["setup_s"] += time.perf_counter() - t0 - self.timings["compile_s"]
        t0 = time.perf_counter()
        self.scene = scene
        if resume:
            self._load_checkpoint(sim)
        else:
            self.prepare(sim)
        if large:
            release_freed_memory()
        # Everything above may still refuse the run; from here on it writes (and clears an earlier run).
        begin_writing(self.outdir)
        self.log.attach(self.outdir / "run.log")
        self.disk = DiskGuard(self.outdir)
        try:
            return self._write_run(sim, scene, resume, t0)
        except (OSError, RuntimeError) as err:  # h5py reports a failed flush as a RuntimeError
            if not disk_full(err):
                raise
            # Usually DiskGuard stopped the run before a write failed and every file is whole; after a failed
            # HDF5 write the cleanup itself may fail, and must not hide the one line that matters.
            self.status = "failed"
            message = disk_full_message(self.outdir, sim.step)
            self.messages.append(message)
            with contextlib.suppress(Exception):
                self._close_writers(quiet=True)
            with contextlib.suppress(Exception):
                self._write_summary(sim, final=True)
            raise RunError(message) from None

    def _write_run(self, sim: Simulation, scene, resume: bool, t0: float) -> dict:
        log = self.log
        command = " ".join(self.argv) if self.argv else "sootdem"
        h5_on = bool(self.deck.get("output", "h5", True))
        vtu_on = bool(self.deck.get("output", "vtu", True))
        try:
            self.traj = (TrajectoryWriter(self.outdir / "trajectory.h5", scene.n,
                                          parameters_toml=self.deck.to_toml(), version=__version__, seed=self.seed,
                                          command_line=command, neck_capacity=max(len(scene.necks), 1),
                                          append=resume, flush_every_s=RunLog.LINE_EVERY_S)
                         if h5_on else None)
        except (ValueError, FileNotFoundError) as err:
            raise DeckError(f"the trajectory of the interrupted run cannot be continued ({err})",
                            file=self.outdir / "trajectory.h5",
                            fix=f"rerun from the start: sootdem run {self.outdir}/deck.toml -o {self.outdir} "
                                "--overwrite") from None
        except OSError as err:
            if not resume or disk_full(err):
                raise
            raise DeckError("the trajectory of the interrupted run is unreadable (truncated or damaged)",
                            file=self.outdir / "trajectory.h5",
                            fix=f"rerun from the start: sootdem run {self.outdir}/deck.toml -o {self.outdir} "
                                "--overwrite") from None
        if self.traj is not None:
            link_h5md_name(self.traj.path)
            if not resume:
                report = getattr(self, "neck_report", None) or {}
                self.traj.set_necks_inserted(int(report.get("necks_initial", len(scene.necks))))
        try:
            self.frames = FrameSeries(self.outdir, append=resume) if vtu_on else None
        except (ValueError, ET.ParseError) as err:
            raise DeckError(f"the frames of the interrupted run cannot be continued ({err})", file=self.outdir,
                            fix=f"rerun from the start: sootdem run {self.outdir}/deck.toml -o {self.outdir} "
                                "--overwrite") from None
        if resume:
            if self.traj is not None:
                self.traj.truncate_after(sim.step)
            if self.frames is not None:
                self.frames.truncate_after(sim.step)
        self.timings["setup_s"] += time.perf_counter() - t0
        self.stepping_before = sim.wall_time
        self.steps_before = sim.step
        try:
            with _StopSignal() as stop_signal:
                if not resume:
                    self._dump(sim)
                self._loop(sim, log, stop_signal)
        except RunError as err:
            self.status = "failed"
            self.messages.append(str(err))
            self._close_writers()
            self._write_summary(sim, final=True)
            log.say(f"failed: {err}", stderr=False)
            raise
        self._close_writers()
        if self.status == "interrupted":
            self._write_summary(sim, final=False)
            log.say(f"interrupted by {self.stop_reason} at step {sim.step}", stderr=False)
            raise RunError(f"run interrupted by {self.stop_reason} at step {sim.step}; everything up to it is "
                           f"saved: continue with `sootdem resume {self.outdir}`")
        self.disk.before(extra=self._checkpoint_bytes())
        t0 = time.perf_counter()
        self.finish(sim)
        self._write_final_state(sim)
        self.timings["final_s"] += time.perf_counter() - t0
        summary = self._write_summary(sim, final=True)
        ckpt = self.outdir / CHECKPOINT
        if ckpt.exists():
            ckpt.unlink()
        t = summary.get("timings") or {}
        log.say(f"done: {summary['steps_done']} steps; stepping {t.get('stepping_s', 0):.2f} s, output "
                f"{t.get('dumps_s', 0):.2f} s, analysis {t.get('analysis_s', 0):.2f} s, set-up "
                f"{t.get('setup_s', 0):.2f} s, compile {t.get('compile_s', 0):.2f} s", stderr=False)
        return summary

    def cadence(self) -> Cadence:
        cadence = Cadence()
        cadence.every("dump", self.dump_period)
        cadence.every("check", self.check_every())
        cadence.every("checkpoint", self.checkpoint_period)
        self.schedule(cadence)
        return cadence

    def _loop(self, sim: Simulation, log: RunLog, stop_signal: _StopSignal):
        cadence = self.cadence()
        chunk = 200
        while sim.step < self.n_steps:
            target = cadence.next_stop(sim.step, self.n_steps)
            while sim.step < target:
                n = min(chunk, target - sim.step)
                t0 = time.perf_counter()
                done = sim.run(n)
                elapsed = time.perf_counter() - t0
                # Aim each compiled chunk at a fixed wall time so Ctrl-C and the progress bar stay responsive
                # (from the steps this chunk really ran: one cut short at a dump would inflate the estimate).
                if elapsed > 0 and done > 0:
                    chunk = int(min(max(done * CHUNK_WALL_SECONDS / elapsed, 10), 10_000_000))
                log.update(sim.step, self._energy_error())
                if done < n:  # the force record is full: nothing more can be recorded
                    self.status = "completed"
                    self.stop_reason = "force record full"
                    break
                if stop_signal.caught:
                    break
            # A signal that arrives as the chunk reaches a dump still gets that dump (and the checks due
            # there) before the checkpoint: the resumed run starts after it and would never write it.
            if stop_signal.caught and sim.step < target:
                self._interrupted(sim, stop_signal)
                return
            if self.stop_reason == "force record full":
                break
            due = cadence.due(sim.step)
            for name in sorted(due & set(cadence.once)):
                self.on_event(name, sim)
            reason = self.should_stop(sim) if due & {"check", "dump"} else None
            if "dump" in due or reason or sim.step >= self.n_steps:
                self._dump(sim)
            if "checkpoint" in due and not reason:
                self._save_checkpoint(sim)
            if reason:
                self.stop_reason = reason
                self.messages.append(f"stopped at t = {sim.time:.4e} s: {reason}")
                break
            if stop_signal.caught and sim.step < self.n_steps:
                self._interrupted(sim, stop_signal)
                return
        log.update(sim.step, self._energy_error(), force=True)

    def _interrupted(self, sim: Simulation, stop_signal: _StopSignal):
        self.stop_reason = stop_signal.caught
        self.status = "interrupted"
        self._save_checkpoint(sim)

    # -- output --------------------------------------------------------------------------------------
    def _energy_error(self):
        """The energy balance error of the last dump (computing the ledger between dumps would cost steps)."""
        return self.last_observables.get("energy_balance_error")

    def _ledger(self, sim: Simulation) -> dict:
        e = sim.energies()
        if self.energy0 is None:
            self.energy0 = e["total"]
        scale = energy_scale(e)
        self.energy_scale = max(self.energy_scale, scale, abs(self.energy0))
        e["energy_total"] = e.pop("total")
        e["energy_balance_error"] = ((e["energy_total"] - self.energy0) / self.energy_scale
                                     if self.energy_scale > 0 else 0.0)
        return e

    def _dump(self, sim: Simulation):
        disk = getattr(self, "disk", None)
        if disk is not None:
            disk.before()
        self._write_frame(sim)
        if disk is not None:
            disk.after()

    def sampled_observables(self, sim: Simulation):
        """Observables the mode samples more often than frames, gathered since the last dump, as
        ``(steps, times, {name: values})``, or None; written with the frame."""
        return None

    def _checkpoint_bytes(self) -> int:
        try:
            return (self.outdir / CHECKPOINT).stat().st_size
        except OSError:
            return 0

    def _write_frame(self, sim: Simulation):
        t0 = time.perf_counter()
        x, v, w, radius = sim.positions, sim.velocities, sim.angular_velocities, sim.radii
        obs = self._ledger(sim)
        necks = sim.alive_necks()
        obs["radius_of_gyration"] = float(radius_of_gyration(x)) if sim.n > 0 else 0.0
        touching = pairs_within_gap(x, radius, self.coordination_gap)
        obs["coordination_number"] = float(coordination_number(x, radius, pairs=touching))
        obs["neck_count"] = float(len(necks))
        obs.update(self.observables(sim))
        self.last_observables = obs
        neck_data = self.neck_data(sim)
        ids = np.arange(sim.n)
        vtu_due = self.frames is not None and (self.n_frames % self.vtu_every == 0 or sim.step >= self.n_steps)
        if vtu_due:
            counts = pairs_per_primary(necks, sim.n)
            coordination = pairs_per_primary(touching, sim.n)
        del touching
        # What the analysis freed, and then what the trajectory's writer freed, goes back before the next
        # stage takes its own: at 10^6 primaries each holds 100-200 MiB at its peak, and glibc would keep
        # their freed pages resident under the next one's (benchmarks/memory_stages.py).
        large = sim.n >= RELEASE_MIN_PARTICLES
        if large:
            release_freed_memory()
        t1 = time.perf_counter()
        self.timings["analysis_s"] += t1 - t0
        sampled = self.sampled_observables(sim)
        if self.traj is not None:
            self.traj.append_frame(sim.step, sim.time, x, v, w, radius, ids, necks=necks,
                                   neck_data=neck_data, observables=obs)
            if sampled is not None:
                self.traj.append_observables(*sampled)
            if large:
                release_freed_memory()
        if vtu_due:
            self.frames.write(sim.step, sim.time, x, radius, v, w, ids,
                              point_data={"neck_count": counts.astype(np.float64),
                                          "coordination": coordination.astype(np.float64),
                                          "fixed": sim.fixed.astype(np.float64)},
                              necks=necks, neck_data=neck_data, meshes=self.meshes(sim))
        self.n_frames += 1
        self.timings["dumps"] += 1
        if large:
            release_freed_memory()  # what the VTU writer freed
        self.timings["dumps_s"] += time.perf_counter() - t1

    def _flush_outputs(self):
        """Frames held by the trajectory writer go to disk (before progress is reported, and checkpoints)."""
        if getattr(self, "traj", None) is not None:
            t0 = time.perf_counter()
            self.traj.flush()
            self.timings["dumps_s"] += time.perf_counter() - t0

    def _close_writers(self, quiet: bool = False):
        if getattr(self, "traj", None) is not None:
            t0 = time.perf_counter()
            try:
                self.traj.close()
            except OSError:
                if not quiet:
                    raise
            self.timings["dumps_s"] += time.perf_counter() - t0
            self.traj = None
        if getattr(self, "frames", None) is not None:
            close = getattr(self.frames, "close", None)
            if close:
                close()

    def final_aggregate(self, sim: Simulation) -> Aggregate:
        alive = sim.neck_alive
        strengths = sim.neck_strengths[alive]
        return Aggregate(positions=sim.positions.copy(), radii=sim.radii.copy(), velocities=sim.velocities.copy(),
                         angular_velocities=sim.angular_velocities.copy(), fixed=sim.fixed > 0,
                         necks=sim.necks[alive].copy(),
                         neck_strengths=strengths if np.all(np.isfinite(strengths)) else None)

    def _write_final_state(self, sim: Simulation):
        agg = self.final_aggregate(sim)
        write_aggregate(self.outdir / "state_final.h5", agg, type="h5", r_part=self.r_part)
        write_aggregate(self.outdir / "final.vtk", agg, type="vtk", r_part=self.r_part)
        if agg.necks is not None:
            energies = {k: v for k, v in neck_fields(sim).items() if k != "strength"}
            write_neck_vtk(self.outdir / "necks_final.vtk", agg.positions, agg.necks, self.r_part,
                           strengths=agg.neck_strengths, energies=energies, radii=agg.radii)

    def summary(self, sim: Simulation, final: bool) -> dict:
        necks = self.results.get("necks")
        if isinstance(necks, dict) and "necks_initial" in necks:
            # The one definition (docs/outputs.md): living necks over the necks the deck inserted.
            necks["neck_fraction"] = neck_fraction(len(sim.alive_necks()), necks["necks_initial"])
        # Stepping only: the time loop's own wall time (compile, set-up and output are in "timings").
        wall = sim.wall_time
        steps = sim.step
        timings = dict(self.timings, stepping_s=wall - getattr(self, "stepping_before", 0.0))
        energies = self._ledger(sim) if sim is not None else {}
        outputs = sorted(str(f.relative_to(self.outdir)) for f in self.outdir.iterdir()
                         if f.is_file() and f.name != "summary.json" and not f.name.startswith("."))
        return {
            "mode": self.mode, "variant": self.deck.variant, "deck": str(self.deck.path),
            "n_particles": sim.n, "n_steps": self.n_steps, "steps_done": steps, "dt": self.dt,
            "t_end": sim.time, "status": self.status if final or self.status != "completed" else "running",
            "stop_reason": self.stop_reason, "message": "; ".join(self.messages),
            "wall_time_s": wall, "particle_steps_per_s": (sim.n * steps / wall) if wall > 0 else None,
            "timings": timings,
            "threads": sim.threads, "steps_on_team": sim.executors.steps[True] if sim.threads > 1 else 0,
            "active_effects": self.scene.active_effects(),
            "counters": sim.counters(), "energies": energies,
            "energy_balance_error": energies.get("energy_balance_error"),
            "results": self.results, "outputs": outputs, "deck_sha256": deck_digest(self.deck.to_toml()),
            "sootdem_version": __version__, "rng_seed": self.seed,
            "memory_bytes_per_particle": sim.memory_bytes() / max(sim.n, 1),
        }

    def _write_summary(self, sim, final: bool) -> dict:
        summary = with_units(jsonable(self.summary(sim, final)))
        atomic_write_text(self.outdir / "summary.json", json.dumps(summary, indent=2) + "\n")
        return summary

    # -- checkpoints ---------------------------------------------------------------------------------
    def _save_checkpoint(self, sim: Simulation):
        self._flush_outputs()  # a resume truncates the trajectory to the checkpoint: it must hold all before it
        arrays = sim.checkpoint_arrays()
        extra = {"energy0": self.energy0, "energy_scale": self.energy_scale, "n_frames": self.n_frames,
                 "threads": sim.threads, "wall_time": sim.wall_time, "mode": self.extra_state()}
        if getattr(self, "disk", None) is not None:
            self.disk.before(extra=self._checkpoint_bytes())
        write_checkpoint(self.outdir / CHECKPOINT, arrays, extra, deck_toml=self.deck.to_toml(), version=__version__)

    def _load_checkpoint(self, sim: Simulation):
        path = self.outdir / CHECKPOINT
        if not path.exists():
            raise DeckError("no checkpoint to resume from", file=path,
                            fix="a run writes checkpoint.h5 when it is interrupted or at output.checkpoint_every")
        fix = f"rerun from the start: sootdem run {self.outdir}/deck.toml -o {self.outdir} --overwrite"
        try:
            arrays, extra = read_checkpoint(path, ("threads", "wall_time", "energy0", "energy_scale", "n_frames",
                                                   "mode"))
        except UnreadableCheckpoint:
            raise DeckError("the checkpoint is not a readable sootdem checkpoint (truncated or damaged)",
                            file=path, fix=fix) from None
        if int(extra["threads"]) != sim.threads:
            raise DeckError(f"the checkpoint was written with {extra['threads']} threads, this run has "
                            f"{sim.threads}", file=path, key="run.threads",
                            fix=f"resume with --set run.threads={extra['threads']} for a bit-identical result")
        try:
            sim.restore(arrays)
        except IncompleteState as missing:
            raise DeckError(f"the checkpoint was written by another version of sootdem's engine (it has no "
                            f"{missing.args[0]})", file=path, fix=fix) from None
        except (KeyError, ValueError, IndexError) as err:
            raise DeckError(f"the checkpoint does not fit this run's scene ({err})", file=path, fix=fix) from None
        sim.wall_time = float(extra["wall_time"])
        self.energy0 = extra["energy0"]
        self.energy_scale = extra["energy_scale"]
        self.n_frames = int(extra["n_frames"])
        self.restore_extra_state(extra["mode"])


def neck_fields(sim: Simulation) -> dict:
    """Strain energies (J) of the living necks, and their strengths (J) where every one can break.

    ``strain_energy`` is the elastic energy the neck's springs hold, ``energy_tensile`` its stretched normal
    spring, ``energy_shear`` tangential + rolling + torsion. Unbreakable necks have an infinite strength,
    which no colour map can show, so ``strength`` is left out then.
    """
    alive = sim.neck_alive
    if not alive.any():
        return {}
    e = sim.neck_energies()[alive]
    out = {"strain_energy": e.sum(axis=1), "energy_tensile": e[:, 0], "energy_shear": e[:, 2] + e[:, 3] + e[:, 4]}
    strengths = sim.neck_strengths[alive]
    if np.all(np.isfinite(strengths)):
        out["strength"] = strengths
    return out


def with_units(summary: dict) -> dict:
    """The summary with its ``units`` entry: dotted key -> SI unit of every number it holds."""
    summary = {k: v for k, v in summary.items() if k != "units"}
    summary["units"] = summary_units(summary)
    return summary


def jsonable(obj):
    """``obj`` as plain JSON values: numpy arrays and scalars as lists and numbers, non-finite floats as null,
    paths as strings."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj

