"""deform: push two primaries apart with a constant force and record the neck strain energies it causes
(reference `mechanics_testing`; the DEM study of the AFM paper, afm_paper_targets.md)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull

from sootdem_cli.engine import params as p
from sootdem_cli.errors import DeckError
from sootdem_cli.io.atomic import atomic_write_text
from sootdem_cli.modes.common import deck_tables, load_aggregate, setup_necks
from sootdem_cli.modes.driver import ModeRun
from sootdem_cli.scene.build import make_scene

ENERGY_NAMES = ("energy_tensile", "energy_compressive", "energy_tangential", "energy_rolling", "energy_torsional")


def farthest_pair(x: np.ndarray) -> tuple[int, int]:
    """The two primaries farthest apart (the pair lies on the convex hull, so only its vertices are compared)."""
    idx = np.arange(len(x))
    if len(x) > 4:
        try:
            idx = ConvexHull(x).vertices
        except Exception:  # flat or degenerate aggregates: compare everything
            idx = np.arange(len(x))
    pts = x[idx]
    d2 = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    a, b = np.unravel_index(np.argmax(d2), d2.shape)
    i, j = sorted((int(idx[a]), int(idx[b])))
    return i, j


def neck_table(energies: np.ndarray) -> dict:
    out = {name: energies[:, k] for k, name in enumerate(ENERGY_NAMES)}
    out["energy_shear"] = energies[:, 2] + energies[:, 3] + energies[:, 4]
    return out


def concentration(values: np.ndarray) -> float | None:
    """Share of the total held by the two largest values (positive part): 1 = all in two necks."""
    pos = np.clip(values, 0.0, None)
    total = pos.sum()
    return float(np.sort(pos)[-2:].sum() / total) if total > 0 else None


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
                           neck_strength=setup.strengths)
        scene.P[p.APPLIED_F] = float(deck.get("deform", "applied_force_magnitude"))
        scene.IP[p.APPLIED_I], scene.IP[p.APPLIED_J] = self.pulled
        self.relaxed = None
        self.loaded = False
        return scene

    def prepare(self, sim):
        if self.relax_steps == 0:
            self._apply_load(sim)

    def _apply_load(self, sim):
        self.relaxed = sim.neck_energies()
        sim.state.IP[p.FLAGS] |= p.EFF_APPLIED
        self.loaded = True
        self.load_step = sim.step

    def check_every(self):
        return self.relax_steps if self.relax_steps > 0 else max(self.dump_period // 10, 1)

    def should_stop(self, sim):
        if not self.loaded:
            if sim.step >= self.relax_steps:
                self._apply_load(sim)
            return None
        if self.ke_rest is not None and sim.step > self.load_step:
            ke = sim.energies()["kinetic"]
            if ke < self.ke_rest:
                return f"at rest: kinetic energy {ke:.3e} J below deform.ke_rest"
        return None

    def neck_data(self, sim):
        table = neck_table(sim.neck_energies())
        return {**super().neck_data(sim), **{k: v[sim.state.neck_alive > 0] for k, v in table.items()}}

    def extra_state(self):
        return {"loaded": self.loaded, "load_step": getattr(self, "load_step", None),
                "relaxed": None if self.relaxed is None else self.relaxed.tolist()}

    def restore_extra_state(self, state):
        self.loaded = state["loaded"]
        self.load_step = state["load_step"]
        self.relaxed = None if state["relaxed"] is None else np.array(state["relaxed"])

    def finish(self, sim):
        s = sim.state
        final = sim.neck_energies()
        relaxed = self.relaxed if self.relaxed is not None else np.zeros_like(final)
        f, r0 = neck_table(final), neck_table(relaxed)
        d_tensile = f["energy_tensile"] - r0["energy_tensile"]
        d_shear = f["energy_shear"] - r0["energy_shear"]
        rows = ["i,j,energy_tensile_J,energy_shear_J,relaxed_tensile_J,relaxed_shear_J,load_tensile_J,load_shear_J,"
                "energy_compressive_J,energy_tangential_J,energy_rolling_J,energy_torsional_J"]
        for k in range(len(s.neck_ij)):
            rows.append(",".join([str(int(s.neck_ij[k, 0])), str(int(s.neck_ij[k, 1]))] + [
                f"{v:.9e}" for v in (f["energy_tensile"][k], f["energy_shear"][k], r0["energy_tensile"][k],
                                     r0["energy_shear"][k], d_tensile[k], d_shear[k], f["energy_compressive"][k],
                                     f["energy_tangential"][k], f["energy_rolling"][k], f["energy_torsional"][k])]))
        atomic_write_text(self.outdir / "neck_energies.csv", "\n".join(rows) + "\n")

        def largest(values):
            if len(values) == 0:
                return None
            k = int(np.argmax(values))
            return {"neck": [int(s.neck_ij[k, 0]), int(s.neck_ij[k, 1])], "energy_J": float(values[k])}

        self.results = {
            "pulled_primaries": list(self.pulled), "applied_force_N": float(s.P[p.APPLIED_F]),
            "relaxed_before_load": self.relaxed is not None and self.relax_steps > 0,
            "load_tensile_total_J": float(d_tensile.sum()), "load_shear_total_J": float(d_shear.sum()),
            "largest_tensile": largest(d_tensile), "largest_shear": largest(d_shear),
            "tensile_top2_share": concentration(d_tensile), "shear_top2_share": concentration(d_shear),
            "necks": {**self.neck_report, "final": int(len(sim.alive_necks()))},
        }


def run(deck, outdir, quiet=False, argv=None, resume=False):
    return DeformRun(deck, outdir, quiet, argv).run(resume=resume)
