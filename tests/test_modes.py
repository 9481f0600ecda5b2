"""Every mode end to end on tiny aggregates: the files a run writes, and the physics issues 4 and 5 ask for.

Each run is a few seconds once the engine is compiled (the first run of a session compiles it, ~45 s in
a fresh cache). Decks are written as TOML next to the aggregate and run in-process through run_deck,
the entry point the CLI uses.
"""

from __future__ import annotations

import csv
import json
import math

import h5py
import numpy as np
import pytest
import tomli_w

from sootdem_cli.analysis.morphology import clusters, fit_fractal_ensemble, radius_of_gyration
from sootdem_cli.deck.load import load_deck
from sootdem_cli.io.aggregates import read_aggregate
from sootdem_cli.modes import run_deck
from sootdem_cli.modes.common import load_aggregate

R = 14e-9
RHO = 1700.0
MASS = 4.0 / 3.0 * math.pi * R ** 3 * RHO
DT = 5e-14  # the published decks' step, safe for the neck springs
STATIC_RUN = {"dt": DT, "t_tot": 1e-11}  # [run] of the modes without time steps (dt is always required)

# summary.json keys every run writes (docs/outputs.md)
SUMMARY_KEYS = {"mode", "variant", "deck", "n_particles", "n_steps", "steps_done", "dt", "t_end", "status",
                "message", "wall_time_s", "particle_steps_per_s", "threads", "active_effects", "counters",
                "energies", "energy_balance_error", "results", "outputs", "sootdem_version", "rng_seed"}

README_POINT_ARRAYS = {"radius", "velocity", "angular_velocity", "id", "neck_count", "coordination", "fixed"}
README_NECK_ARRAYS = {"strain_energy", "energy_tensile", "energy_shear"}

COATING = {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 178571429.0}


def run_mode(folder, name: str, mode: str, tables: dict):
    """Write ``tables`` as the deck ``folder/name.toml``, run it into ``folder/name``; (summary, outdir)."""
    deck_path = folder / f"{name}.toml"
    deck_path.write_text(tomli_w.dumps({"mode": mode, **tables}))
    outdir = folder / name
    summary = run_deck(load_deck(deck_path), outdir, quiet=True)
    return summary, outdir


def check_outputs(outdir, summary: dict, n: int, *, frames_min: int = 2):
    """The run folder holds what docs/outputs.md promises, and its final state feeds another deck."""
    on_disk = json.loads((outdir / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(on_disk), SUMMARY_KEYS - set(on_disk)
    assert on_disk["n_particles"] == n and on_disk["status"] == summary["status"]
    for name in ("trajectory.h5", "frames.pvd", "state_final.h5", "final.vtk"):
        assert (outdir / name).is_file(), name
        assert name in on_disk["outputs"]
    assert (outdir / "frames" / "particles_00000.vtu").is_file()
    # The arrays the ParaView recipe of docs/outputs.md names, in every mode; neck arrays wherever there are necks.
    import meshio

    last = meshio.read(sorted((outdir / "frames").glob("particles_*.vtu"))[-1])
    assert README_POINT_ARRAYS <= set(last.point_data), README_POINT_ARRAYS - set(last.point_data)
    if "line" in last.cells_dict:
        assert README_NECK_ARRAYS <= set(last.cell_data), README_NECK_ARRAYS - set(last.cell_data)
    assert "units" in on_disk and on_disk["units"].get("t_end") == "s"
    with h5py.File(outdir / "trajectory.h5", "r") as h5:
        frames, n_held, _ = h5["particles/primaries/position/value"].shape
    assert n_held == n and frames >= frames_min
    final = read_aggregate(outdir / "state_final.h5")
    assert final.n == n and np.all(np.isfinite(final.positions))
    # Any other mode's deck loads the state as its [aggregate] (restructure needs nothing else).
    deck_path = outdir.parent / f"{outdir.name}_reload.toml"
    deck_path.write_text(tomli_w.dumps({"mode": "restructure", "run": STATIC_RUN,
                                        "aggregate": {"path": str(outdir / "state_final.h5")}}))
    again = load_aggregate(load_deck(deck_path))
    np.testing.assert_array_equal(again.positions, final.positions)
    return final


def neck_rows(outdir) -> list[dict]:
    with open(outdir / "neck_energies.csv", newline="") as fh:
        return [{k: (int(v) if k in "ij" else float(v)) for k, v in row.items()} for row in csv.DictReader(fh)]


def hamaker_pull_off(A: float, h0: float, r: float = R) -> float:
    """Sphere-half-space Hamaker force at the saturation gap: (2A/3) r^3 / (h0^2 (h0 + 2r)^2)."""
    return (2.0 * A / 3.0) * r ** 3 / (h0 ** 2 * (h0 + 2.0 * r) ** 2)


# ------------------------------------------------------------------------------------------------ generate

def test_generate_dem_coagulates_into_one_cluster(tmp_path):
    """Four primaries flying at 1 m/s in a closed 100 nm box stick on contact (van der Waals) until one
    cluster is left; the run stops there, and the neck mode then bonds that cluster with N - 1 necks."""
    summary, out = run_mode(tmp_path, "gen", "generate", {
        "run": {"dt": 3e-13, "t_tot": 5e-7, "n_dumps": 50, "r_verlet": 42e-9, "rng_seed": 0},
        "generate": {"n_part": 4, "box_size": 1e-7, "v0_part": 1.0}, "contact": {}, "vdw": {}})
    assert summary["status"] == "completed"
    assert summary["stop_reason"] == "all primaries form one aggregate"
    assert summary["steps_done"] < summary["n_steps"]
    assert summary["results"]["n_clusters"] == 1 and summary["results"]["largest_cluster"] == 4
    final = check_outputs(out, summary, 4)
    _, sizes = clusters(final.positions, final.radii, 1e-9)
    assert list(sizes) == [4]
    assert np.all(np.abs(final.positions) < 0.5e-7), "inside the box"

    necked, _ = run_mode(tmp_path, "gen_necks", "neck", {
        "run": STATIC_RUN, "aggregate": {"path": str(out / "state_final.h5")}, "neck": {}})
    assert necked["results"]["neck_count"] == 3


def test_generate_tunable_hits_df_and_k0(tmp_path):
    """method = "tunable": N = k0 (Rg/a)^Df on every aggregate; Df measured from the written state."""
    dfs, sizes, rgs = [], [], []
    for n in (20, 40):
        for seed in range(4):
            summary, out = run_mode(tmp_path, f"tun_{n}_{seed}", "generate", {
                "run": {**STATIC_RUN, "rng_seed": seed},
                "generate": {"method": "tunable", "n_part": n, "df": 1.78, "k0": 1.3}})
            final = read_aggregate(out / "state_final.h5")
            rg = radius_of_gyration(final.positions)
            dfs.append(math.log(n / 1.3) / math.log(rg / R))
            sizes.append(n)
            rgs.append(rg)
            _, parts = clusters(final.positions, final.radii, 1e-3 * R)
            assert len(parts) == 1, "the aggregate is connected"
    check_outputs(out, summary, 40, frames_min=1)
    assert abs(np.mean(dfs) - 1.78) < 0.05
    df, k0 = fit_fractal_ensemble(sizes, rgs, R)
    assert df == pytest.approx(1.78, abs=0.05) and k0 == pytest.approx(1.3, rel=0.05)


# ---------------------------------------------------------------------------------------------------- neck

def _cube_plus(aggregates):
    """A 3x3x3 cube (54 contacts, 27 primaries), a touching pair and a lone primary: 30 primaries, 3 parts."""
    cube = aggregates.cube(3)
    pair = np.array([[10 * R, 0.0, 0.0], [12 * R, 0.0, 0.0]])
    lone = np.array([[0.0, 10 * R, 0.0]])
    return np.vstack([cube, pair, lone])


@pytest.mark.parametrize("cycles, expected", [("prevent", 30 - 3), ("allow", 55)])
def test_neck_cycle_prevention_gives_spanning_forest(tmp_path, aggregates, cycles, expected):
    path = aggregates.write("cube_plus", _cube_plus(aggregates))
    summary, out = run_mode(tmp_path, f"necks_{cycles}", "neck", {
        "run": STATIC_RUN, "aggregate": {"path": path}, "neck": {"cycles": cycles}})
    report = summary["results"]["necks"]
    assert report["candidates"] == 55 and report["components"] == 3
    assert summary["results"]["neck_count"] == expected == report["necks"]
    assert report["cycles_prevented"] == 55 - expected
    final = check_outputs(out, summary, 30, frames_min=1)
    assert len(final.necks) == expected
    if cycles == "prevent":
        # A forest: every part stays connected through necks alone, with no loop.
        n_parts = _components(30, final.necks)
        assert n_parts == 3


def _components(n, necks) -> int:
    parent = list(range(n))

    def find(a):
        while parent[a] != a:
            a = parent[a]
        return a

    for i, j in necks:
        parent[find(int(i))] = find(int(j))
    return len({find(a) for a in range(n)})


def _neck_run(tmp_path, name, path, neck, seed):
    summary, out = run_mode(tmp_path, name, "neck", {"run": {**STATIC_RUN, "rng_seed": seed},
                                                     "aggregate": {"path": path}, "neck": neck})
    return summary, read_aggregate(out / "state_final.h5"), out


@pytest.mark.parametrize("frac, kept", [(0.5, 13), (0.29, 7), (0.0, 0), (1.0, 26)])
def test_neck_frac_necks_count_exact_and_seeded(tmp_path, aggregates, frac, kept):
    """floor(26 frac) of the cube's 26 necks survive; the same seed keeps the same ones."""
    path = aggregates.write("cube", aggregates.cube(3))
    neck = {"frac_necks": frac}
    s1, a1, _ = _neck_run(tmp_path, "f1", path, neck, seed=7)
    s2, a2, _ = _neck_run(tmp_path, "f2", path, neck, seed=7)
    s3, a3, _ = _neck_run(tmp_path, "f3", path, neck, seed=8)
    assert s1["results"]["necks"]["necks_initial"] == 26
    assert len(a1.necks) == len(a2.necks) == len(a3.necks) == kept
    np.testing.assert_array_equal(a1.necks, a2.necks)
    if 0 < kept < 26:
        assert not np.array_equal(a1.necks, a3.necks)


def test_neck_break_n_necks_from_file_with_strengths(tmp_path, aggregates):
    """break_n_necks removes exactly n necks of a neck file, seeded; strengths = "file" keeps each surviving
    neck's own strength; strengths = "radius" gives C w^2 with w ~ N(mean, std) > 0."""
    path = aggregates.write("cube", aggregates.cube(3))
    radius = {"strengths": "radius", "mean_neck_radius": 5e-9, "std_neck_radius": 1e-9,
              "neck_strength_constant": 1.0}
    s0, a0, out0 = _neck_run(tmp_path, "all", path, {"cycles": "allow", **radius}, seed=1)
    assert len(a0.necks) == 54 and a0.neck_strengths is not None and np.all(a0.neck_strengths > 0)
    assert a0.neck_strengths.mean() == pytest.approx(1.0 * (5e-9 ** 2 + 1e-9 ** 2), rel=0.25)
    strength_of = {tuple(p): s for p, s in zip(a0.necks.tolist(), a0.neck_strengths)}
    from_file = {"necks_path": str(out0 / "necks_final.vtk"), "break_n_necks": 10, "strengths": "file"}
    s1, a1, _ = _neck_run(tmp_path, "b1", path, from_file, seed=3)
    s2, a2, _ = _neck_run(tmp_path, "b2", path, from_file, seed=3)
    s3, a3, _ = _neck_run(tmp_path, "b3", path, from_file, seed=4)
    assert len(a1.necks) == len(a3.necks) == 44
    np.testing.assert_array_equal(a1.necks, a2.necks)
    assert not np.array_equal(a1.necks, a3.necks)
    for agg in (a1, a3):
        expected = [strength_of[tuple(p)] for p in agg.necks.tolist()]
        np.testing.assert_allclose(agg.neck_strengths, expected, rtol=1e-12)


def test_neck_remove_gaps_closes_neck_gaps(tmp_path, aggregates):
    x = aggregates.chain(5)
    x[:, 0] *= (2 * R + 0.5e-9) / (2 * R)  # 0.5 nm gaps, below d_crit = 1 nm
    path = aggregates.write("gappy", x)
    summary, agg, _ = _neck_run(tmp_path, "closed", path, {"remove_gaps": True}, seed=0)
    assert len(agg.necks) == 4
    gaps = np.linalg.norm(np.diff(agg.positions, axis=0), axis=1) - 2 * R
    assert np.max(np.abs(gaps)) < 1e-6 * R
    assert summary["results"]["gaps"]["max_neck_gap"] < 1e-6 * R


# ------------------------------------------------------------------------------------------------- deposit

@pytest.mark.physics
def test_deposit_ends_at_rest_touching_the_substrate(tmp_path, aggregates):
    """A necked 2x2x2 cube dropped flat at 1 m/s lands on its four bottom primaries and comes to rest.

    At rest each bottom primary presses into the substrate until the contact spring balances the substrate's
    Hamaker pull, saturated at h0: overlap = F(A, h0) / k_n = 0.218 nN / 1e4 N/m = 21.8 fm (the far primaries
    add 0.03 %)."""
    path = aggregates.write("cube2", aggregates.cube(2))
    summary, out = run_mode(tmp_path, "dep", "deposit", {
        "run": {"dt": DT, "t_tot": 2e-8, "n_dumps": 40}, "aggregate": {"path": path},
        "contact": {}, "neck": {}, "vdw": {}, "substrate": {}, "deposit": {"vz0": 1.0, "ke_stop": 1e-30}})
    assert summary["stop_reason"].startswith("kinetic energy")
    assert summary["steps_done"] < summary["n_steps"]
    final = check_outputs(out, summary, 8)
    res = summary["results"]
    assert res["primaries_touching_substrate"] == 4 and res["necks"]["final"] == 7
    assert np.max(np.linalg.norm(final.velocities, axis=1)) < 1e-4  # m/s, from 1 m/s
    gap = final.positions[:, 2] - final.radii
    bottom = np.sort(gap)[:4]
    overlap = hamaker_pull_off(1e-19, 1e-9) / 1e4
    np.testing.assert_allclose(-bottom, overlap, rtol=0.01)
    assert np.all(np.sort(gap)[4:] > R)


# -------------------------------------------------------------------------------------------------- deform

@pytest.mark.physics
def test_deform_straight_chain_spreads_tensile_energy_evenly(tmp_path, aggregates):
    """Pulling the ends of a straight bonded chain apart with F = 2 nN loads every neck with the same
    tension F: each stores F^2 / (2 k_n) = 2e-23 J, and no neck is sheared."""
    path = aggregates.write("chain6", aggregates.chain(6))
    summary, out = run_mode(tmp_path, "straight", "deform", {
        "run": {"dt": DT, "t_tot": 2e-9, "n_dumps": 20}, "aggregate": {"path": path}, "neck": {},
        "deform": {"applied_force_magnitude": 2e-9}})
    check_outputs(out, summary, 6)
    res = summary["results"]
    assert res["pulled_primaries"] == [0, 5]
    rows = neck_rows(out)
    tensile = np.array([r["load_tensile_J"] for r in rows])
    shear = np.array([r["load_shear_J"] for r in rows])
    assert len(rows) == 5
    np.testing.assert_allclose(tensile, (2e-9) ** 2 / (2 * 1e5), rtol=1e-3)
    assert np.ptp(tensile) < 1e-3 * tensile.mean()
    assert np.all(np.abs(shear) < 1e-6 * tensile.mean())
    assert res["tensile_top2_share"] == pytest.approx(2 / 5, abs=1e-3)


@pytest.mark.physics
def test_deform_bent_chain_concentrates_shear_at_the_bend(tmp_path, aggregates):
    """An L of two 3-neck arms pulled apart at its ends: the force acts along the diagonal, so the bending
    moment on a neck grows with its distance from that line, which is largest at the corner. The rolling
    energy (~ M^2) of the necks goes 1 : 9 : 25 from each end to the corner, and the two corner necks hold
    most of the shear."""
    path = aggregates.write("ell", aggregates.bent_chain(3))
    summary, out = run_mode(tmp_path, "bent", "deform", {
        "run": {"dt": DT, "t_tot": 4e-9, "n_dumps": 20}, "aggregate": {"path": path}, "neck": {},
        "deform": {"applied_force_magnitude": 2e-9}})
    res = summary["results"]
    assert res["pulled_primaries"] == [0, 6]
    rows = {(r["i"], r["j"]): r for r in neck_rows(out)}
    corner = 3
    assert corner in res["largest_shear"]["neck"]
    for arm in ([(0, 1), (1, 2), (2, 3)], [(5, 6), (4, 5), (3, 4)]):  # from the end to the corner
        shear = np.array([rows[k]["load_shear_J"] for k in arm])
        rolling = np.array([rows[k]["energy_rolling_J"] for k in arm])
        assert np.all(np.diff(shear) > 0)
        np.testing.assert_allclose(rolling / rolling[0], [1, 9, 25], rtol=0.05)
    corner_shear = [rows[(2, 3)]["load_shear_J"], rows[(3, 4)]["load_shear_J"]]
    assert corner_shear[0] == pytest.approx(corner_shear[1], rel=0.02)
    assert res["shear_top2_share"] > 0.6
    assert res["load_shear_total_J"] > 5 * res["load_tensile_total_J"]


@pytest.mark.physics
def test_deform_load_energy_of_a_prestressed_oscillating_neck_is_the_loads_alone(tmp_path, aggregates):
    """A neck inserted across a 0.3 nm gap is prestressed (30 uN) and rings, lightly damped (zeta = 0.04). A
    2 nN pull switched on while it rings is a step load on a linear oscillator: by superposition the neck's
    extension is the unloaded ringing plus the step response Delta(t) of the load alone, and the load's own
    energy is 1/2 k Delta(t)^2, settling to F^2 / (2 k). The twin gives exactly that, although at the end the
    prestress still holds ~600x, and its cross term with the load ~50x, the load's energy (the signed energy
    difference the old report used would be all cross term)."""
    gap, force, k_n = 0.3e-9, 2e-9, 1e5
    mu = MASS / 2.0
    zeta = 0.04
    gamma = 2.0 * zeta * math.sqrt(k_n * mu)
    x = np.array([[-R - gap / 2, 0.0, 0.0], [R + gap / 2, 0.0, 0.0]])
    path = aggregates.write("dimer_gap", x)
    relax, t_tot = 5e-12, 5e-11
    summary, out = run_mode(tmp_path, "prestressed", "deform", {
        "run": {"dt": DT / 5, "t_tot": t_tot, "n_dumps": 10}, "aggregate": {"path": path},
        "neck": {"k_n_bond": k_n, "gamma_n_bond": gamma},
        "deform": {"applied_force_magnitude": force, "relax_time": relax}})
    res = summary["results"]
    assert res["pulled_primaries"] == [0, 1] and res["load_time_s"] == pytest.approx(t_tot - relax)
    (row,) = neck_rows(out)
    omega = math.sqrt(k_n / mu)
    omega_d = omega * math.sqrt(1 - zeta ** 2)
    t = t_tot - relax
    delta = force / k_n * (1 - math.exp(-zeta * omega * t) * (math.cos(omega_d * t)
                                                              + zeta / math.sqrt(1 - zeta ** 2) * math.sin(omega_d * t)))
    static = force ** 2 / (2 * k_n)
    assert row["load_tensile_J"] == pytest.approx(0.5 * k_n * delta ** 2, rel=2e-3)
    assert row["load_tensile_J"] == pytest.approx(static, rel=0.02)
    assert row["load_shear_J"] < 1e-9 * static
    # The prestress is still there and still moving: the twin's neck energy and motion dwarf the load's.
    ringing = res["twin_neck_elastic_J"] + res["twin_kinetic_J"]
    assert ringing > 100 * static and res["twin_kinetic_J"] > 0
    signed_difference = (row["energy_tensile_J"] + row["energy_compressive_J"]
                         - row["twin_tensile_J"] - row["twin_compressive_J"])
    assert abs(signed_difference - static) > 5 * static


# ----------------------------------------------------------------------------------------------------- afm

@pytest.mark.physics
@pytest.mark.parametrize("a_substrate", [1e-19, 1e-17], ids=["substrate_lets_go", "tip_lets_go"])
def test_afm_single_primary_pull_off(tmp_path, aggregates, a_substrate):
    """One primary resting on the substrate, indented and pulled off by the tip: one adhesion peak, at the
    pull-off force the model predicts.

    Prediction. Tip and substrate each hold the primary with the sphere-half-space Hamaker force
    F(A) = (2A/3) r^3 / (h0^2 (h0 + 2r)^2), constant while the gap is below the saturation distance h0. For
    the tip this is the engine's model, not an approximation of it: it takes the single closest point of
    the whole tip body, here the apex where its three facets meet, right above the primary, and applies
    the half-space formula there, so the sharp pyramid pulls as hard as a plane would. On retraction the
    weaker adhesion gives way first. With the reference constants (A_tip = 1e-18 J, A_substrate = 1e-19 J)
    that is the substrate: the peak is F(A_substrate) = 0.218 nN, not the tip's 2.18 nN, plus m a_tip, the
    force the tip spends accelerating the primary it now carries (1.3 % here: the tanh reversal
    accelerates at v_afm s / cosh^2(s (t - t_reversal))). (On approach the tip's pull already exceeds the
    substrate's at a gap of about 3 nm, so the primary jumps up to the tip and is pressed back down.) With
    A_substrate = 1e-17 J the tip gives way instead and the peak is F(A_tip) itself.

    Deck. t_reversal is chosen so the tip overshoots the resting primary's top by only 0.01 nm: the
    compressive load stays below 1e-7 N. (A reference indentation would load the stiff contacts to ~2 uN,
    and the default smallest peak, 1e-3 of the retraction's force range, would then hide both adhesions.)

    Tolerance 1 %. The cantilever filter is a critically damped low-pass; its step response misses the
    input by (1 + w t) exp(-w t). The saturated pull lasts as long as the opening gap stays below h0, about
    3 ns here. With the reference omega_trans = 4.4e8 rad/s the filter is still 55 % short after 3 ns (the
    filtered peak would be about half the pull-off force), so the deck raises omega_trans to 5e10 rad/s:
    the filter settles onto the plateau within 0.3 ns, and the peak it reports differs from the plateau only
    by the plateau's drift over that time (< 0.1 %). Samples every 10 ps on that plateau add < 0.01 %.
    """
    a_tip, h0, v_afm, sharpness = 1e-18, 1e-9, 1.5, 1e8
    overshoot = 1e-11
    # The apex starts 0.5 r above the primary; the tanh motion descends (v/s) ln cosh(s t) by t_reversal.
    t_rev = math.acosh(math.exp(sharpness * (0.5 * R + overshoot) / v_afm)) / sharpness
    path = aggregates.write("one", np.array([[0.0, 0.0, R]]))
    summary, out = run_mode(tmp_path, "afm", "afm", {
        "run": {"dt": 1e-13, "t_tot": 2e-8, "n_dumps": 10}, "aggregate": {"path": path},
        "substrate": {"A": a_substrate, "h0": h0},
        "tip": {"A": a_tip, "h0": h0, "v_afm": v_afm, "t_reversal": t_rev, "reversal_sharpness": sharpness,
                "omega_trans": 5e10, "n_force_pts": 2000},
        "afm": {"target": 0}})
    final = check_outputs(out, summary, 1)
    afm, peaks = summary["results"]["afm"], summary["results"]["peaks"]
    assert afm["n_peaks"] == 1
    curve = np.loadtxt(out / "force_displacement.csv", delimiter=",", skiprows=1)
    assert curve.shape == (summary["results"]["n_force_samples"], 5)
    t_peak = curve[peaks[0]["index"], 3]
    f_tip, f_sub = hamaker_pull_off(a_tip, h0), hamaker_pull_off(a_substrate, h0)
    if f_sub < f_tip:
        accel = v_afm * sharpness / math.cosh(sharpness * (t_peak - t_rev)) ** 2
        predicted = f_sub + MASS * accel
        assert final.positions[0, 2] - R > 5 * h0, "the primary left with the tip"
    else:
        predicted = f_tip
        assert abs(final.positions[0, 2] - R) < 0.01 * h0, "the primary stayed on the substrate"
    assert afm["F_max"] == pytest.approx(predicted, rel=0.01)
    assert peaks[0]["force"] == pytest.approx(-afm["F_max"])


def test_afm_target_draw_skips_placements_where_the_tip_cuts_a_primary():
    """Both primaries are unhindered (nothing straight above either), but the pyramid placed over the low one
    passes through the high one's sphere, which the first step would refuse as an overlap; every draw lands
    on the high one. With the neighbour moved out of the pyramid's reach both are drawn."""
    from sootdem_cli.engine.kernels.facets import closest_point_body
    from sootdem_cli.modes.afm import draw_tip_target
    from sootdem_cli.scene.geometry import tip_triangles, unhindered

    r = 14e-9
    radii = np.full(2, r)
    x = np.array([[0.0, 0.0, 0.0], [2.2 * r, 0.0, 4.5 * r]])
    assert unhindered(x, radii).all()
    tris = tip_triangles(x[0] + [0.0, 0.0, 1.5 * r], r)
    assert closest_point_body(*x[1], tris, 0.0, 0.0, 0.0, False)[3] < r
    assert {draw_tip_target(x, radii, r, np.random.default_rng(seed)) for seed in range(20)} == {1}
    far = np.array([[0.0, 0.0, 0.0], [30.0 * r, 0.0, 1.5 * r]])
    assert {draw_tip_target(far, radii, r, np.random.default_rng(seed)) for seed in range(20)} == {0, 1}
    assert draw_tip_target(x[:1], radii[:1], r, np.random.default_rng(0)) == 0


# -------------------------------------------------------------------------------------------- restructure

@pytest.mark.physics
@pytest.mark.parametrize("frac", [0.0, 1.0], ids=["all_necks_broken", "all_necks_kept"])
def test_restructure_compacts_only_without_necks(tmp_path, aggregates, frac):
    """The capillary coating folds a floppy 16-primary chain whose necks are all broken (coordination rises,
    Rg falls: by 25 % and from 1.9 to 3.1 in 12 ns; seeds 1-3 give 10-20 % and +0.6-1.6), and cannot deform
    one whose necks are all kept (a spanning tree of stiff bonds; gaps removed first so no neck starts
    stretched)."""
    path = aggregates.write("chain16", aggregates.random_chain(16, seed=0))
    summary, out = run_mode(tmp_path, f"res_{frac}", "restructure", {
        "run": {"dt": DT, "t_tot": 1.2e-8, "n_dumps": 12, "r_verlet": 70e-9},
        "aggregate": {"path": path}, "contact": {}, "vdw": {}, "coating": COATING,
        "neck": {"frac_necks": frac, "remove_gaps": True}})
    check_outputs(out, summary, 16)
    res = summary["results"]
    start, end = res["morphology_initial"], res["morphology_final"]
    assert res["necks"]["necks_initial"] == 15 and end["neck_count"] == int(15 * frac)
    rg0, rg1 = start["radius_of_gyration"], end["radius_of_gyration"]
    if frac == 0.0:
        assert rg1 < 0.95 * rg0
        assert end["coordination_number"] > start["coordination_number"] + 0.5
    else:
        assert abs(rg1 - rg0) < 1e-5 * rg0
        assert end["coordination_number"] == start["coordination_number"]
        assert end["convexity_3d"] == pytest.approx(start["convexity_3d"], abs=1e-4)
    with h5py.File(out / "trajectory.h5", "r") as h5:
        assert "convexity_3d" in h5["observables"]


@pytest.mark.parametrize("gap", [None, 3e-9])
def test_vtu_h5md_and_summary_count_coordination_at_the_decks_gap(tmp_path, aggregates, gap):
    """ParaView's `coordination` field, the H5MD coordination number and summary.json's use one gap: the deck's
    restructure.coordination_gap (default r/10). A row of three primaries 2 nm apart has coordination 0 at
    1.4 nm and 4/3 at 3 nm."""
    import meshio

    x = aggregates.chain(3) * (2 * R + 2e-9) / (2 * R)
    path = aggregates.write("row", x)
    tables = {"run": {"dt": DT, "t_tot": 20 * DT, "n_dumps": 2}, "aggregate": {"path": path}, "contact": {}}
    if gap is not None:
        tables["restructure"] = {"coordination_gap": gap}
    summary, outdir = run_mode(tmp_path, "row", "restructure", tables)
    want = 4.0 / 3.0 if gap else 0.0
    assert summary["results"]["morphology_final"]["coordination_number"] == pytest.approx(want)
    with h5py.File(outdir / "trajectory.h5", "r") as h5:
        assert np.allclose(h5["observables/coordination_number/value"][()], want)
    for frame in sorted((outdir / "frames").glob("particles_*.vtu")):
        assert meshio.read(frame).point_data["coordination"].mean() == pytest.approx(want)


def test_cadence_stops_at_every_due_event_once():
    """The driver's one trigger mechanism: the engine is stopped at the first step any event is due, and there
    every event due at that step is reported (periodic ones at multiples, one-time ones at their step)."""
    from sootdem_cli.modes.driver import Cadence

    cadence = Cadence()
    cadence.every("dump", 10)
    cadence.every("check", 4)
    cadence.every("checkpoint", 0)  # off
    cadence.at("apply load", 6)
    stops, step = [], 0
    while step < 20:
        step = cadence.next_stop(step, 20)
        stops.append((step, sorted(cadence.due(step))))
    assert stops == [(4, ["check"]), (6, ["apply load"]), (8, ["check"]), (10, ["dump"]), (12, ["check"]),
                     (16, ["check"]), (20, ["check", "dump"])]


def test_farthest_pair_in_blocks_is_the_brute_force_pair(monkeypatch):
    from scipy.spatial import ConvexHull

    from sootdem_cli.modes import deform

    x = np.random.default_rng(7).normal(size=(400, 3))
    v = ConvexHull(x).vertices
    d2 = ((x[v][:, None, :] - x[v][None, :, :]) ** 2).sum(-1)
    a, b = np.unravel_index(np.argmax(d2), d2.shape)
    expected = tuple(sorted((int(v[a]), int(v[b]))))
    assert deform.farthest_pair(x) == expected
    monkeypatch.setattr(deform, "_PAIR_BLOCK", 1)  # one row per block
    assert deform.farthest_pair(x) == expected
