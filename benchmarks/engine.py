"""Engine throughput: particle-steps per second for the reference's restructuring scene and for larger
generated aggregates, memory per particle, JIT compile time, and the cost of each effect.

Run: `make bench` (or `.venv/bin/python benchmarks/engine.py [--quick]`). Numbers are printed, not asserted.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

R = 14e-9
REFERENCE = {"1 thread": 1.55e6, "2 threads": 2.65e6}   # C++ reference, restructuring scene, this machine
TARGET = 10 * REFERENCE["2 threads"]                     # issue 9
RESTRUCTURE_TABLES = {
    "run": {"dt": 5e-14, "r_verlet": 70e-9, "neighbor_update_period": None},
    "contact": {}, "neck": {}, "vdw": {"A": 1e-19, "h0": 1e-9},
    "coating": {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 178571429.0},
}


def restructure_scene(x, radius=None, tables=None, seed=0):
    from sootdem_cli.scene.build import make_scene
    from sootdem_cli.scene.necks import insert_necks, keep_fraction, remove_gaps

    tables = tables or RESTRUCTURE_TABLES
    r = np.full(len(x), R) if radius is None else radius
    necks = np.zeros((0, 2), np.int64)
    if "neck" in tables:
        x, _ = remove_gaps(x, r, 1e-9)
        necks = keep_fraction(insert_necks(x, r, 1e-9).necks, 0.8, np.random.default_rng(seed))
    return make_scene(tables, x, r, necks=necks)


def example_aggregate():
    from sootdem_cli.io.aggregates import read_aggregate

    return read_aggregate(ROOT / "inputs/data/example_aggregate_150.txt", "mackowski", r_part=R).positions


def big_aggregate(n, seed=1):
    """A fractal-like aggregate of n primaries made of copies of the tunable generator's output."""
    from sootdem_cli.scene.tunable import tunable_aggregate

    base, _, _ = tunable_aggregate(min(n, 1500), 1.78, 1.3, R, rng=np.random.default_rng(seed))
    if n <= len(base):
        return base[:n]
    reps = int(np.ceil(n / len(base)))
    side = int(np.ceil(reps ** (1 / 3)))
    span = np.ptp(base, axis=0).max() + 4 * R
    blocks = [base + span * np.array([i, j, k]) for i in range(side) for j in range(side) for k in range(side)]
    return np.concatenate(blocks)[:n]


def timed_steps(sim, seconds):
    """Particle-steps per second of ``sim``: steps in growing batches until one takes a quarter of ``seconds``."""
    sim.run(50)  # warm up (compiled already)
    steps = 100
    while True:
        t0 = time.perf_counter()
        sim.run(steps)
        wall = time.perf_counter() - t0
        if wall > seconds / 4 or steps > 10_000_000:
            break
        steps *= 4
    return sim.n * steps / wall


def throughput(scene, threads, seconds=2.0):
    from sootdem_cli.engine.simulation import Simulation

    sim = Simulation(scene, threads=threads)
    return timed_steps(sim, seconds), sim


def throughput_and_balance(scene, threads, seconds=2.0):
    """throughput, and the energy ledger's balance error over every step the simulation took (as a run reports
    it: against the sum of every energy the ledger holds)."""
    from sootdem_cli.engine.simulation import Simulation
    from sootdem_cli.modes.driver import energy_scale

    sim = Simulation(scene, threads=threads)
    e0 = sim.energies()["total"]
    rate = timed_steps(sim, seconds)
    e = sim.energies()
    return rate, sim, (e["total"] - e0) / max(energy_scale(e), abs(e0))


def team_share(sim) -> str:
    """Which executor ran a split state's steps (simulation.ExecutorChoice): the persistent region or one thread."""
    steps = sim.executors.steps
    total = steps[True] + steps[False]
    return f", {100 * steps[True] / total:.0f} % of the steps on the team" if sim.threads > 1 and total else ""


def compile_times():
    """Cold and cached start-up: a fresh process runs a 2-particle scene (cold uses an empty cache dir)."""
    code = ("import time; t=time.perf_counter(); import numpy as np;"
            "from sootdem_cli.scene.build import make_scene; from sootdem_cli.engine.simulation import Simulation;"
            "s=Simulation(make_scene({'run':{'dt':5e-14},'contact':{},'neck':{},'vdw':{},"
            "'coating':{'f_coat_max':1e-11,'f_coat_cutoff':5.6e-8,'f_coat_drop_rate':1.8e8}},"
            "[[0,0,0],[3e-8,0,0]], necks=np.array([[0,1]]))); s.run(10); print(time.perf_counter()-t)")
    env = dict(os.environ)
    import tempfile
    out = {}
    with tempfile.TemporaryDirectory() as cache:
        env["NUMBA_CACHE_DIR"] = cache
        for label in ("cold", "cached"):
            res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT)
            out[label] = float(res.stdout.strip().splitlines()[-1]) if res.returncode == 0 else float("nan")
    return out


def options_tables(soft_interval=1, soft_table=0, soft_split=None):
    run = {**RESTRUCTURE_TABLES["run"], "soft_interval": soft_interval, "soft_table": soft_table}
    if soft_split is not None:
        run["soft_split"] = soft_split
    return {**RESTRUCTURE_TABLES, "run": run}


def peak_rss_bytes() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def exact_restructuring(rounds: int) -> None:
    print("\n# reference restructuring scene: 150 primaries, contact + necks + vdW + coating, dt 5e-14, r_verlet 70 nm")
    print(f"  target: >= {TARGET / 1e6:.1f} M particle-steps/s on 2 cores (10x the C++ reference's "
          f"{REFERENCE['2 threads'] / 1e6:.2f} M on 2 threads); 2 threads >= 1.6x one thread, back to back")
    scene = restructure_scene(example_aggregate())
    exact = {1: [], 2: []}
    # Alternated, so that a change of this VM's speed between two measurements shows as scatter, not as a ratio.
    for _ in range(rounds):
        for threads, label in ((1, "1 thread"), (2, "2 threads")):
            rate, sim = throughput(scene, threads)
            exact[threads].append(rate)
            print(f"  exact, {label:<10} {rate / 1e6:7.2f} M particle-steps/s   (C++ reference {REFERENCE[label] / 1e6:.2f} M: "
                  f"x{rate / REFERENCE[label]:.1f}; the engine ran {sim.threads} thread(s){team_share(sim)}); "
                  f"{rate / TARGET:.2f} of the target", flush=True)
    ratios = [two / one for one, two in zip(exact[1], exact[2])]
    best = max(exact[2]) / max(exact[1])
    print(f"  2 threads / 1 thread, back to back: {', '.join(f'{r:.3f}x' for r in ratios)}; best against best "
          f"{best:.3f}x (target >= 1.6x: {'met' if best >= 1.6 else 'missed'}; load average {os.getloadavg()[0]:.2f})")


def threads_by_size() -> None:
    print("\n# one or two threads by scene size (sets simulation.PARALLEL_MIN_PARTICLES): exact restructuring physics")
    scene = restructure_scene(example_aggregate())
    for n in (20, 50, 100, 150, 300, 1000):
        sub = restructure_scene(big_aggregate(n)) if n != 150 else scene
        rates = [throughput(sub, threads, seconds=1.0)[0] for threads in (1, 2)]
        print(f"  N = {n:>5}: 1 thread {rates[0] / 1e6:6.2f} M, 2 threads {rates[1] / 1e6:6.2f} M particle-steps/s "
              f"({rates[1] / rates[0]:.2f}x)", flush=True)


def approximations() -> None:
    print("\n# opt-in approximations (the error they cost is measured by `sootdem study`, docs/accuracy.md; 2 threads "
          "allowed; the ledger's balance error over the steps timed, about 10^5-10^6)")
    for k, table, split in ((1, 65536, None), (5, 0, None), (10, 0, 0.0), (10, 0, None), (20, 0, 0.0),
                            (20, 0, None), (20, 0, 0.25 * R), (20, 65536, None)):
        tables = options_tables(k, table, split)
        rate, sim, balance = throughput_and_balance(restructure_scene(example_aggregate(), tables=tables), 2)
        gap = "" if k == 1 else f"soft_split = {split / R:.2g} r" if split is not None else "soft_split default"
        print(f"  run.soft_interval = {k:<3} run.soft_table = {table:<6} {gap:<20} {rate / 1e6:7.2f} M particle-steps/s "
              f"(x{rate / REFERENCE['2 threads']:.1f} the reference; {rate / TARGET:.2f} of the target); ledger balance "
              f"error {balance:.1e}", flush=True)


def effect_costs() -> None:
    print("\n# cost of each effect (150-primary scene, 1 thread): time per step with the effect alone")
    base = {"run": RESTRUCTURE_TABLES["run"]}
    for name in ("contact", "neck", "vdw", "coating"):
        tables = {**base, name: RESTRUCTURE_TABLES[name]}
        rate, _ = throughput(restructure_scene(example_aggregate(), tables=tables), 1, seconds=1.0)
        print(f"  {name:<8} {150 / rate * 1e6:7.2f} us/step  ({rate / 1e6:6.2f} M particle-steps/s)")
    rate, _ = throughput(restructure_scene(example_aggregate(), tables=base), 1, seconds=1.0)
    print(f"  {'none':<8} {150 / rate * 1e6:7.2f} us/step  (integration and loop overhead)")


def at_scale(sizes, rounds: int = 1) -> None:
    print("\n# generated aggregates, all four effects; targets: per-primary time at 10^6 on one thread within 1.2x "
          "of that at 10^3 (issue 18; 1.5x at 10^5, issue 9), on 2 threads >= 1.8x one thread; 10^6 primaries in "
          "under 2 GB. From 10,000 primaries the engine puts them in cache order where the scene's order is poor "
          f"(engine/ordering.py). {rounds} round(s), each size and thread count one after the other in each, so "
          "that a change of this VM's speed shows as scatter between rounds, not as a ratio")
    from sootdem_cli.engine.simulation import Simulation

    sims = {}
    for n in sizes:
        t0 = time.perf_counter()
        scene = restructure_scene(big_aggregate(n))
        built = time.perf_counter() - t0
        for threads in (1, 2):
            sims[(n, threads)] = sim = Simulation(scene, threads=threads)
            print(f"  N = {n:>8}  {threads} thread(s) allowed, {sim.threads} used: engine state "
                  f"{sim.state.memory_bytes() / n:5.0f} bytes/primary ({sim.state.memory_bytes() / 2**30:.3f} GiB), "
                  f"{sim.state.pairs.nbr.shape[0] / n:4.1f} list pairs/primary, "
                  f"{'cache order' if sim._order is not None and (sim._order != np.arange(n)).any() else 'scene order'}"
                  f" (scene built in {built:.0f} s)", flush=True)
        del scene
    rates = {key: [] for key in sims}
    for r in range(rounds):
        for (n, threads), sim in sims.items():
            rates[(n, threads)].append(timed_steps(sim, seconds=3.0 if n < 1_000_000 else 20.0))
        print(f"  round {r + 1}: " + ", ".join(f"N = {n} on {threads}: {rates[(n, threads)][-1] / 1e6:.2f} M"
                                              for n, threads in sims) + " particle-steps/s", flush=True)
    for (n, threads), sim in sims.items():
        print(f"  N = {n:>8}  {threads} thread(s): best {max(rates[(n, threads)]) / 1e6:7.2f} M particle-steps/s"
              f"{team_share(sim)}")
    print(f"  process peak RSS {peak_rss_bytes() / 2**30:.2f} GiB (every simulation above alive at once)")
    base = sizes[0]

    def ratio_text(top, bottom):
        each = [a / b for a, b in zip(rates[top], rates[bottom])]
        return max(rates[top]) / max(rates[bottom]), ", ".join(f"{x:.3f}" for x in each)

    for n in sizes[1:]:
        limit = 1.2 if n >= 1_000_000 else 1.5
        for threads in (1, 2):
            ratio, each = ratio_text((base, threads), (n, threads))
            print(f"  per-primary time at {n} / at {base} ({threads} thread(s) allowed): best against best {ratio:.3f}, "
                  f"round by round {each} ({'within' if ratio <= limit else 'beyond'} the {limit}x target)")
        speedup, each = ratio_text((n, 2), (n, 1))
        print(f"  2 threads / 1 thread at {n}: best against best {speedup:.3f}, round by round {each}"
              + (f" ({'met' if speedup >= 1.8 else 'not met'}: target >= 1.8x)" if n >= 1_000_000 else ""))


def polydisperse(n: int) -> None:
    print(f"\n# log-normal radii (sigma_g = 1.2): a tunable aggregate of {n} primaries, necked, with the deform "
          "deck's physics (contact, necks, vdW cut at 42 nm); the list holds each pair within its own reach, "
          "max(cutoff, r_i + r_j) + skin (2026-12-25: 4.83 -> 1.92 pairs a primary at 10^5)")
    from sootdem_cli.scene.build import make_scene
    from sootdem_cli.scene.necks import insert_necks
    from sootdem_cli.scene.tunable import tunable_aggregate

    t0 = time.perf_counter()
    x, r, _ = tunable_aggregate(n, 1.78, 1.3, R, sigma_g=1.2, rng=np.random.default_rng(0))
    tables = {"run": {"dt": 1e-14, "r_verlet": 42e-9}, "contact": {}, "neck": {}, "vdw": {"A": 1e-19, "h0": 1e-9}}
    scene = make_scene(tables, x, r, necks=insert_necks(x, r, 1e-9).necks)
    built = time.perf_counter() - t0
    for threads in (1, 2):
        rate, sim = throughput(scene, threads, seconds=4.0)
        pairs = sim.state.pairs
        print(f"  {threads} thread(s) allowed, {sim.threads} used: {rate / 1e6:7.2f} M particle-steps/s, "
              f"{len(pairs.nbr) / n:4.2f} list pairs and {len(pairs.hist) / n:4.2f} history rows a primary, engine "
              f"state {sim.state.memory_bytes() / n:4.0f} bytes/primary{team_share(sim)} (aggregate built in "
              f"{built:.0f} s)", flush=True)


SECTIONS = ("exact", "sizes", "approximations", "effects", "scale", "polydisperse", "jit")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="only 10^3 and 10^4 primaries, no compile times")
    ap.add_argument("--no-million", action="store_true", help="skip the 10^6-primary case (about 3 minutes)")
    ap.add_argument("--only", nargs="+", choices=SECTIONS, metavar="SECTION",
                    help=f"these sections only ({', '.join(SECTIONS)})")
    ap.add_argument("--rounds", type=int, default=2, help="alternated 1- and 2-thread rounds of the exact scene")
    ap.add_argument("--sizes", type=int, nargs="+", help="the scale section's sizes (the first is the base)")
    ap.add_argument("--scale-rounds", type=int, default=2, help="rounds of the scale section (every size in each)")
    ap.add_argument("--poly-n", type=int, default=20_000, help="primaries of the polydisperse section")
    args = ap.parse_args()
    import numba

    wanted = set(args.only or SECTIONS)
    print(f"machine: {os.cpu_count()} cores, numba {numba.__version__}, {time.strftime('%Y-%m-%d %H:%M')}, load average "
          f"{os.getloadavg()[0]:.2f}")
    if "exact" in wanted:
        exact_restructuring(args.rounds)
    if "sizes" in wanted:
        threads_by_size()
    if "approximations" in wanted:
        approximations()
    if "effects" in wanted:
        effect_costs()
    if "scale" in wanted:
        sizes = args.sizes or [1000, 10_000] + ([] if args.quick else [100_000] + ([] if args.no_million else [1_000_000]))
        at_scale(sizes, args.scale_rounds)
    if "polydisperse" in wanted:
        polydisperse(args.poly_n)
    if "jit" in wanted and not args.quick:
        ct = compile_times()
        print(f"\n# JIT: cold start {ct['cold']:.1f} s, cached start {ct['cached']:.2f} s (target: cached < 2 s)")


if __name__ == "__main__":
    main()
