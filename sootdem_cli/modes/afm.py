"""afm: tip indentation and retraction over a deposited aggregate (reference afm_necking_fraction /
afm_breaking_necks, reference_io §3.2-3.3, model.md §8.3)."""

from __future__ import annotations

import numpy as np

from sootdem_cli.analysis.afm_features import extract_features
from sootdem_cli.engine import params as p
from sootdem_cli.engine.kernels.facets import closest_point_body
from sootdem_cli.errors import DeckError
from sootdem_cli.io.atomic import atomic_write_text
from sootdem_cli.modes.common import deck_tables, load_aggregate, setup_necks
from sootdem_cli.modes.deposit import require_substrate
from sootdem_cli.modes.driver import ModeRun
from sootdem_cli.pairs import connected_labels, pairs_within
from sootdem_cli.scene.build import make_scene
from sootdem_cli.scene.geometry import mesh_of, substrate_triangles, tip_triangles, unhindered

def tip_surface_gaps(x: np.ndarray, radii: np.ndarray, tris: np.ndarray, offset_z: float = 0.0,
                     area_test: bool = False) -> np.ndarray:
    """Surface gap of every primary to the tip's facets, lifted by ``offset_z`` (negative: cutting in)."""
    return np.array([closest_point_body(x[i, 0], x[i, 1], x[i, 2], tris, 0.0, 0.0, offset_z, area_test)[3]
                     - radii[i] for i in range(len(x))])


def draw_tip_target(x: np.ndarray, radii: np.ndarray, r_part: float, rng) -> int | None:
    """A uniform draw among the unhindered primaries (the reference draws indices until one is unhindered),
    redrawn while the tip placed over the drawn primary would cut another primary: the reference only looks
    straight up, and its pyramid, 12 r wide 5 r above the apex, can pass through a neighbour of a primary of
    a lying aggregate, which the first step then refuses (docs/differences.md). A draw whose tip fits is the
    reference's draw. None when no unhindered primary has room for the tip."""
    candidates = list(np.nonzero(unhindered(x, radii))[0])
    while candidates:
        target = int(rng.choice(candidates))
        tris = tip_triangles(x[target] + np.array([0.0, 0.0, radii[target] + 0.5 * r_part]), r_part)
        gaps = tip_surface_gaps(x, radii, tris)
        gaps[target] = np.inf
        if np.all(gaps > 0.0):
            return target
        candidates.remove(target)
    return None


BREAK_MODES = {1: "normal", 2: "tangential", 3: "rolling", 4: "torsional", 5: "strength"}


class AfmRun(ModeRun):
    mode = "afm"

    def build_scene(self):
        deck = self.deck
        require_substrate(deck, "afm")
        if not deck.has("tip"):
            raise DeckError("mode afm needs a tip", file=deck.path, key="tip",
                            fix="add a [tip] table (contact and Hamaker constants, v_afm, t_reversal, ...)")
        agg = load_aggregate(deck)
        setup = setup_necks(deck, agg, self.rng)
        self.neck_report = setup.report
        x = setup.x
        target = deck.get("afm", "target")
        if target is None:
            target = draw_tip_target(x, agg.radii, self.r_part, self.rng)
            if target is None:
                raise DeckError("no primary of the aggregate has room for the tip above it (every unhindered "
                                "primary's tip placement cuts another primary)", file=deck.path,
                                key="afm.target", fix="set afm.target to the primary to indent")
        elif not 0 <= int(target) < len(x):
            raise DeckError(f"afm.target = {target} is not a primary index (0..{len(x) - 1})", file=deck.path,
                            key="afm.target")
        self.target = int(target)
        apex = x[self.target] + np.array([0.0, 0.0, agg.radii[self.target] + 0.5 * self.r_part])
        n_pts = int(deck.get("tip", "n_force_pts", 10000))
        self.record_period = max(self.n_steps // n_pts, 1)
        scene = make_scene(deck_tables(deck), x, agg.radii, r_part=self.r_part, rho=self.rho, fixed=agg.fixed,
                           necks=setup.necks,
                           neck_strength=setup.strengths,
                           substrate_tris=substrate_triangles(float(deck.get("substrate", "size"))),
                           tip_tris=tip_triangles(apex, self.r_part),
                           record_capacity=self.n_steps // self.record_period + 2,
                           tip_apex_z=apex[2], record_period=self.record_period)
        gap = deck.get("afm", "detach_gap")
        self.detach_gap = float(gap) if gap is not None else None
        self.t_reversal = float(deck.get("tip", "t_reversal"))
        # The critically damped filter's step response misses by (1 + x) e^-x, x = omega t: 5e-4 at x = 10.
        self.settle_time = 10.0 / float(deck.get("tip", "omega_trans"))
        return scene

    def check_every(self):
        return max(self.dump_period // 10, 1) if self.detach_gap is not None else 0

    def tip_gaps(self, sim) -> np.ndarray:
        """Surface gap of every primary to the tip body (negative: touching)."""
        # The closest point the engine uses (model.triangle_test).
        return tip_surface_gaps(sim.positions, sim.radii, sim.tip_triangles, sim.tip_offset,
                                sim.has(p.REF_TRIANGLE))

    def load_path_broken(self, sim) -> bool:
        """Whether nothing connects the tip to the substrate any more: in the graph of primaries joined where
        their surfaces are within detach_gap (of each other, of the tip, of the substrate), the tip and the
        substrate lie in different components. The tip then holds nothing, or carries off a piece that
        touches nothing else."""
        x, r = sim.positions, sim.radii
        n = len(x)
        gap = self.detach_gap
        pairs = pairs_within(x, 2.0 * float(r.max()) + gap)
        if len(pairs):
            d = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
            pairs = pairs[d - r[pairs[:, 0]] - r[pairs[:, 1]] < gap]
        tip, substrate = n, n + 1
        on_tip = np.nonzero(self.tip_gaps(sim) < gap)[0]
        on_substrate = np.nonzero(x[:, 2] - r < gap)[0]
        rows = np.concatenate((pairs[:, 0], on_tip, on_substrate))
        cols = np.concatenate((pairs[:, 1], np.full(len(on_tip), tip), np.full(len(on_substrate), substrate)))
        _, label = connected_labels(n + 2, np.stack((rows, cols), axis=1))
        return bool(label[tip] != label[substrate])

    def should_stop(self, sim):
        # Once the retracting tip has let go, or carries off a piece that touches nothing else, the rest of
        # t_tot records only the cantilever settling (and the weight of what hangs on the tip): stop after it
        # has settled.
        if self.detach_gap is None or sim.time <= self.t_reversal:
            return None
        if not self.load_path_broken(sim):
            self.detached_at = None
            return None
        if self.detached_at is None:
            self.detached_at = sim.time
        if sim.time - self.detached_at >= self.settle_time:
            return (f"detached: no chain of primaries within afm.detach_gap = {self.detach_gap:.3g} m of each other "
                    f"joins the tip to the substrate since t = {self.detached_at:.4e} s, cantilever settled")
        return None

    detached_at = None

    def meshes(self, sim):
        return {"substrate": mesh_of(sim.substrate_triangles),
                "tip": mesh_of(sim.tip_triangles, (0.0, 0.0, sim.tip_offset))}

    def observables(self, sim):
        force, raw = sim.tip_force()
        return {"tip_z": sim.tip_apex_height, "tip_force": force, "tip_force_raw": raw}

    def finish(self, sim):
        rec = sim.force_record()
        t, z, f_raw, f = rec[:, 0], rec[:, 1], rec[:, 2], rec[:, 3]
        features = extract_features(z, f, min_drop=self.deck.get("afm", "min_drop")) if len(z) > 3 else {"n_peaks": 0}
        zero_z = features.get("zero_z")
        disp = z - (zero_z if zero_z is not None else z.min() if len(z) else 0.0)
        lines = ["displacement_m,force_N,tip_z_m,time_s,force_raw_N"]
        lines += [f"{a:.9e},{b:.9e},{c:.9e},{d:.9e},{e:.9e}" for a, b, c, d, e in zip(disp, f, z, t, f_raw)]
        atomic_write_text(self.outdir / "force_displacement.csv", "\n".join(lines) + "\n")
        necks, (break_step, break_mode) = sim.necks, sim.neck_breaks()
        broken = np.nonzero(break_step >= 0)[0]
        events = [{"neck": [int(necks[k, 0]), int(necks[k, 1])], "time_s": float(break_step[k] * self.dt),
                   "mode": BREAK_MODES.get(int(break_mode[k]), "?")} for k in broken]
        events.sort(key=lambda e: e["time_s"])
        summary_features = {k: v for k, v in features.items() if k not in ("peaks",)}
        self.results = {"afm": summary_features, "peaks": features.get("peaks", []), "target_primary": self.target,
                        "cantilever_work_J": sim.cantilever_work,
                        "n_force_samples": int(len(z)), "necks_broken": events,
                        "necks": {**self.neck_report, "final": int(len(sim.alive_necks()))}}

    def sampled_observables(self, sim):
        # The force curve is sampled more often than frames: its new samples join the trajectory at each dump.
        rec = sim.force_record()
        new = rec[self.curve_n:]
        self.curve_n = len(rec)
        if not len(new):
            return None
        steps = np.round(new[:, 0] / self.dt).astype(np.int64)
        return steps, new[:, 0], {"tip_z_curve": new[:, 1], "tip_force_curve": new[:, 3],
                                  "tip_force_raw_curve": new[:, 2]}

    curve_n = 0

    def extra_state(self):
        return {"curve_n": self.curve_n, "detached_at": self.detached_at}

    def restore_extra_state(self, state):
        self.curve_n = int(state["curve_n"])
        self.detached_at = state.get("detached_at")


def run(deck, outdir, quiet=False, argv=None, resume=False):
    return AfmRun(deck, outdir, quiet, argv).run(resume=resume)
