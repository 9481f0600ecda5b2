"""Writes the dense test aggregates of this folder (run once; the outputs are committed).

Published aggregates after deposition or restructuring are denser than the fractal ones they start from: their
primaries touch up to six others and carry up to five necks. These are grown on a face-centred cubic lattice,
one primary at a time at a random free site next to the cluster, never giving any primary more than six lattice
neighbours; the lattice spacing is 2 r + 0.8 nm and each primary is shifted by up to 0.35 nm per axis, so the
surface gaps spread over about 0 to 1.4 nm: below neck.d_crit = 1 nm they become necks (gaps closed by
neck.remove_gaps), above it they count as contacts within 0.1 r (coordination) but carry no neck.

Files are legacy VTK polydata in units of r_part, as the published decks read them (aggregate_type "vtk").
dense_150_on_substrate.vtk is grown the same way within two lattice layers and lifted so that its lower layer
touches the plane z = 0: a deposited aggregate, as the AFM deck reads one (run/particles_499.vtk, a
deposition output), flat enough that the tip, lowered over any unhindered primary, starts clear of the others.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

R_NM = 14.0
SPACING = (2 * R_NM + 0.8) / R_NM     # in r_part
JITTER = 0.35 / R_NM
MAX_NEIGHBOURS = 6


def fcc_neighbours() -> np.ndarray:
    out = []
    for a in (-1, 1):
        for b in (-1, 1):
            out += [(a, b, 0), (a, 0, b), (0, a, b)]
    return np.array(out)


def grow(n: int, seed: int, layers: int | None = None) -> np.ndarray:
    rng = np.random.default_rng(seed)
    steps = fcc_neighbours()
    sites = {(0, 0, 0)}
    order = [(0, 0, 0)]
    count = {(0, 0, 0): 0}
    while len(order) < n:
        base = order[rng.integers(len(order))]
        cand = tuple(np.add(base, steps[rng.integers(len(steps))]))
        if cand in sites or (layers is not None and not 0 <= cand[2] < layers):
            continue
        near = [tuple(np.add(cand, s)) for s in steps]
        near = [s for s in near if s in sites]
        if len(near) > MAX_NEIGHBOURS or any(count[s] >= MAX_NEIGHBOURS for s in near):
            continue
        # Prefer pockets (more neighbours) half of the time: compaction, as in restructured aggregates.
        if len(near) < 3 and rng.random() < 0.5:
            continue
        sites.add(cand)
        order.append(cand)
        count[cand] = len(near)
        for s in near:
            count[s] += 1
    x = np.array(order, float) * SPACING / np.sqrt(2.0)   # fcc neighbours sit at |(1,1,0)| = sqrt 2
    x += rng.uniform(-JITTER, JITTER, size=x.shape)
    return x - x.mean(axis=0)


def write_vtk(path: Path, x: np.ndarray) -> None:
    lines = ["# vtk DataFile Version 3.0", "dense test aggregate (units of r_part)", "ASCII",
             "DATASET POLYDATA", f"POINTS {len(x)} double"]
    lines += [f"{a:.9f} {b:.9f} {c:.9f}" for a, b, c in x]
    path.write_text("\n".join(lines) + "\n")


def stats(x: np.ndarray) -> str:
    from scipy.spatial import cKDTree

    pairs = cKDTree(x).query_pairs(2.2, output_type="ndarray")
    gap = (np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) - 2.0) * R_NM
    touch = np.bincount(pairs[gap <= 1.4].ravel(), minlength=len(x))
    neck = np.bincount(pairs[gap < 1.0].ravel(), minlength=len(x))
    return (f"N = {len(x)}, contacts per primary <= {touch.max()} (histogram {np.bincount(touch).tolist()}), "
            f"necks <= {neck.max()} (histogram {np.bincount(neck).tolist()}), min gap {gap.min():.2f} nm")


if __name__ == "__main__":
    here = Path(__file__).parent
    for name, n, seed in (("dense_150.vtk", 150, 8), ("dense_40.vtk", 40, 8)):
        x = grow(n, seed)
        write_vtk(here / name, x)
        print(name, stats(x), file=sys.stderr)
        if n == 150:
            flat = grow(n, seed, layers=2)
            flat[:, 2] += 1.0 - flat[:, 2].min()
            write_vtk(here / "dense_150_on_substrate.vtk", flat)
            print("dense_150_on_substrate.vtk", stats(flat), file=sys.stderr)
