"""Did a change slow sootdem down? Paired end-to-end runs of this checkout against another commit.

    python benchmarks/paired.py --base main                  # the bundled examples, 3 pairs each
    python benchmarks/paired.py --base 8508e5c --reps 5 --t-tot 2e-8 --decks restructure_example

The base commit's package and inputs are extracted (git archive) into ~/.cache/sootdem/bench-trees/<commit>,
a stable folder, so numba's cache of its engine is reused from one call to the next (the first call compiles
it: a minute or two). Each repetition runs every deck with the base code and with this checkout's, alternately
and as fresh `sootdem run` processes, so that a shared machine's load falls on both alike; a first warm-up
pair is not counted. The table gives the median of each part of summary.json's "timings" and of the whole
process, and the time loop's particle-steps per second. ``--set`` passes deck overrides to every run (for
instance ``--set run.threads=1 --set run.soft_interval=10``). Numbers are printed, not asserted: on a shared
2-core machine pairs differ by 5-10 % run to run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DECKS = ("restructure_example", "deposit_example", "generate_example")
PARTS = ("stepping_s", "dumps_s", "analysis_s", "setup_s")


def base_tree(rev: str) -> tuple[str, Path]:
    sha = subprocess.run(["git", "rev-parse", rev], cwd=ROOT, check=True, capture_output=True,
                         text=True).stdout.strip()
    home = Path(os.environ.get("SOOTDEM_CACHE_HOME", Path.home() / ".cache" / "sootdem"))
    tree = home / "bench-trees" / sha
    if not (tree / "sootdem_cli" / "__init__.py").exists():
        tree.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile() as tar:
            subprocess.run(["git", "archive", sha, "sootdem_cli", "inputs"], cwd=ROOT, check=True, stdout=tar)
            tar.seek(0)
            with tarfile.open(fileobj=tar) as archive:
                archive.extractall(tree, filter="data")
    return sha[:10], tree


def imported_from(tree: Path, cwd: Path) -> Path:
    """Where a process of this benchmark imports sootdem_cli from (``-m`` puts its folder first on the path,
    so every process runs from a scratch folder, never from a checkout)."""
    out = subprocess.run([sys.executable, "-c", "import sootdem_cli; print(sootdem_cli.__file__)"], cwd=cwd,
                         env=dict(os.environ, PYTHONPATH=str(tree)), check=True, capture_output=True, text=True)
    return Path(out.stdout.strip()).resolve().parents[1]


def run_once(tree: Path, deck: str, outdir: Path, t_tot: float, n_dumps: int, overrides=()) -> dict:
    # With the bytecode cache on, as an installed package has it (end_to_end.py says why).
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(tree)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "sootdem_cli", "run", str(tree / "inputs" / f"{deck}.toml"), "-o",
                    str(outdir), "--overwrite", "--quiet", "--set", f"run.t_tot={t_tot!r}", "--set",
                    f"run.n_dumps={n_dumps}", *[a for o in overrides for a in ("--set", o)]], env=env,
                   cwd=outdir.parent, check=False, capture_output=True)
    process = time.perf_counter() - t0
    summary = json.loads((outdir / "summary.json").read_text())
    timings = summary["timings"]
    return {"process_s": process, **{k: float(timings[k]) for k in PARTS},
            "steps_per_s": float(summary["particle_steps_per_s"])}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default="main", help="commit to compare with (default: main)")
    parser.add_argument("--decks", nargs="+", default=list(DECKS), help="example decks of inputs/")
    parser.add_argument("--reps", type=int, default=3, help="counted pairs per deck")
    parser.add_argument("--t-tot", type=float, default=1e-8, help="simulated time of each run (s)")
    parser.add_argument("--n-dumps", type=int, default=20)
    parser.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                        help="a deck override for every run (repeatable), e.g. --set run.threads=1")
    args = parser.parse_args(argv)
    label, tree = base_tree(args.base)
    trees = {label: tree, "this checkout": ROOT}
    results = {(deck, name): [] for deck in args.decks for name in trees}
    with tempfile.TemporaryDirectory() as tmp:
        for name, src in trees.items():
            found = imported_from(src, Path(tmp))
            if found != src.resolve():
                sys.exit(f"{name}: sootdem_cli imports from {found}, not {src}")
        for rep in range(args.reps + 1):
            for deck in args.decks:
                for name, src in trees.items():
                    row = run_once(src, deck, Path(tmp) / f"{deck}_{len(name)}", args.t_tot, args.n_dumps,
                                   args.set)
                    if rep > 0:  # the first pair warms (or compiles) both engines
                        results[(deck, name)].append(row)
    print(f"medians of {args.reps} pairs, t_tot = {args.t_tot:g} s, {args.n_dumps} dumps (wall s)")
    print(f"{'deck':<22} {'code':<14} {'process':>8} " + " ".join(f"{k[:-2]:>9}" for k in PARTS)
          + "  particle-steps/s (median; min-max)")
    for (deck, name), rows in results.items():
        med = {k: statistics.median(r[k] for r in rows) for k in ("process_s", *PARTS, "steps_per_s")}
        rates = [r["steps_per_s"] for r in rows]
        print(f"{deck:<22} {name:<14} {med['process_s']:8.2f} " + " ".join(f"{med[k]:9.3f}" for k in PARTS)
              + f"  {med['steps_per_s'] / 1e6:.2f} M; {min(rates) / 1e6:.2f}-{max(rates) / 1e6:.2f} M")


if __name__ == "__main__":
    main()
