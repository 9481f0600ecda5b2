"""`make bench`: every benchmark of the project, one after the other (numbers are printed, not asserted).

    python benchmarks/run_all.py                 # everything (an hour or more on 2 shared cores)
    python benchmarks/run_all.py --quick         # smaller sizes (engine.py --quick, memory at 2x10^4)
    python benchmarks/run_all.py --only memory sweep

First the targets of issue 18 are listed with the script that measures each; each script then prints its
measurements against them. The machine's speed varies by day, so every ratio is against a baseline run
back to back in the same script.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (target of issue 18, the script that prints its measurement)
TARGETS = (
    ("the restructuring example, exact physics, 2 cores: >= 1.6x the single-thread figure", "engine.py"),
    ("the restructuring, deposition and AFM examples at the cheapest setting inside the noise floor: >= 10x the "
     "C++ reference (2.65 M, 3.09 M, 1.99 M particle-steps/s on 2 threads), with its ledger balance error",
     "scenes.py (the examples as `sootdem run` runs them), engine.py (each approximation's rate and ledger error)"),
    ("10^6 primaries on one thread within 1.2x of the per-primary time at 10^3; on 2 threads >= 1.8x one thread",
     "engine.py (ordering.py: what the order of the primaries changes; phases.py: where one thread's step goes)"),
    ("the whole process of every mode under 2 KB per primary at its peak (restructure with its dump analysis)",
     "memory.py"),
    ("a sweep of 8 restructuring runs with --jobs 2: >= 1.9x the throughput of one run", "sweep.py"),
)

# script -> (arguments of a full run, arguments of a quick run)
SCRIPTS = {
    "engine.py": ([], ["--quick"]),
    "scenes.py": ([], []),
    "ordering.py": (["--n", "1000", "1000000", "--orders", "input", "auto", "shuffled", "shuffled+auto"],
                    ["--n", "1000", "100000", "--orders", "input", "auto", "shuffled", "shuffled+auto"]),
    # The full run measures 10^5 primaries, then a chain of 10 copies (10^6), where the target can be met.
    "memory.py": (["--copies", "10"], ["--n", "20000", "--no-dem"]),
    "sweep.py": (["--repeat", "2"], ["--repeat", "1"]),
    "phases.py": (["1000", "1000000"], ["1000", "100000"]),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="the smaller sizes of every script")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="these scripts only (engine, scenes, ordering, memory, sweep, phases)")
    ap.add_argument("--list", action="store_true", help="list the targets and exit")
    args = ap.parse_args()
    print(f"make bench: {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} cores, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("targets of issue 18 (each printed again below against its measurement):")
    for target, script in TARGETS:
        print(f"  - {target}  [{script}]")
    if args.list:
        return
    names = list(SCRIPTS)
    if args.only:
        wanted = {n if n.endswith(".py") else f"{n}.py" for n in args.only}
        unknown = wanted - set(SCRIPTS)
        if unknown:
            raise SystemExit(f"unknown benchmark(s): {', '.join(sorted(unknown))}; known: {', '.join(SCRIPTS)}")
        names = [n for n in names if n in wanted]
    for script in names:
        path = HERE / script
        if not path.exists():
            continue
        extra = SCRIPTS[script][1 if args.quick else 0]
        print(f"\n===== {script} {' '.join(extra)} =====", flush=True)
        subprocess.run([sys.executable, str(path), *extra], check=False)


if __name__ == "__main__":
    main()
