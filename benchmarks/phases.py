"""Where one thread's step goes, phase by phase: cycle counts of the time loop's phases on the restructuring
scene of generated aggregates (benchmarks/engine.py's scale section), in ns a primary and a step.

Run: `.venv/bin/python benchmarks/phases.py [sizes...]` (default 1000 1000000). The phases are called one after
the other as the serial loop calls them (kick and drift, clearing the forces, the pair pass, the bonded pass,
the effects on one primary, the field forces, adding the soft forces, the kick), without the books and the checks between them, so their
sum is a little below the loop's own time. Numbers are printed, not asserted. The function that times them is
compiled for this run (about 20 s).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from engine import big_aggregate, restructure_scene  # noqa: E402
from sootdem_cli.engine import params as p  # noqa: E402
from sootdem_cli.engine.effects.neck import neck_range  # noqa: E402
from sootdem_cli.engine.effects.coating import sphere_geometry  # noqa: E402
from sootdem_cli.engine.forces import _NO_SPHERE, FIELD_BITS, add_soft_forces, field_forces, pair_rows, unary_range  # noqa: E402,E501
from sootdem_cli.engine.loop import kick_check, kick_drift, loop_settings  # noqa: E402
from sootdem_cli.engine.simulation import Simulation  # noqa: E402
from sootdem_cli.engine.sync import cycle_counter  # noqa: E402

PHASES = ("kick and drift", "clearing f, fs, tq", "pairs", "necks", "effects on one primary", "field forces",
          "adding soft forces", "kick")


@njit
def timed_phases(reps, step, particles, pairs, necks, bodies, params, scratch, cycles):
    x, v, w, vp, wp, f, fs, tq = particles.x, particles.v, particles.w, particles.vp, particles.wp, particles.f, \
        particles.fs, particles.tq
    radius, inv_mass, inv_inertia, x_ref = particles.radius, particles.inv_mass, particles.inv_inertia, particles.x_ref
    P = params.P
    IP = params.IP
    flags = IP[p.FLAGS]
    dt, _, _, _, use_walls, _, _, _, box, max_speed2 = loop_settings(P, IP)
    n = x.shape[0]
    acc = scratch.acc[0]
    cnt = scratch.cnt[0]
    for r in range(reps):
        t = (step + r + 1) * dt
        t0 = cycle_counter()
        kick_drift(0, n, x, v, w, vp, wp, f, fs, tq, inv_mass, inv_inertia, x_ref, dt, 0.0)
        t1 = cycle_counter()
        f[:, :] = 0.0
        tq[:, :] = 0.0
        fs[:, :] = 0.0
        t2 = cycle_counter()
        pair_rows(0, n, x, v, w, vp, wp, radius, pairs.row_start, pairs.nbr, pairs.hist, pairs.hslot, pairs.pstate, P,
                  flags, dt, 1.0, f, fs, tq, acc, cnt)
        t3 = cycle_counter()
        neck_range(0, necks.ij.shape[0], x, v, w, vp, wp, radius, necks.ij, necks.hist, necks.alive, P, flags, dt, f,
                   tq, acc, cnt)
        t4 = cycle_counter()
        if (flags & (p.EFF_SUBSTRATE | p.EFF_TIP | p.EFF_SPHERE)) != 0:
            sphere = sphere_geometry(x, P, IP, t) if (flags & p.EFF_SPHERE) != 0 else _NO_SPHERE
            unary_range(0, n, x, v, w, vp, wp, radius, bodies, params, sphere, dt, 1.0, f, fs, tq, acc, cnt)
        t5 = cycle_counter()
        if (flags & FIELD_BITS) != 0:
            field_forces(0, n, x, radius, P, flags, f, cnt)
        t6 = cycle_counter()
        add_soft_forces(0, n, 1.0, f, fs)
        t7 = cycle_counter()
        kick_check(0, n, x, v, w, f, tq, radius, inv_mass, inv_inertia, dt, use_walls, box, max_speed2)
        t8 = cycle_counter()
        for k, (a, b) in enumerate(((t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t5, t6), (t6, t7), (t7, t8))):
            cycles[k] += b - a


def main():
    sizes = [int(a) for a in sys.argv[1:]] or [1000, 1_000_000]
    for n in sizes:
        sim = Simulation(restructure_scene(big_aggregate(n)), threads=1)
        sim.run(20)
        s = sim.state
        cycles = np.zeros(len(PHASES), np.int64)
        timed_phases(1, sim.step, s.particles, s.pairs, s.necks, s.bodies, s.params, s.scratch, cycles)
        reps = max(3, int(2e7 // n))
        for rnd in range(2):
            cycles[:] = 0
            t0 = time.perf_counter()
            timed_phases(reps, sim.step, s.particles, s.pairs, s.necks, s.bodies, s.params, s.scratch, cycles)
            wall = time.perf_counter() - t0
            per = cycles / (cycles.sum() / (wall * 1e9)) / reps / n  # the cycle counter's rate from the wall time
            print(f"N = {n:>8}, round {rnd + 1}: {wall / reps / n * 1e9:6.1f} ns a primary and a step ("
                  f"{len(s.pairs.nbr) / n:.2f} pairs, {len(s.necks.ij) / n:.2f} necks a primary): "
                  + ", ".join(f"{name} {t:.1f}" for name, t in zip(PHASES, per)), flush=True)
        del sim, s


if __name__ == "__main__":
    main()
