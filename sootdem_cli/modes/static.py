"""Outputs of the modes that prepare an aggregate without integrating time (tunable generate, neck)."""

from __future__ import annotations

import json
import time

import numpy as np

from sootdem_cli import __version__
from sootdem_cli.analysis.morphology import (coordination_number, neck_fraction, pairs_per_primary, pairs_within_gap,
                                             radius_of_gyration)
from sootdem_cli.deck.derived import coordination_gap
from sootdem_cli.io.aggregates import Aggregate, write_aggregate, write_neck_vtk
from sootdem_cli.io.atomic import atomic_write_text
from sootdem_cli.io.h5md import TrajectoryWriter, link_h5md_name
from sootdem_cli.io.run_folder import begin_writing, deck_digest
from sootdem_cli.io.vtu import FrameSeries
from sootdem_cli.modes.driver import jsonable, with_units


def write_prepared(deck, outdir, agg: Aggregate, results: dict, started: float, mode: str,
                   argv=None) -> dict:
    """State file, reference VTK files, a one-frame trajectory and ParaView frame, and the summary.

    The files and summary keys are those of a time-stepping run (docs/outputs.md), so that plots, sweeps
    and later decks treat a prepared aggregate like any other run folder.
    """
    begin_writing(outdir)
    r_part = float(deck.get("material", "r_part"))
    seed = int(deck.get("run", "rng_seed", 0) or 0)
    write_aggregate(outdir / "state_final.h5", agg, type="h5", r_part=r_part)
    write_aggregate(outdir / "final.vtk", agg, type="vtk", r_part=r_part)
    necks = agg.necks if agg.necks is not None else np.zeros((0, 2), np.int64)
    write_neck_vtk(outdir / "necks_final.vtk", agg.positions, necks, r_part, strengths=agg.neck_strengths,
                   radii=agg.radii)
    rg = float(radius_of_gyration(agg.positions))
    gap = coordination_gap(deck)
    touching = pairs_within_gap(agg.positions, agg.radii, gap)
    cn = float(coordination_number(agg.positions, agg.radii, pairs=touching))
    # Necks placed on these positions are at rest: no strain energy yet (the arrays of a run's frames).
    rest = np.zeros(len(necks))
    neck_data = {"strain_energy": rest, "energy_tensile": rest, "energy_shear": rest}
    if agg.neck_strengths is not None:
        neck_data["strength"] = agg.neck_strengths
    zeros = np.zeros((agg.n, 3))
    velocities = agg.velocities if agg.velocities is not None else zeros
    spins = agg.angular_velocities if agg.angular_velocities is not None else zeros
    if deck.get("output", "h5", True):
        command = " ".join(argv) if argv else "sootdem"
        with TrajectoryWriter(outdir / "trajectory.h5", agg.n, parameters_toml=deck.to_toml(), version=__version__,
                              seed=seed, command_line=command, neck_capacity=max(len(necks), 1)) as traj:
            traj.append_frame(0, 0.0, agg.positions, velocities, spins, agg.radii, np.arange(agg.n), necks=necks,
                              neck_data=neck_data, observables={"radius_of_gyration": rg, "coordination_number": cn,
                                                                "neck_count": float(len(necks))})
            report = results.get("necks") if isinstance(results.get("necks"), dict) else {}
            traj.set_necks_inserted(int(report.get("necks_initial", len(necks))))
        link_h5md_name(outdir / "trajectory.h5")
    if deck.get("output", "vtu", True):
        with FrameSeries(outdir) as frames:
            # The point arrays of a time-stepping run's frames (docs/outputs.md), so one ParaView recipe fits all.
            counts = pairs_per_primary(necks, agg.n)
            coordination = pairs_per_primary(touching, agg.n)
            fixed = agg.fixed if agg.fixed is not None else np.zeros(agg.n, bool)
            frames.write(0, 0.0, agg.positions, agg.radii, velocities, spins, ids=np.arange(agg.n),
                         point_data={"neck_count": counts.astype(np.float64),
                                     "coordination": coordination.astype(np.float64),
                                     "fixed": fixed.astype(np.float64)},
                         necks=necks, neck_data=neck_data)
    results = {"n_particles": agg.n, "radius_of_gyration_m": rg, "coordination_number": cn,
               "neck_count": int(len(necks)), **results}
    if isinstance(results.get("necks"), dict) and "necks_initial" in results["necks"]:
        results["necks"]["neck_fraction"] = neck_fraction(len(necks), results["necks"]["necks_initial"])
    outputs = sorted(f.name for f in outdir.iterdir()
                     if f.is_file() and f.name != "summary.json" and not f.name.startswith("."))
    wall = time.perf_counter() - started
    summary = {"mode": mode, "variant": deck.variant, "deck": str(deck.path), "n_particles": agg.n, "n_steps": 0,
               "steps_done": 0, "dt": deck.get("run", "dt"), "t_end": 0.0, "status": "completed",
               "stop_reason": None, "message": "", "wall_time_s": wall, "particle_steps_per_s": None,
               "threads": 1, "steps_on_team": 0, "active_effects": [], "counters": {}, "energies": {},
               "energy_balance_error": None,
               "results": results, "outputs": outputs, "deck_sha256": deck_digest(deck.to_toml()),
               "sootdem_version": __version__, "rng_seed": seed}
    summary = with_units(jsonable(summary))
    atomic_write_text(outdir / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
