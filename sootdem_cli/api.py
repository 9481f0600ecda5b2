"""sootdem from Python (notebooks, scripts): load a deck, run it, read what it wrote as numpy arrays and dicts.

The same code path as ``sootdem run``: :func:`run` calls what the command calls once its deck is loaded
(:func:`sootdem_cli.modes.run_in_folder`), so a run started here writes the same folder, files and summary.
Everything returned is plain numpy / Python and SI (positions in m, whatever unit trajectory.h5 stores).

Example::

    from sootdem_cli import api

    deck = api.load_deck("inputs/restructure_example.toml", {"neck.frac_necks": 0.5, "run.t_tot": 1e-10})
    run = api.run(deck, "out/frac05", progress=lambda step, total, t: print(step, total, t))
    run.summary["results"]["necks"]["neck_fraction"]
    traj = run.trajectory()          # {"time", "step", "positions", "velocities", "radius", "necks"}
    rows = run.analyze(frames=[0, -1])
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np

__all__ = ["load_deck", "run", "open_run", "Run"]

Progress = Callable[[int, int, float], Any]


def _override_strings(overrides) -> list[str]:
    """``{"table.key": value}`` (values as Python numbers, strings, booleans, lists) or ``["table.key=value"]``."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        import tomli_w

        out = []
        for key, value in overrides.items():
            text = tomli_w.dumps({"v": value}).strip()
            out.append(f"{key}={text.split('=', 1)[1].strip()}")
        return out
    if isinstance(overrides, str):
        return [overrides]
    return [str(o) for o in overrides]


def load_deck(path: str | os.PathLike, overrides: Mapping[str, Any] | Iterable[str] | None = None):
    """Read and validate a deck (TOML or published XML) with overrides, as ``sootdem run --set`` does.

    Raises :class:`sootdem_cli.errors.DeckError` (with the file, the key and the fix) for a bad deck.
    """
    from sootdem_cli.deck.load import load_deck as _load

    return _load(path, _override_strings(overrides))


def run(deck, outdir: str | os.PathLike | None = None, *, overrides=None, progress: Progress | None = None,
        quiet: bool = True) -> "Run":
    """Run a deck (a path, with ``overrides``, or the result of :func:`load_deck`) into ``outdir`` (default: a
    folder named after the deck, next to it); returns the finished :class:`Run`.

    ``progress(step, total_steps, time_s)`` is called about twice a second while the engine steps and once at
    the end. ``quiet=False`` also draws the command line's progress bar on stderr.
    """
    from sootdem_cli.modes import run_in_folder
    from sootdem_cli.modes.driver import PROGRESS_CALLBACK

    if not hasattr(deck, "tables"):
        deck = load_deck(deck, overrides)
    elif overrides:
        raise ValueError("overrides go with a deck path; a loaded deck already has its own (load_deck(path, ...))")

    token = PROGRESS_CALLBACK.set(progress)
    try:
        _, folder = run_in_folder(deck, outdir, quiet=quiet, argv=["sootdem_cli.api.run", str(deck.path)])
    finally:
        PROGRESS_CALLBACK.reset(token)
    return open_run(folder)


def open_run(outdir: str | os.PathLike) -> "Run":
    """A run's output folder (one this API, ``sootdem run`` or a sweep wrote)."""
    from sootdem_cli.errors import DeckError

    outdir = Path(outdir)
    if not (outdir / "summary.json").is_file():
        raise DeckError("not a sootdem output folder (no summary.json)", file=outdir,
                        fix="give the folder a run wrote")
    return Run(outdir)


@dataclass
class Run:
    """What one run wrote, read on demand."""

    outdir: Path

    @property
    def summary(self) -> dict:
        """summary.json as a dict (its ``units`` entry gives the unit of every number)."""
        return json.loads((self.outdir / "summary.json").read_text())

    @property
    def trajectory_path(self) -> Path:
        return self.outdir / "trajectory.h5"

    def _reader(self):
        from sootdem_cli.io.h5md import TrajectoryReader

        return TrajectoryReader(self.trajectory_path)

    def trajectory(self) -> dict[str, Any]:
        """Every frame at once: ``time`` (F,) s, ``step`` (F,), ``positions`` and ``velocities`` (F, N, 3) in m and
        m/s, ``radius`` (F, N) m, ``necks`` (a list of F (K_f, 2) index arrays: necks break)."""
        with self._reader() as r:
            out: dict[str, Any] = {"time": r.times, "step": r.steps, "positions": r.particle_values("position")}
            have = r.file["particles/primaries"]
            for key, name in (("velocities", "velocity"), ("angular_velocities", "angular_velocity"),
                              ("radius", "radius")):
                if name in have:
                    out[key] = r.particle_values(name)
            out["necks"] = [fr["necks"] if fr["necks"] is not None else np.zeros((0, 2), np.int64)
                            for fr in r.frames()]
        return out

    def frame(self, k: int) -> dict:
        """One frame (negative counts from the end) as :meth:`TrajectoryReader.frame` gives it, SI."""
        with self._reader() as r:
            return r.frame(k)

    def observables(self) -> dict[str, dict[str, np.ndarray]]:
        """Every observable: name -> {"step", "time" (s), "value" (its unit in ``units()``)}."""
        with self._reader() as r:
            out = {}
            for name in r.observable_names():
                step, time, value = r.observable(name)
                out[name] = {"step": step, "time": time, "value": value}
            return out

    def units(self) -> dict[str, str]:
        """The unit of each observable, as the trajectory records it ("" for dimensionless)."""
        with self._reader() as r:
            return {name: r.unit(f"observables/{name}") or "" for name in r.observable_names()}

    def analyze(self, frames=None, k0: float = 1.3, gap: float | None = None) -> list[dict]:
        """``sootdem analyze`` on this run: one dict of morphology per frame (SI; see :mod:`units`)."""
        from sootdem_cli.analysis.metrics import analyze_frames

        with self._reader() as r:
            return analyze_frames(r, k0=k0, gap=gap, frames=None if frames is None else list(frames))
