"""neck: insert necks between touching primaries, thin them, give them strengths (model.md §5.2, §6)."""

from __future__ import annotations

import time

import numpy as np

from sootdem_cli.errors import DeckError
from sootdem_cli.io.aggregates import Aggregate
from sootdem_cli.modes.common import gap_diagnostics, load_aggregate, setup_necks
from sootdem_cli.modes.static import write_prepared


def run(deck, outdir, quiet=False, argv=None, resume=False):
    if resume:
        raise DeckError("a neck run has no time steps and nothing to resume", file=outdir)
    started = time.perf_counter()
    if not deck.has("neck"):
        raise DeckError("mode neck needs a [neck] table", file=deck.path, key="neck",
                        fix="add [neck] with d_crit (and frac_necks, strengths, ...)")
    agg = load_aggregate(deck)
    rng = np.random.default_rng(int(deck.get("run", "rng_seed", 0) or 0))
    setup = setup_necks(deck, agg, rng)
    strengths = setup.strengths if np.all(np.isfinite(setup.strengths)) else None
    out = Aggregate(positions=setup.x, radii=agg.radii, velocities=agg.velocities,
                    angular_velocities=agg.angular_velocities, fixed=agg.fixed, necks=setup.necks,
                    neck_strengths=strengths)
    results = {"necks": setup.report, "gaps": gap_diagnostics(setup.x, agg.radii, setup.necks)}
    if strengths is not None and len(strengths):
        results["strength_J"] = {"min": float(strengths.min()), "mean": float(strengths.mean()),
                                 "max": float(strengths.max())}
    summary = write_prepared(deck, outdir, out, results, started, "neck", argv=argv)
    if not quiet:
        rep = setup.report
        print(f"necks: {rep.get('necks')} (source: {rep.get('source')}; candidates {rep.get('candidates', '-')}, "
              f"cycles prevented {rep.get('cycles_prevented', '-')})")
    return summary
