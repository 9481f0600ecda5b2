"""Whole `sootdem run` processes, timed from the shell's point of view, with the split of where the time goes.

    python benchmarks/end_to_end.py                # published decks + bundled examples at t_tot = 2e-8 s
    python benchmarks/end_to_end.py --only published --t-tot 2e-8
    python benchmarks/end_to_end.py --full         # examples as shipped (minutes each)

The published XML decks (tests/data/reference_decks, unchanged) run on the dense 150-primary test aggregate
(tests/data/dense/dense_150.vtk: primaries touching up to six others, up to six necks) placed where they
expect their aggregate (lifted onto the substrate for the AFM deck); the bundled examples run from a copy of inputs/ (in their chained order: neck before
deform, deposit before afm). Each run is a fresh `sootdem run DECK -o OUT --quiet` process on a warm
compilation cache (a first, untimed 10-step run fills it). The split comes from the run's summary.json
("timings"); start-up is the process's wall time minus everything the run timed itself (interpreter, imports,
deck reading, exit). Then every target of issue 15 is printed against its measurement.

The processes run with Python's bytecode cache on, as an installed package has it: a shell that sets
PYTHONDONTWRITEBYTECODE (this project's VM does) would otherwise have every process compile sootdem's own
sources again (0.15-0.2 s of each start, measured 2026-12-18); the warm-up run writes the __pycache__ folders.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SOOTDEM = [sys.executable, "-m", "sootdem_cli"]
PUBLISHED = ("restructuring_input.xml", "deposition_input.xml", "afm_necking_fraction_input.xml")
EXAMPLES = ("neck_example.toml", "deform_example.toml", "deposit_example.toml", "afm_example.toml",
            "restructure_example.toml", "generate_tunable_example.toml")
# A user's installed package has its bytecode; see the module docstring.
CHILD_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
PARTS = ("startup_s", "setup_s", "compile_s", "stepping_s", "dumps_s", "analysis_s", "final_s")


def published_folder(base: Path) -> Path:
    folder = base / "published"
    (folder / "run").mkdir(parents=True)
    for f in (ROOT / "tests" / "data" / "reference_decks").glob("*.xml"):
        shutil.copy(f, folder / f.name)
    agg = ROOT / "tests" / "data" / "dense" / "dense_150.vtk"
    shutil.copy(agg, folder / "example_aggregate.vtk")
    shutil.copy(agg.with_name("dense_150_on_substrate.vtk"), folder / "run" / "particles_499.vtk")
    return folder


def run(deck: Path, out: Path, overrides: list[str]) -> dict:
    sets = [a for o in overrides for a in ("--set", o)]
    t0 = time.perf_counter()
    proc = subprocess.run([*SOOTDEM, "run", str(deck), "-o", str(out), "--quiet", *sets], capture_output=True,
                          text=True, cwd=deck.parent, env=CHILD_ENV)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"deck": deck.name, "error": (proc.stderr.strip().splitlines() or ["?"])[-1], "process_s": wall}
    summary = json.loads((out / "summary.json").read_text())
    t = dict(summary.get("timings") or {})
    t["startup_s"] = wall - sum(t.get(k, 0.0) for k in PARTS if k != "startup_s")
    t.setdefault("dumps", 0)
    return {"deck": deck.name, "process_s": wall, "n": summary["n_particles"], "steps": summary["steps_done"],
            "dumps": t.get("dumps", 0), "speed": summary.get("particle_steps_per_s") or 0.0, **t}


def table(rows: list[dict]) -> None:
    head = (f"{'deck':<34} {'N':>4} {'steps':>7} {'dumps':>5} {'process':>8} {'start-up':>8} {'set-up':>7} "
            f"{'compile':>7} {'stepping':>8} {'dumps':>7} {'analysis':>8} {'summary':>7} {'M p-st/s':>8}")
    print(head)
    for r in rows:
        if "error" in r:
            print(f"{r['deck']:<34} failed: {r['error']}")
            continue
        # Modes without dynamics (neck, tunable generation) time nothing of their own: all is start-up.
        cells = [(f"{r[k]:.2f}s" if k in r else "-").rjust(8 if k == "stepping_s" else 7) for k in
                 ("startup_s", "setup_s", "compile_s", "stepping_s", "dumps_s", "analysis_s", "final_s")]
        print(f"{r['deck']:<34} {r['n']:>4} {r['steps']:>7} {r['dumps']:>5} {r['process_s']:>7.2f}s "
              + " ".join(cells) + f" {r['speed'] / 1e6:>8.2f}")


def targets(rows: list[dict]) -> None:
    ok = [r for r in rows if "error" not in r]
    print("\nissue 15 targets (this machine):")

    def line(what, value, limit, unit=""):
        verdict = "met" if value <= limit else "MISSED"
        print(f"  {what:<70} {value:>9.4g}{unit} (target < {limit:g}{unit}) {verdict}")

    for r in ok:
        if "setup_s" in r:
            line(f"{r['deck']}: cached start-up + set-up [s]", r["startup_s"] + r["setup_s"] + r["compile_s"], 1.0)
    for r in ok:
        if r["n"] >= 100 and r["dumps"]:
            line(f"{r['deck']}: one dump, H5MD + VTU frame, {r['n']} primaries [ms]",
                 1e3 * r["dumps_s"] / r["dumps"], 5.0)
    for r in ok:
        if r["dumps"]:
            line(f"{r['deck']}: analysis at the dumps, share of the process [%]",
                 100 * r["analysis_s"] / r["process_s"], 5.0)
    for r in ok:
        if r["deck"] == "restructuring_input.xml":
            line(f"{r['deck']}: whole process / stepping ({r['steps']} steps, {r['dumps']} dumps)",
                 r["process_s"] / r["stepping_s"], 1.15, "x")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", choices=("published", "examples", "all"), default="all")
    ap.add_argument("--t-tot", type=float, default=2e-8, help="simulated time of every run [s] (default 2e-8)")
    ap.add_argument("--n-dumps", type=int, default=50, help="dumps of every run (default 50)")
    ap.add_argument("--full", action="store_true", help="the examples as shipped (t_tot and dumps of the deck)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per deck; the fastest process is kept")
    ap.add_argument("--json", type=Path, help="also write the measurements to this file")
    args = ap.parse_args()
    short = [f"run.t_tot={args.t_tot}", f"run.n_dumps={args.n_dumps}"]
    with tempfile.TemporaryDirectory(prefix="sootdem-e2e-") as tmp:
        base = Path(tmp)
        jobs = []
        if args.only in ("published", "all"):
            folder = published_folder(base)
            jobs += [(folder / name, short) for name in PUBLISHED]
        if args.only in ("examples", "all"):
            shutil.copytree(ROOT / "inputs", base / "inputs")
            jobs += [(base / "inputs" / name, [] if args.full else short) for name in EXAMPLES]
        # Fill the compilation cache (and the chained examples' inputs) untimed.
        first = jobs[0][0]
        subprocess.run([*SOOTDEM, "run", str(first), "-o", str(base / "warm"), "--quiet", "--set",
                        f"run.t_tot={10 * 5e-14}", "--set", "run.n_dumps=1"], capture_output=True, cwd=first.parent,
                       env=CHILD_ENV)
        rows = []
        for deck, overrides in jobs:
            best = None
            for _ in range(args.repeat):
                out = deck.parent / deck.stem
                if out.exists():
                    shutil.rmtree(out)
                r = run(deck, out, overrides)
                if best is None or ("error" not in r and r["process_s"] < best.get("process_s", 1e99)):
                    best = r
            rows.append(best)
            print(f"  ran {deck.name}: {best['process_s']:.2f} s", file=sys.stderr, flush=True)
    print(f"\nwhole `sootdem run` processes, t_tot = {'as shipped' if args.full else args.t_tot} "
          f"({time.strftime('%Y-%m-%d')}, {os.cpu_count()} CPUs)\n")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    table(rows)
    targets(rows)


if __name__ == "__main__":
    main()
