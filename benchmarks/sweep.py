"""Many small runs: the throughput of a sweep of restructuring runs on the local pool against one run alone.

    python benchmarks/sweep.py                 # 8 runs of the restructure example (150 primaries), --jobs 2
    python benchmarks/sweep.py --repeat 2 --t-tot 1e-8 --runs 8 --jobs 2

One run alone is a fresh `sootdem run DECK` process (what a user waits for: interpreter, imports, cache load,
set-up, stepping, dumps, final files). The sweep is a fresh `sootdem sweep SWEEP.toml --jobs J` process over
RUNS copies of the same deck that differ only in run.rng_seed (which necks are removed), so every run does
the same amount of work. Throughput is runs per minute of wall time; the target of issue 18 is a sweep with
--jobs 2 at >= 1.9x the throughput of one run. The issue was written when a 150-primary run used one engine
thread, so the run alone is measured both ways: with its default threads (the persistent region on both cores
when that is faster) and with run.threads = 1 (what the target compares, since each --jobs 2 worker gets one
thread). The two cannot both reach their targets: a run alone that gains g from its second core leaves two
one-thread runs at most 2/g its throughput. The sweep with --jobs 1 is printed too: it separates what
the pool's amortised start-up buys from what the second core buys. The engine threads each run used come
from its summary.json; the load average before each measurement is printed, because the machine is shared.
CPU seconds per run (the sweep process and its workers, from getrusage) tell oversubscription apart from a
busy machine: threads that fight over the cores burn more CPU per run, other users' processes do not.
Numbers are printed, not asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SOOTDEM = [sys.executable, "-m", "sootdem_cli"]
TARGET = 1.9


def load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def prepare(base: Path, t_tot: float, n_dumps: int, runs: int) -> tuple[Path, Path]:
    shutil.copy(ROOT / "inputs" / "restructure_example.toml", base / "deck.toml")
    (base / "data").mkdir()
    shutil.copy(ROOT / "inputs" / "data" / "example_aggregate_150.txt", base / "data")
    text = (base / "deck.toml").read_text()
    lines = []
    for line in text.splitlines():
        key = line.split("=")[0].strip()
        if key == "t_tot":
            line = f"t_tot = {t_tot!r}"
        elif key == "n_dumps":
            line = f"n_dumps = {n_dumps}"
        lines.append(line)
    (base / "deck.toml").write_text("\n".join(lines) + "\n")
    (base / "sweep.toml").write_text(f'base = "deck.toml"\n\n[sweep]\nmode = "grid"\nn_seeds = {runs}\n')
    return base / "deck.toml", base / "sweep.toml"


def timed(cmd: list[str], cwd: Path) -> tuple[float, float]:
    """(wall s, CPU s of the process and every worker it waited for) of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return wall, (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)


def threads_used(folder: Path) -> str:
    """The engine threads the runs used, and the median of their stepping time (from summary.json)."""
    summaries = [json.loads(p.read_text()) for p in folder.rglob("summary.json")]
    threads = sorted({int(s.get("threads") or 0) for s in summaries})
    stepping = sorted(float((s.get("timings") or {}).get("stepping_s") or 0.0) for s in summaries)
    return f"{threads}, stepping {stepping[len(stepping) // 2]:.2f} s a run (median)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--t-tot", type=float, default=1e-8, help="simulated time per run (s); 2e5 steps at 1e-8")
    ap.add_argument("--n-dumps", type=int, default=20)
    ap.add_argument("--repeat", type=int, default=1, help="measurements of each kind, back to back")
    args = ap.parse_args()
    print(f"machine: {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M')}; restructure example (150 primaries), "
          f"t_tot = {args.t_tot:g} s, {args.n_dumps} dumps; {args.runs} runs per sweep")
    print(f"  target: a sweep with --jobs {args.jobs} >= {TARGET}x the throughput of one run")
    with tempfile.TemporaryDirectory(prefix="sootdem_bench_sweep_") as tmp:
        base = Path(tmp)
        deck, sweep = prepare(base, args.t_tot, args.n_dumps, args.runs)
        timed([*SOOTDEM, "run", str(deck), "-o", str(base / "warm"), "--quiet", "--set", "run.t_tot=5e-13", "--set", "run.n_dumps=1"], base)
        single = {"default threads": [], "run.threads = 1": []}
        pooled = {1: [], args.jobs: []}
        for rep in range(args.repeat):
            for label, extra in (("default threads", []), ("run.threads = 1", ["--set", "run.threads=1"])):
                avg = load()
                out = base / f"one_{len(single[label])}_{label[:3]}"
                wall, cpu = timed([*SOOTDEM, "run", str(deck), "-o", str(out), "--quiet", *extra], base)
                single[label].append(wall)
                print(f"  one run alone, {label:15s}: {wall:6.2f} s  = {60 / wall:5.1f} runs/min, CPU {cpu:5.2f} s a "
                      f"run; threads {threads_used(out)}; load before {avg}", flush=True)
            for jobs in sorted(pooled):
                avg = load()
                out = base / f"sweep_j{jobs}_{rep}"
                wall, cpu = timed([*SOOTDEM, "sweep", str(sweep), "-o", str(out), "--jobs", str(jobs), "--quiet"],
                                  base)
                pooled[jobs].append(wall)
                print(f"  sweep of {args.runs}, --jobs {jobs}:          {wall:6.2f} s  = {60 * args.runs / wall:5.1f} "
                      f"runs/min, CPU {cpu / args.runs:5.2f} s a run; threads {threads_used(out)}; load before {avg}",
                      flush=True)
        for label, walls_alone in single.items():
            one = min(walls_alone)
            for jobs, walls in sorted(pooled.items()):
                ratio = args.runs * one / min(walls)
                verdict = "met" if ratio >= TARGET else "not met"
                note = f" (target >= {TARGET}x: {verdict})" if jobs == args.jobs else ""
                print(f"  --jobs {jobs}: {ratio:.2f}x the throughput of one run alone with {label} "
                      f"(best of {len(walls)}){note}")
        if args.jobs in pooled and 1 in pooled and args.jobs != 1:
            print(f"  --jobs {args.jobs} against --jobs 1: {min(pooled[1]) / min(pooled[args.jobs]):.2f}x")


if __name__ == "__main__":
    main()
