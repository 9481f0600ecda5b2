"""Where a `sootdem run` process's peak memory goes, stage by stage (Linux only).

    python benchmarks/memory_stages.py DECK -o OUTDIR [--set key=value ...]

Runs the deck in this process (like `sootdem run DECK -o OUTDIR --overwrite --quiet`) with the driver's
stages wrapped: the aggregate's loading, the necks' set-up, the scene, the time-step check, the engine's
state and time loop, each dump's analysis and writes, the final files. Each stage's peak resident set is
the kernel's high-water mark (VmHWM in /proc/self/status), which is reset at every stage boundary by
writing 5 to /proc/self/clear_refs, so a stage's peak is its own and not an earlier one's. Printed per
stage: the resident set on entry, the stage's peak, and the peak above the resident set on entry, in MiB
and in bytes per primary. The whole-process figure of benchmarks/memory.py is the largest peak here.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"no {field} in /proc/self/status")


def _reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")


class Stages:
    """Nested stage peaks: a stage's peak includes the peaks of the stages it calls."""

    def __init__(self):
        self.open: list[list] = []   # [name, rss on entry, peak so far] of the stages being run
        self.rows: list[tuple[int, int, str, int, int]] = []
        self.calls = 0
        self.n = None  # primaries of the scene the run built

    def _fold(self):
        hwm = _status_kib("VmHWM")
        for stage in self.open:
            stage[2] = max(stage[2], hwm)
        _reset_peak()

    def wrap(self, owner, name: str, label: str | None = None):
        func = getattr(owner, name)
        label = label or name

        @functools.wraps(func)
        def wrapped(*args, **kwargs):
            self._fold()
            rss = _status_kib("VmRSS")
            entry = [label, rss, rss]
            depth, order = len(self.open), self.calls
            self.calls += 1
            self.open.append(entry)
            try:
                out = func(*args, **kwargs)
                if self.n is None and hasattr(out, "n") and hasattr(out, "radius"):
                    self.n = int(out.n)
                return out
            finally:
                self._fold()
                self.open.pop()
                self.rows.append((order, depth, entry[0], entry[1], entry[2]))

        setattr(owner, name, wrapped)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("deck", type=Path)
    ap.add_argument("-o", "--output", type=Path, required=True)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--wrap", action="append", default=[], metavar="MODULE:NAME",
                    help="also report this function (e.g. sootdem_cli.pairs:pairs_within)")
    args = ap.parse_args()

    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.modes import _mode_module, run_deck
    from sootdem_cli.modes import common, driver
    from sootdem_cli.engine import simulation
    from sootdem_cli.scene import checks

    deck = load_deck(args.deck, tuple(args.overrides))
    module = _mode_module(deck.mode)
    stages = Stages()
    for name in ("load_aggregate", "setup_necks", "gap_diagnostics", "make_scene"):
        if hasattr(module, name):
            stages.wrap(module, name)
    for name in ("insert_necks", "remove_gaps"):
        for mod in (common, module):
            if hasattr(mod, name):
                stages.wrap(mod, name)
    stages.wrap(checks, "check_time_step", "time-step check")
    stages.wrap(checks, "touching_pairs")
    runs = [c for c in vars(module).values() if isinstance(c, type) and issubclass(c, driver.ModeRun)]
    for cls in {*runs, driver.ModeRun}:
        for name in ("build_scene", "prepare", "observables", "finish"):
            if name in vars(cls):
                stages.wrap(cls, name, f"{cls.__name__}.{name}")
    for name in ("make_simulation", "_dump", "_write_frame", "_loop", "_write_final_state", "_write_summary",
                 "_close_writers"):
        stages.wrap(driver.ModeRun, name)
    stages.wrap(simulation.Simulation, "__init__", "Simulation.__init__")
    stages.wrap(simulation.Simulation, "load_time_loop", "Simulation.load_time_loop")
    for name in ("_rebuild", "alive_necks"):
        stages.wrap(simulation.Simulation, name, f"Simulation.{name}")
    stages.wrap(simulation.EngineState, "from_scene", "EngineState.from_scene")
    from sootdem_cli.io import h5md, vtu
    stages.wrap(h5md.TrajectoryWriter, "append_frame", "TrajectoryWriter.append_frame")
    stages.wrap(vtu.FrameSeries, "write", "FrameSeries.write")
    for owner in (driver, module):
        for name in ("pairs_within_gap", "coordination_number", "pairs_per_primary", "radius_of_gyration",
                     "neck_fields", "clusters", "convexity_2d_all", "convexity_3d", "morphology", "insert_necks",
                     "remove_gaps"):
            if hasattr(owner, name) and callable(getattr(owner, name)):
                stages.wrap(owner, name)
    stages.wrap(common, "read_aggregate")
    stages.wrap(common.neck_rules, "insert_necks")
    stages.wrap(common.neck_rules, "remove_gaps")
    for spec in args.wrap:
        mod, _, attr = spec.partition(":")
        owner = importlib.import_module(mod)
        *path, name = attr.split(".")
        for part in path:
            owner = getattr(owner, part)
        stages.wrap(owner, name, attr)
    _reset_peak()
    start_rss = _status_kib("VmRSS")
    t0 = time.perf_counter()
    stages.wrap(sys.modules[__name__], "_run", "whole run")
    summary = _run(run_deck, deck, args.output)
    wall = time.perf_counter() - t0
    del summary
    n = stages.n
    print(f"{deck.mode}: {args.deck.name}, N = {n}, {wall:.1f} s, RSS before the run {start_rss / 1024:.0f} MiB; "
          f"VmHWM {_status_kib('VmHWM') / 1024:.0f} MiB since the last reset")
    print(f"  {'stage':<44} {'entry MiB':>9} {'peak MiB':>9} {'peak-entry':>10} {'B/primary':>9}")
    for _, depth, name, entry, top in sorted(stages.rows):
        per = f"{(top - entry) * 1024 / n:9.0f}" if n else "        -"
        print(f"  {'  ' * depth + name:<44} {entry / 1024:9.0f} {top / 1024:9.0f} {(top - entry) / 1024:10.0f} {per}")


def _run(run_deck, deck, outdir):
    return run_deck(deck, outdir, quiet=True, overwrite=True)


if __name__ == "__main__":
    main()
