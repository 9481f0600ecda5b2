"""The bonded neck kernel alone (engine/effects/neck.py neck_range): nanoseconds per neck on the restructuring
example's necks, and what its machine code is made of.

    python benchmarks/necks.py                 # this checkout: ns per neck, min and median of the rounds
    python benchmarks/necks.py --base main     # interleaved with another commit's kernel, pair by pair
    python benchmarks/necks.py --asm           # instruction counts of the compiled kernel (sqrt, div, packed)

Only the neck kernel and a small driver are compiled (seconds, not the engine's minutes), so a kernel change can
be measured at once. The scene is inputs/restructure_example.toml's (150 primaries, its necks after gap removal
and random removal); velocities are random (0.5 m/s, 3e7 rad/s: the thermal scale of a 14 nm primary) and
the springs are wound up by a warm-up of the kernel itself, so that every branch of the kernel sees what it
sees in a run (non-zero springs, a steady sign of each torsion spring). The forces accumulate unread; a
digest of the springs, forces, torques and damping sum after a fixed count of calls (7 rounds of 20000 calls
by default) tells whether two codes compute the same bits.
Each process measures ``--rounds`` rounds of ``--calls`` calls, in CPU time of its thread (wall time, which a
shared machine's other processes inflate whenever they take the core, is printed beside it); with ``--base`` the two codes run in
alternate processes (``--pairs`` of them), so a shared machine's drift falls on both alike. Numbers are
printed, not asserted.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DECK = "inputs/restructure_example.toml"


def neck_state(tree: Path, seed: int = 0):
    from sootdem_cli import api
    from sootdem_cli.engine import params as p
    from sootdem_cli.engine.state import N_COUNTERS
    from sootdem_cli.modes import run_scene

    scene = run_scene(api.load_deck(tree / DECK))
    rng = np.random.default_rng(seed)
    n = scene.n
    v = rng.normal(0.0, 0.5, (n, 3))
    w = rng.normal(0.0, 3e7, (n, 3))
    k = len(scene.necks)
    return dict(x=scene.x.copy(), v=v, w=w, vp=v + rng.normal(0.0, 1e-3, (n, 3)),
                wp=w + rng.normal(0.0, 1e5, (n, 3)), radius=scene.radius.copy(),
                ij=np.ascontiguousarray(scene.necks, np.int64), hist=np.zeros((k, 3, 3)),
                alive=np.ones(k, np.uint8), P=scene.P.copy(), flags=int(scene.IP[p.FLAGS]), dt=float(scene.dt),
                f=np.zeros((n, 3)), tq=np.zeros((n, 3)), acc=np.zeros(p.N_ACC),
                cnt=np.zeros(N_COUNTERS, np.int64))


def measure(tree: Path, rounds: int, calls: int) -> dict:
    from numba import njit

    from sootdem_cli.engine.effects.neck import neck_range

    # Not cached: the driver must be compiled against whichever tree's kernel this process imported.
    @njit
    def repeat(n, x, v, w, vp, wp, radius, ij, hist, alive, P, flags, dt, f, tq, acc, cnt):
        for _ in range(n):
            neck_range(0, ij.shape[0], x, v, w, vp, wp, radius, ij, hist, alive, P, flags, dt, f, tq, acc, cnt)

    s = neck_state(tree)
    args = (s["x"], s["v"], s["w"], s["vp"], s["wp"], s["radius"], s["ij"], s["hist"], s["alive"], s["P"],
            s["flags"], s["dt"], s["f"], s["tq"], s["acc"], s["cnt"])
    t0 = time.perf_counter()
    repeat(1000, *args)  # compiles; winds the springs up
    compile_s = time.perf_counter() - t0
    k = s["ij"].shape[0]
    per_neck = []
    wall = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        c0 = time.thread_time()
        repeat(calls, *args)
        per_neck.append((time.thread_time() - c0) / (calls * k) * 1e9)
        wall.append((time.perf_counter() - t0) / (calls * k) * 1e9)
    digest = hashlib.sha1(b"".join(s[key].tobytes() for key in ("hist", "f", "tq", "acc"))).hexdigest()[:12]
    return {"necks": k, "ns_per_neck": per_neck, "wall_ns_per_neck": wall, "compile_s": compile_s, "digest": digest}


def asm_counts(tree: Path, keep: str | None = None) -> dict:
    """Instruction counts of neck_range's machine code: square roots, divisions, and the arithmetic on packed
    doubles (vectorised, ``pd`` on xmm/ymm) against that on scalars (``sd``)."""
    from numba import njit

    from sootdem_cli.engine.effects.neck import neck_range
    from sootdem_cli.engine.jit import KERNEL

    # A fresh compilation (numba shows no machine code for a function loaded from its cache).
    kernel = njit(**{**KERNEL, "cache": False})(neck_range.py_func)
    s = neck_state(tree)
    kernel(0, s["ij"].shape[0], s["x"], s["v"], s["w"], s["vp"], s["wp"], s["radius"], s["ij"], s["hist"],
           s["alive"], s["P"], s["flags"], s["dt"], s["f"], s["tq"], s["acc"], s["cnt"])
    text = "\n".join(kernel.inspect_asm().values())
    if keep:
        Path(keep).write_text(text)
    lines = [ln.split(None, 1)[0] for ln in text.splitlines() if re.match(r"\s+v?[a-z]", ln)]
    count = lambda pattern: sum(1 for op in lines if re.fullmatch(pattern, op))  # noqa: E731
    return {"instructions": len(lines), "sqrt scalar": count(r"v?sqrtsd"), "sqrt packed": count(r"v?sqrtpd"),
            "div scalar": count(r"v?divsd"), "div packed": count(r"v?divpd"),
            "fma scalar": count(r"vf[n]?m(add|sub)\d+sd"), "fma packed": count(r"vf[n]?m(add|sub)\d+pd"),
            "mul/add scalar": count(r"v?(mul|add|sub)sd"), "mul/add packed": count(r"v?(mul|add|sub)pd"),
            "gathers": count(r"vgather\w+")}


def child(tree: Path, rounds: int, calls: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, __file__, "--child", str(tree), "--rounds", str(rounds), "--calls",
                          str(calls)], env=env, check=True, capture_output=True, text=True, cwd="/")
    return json.loads(out.stdout.strip().splitlines()[-1])


def summary(name: str, values: list) -> str:
    return (f"{name:<16} CPU time: min {min(values):6.2f}  median {statistics.median(values):6.2f} ns/neck "
            f"({len(values)} rounds)")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", help="commit whose kernel to interleave with this checkout's")
    parser.add_argument("--pairs", type=int, default=3, help="alternating processes per code (with --base)")
    parser.add_argument("--rounds", type=int, default=7, help="timed rounds per process")
    parser.add_argument("--calls", type=int, default=20000, help="kernel calls per round")
    parser.add_argument("--asm", action="store_true", help="print instruction counts of the compiled kernel")
    parser.add_argument("--keep-asm", metavar="FILE", help="with --asm: write the machine code to FILE")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(measure(Path(args.child), args.rounds, args.calls)))
        return
    if args.asm:
        for key, n in asm_counts(ROOT, args.keep_asm).items():
            print(f"{key:<16} {n}")
        return
    trees = {"this checkout": ROOT}
    if args.base:
        sys.path.insert(0, str(ROOT / "benchmarks"))
        from paired import base_tree

        label, tree = base_tree(args.base)
        trees = {label: tree, **trees}
    results = {name: [] for name in trees}
    walls = {name: [] for name in trees}
    for _ in range(args.pairs if args.base else 1):
        for name, tree in trees.items():
            row = child(tree, args.rounds, args.calls)
            results[name] += row["ns_per_neck"]
            walls[name] += row["wall_ns_per_neck"]
            print(f"{name:<16} {row['necks']} necks, CPU ns/neck: " + " ".join(f"{t:.2f}" for t in row["ns_per_neck"])
                  + f"  (state after the calls: sha1 {row['digest']})", flush=True)
    for name, values in results.items():
        print(summary(name, values) + f"; wall: min {min(walls[name]):.2f}, median "
              f"{statistics.median(walls[name]):.2f}")


if __name__ == "__main__":
    if "--child" not in sys.argv:
        sys.path.insert(0, str(ROOT))
    main()
