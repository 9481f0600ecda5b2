"""Peak memory of the whole `sootdem run` process, mode by mode, per primary.

    python benchmarks/memory.py                    # 10^5 primaries (10-15 minutes on 2 shared cores)
    python benchmarks/memory.py --n 150000 --keep /tmp/mem   # keep the folders (and reuse the aggregate)
    python benchmarks/memory.py --aggregate big.h5 --modes restructure   # one mode on a given aggregate
    python benchmarks/memory.py --copies 10 --no-dem    # then on a chain of 10 copies (10^6 primaries, ~1 hour)

Every mode runs as a fresh `sootdem run` process on one generated aggregate: the tunable generator makes it
(that run is the generate mode's measurement, and its state_final.h5 the input of the others), the neck
mode bonds it, deposit, deform, AFM and restructure run a few steps with two dumps each (so the
restructuring run does its dump-time morphology twice: clusters, coordination, Rg, 3-D and 2-D
convexity), and the DEM generator (coagulation in a box) takes a few steps on as many primaries. The
radii are log-normal (sigma_g = 1.2) unless --sigma-g 1: equal radii take the exact (Steiner) hull, unequal
ones the sampled hull, which is what used to hold every sphere's surface samples at once.

The peak resident set of each process is read with getrusage(RUSAGE_CHILDREN) in a wrapper process of its
own (the maximum over that wrapper's only child). The same pipeline on a 150-primary aggregate gives the
fixed part (interpreter, numpy, numba and LLVM, scipy, h5py: about 0.2-0.3 GB whatever N); printed are the
peak, the peak per primary, and the marginal bytes per primary (peak - peak at 150) / (N - 150). Target of
issue 18: the whole process of every mode under 2 KB per primary at its peak. Numbers are printed, not
asserted.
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
TARGET = 2048.0
STEPS = 20
WRAPPER = ("import resource, subprocess, sys; p = subprocess.run(sys.argv[1:], capture_output=True, text=True); "
           "print(p.returncode, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024); "
           "sys.stderr.write(p.stderr[-1500:])")


def peak(deck: Path, out: Path, sets: list[str]) -> tuple[int, int, float]:
    """(exit status, peak RSS in bytes, wall s) of `sootdem run DECK -o OUT --set ...`."""
    cmd = [sys.executable, "-m", "sootdem_cli", "run", str(deck), "-o", str(out), "--quiet", "--overwrite"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", WRAPPER, *cmd], capture_output=True, text=True, cwd=deck.parent)
    wall = time.perf_counter() - t0
    rc, rss = (int(v) for v in proc.stdout.split()[:2])
    if rc != 0:
        print(f"    ({deck.name} exited with {rc}: {(proc.stderr.strip().splitlines() or ['?'])[-1]})", flush=True)
    return rc, rss, wall


# What each mode's run starts from (the modes it needs run first).
NEEDS = {"neck": ("generate (tunable)",), "deform": ("neck",), "afm": ("deposit",)}
MODES = ("generate (tunable)", "neck", "deposit", "deform", "afm", "restructure", "generate (dem)")


def wanted(modes: set[str] | None) -> set[str]:
    """``modes`` and the modes they start from (every mode when None)."""
    if modes is None:
        return set(MODES)
    out = set(modes)
    for mode in list(out):
        out.update(NEEDS.get(mode, ()))
    return out


def pipeline(base: Path, n: int, sigma_g: float, dem: bool, reuse: bool = False, modes: set[str] | None = None,
             aggregate: Path | None = None) -> dict[str, tuple[int, int, float]]:
    """Every mode on an n-primary aggregate in BASE; returns mode -> (status, peak bytes, wall s).
    ``reuse``: an aggregate of n primaries already in BASE is taken instead of generated (and measured);
    ``aggregate``: this h5 aggregate is taken (the tunable generator is not run); ``modes``: only these
    (and what they start from)."""
    run_modes = wanted(modes)
    base.mkdir(parents=True, exist_ok=True)
    inputs = base / "inputs"
    if not inputs.exists():
        shutil.copytree(ROOT / "inputs", inputs, ignore=shutil.ignore_patterns("studies"))
    # The smallest primaries of 10^5 log-normal radii need a far shorter step than the examples' 5e-14 s.
    few = lambda dt: [f"run.dt={dt!r}", f"run.t_tot={STEPS * dt!r}", "run.n_dumps=2"]  # noqa: E731
    res = {}
    gen = inputs / "generate_tunable_example.toml"
    agg = base / "generate_tunable" / "state_final.h5"
    sets = [f"generate.n_part={n}", f"generate.sigma_g={sigma_g}"]
    measured = base / "generate_tunable_peak.json"
    if aggregate is not None:
        agg = aggregate
    elif reuse and agg.exists() and measured.exists() and json.loads(measured.read_text())[0] == 0:
        print(f"    generate (tunable): reusing {agg} and its measurement", flush=True)
        res["generate (tunable)"] = tuple(json.loads(measured.read_text()))
    else:
        res["generate (tunable)"] = peak(gen, base / "generate_tunable", sets)
        measured.write_text(json.dumps(res["generate (tunable)"]))
    path = [f'aggregate.path="{agg}"', "aggregate.type=h5"]
    necked = [f'aggregate.path="{base / "neck" / "state_final.h5"}"', "aggregate.type=h5"]
    # A substrate large enough for the aggregate: the examples' 0.7 um square holds 150 primaries.
    side = f"substrate.size={max(7e-7, 4.0 * 14e-9 * n ** 0.6)!r}"
    deposited = [f'aggregate.path="{base / "deposit" / "state_final.h5"}"', "aggregate.type=h5"]
    runs = {"neck": ("neck_example.toml", "neck", path),
            "deposit": ("deposit_example.toml", "deposit", [*path, side, *few(1e-14)]),
            "deform": ("deform_example.toml", "deform", [*necked, "deform.relax_time=0.0", *few(1e-14)]),
            "afm": ("afm_example.toml", "afm", [*deposited, side, *few(1e-14)]),
            "restructure": ("restructure_example.toml", "restructure", [*path, *few(1e-14)])}
    for mode, (deck, folder, sets) in runs.items():
        if mode in run_modes:
            res[mode] = peak(inputs / deck, base / folder, sets)
    if dem and "generate (dem)" in run_modes:
        box = 2.5e-7 * (n / 40.0) ** (1.0 / 3.0)
        res["generate (dem)"] = peak(inputs / "generate_example.toml", base / "generate_dem",
                                     [f"generate.n_part={n}", f"generate.box_size={box!r}", *few(3e-13)])
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100_000, help="primaries")
    ap.add_argument("--sigma-g", type=float, default=1.2, help="geometric standard deviation of the radii")
    ap.add_argument("--keep", type=Path, help="work in this folder and keep it (the aggregate is reused)")
    ap.add_argument("--no-dem", action="store_true", help="skip the DEM generator")
    ap.add_argument("--modes", help="comma-separated modes to measure (and the modes they start from), e.g. "
                                    "restructure; default: every mode")
    ap.add_argument("--aggregate", type=Path, help="an h5 aggregate to run the modes on instead of the tunable "
                                                   "generator's (its primaries set N; generate is not measured)")
    ap.add_argument("--copies", type=int, default=1,
                    help="then measure the modes again on a chain of this many copies of the aggregate "
                         "(benchmarks/chain.py), where the fixed part of the process weighs less")
    args = ap.parse_args()
    modes = None if args.modes is None else {m.strip() for m in args.modes.split(",")}
    if modes is not None and not modes <= set(MODES):
        ap.error(f"--modes: choose from {', '.join(MODES)}")
    if args.aggregate is not None:
        import h5py

        args.aggregate = args.aggregate.resolve()
        with h5py.File(args.aggregate, "r") as fh:
            args.n = int(fh["positions"].shape[0]) if "positions" in fh else args.n
    print(f"machine: {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M')}, load {os.getloadavg()[0]:.2f}; "
          f"N = {args.n}, sigma_g = {args.sigma_g}, {STEPS} steps and 2 dumps per dynamic mode")
    print(f"  target: every mode's whole process under {TARGET:.0f} B per primary at its peak")
    tmp = None
    if args.keep is None:
        tmp = tempfile.TemporaryDirectory(prefix="sootdem_bench_memory_")
        work = Path(tmp.name)
    else:
        work = args.keep
    try:
        # The first pass fills numba's cache (a compiling process peaks far higher), the second is measured.
        pipeline(work / "n150", 150, args.sigma_g, not args.no_dem, modes=modes)
        small = pipeline(work / "n150", 150, args.sigma_g, not args.no_dem, modes=modes)
        big = pipeline(work / f"n{args.n}", args.n, args.sigma_g, not args.no_dem, reuse=True, modes=modes,
                       aggregate=args.aggregate)
        report(big, small, args.n, modes)
        if args.copies > 1:
            from chain import chain
            from sootdem_cli.io.aggregates import Aggregate, read_aggregate, write_aggregate

            one = read_aggregate(args.aggregate or work / f"n{args.n}" / "generate_tunable" / "state_final.h5",
                                 type="h5")
            xs, rs, _ = chain(one.positions, one.radii, args.copies)
            linked = work / f"chain{args.copies}.h5"
            write_aggregate(linked, Aggregate(positions=xs, radii=rs), type="h5")
            print(f"  a chain of {args.copies} copies: N = {len(xs)}", flush=True)
            # (The DEM generator is not run there: its random placement is O(N^2) in time.)
            chained = pipeline(work / f"n{len(xs)}", len(xs), args.sigma_g, False, modes=modes, aggregate=linked)
            report(chained, small, len(xs), modes)
    finally:
        if tmp is not None:
            tmp.cleanup()


def report(results: dict, small: dict, n: int, modes: set[str] | None) -> None:
    """Each mode's peak at n primaries, per primary against the target, and its marginal bytes above the fixed
    part (the same mode at 150 primaries)."""
    for mode, (rc, rss, wall) in results.items():
        if modes is not None and mode not in modes:
            continue
        fixed = small.get(mode, (0, 0, 0.0))[1]
        per = rss / n
        marginal = (rss - fixed) / (n - 150) if fixed else float("nan")
        verdict = "met" if per < TARGET else "not met"
        status = "" if rc == 0 else f" (exit {rc}{': not coagulated, as expected' if 'dem' in mode else ''})"
        print(f"  N = {n}: {mode:<19} peak {rss / 2**20:7.0f} MiB = {per:6.0f} B/primary ({verdict}); at 150 "
              f"primaries {fixed / 2**20:5.0f} MiB; marginal {marginal:6.0f} B/primary; {wall:5.1f} s{status}",
              flush=True)


if __name__ == "__main__":
    main()
