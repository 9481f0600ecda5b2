"""A chain of K copies of an aggregate, each copy touching the next at one pair of primaries: the large
aggregates of benchmarks/memory.py (10 copies of its 10^5-primary aggregate make 10^6 primaries).

    python benchmarks/chain.py AGGREGATE.h5 K OUT.h5
    python benchmarks/memory.py --aggregate OUT.h5 --modes restructure,deposit,afm,deform

Copy c is the aggregate shifted by c times the vector that puts the leftmost sphere (smallest x - r) of the
next copy against the rightmost sphere (largest x + r) of this one, along x: every other sphere of the next
copy lies to the right of that joint, so the copies overlap nowhere and touch at exactly one pair, which the
necks inserted by d_crit join (the dump morphology of restructure then works on one aggregate of K N
primaries). The gap at each joint is printed (0 up to rounding).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sootdem_cli.io.aggregates import Aggregate, read_aggregate, write_aggregate  # noqa: E402


def chain(x: np.ndarray, r: np.ndarray, copies: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Positions and radii of ``copies`` copies of (x, r) in a chain along x, and the largest |surface gap| at
    a joint."""
    a = int(np.argmax(x[:, 0] + r))
    b = int(np.argmin(x[:, 0] - r))
    shift = x[a] - x[b] + np.array([r[a] + r[b], 0.0, 0.0])
    xs = np.concatenate([x + c * shift for c in range(copies)])
    rs = np.tile(r, copies)
    n = len(x)
    gaps = [np.linalg.norm(xs[c * n + a] - xs[(c + 1) * n + b]) - r[a] - r[b] for c in range(copies - 1)]
    return xs, rs, float(np.abs(gaps).max()) if gaps else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("aggregate", type=Path, help="an h5 aggregate (e.g. the state_final.h5 of a generate run)")
    ap.add_argument("copies", type=int)
    ap.add_argument("out", type=Path)
    args = ap.parse_args()
    agg = read_aggregate(args.aggregate, type="h5")
    xs, rs, gap = chain(agg.positions, agg.radii, args.copies)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_aggregate(args.out, Aggregate(positions=xs, radii=rs), type="h5")
    print(f"{args.copies} copies of {agg.n} primaries: {len(xs)} primaries in {args.out}; largest |gap| at a "
          f"joint {gap:.3e} m")


if __name__ == "__main__":
    main()
