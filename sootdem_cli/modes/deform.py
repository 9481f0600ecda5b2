"""deform: push two primaries apart with a constant force and record the neck strain energies it causes
(reference `mechanics_testing`; the DEM study of the AFM paper, afm_paper_targets.md).

What the load causes is measured against an unloaded twin: at the moment the load is switched on, the
state is copied into a second simulation that is stepped in lockstep without the load. A neck's load-caused
energy is that of the strain difference, 1/2 k (xi_loaded - xi_twin)^2 for each of its springs, so a neck
that was prestressed or still oscillating when the load came contributes only what the load added. (The
signed difference of energies E_loaded - E_before would carry the cross term k xi_prestress xi_load, which is
larger than the load's own energy wherever the prestress is, and averages to zero only over many periods.)
"""

from __future__ import annotations

import time

import numpy as np

from sootdem_cli.engine import params as p
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.errors import DeckError
from sootdem_cli.io.atomic import atomic_write_pieces
from sootdem_cli.modes.common import deck_tables, load_aggregate, setup_necks
from sootdem_cli.modes.driver import ModeRun
from sootdem_cli.scene.build import make_scene

ENERGY_NAMES = ("energy_tensile", "energy_compressive", "energy_tangential", "energy_rolling", "energy_torsional")
TWIN_PREFIX = "twin__"
_HULL_ABOVE = 1000
# Elements of one block of the hull vertices' squared-distance matrix (2 MB).
_PAIR_BLOCK = 1 << 18


def farthest_pair(x: np.ndarray) -> tuple[int, int]:
    """The two primaries farthest apart (the pair lies on the convex hull, so a large aggregate compares only its
    vertices; below _HULL_ABOVE primaries comparing all is faster than importing scipy.spatial, 0.15-0.25 s)."""
    idx = np.arange(len(x))
    if len(x) > _HULL_ABOVE:
        from scipy.spatial import ConvexHull

        try:
            idx = ConvexHull(x).vertices
        except Exception:  # flat or degenerate aggregates: compare everything
            idx = np.arange(len(x))
    pts = x[idx]
    # In row blocks: a large aggregate's hull has thousands of vertices, and the whole (V, V, 3) difference
    # array would be hundreds of MB. Strictly greater keeps the first maximum in row-major order, as one argmax.
    best, a, b = -1.0, 0, 0
    rows = max(1, _PAIR_BLOCK // len(pts))
    for start in range(0, len(pts), rows):
        d2 = ((pts[start:start + rows, None, :] - pts[None, :, :]) ** 2).sum(-1)
        k = int(np.argmax(d2))
        if d2.flat[k] > best:
            best, (a, b) = float(d2.flat[k]), np.unravel_index(k, d2.shape)
            a += start
    i, j = sorted((int(idx[a]), int(idx[b])))
    return i, j


def neck_table(energies: np.ndarray) -> dict:
    out = {name: energies[:, k] for k, name in enumerate(ENERGY_NAMES)}
    out["energy_shear"] = energies[:, 2] + energies[:, 3] + energies[:, 4]
    return out


def neck_extension(sim: Simulation) -> np.ndarray:
    """Extension of every neck's normal spring (centre distance minus the two radii; > 0 in tension)."""
    x, r, necks = sim.positions, sim.radii, sim.necks
    i, j = necks[:, 0], necks[:, 1]
    return np.linalg.norm(x[i] - x[j], axis=1) - r[i] - r[j]


def load_caused_energies(loaded: Simulation, twin: Simulation) -> np.ndarray:
    """Per-neck energies (K, 5), in ENERGY_NAMES order, of the strain the load added: 1/2 k (xi - xi_twin)^2.

    ``loaded`` and ``twin`` are simulations of the same scene stepped side by side, with and without the
    load. The normal part is tensile where the load lengthened the neck, compressive where it shortened it.
    A neck broken in either is reported as 0 (its spring no longer holds what the load put in).
    """
    d_ext = neck_extension(loaded) - neck_extension(twin)
    d_hist = loaded.neck_history - twin.neck_history
    out = np.zeros((len(d_ext), 5))
    e_n = 0.5 * loaded.parameter(p.BOND + p.K_N) * d_ext ** 2
    out[:, 0] = np.where(d_ext > 0.0, e_n, 0.0)
    out[:, 1] = np.where(d_ext > 0.0, 0.0, e_n)
    for m, key in enumerate((p.K_T, p.K_R, p.K_O)):
        out[:, 2 + m] = 0.5 * loaded.parameter(p.BOND + key) * (d_hist[:, m, :] ** 2).sum(axis=1)
    out[~loaded.neck_alive | ~twin.neck_alive] = 0.0
    return out


def concentration(values: np.ndarray) -> float | None:
    """Share of the total held by the two largest values (positive part): 1 = all in two necks."""
    return shares(values)["top2_share"]


def shares(values: np.ndarray) -> dict:
    """How concentrated a per-neck energy is: the shares of the largest and the two largest necks, and the
    fewest necks that together hold half of the total (positive parts; None where the total is 0)."""
    pos = np.sort(np.clip(np.asarray(values, dtype=np.float64), 0.0, None))[::-1]
    total = pos.sum()
    if not total > 0:
        return {"top1_share": None, "top2_share": None, "necks_for_half": None}
    cumulative = np.cumsum(pos) / total
    return {"top1_share": float(pos[0] / total), "top2_share": float(pos[:2].sum() / total),
            "necks_for_half": int(np.searchsorted(cumulative, 0.5 - 1e-12) + 1)}


class TwinnedSimulation(Simulation):
    """The loaded simulation, carrying from the moment of loading an unloaded twin that every ``run`` advances
    by the same steps (and whose state travels in the checkpoints)."""

    def __init__(self, scene, threads: int = 0):
        super().__init__(scene, threads)
        self.twin: Simulation | None = None

    def start_twin(self):
        """Copy the present state into the twin (before the load is switched on here)."""
        self.twin = self.companion()

    def run(self, n_steps: int) -> int:
        done = super().run(n_steps)
        if self.twin is not None and done > 0:
            t0 = time.perf_counter()
            self.twin.run(done)
            self.wall_time += time.perf_counter() - t0
        return done

    def checkpoint_arrays(self) -> dict:
        arrays = super().checkpoint_arrays()
        if self.twin is not None:
            arrays.update({TWIN_PREFIX + k: v for k, v in self.twin.checkpoint_arrays().items()})
        return arrays

    def restore(self, arrays: dict):
        super().restore({k: v for k, v in arrays.items() if not k.startswith(TWIN_PREFIX)})
        own = {k[len(TWIN_PREFIX):]: v for k, v in arrays.items() if k.startswith(TWIN_PREFIX)}
        if own:
            # Every array the twin keeps comes from the checkpoint (companion only lends it the scratch).
            self.twin = self.companion()
            self.twin.restore(own)

    def load_energies(self) -> np.ndarray:
        """Load-caused per-neck energies (K, 5); zeros before the load (no twin yet)."""
        if self.twin is None:
            return np.zeros((len(self.necks), 5))
        return load_caused_energies(self, self.twin)


class DeformRun(ModeRun):
    mode = "deform"

    def build_scene(self):
        deck = self.deck
        agg = load_aggregate(deck)
        if agg.n < 2:
            raise DeckError("deform needs at least two primaries", file=deck.get("aggregate", "path"))
        setup = setup_necks(deck, agg, self.rng)
        self.neck_report = setup.report
        i, j = deck.get("deform", "applied_particle_i"), deck.get("deform", "applied_particle_j")
        if (i is None) != (j is None):
            raise DeckError("give both applied_particle_i and applied_particle_j, or neither", file=deck.path,
                            key="deform.applied_particle_i")
        if i is None:
            i, j = farthest_pair(setup.x)
        for key, val in (("applied_particle_i", i), ("applied_particle_j", j)):
            if not 0 <= int(val) < agg.n:
                raise DeckError(f"{val} is not a primary index (0..{agg.n - 1})", file=deck.path, key=f"deform.{key}")
        if int(i) == int(j):
            raise DeckError("applied_particle_i and applied_particle_j are the same primary", file=deck.path,
                            key="deform.applied_particle_j")
        self.pulled = (int(i), int(j))
        t_tot = float(deck.get("run", "t_tot"))
        relax = deck.get("deform", "relax_time")
        self.relax_steps = int(round((float(relax) if relax is not None else 0.25 * t_tot) / self.dt))
        ke_rest = deck.get("deform", "ke_rest")
        self.ke_rest = float(ke_rest) if ke_rest is not None else None
        scene = make_scene(deck_tables(deck), setup.x, agg.radii, r_part=self.r_part, rho=self.rho, fixed=agg.fixed,
                           necks=setup.necks,
                           neck_strength=setup.strengths,
                           applied_load=(float(deck.get("deform", "applied_force_magnitude")), *self.pulled))
        self.loaded = False
        return scene

    def make_simulation(self, scene, threads):
        return TwinnedSimulation(scene, threads=threads)

    def prepare(self, sim):
        if self.relax_steps == 0:
            self._apply_load(sim)

    def _apply_load(self, sim):
        sim.start_twin()
        sim.switch_on(p.EFF_APPLIED)
        self.loaded = True
        self.load_step = sim.step

    def check_every(self):
        return self.relax_steps if self.relax_steps > 0 else max(self.dump_period // 10, 1)

    def schedule(self, cadence):
        if self.relax_steps > 0:
            cadence.at("apply load", self.relax_steps)

    def on_event(self, name, sim):
        if name == "apply load" and not self.loaded:
            self._apply_load(sim)

    def should_stop(self, sim):
        if not self.loaded:
            return None
        if self.ke_rest is not None and sim.step > self.load_step:
            ke = sim.energies()["kinetic"]
            if ke < self.ke_rest:
                return f"at rest: kinetic energy {ke:.3e} J below deform.ke_rest"
        return None

    def observables(self, sim):
        load = sim.load_energies()
        twin = sim.twin.energies() if sim.twin is not None else sim.energies()
        return {"load_tensile_energy": float(load[:, 0].sum()), "load_shear_energy": float(load[:, 2:].sum()),
                "twin_kinetic_energy": twin["kinetic"], "twin_neck_elastic_energy": twin["neck_elastic"]}

    def neck_data(self, sim):
        table = neck_table(sim.neck_energies())
        load = neck_table(sim.load_energies())
        table["load_tensile"] = load["energy_tensile"]
        table["load_compressive"] = load["energy_compressive"]
        table["load_shear"] = load["energy_shear"]
        return {**super().neck_data(sim), **{k: v[sim.neck_alive] for k, v in table.items()}}

    def extra_state(self):
        return {"loaded": self.loaded, "load_step": getattr(self, "load_step", None)}

    def restore_extra_state(self, state):
        self.loaded = state["loaded"]
        self.load_step = state["load_step"]

    def finish(self, sim):
        necks, alive = sim.necks, sim.neck_alive
        f = neck_table(sim.neck_energies())
        twin = neck_table(sim.twin.neck_energies() if sim.twin is not None else np.zeros((len(necks), 5)))
        load = neck_table(sim.load_energies())
        d_tensile, d_shear = load["energy_tensile"], load["energy_shear"]
        columns = (("energy_tensile_J", f["energy_tensile"]), ("energy_shear_J", f["energy_shear"]),
                   ("twin_tensile_J", twin["energy_tensile"]), ("twin_compressive_J", twin["energy_compressive"]),
                   ("twin_shear_J", twin["energy_shear"]),
                   ("load_tensile_J", d_tensile), ("load_shear_J", d_shear),
                   ("load_compressive_J", load["energy_compressive"]),
                   ("load_tangential_J", load["energy_tangential"]), ("load_rolling_J", load["energy_rolling"]),
                   ("load_torsional_J", load["energy_torsional"]),
                   ("energy_compressive_J", f["energy_compressive"]), ("energy_tangential_J", f["energy_tangential"]),
                   ("energy_rolling_J", f["energy_rolling"]), ("energy_torsional_J", f["energy_torsional"]))

        def lines():
            # Row by row to the file: the whole text of 10^5 necks was 78 MiB, the peak of a deform run.
            yield ",".join(["i", "j", "alive"] + [name for name, _ in columns]) + "\n"
            for k in range(len(necks)):
                yield ",".join([str(int(necks[k, 0])), str(int(necks[k, 1])), str(int(alive[k]))]
                               + [f"{values[k]:.9e}" for _, values in columns]) + "\n"

        atomic_write_pieces(self.outdir / "neck_energies.csv", lines())

        def largest(values):
            if len(values) == 0:
                return None
            k = int(np.argmax(values))
            return {"neck": [int(necks[k, 0]), int(necks[k, 1])], "energy_J": float(values[k])}

        tensile_shares, shear_shares = shares(d_tensile), shares(d_shear)
        twin_energies = sim.twin.energies() if sim.twin is not None else None
        self.results = {
            "pulled_primaries": list(self.pulled), "applied_force_N": sim.parameter(p.APPLIED_F),
            "relaxed_before_load": self.loaded and self.relax_steps > 0,
            "load_time_s": (sim.step - self.load_step) * self.dt if self.loaded else 0.0,
            "load_method": "unloaded twin stepped in lockstep: 1/2 k (xi - xi_twin)^2 per neck spring",
            "load_tensile_total_J": float(d_tensile.sum()), "load_shear_total_J": float(d_shear.sum()),
            "load_compressive_total_J": float(load["energy_compressive"].sum()),
            "shear_to_tensile": float(d_shear.sum() / d_tensile.sum()) if d_tensile.sum() > 0 else None,
            "largest_tensile": largest(d_tensile), "largest_shear": largest(d_shear),
            "tensile_top1_share": tensile_shares["top1_share"], "tensile_top2_share": tensile_shares["top2_share"],
            "shear_top1_share": shear_shares["top1_share"], "shear_top2_share": shear_shares["top2_share"],
            "necks_for_half_tensile": tensile_shares["necks_for_half"],
            "necks_for_half_shear": shear_shares["necks_for_half"],
            # What the twin removed: the unloaded scene's own neck energy and motion at the end.
            "twin_neck_elastic_J": None if twin_energies is None else twin_energies["neck_elastic"],
            "twin_kinetic_J": None if twin_energies is None else twin_energies["kinetic"],
            "necks": {**self.neck_report, "final": int(len(sim.alive_necks()))},
        }


def run(deck, outdir, quiet=False, argv=None, resume=False):
    return DeformRun(deck, outdir, quiet, argv).run(resume=resume)
