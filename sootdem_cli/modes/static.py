"""Outputs of the modes that prepare an aggregate without integrating time (tunable generate, neck)."""

from __future__ import annotations

import json
import time

import numpy as np

from sootdem_cli import __version__
from sootdem_cli.analysis.morphology import coordination_number, radius_of_gyration
from sootdem_cli.io.aggregates import Aggregate, write_aggregate, write_neck_vtk
from sootdem_cli.io.atomic import atomic_write_text
from sootdem_cli.io.vtu import FrameSeries
from sootdem_cli.modes.driver import _jsonable


def write_prepared(deck, outdir, agg: Aggregate, results: dict, started: float, mode: str) -> dict:
    """State file, reference VTK files, one ParaView frame and the summary of a prepared aggregate."""
    outdir.mkdir(parents=True, exist_ok=True)
    r_part = float(deck.get("material", "r_part"))
    write_aggregate(outdir / "state_final.h5", agg, type="h5", r_part=r_part)
    write_aggregate(outdir / "final.vtk", agg, type="vtk", r_part=r_part)
    necks = agg.necks if agg.necks is not None else np.zeros((0, 2), np.int64)
    write_neck_vtk(outdir / "necks_final.vtk", agg.positions, necks, r_part, strengths=agg.neck_strengths)
    if deck.get("output", "vtu", True):
        with FrameSeries(outdir) as frames:
            data = {"strength": agg.neck_strengths} if agg.neck_strengths is not None else None
            frames.write(0, 0.0, agg.positions, agg.radii, ids=np.arange(agg.n), necks=necks, neck_data=data)
    results = {"n_particles": agg.n, "radius_of_gyration_m": float(radius_of_gyration(agg.positions)),
               "coordination_number": float(coordination_number(agg.positions, agg.radii, 0.1 * r_part)),
               "neck_count": int(len(necks)), **results}
    outputs = sorted(f.name for f in outdir.iterdir() if f.is_file() and f.name != "summary.json")
    summary = {"mode": mode, "variant": deck.variant, "deck": str(deck.path), "n_particles": agg.n, "n_steps": 0,
               "steps_done": 0, "status": "completed", "message": "", "wall_time_s": time.perf_counter() - started,
               "active_effects": [], "results": results, "outputs": outputs, "sootdem_version": __version__,
               "rng_seed": int(deck.get("run", "rng_seed", 0) or 0)}
    summary = _jsonable(summary)
    atomic_write_text(outdir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
