"""Memory order of the primaries against throughput: the same generated aggregate (benchmarks/engine.py's
big_aggregate, all four effects) stepped with its primaries in the input order, shuffled, sorted by the
linear key of their cell, along the Morton curve of the cells, in reverse Cuthill-McKee order of the
neighbour list (``rcm``), and as Simulation puts them by itself (``auto``: the cache order of
engine/ordering.py where it pays; ``shuffled+auto``: a shuffled scene given to it).

Run: `.venv/bin/python benchmarks/ordering.py --n 1000 1000000 [--threads 1 2]`. Numbers are printed, not
asserted.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from engine import big_aggregate, restructure_scene  # noqa: E402


# Bits of one Morton coordinate: 3 x 21 = 63 bits of an int64 key.
_MORTON_BITS = 21


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """The low 21 bits of v, two zero bits inserted after each (the classic magic-number interleave)."""
    v = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in ((32, 0x1F00000000FFFF), (16, 0x1F0000FF0000FF), (8, 0x100F00F00F00F00F),
                        (4, 0x10C30C30C30C30C3), (2, 0x1249249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def morton_order(x: np.ndarray, cell: float) -> np.ndarray:
    """The primaries sorted along the Z-order curve through cells of size ``cell`` (ties, the primaries of
    one cell, keep their order): ``order[k]`` is the primary that goes to place k."""
    lo = x.min(axis=0)
    extent = float((x.max(axis=0) - lo).max())
    cell = max(cell, extent / ((1 << _MORTON_BITS) - 1), np.finfo(float).tiny)
    c = ((x - lo) / cell).astype(np.int64)
    key = _spread_bits(c[:, 0]) | (_spread_bits(c[:, 1]) << np.uint64(1)) | (_spread_bits(c[:, 2]) << np.uint64(2))
    return np.argsort(key, kind="stable")


def cell_order(x, cell):
    c = ((x - x.min(axis=0)) / cell).astype(np.int64)
    dims = c.max(axis=0) + 1
    return np.argsort((c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2], kind="stable")


def orders(x, cell, wanted):
    n = len(x)
    make = {"input": lambda: None, "shuffled": lambda: np.random.default_rng(0).permutation(n),
            "cell": lambda: cell_order(x, cell), "morton": lambda: morton_order(x, cell),
            "rcm": lambda: None, "auto": lambda: None, "shuffled+auto": lambda: None}
    for name in wanted:
        if name.startswith("morton/"):
            # a finer Morton grid: cells of the list radius divided by this
            yield name, morton_order(x, cell / float(name.split("/")[1]))
        else:
            yield name, make[name]()


def locality(sim):
    """Mean and median |i - j| of the list pairs (memory distance of the two primaries of a pair)."""
    pr = sim.state.pairs
    rows = np.repeat(np.arange(sim.n), np.diff(pr.row_start))
    gap = np.abs(pr.nbr - rows)
    return float(gap.mean()), float(np.median(gap))


def timed(sim, seconds):
    sim.run(20)
    steps = 50
    while True:
        t0 = time.perf_counter()
        sim.run(steps)
        wall = time.perf_counter() - t0
        if wall > seconds or steps > 10_000_000:
            return sim.n * steps / wall
        steps = int(steps * max(2.0, 1.2 * seconds / max(wall, 1e-9)))


def main():
    from sootdem_cli.engine import params as p
    from sootdem_cli.engine.ordering import graph_order, relabel
    from sootdem_cli.engine.simulation import Simulation

    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 100_000])
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    ap.add_argument("--orders", nargs="+", default=["input", "shuffled", "cell", "morton"])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    import os
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    for n in args.n:
        t0 = time.perf_counter()
        scene = restructure_scene(big_aggregate(n))
        print(f"N = {n}: scene built in {time.perf_counter() - t0:.0f} s", flush=True)
        cell = float(scene.P[p.LIST_RADIUS])
        for name, order in orders(scene.x, cell, args.orders):
            for threads in args.threads:
                sim = Simulation(scene, threads=threads, cache_order=name == "auto")
                if name in ("rcm", "shuffled+auto"):
                    order = graph_order(sim.state.pairs) if name == "rcm" else np.random.default_rng(0).permutation(n)
                if order is not None:
                    relabel(sim.state, order)
                    sim._rebuild()
                if name == "shuffled+auto":
                    # what Simulation does with a scene in a bad order (at set-up and when its order decays)
                    sim.cache_order = True
                    sim._sort()
                mean_gap, median_gap = locality(sim)
                label = name
                if name in ("auto", "shuffled+auto"):
                    label += " (" + ("sorted" if (sim._order != np.arange(n)).any() else "kept") + ")"
                rates = [timed(sim, args.seconds) for _ in range(args.repeat)]
                print(f"  {label:<9} {threads} thread(s): {' '.join(f'{r / 1e6:6.2f}' for r in rates)} M particle-steps/s"
                      f"  (pair |i-j| mean {mean_gap:9.0f}, median {median_gap:7.0f})", flush=True)
                del sim


if __name__ == "__main__":
    main()
