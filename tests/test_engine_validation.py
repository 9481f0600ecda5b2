"""The reference's own validation cases (model.md §14) and analytic limits, run on the engine directly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.vdw import hamaker_energy, hamaker_force
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.scene.build import make_scene

R = 14e-9
RHO = 1700.0
M = 4.0 / 3.0 * math.pi * R ** 3 * RHO
UNDAMPED = {"gamma_n": 0.0, "gamma_t": 0.0, "gamma_r": 0.0, "gamma_o": 0.0}


def collision(dt, contact, v0, w0=None, dashpot="lagged", t=1e-11):
    """Validation 01-04: particle 0 at the origin hits particle 1 at rest, 2.00001 r away along y."""
    x = np.array([[0.0, 0.0, 0.0], [0.0, 2.00001 * R, 0.0]])
    v = np.array([v0, [0.0, 0.0, 0.0]], float)
    w = np.zeros((2, 3))
    if w0 is not None:
        w[0] = w0
    sim = Simulation(make_scene({"run": {"dt": dt, "dashpot": dashpot}, "contact": contact}, x, v=v, w=w))
    before = (sim.energies(), sim.momentum(), sim.angular_momentum())
    sim.run(int(round(t / dt)))
    return sim, before


def test_head_on_undamped_bounce_conserves_kinetic_energy():
    # Leapfrog/Verlet errs where the force switches on inside a step; the error falls with dt and is
    # below 1e-6 at omega dt = 1e-3 (at the reference's dt = 1e-13 s, omega dt = 0.1, it is ~3e-5).
    errors = []
    for dt in (1e-13, 1e-15):
        sim, (e0, _, _) = collision(dt, UNDAMPED, [0.0, 1.0, 0.0])
        errors.append(abs(sim.energies()["kinetic"] / e0["kinetic"] - 1.0))
    assert errors[1] < 1e-6
    assert errors[0] < 1e-4
    # the particles exchanged velocities
    assert sim.state.particles.v[1, 1] == pytest.approx(1.0, rel=1e-6)
    assert abs(sim.state.particles.v[0, 1]) < 1e-6


def analytic_restitution(k, gamma, m_eff):
    zeta = gamma / (2.0 * math.sqrt(k * m_eff))
    return math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2))


def test_damped_restitution_matches_analytic():
    e_an = analytic_restitution(1e4, 5e-9, M / 2)
    assert e_an == pytest.approx(0.44, abs=0.005)
    # second-order dashpots at the reference's dt
    sim, _ = collision(1e-13, {}, [0.0, 1.0, 0.0], dashpot="predicted")
    e = sim.state.particles.v[1, 1] - sim.state.particles.v[0, 1]
    assert e == pytest.approx(e_an, rel=0.01)
    # the reference's lagged dashpots converge at first order
    errs = []
    for dt in (1e-13, 1e-14):
        sim, _ = collision(dt, {}, [0.0, 1.0, 0.0])
        errs.append(abs((sim.state.particles.v[1, 1] - sim.state.particles.v[0, 1]) / e_an - 1.0))
    assert errs[1] < 0.01
    assert errs[1] < errs[0] / 5


@pytest.mark.parametrize("v0, w0", [([1 / math.sqrt(2), 1 / math.sqrt(2), 0.0], None),
                                    ([0.0, 1.0, 0.0], [0.0, 0.0, 1e8])])
def test_oblique_impact_and_spin_transfer_conserve_momenta(v0, w0):
    sim, (_, p0, l0) = collision(1e-13, {}, v0, w0)
    p_scale = M * 1.0
    l_scale = M * 1.0 * 2 * R + 0.4 * M * R ** 2 * (1e8 if w0 else 0.0)
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-10 * p_scale
    assert np.linalg.norm(sim.angular_momentum() - l0) <= 1e-10 * l_scale
    assert np.abs(sim.state.particles.w).max() > 1e6  # friction turned sliding into rotation
    if w0 is None:
        assert sim.energies()["kinetic_rotational"] > 0


def test_hamaker_approach_converts_potential_into_kinetic_energy():
    """Validation 05: particle 0 free, particle 1 fixed 2.5 r away; KE = -dU until the gap reaches h0."""
    A, h0, rc = 1e-20, 1e-9, 1e-6
    x = np.array([[0.0, 0.0, 0.0], [0.0, 2.5 * R, 0.0]])
    sim = Simulation(make_scene({"run": {"dt": 1e-13}, "contact": {}, "vdw": {"A": A, "h0": h0, "cutoff": rc}}, x,
                                fixed=[0, 1]))
    u0 = hamaker_energy(2.5 * R, R, R, A, h0, rc)
    worst = 0.0
    samples = 0
    while True:
        sim.run(2000)
        d = np.linalg.norm(sim.state.particles.x[1] - sim.state.particles.x[0])
        if d - 2 * R <= h0:
            break
        ke = sim.energies()["kinetic"]
        worst = max(worst, abs(ke / (u0 - hamaker_energy(d, R, R, A, h0, rc)) - 1.0))
        samples += 1
    assert samples > 10
    assert worst < 1e-3


def test_hamaker_force_values_and_derivative():
    A, h0 = 1e-19, 1e-9
    assert hamaker_force(2 * R + h0, R, R, A, h0) == pytest.approx(1.0136e-10, rel=1e-4)
    assert hamaker_force(2 * R + 2e-9, R, R, A, h0) == pytest.approx(2.21e-11, rel=2e-3)
    assert hamaker_force(2 * R + 14e-9, R, R, A, h0) == pytest.approx(1.13e-13, rel=1e-2)
    assert hamaker_energy(2 * R + h0, R, R, A, h0, 1e3) == pytest.approx(-7.75e-20, rel=2e-3)
    # F = -dU/dd for unequal radii too
    for r1, r2, d in ((R, R, 30e-9), (10e-9, 20e-9, 33e-9), (5e-9, 30e-9, 60e-9)):
        eps = 1e-13
        du = (hamaker_energy(d + eps, r1, r2, A, h0, 1e-3) - hamaker_energy(d - eps, r1, r2, A, h0, 1e-3)) / (2 * eps)
        assert hamaker_force(d, r1, r2, A, h0) == pytest.approx(du, rel=1e-5)
    # saturation: any gap below h0 feels the force at h0
    assert hamaker_force(2 * R - 1e-10, R, R, A, h0) == hamaker_force(2 * R + h0, R, R, A, h0)


def trimer(k_bond, gamma_n_bond, dt, t, dashpot="lagged"):
    """Validation 06-09: an L-shaped bonded trimer with v = (1,0,0), 0, (0,1,0)."""
    x = np.array([[0.0, 0.0, 0.0], [0.0, 2 * R, 0.0], [2 * R, 2 * R, 0.0]])
    v = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    neck = {f"k_{m}_bond": k_bond for m in "ntro"}
    neck.update(gamma_n_bond=gamma_n_bond, gamma_t_bond=0.2 * gamma_n_bond, gamma_r_bond=0.05 * gamma_n_bond,
                gamma_o_bond=0.05 * gamma_n_bond)
    sim = Simulation(make_scene({"run": {"dt": dt, "dashpot": dashpot}, "contact": {}, "neck": neck}, x, v=v,
                                necks=np.array([[0, 1], [1, 2]])))
    start = (sim.energies(), sim.momentum(), sim.angular_momentum())
    sim.run(int(round(t / dt)))
    return sim, start


def test_undamped_trimer_conserves_energy_and_momenta():
    sim, (e0, p0, l0) = trimer(0.01, 0.0, 1e-14, 2e-8)
    e1 = sim.energies()
    assert e1["neck_elastic"] > 0.01 * e0["kinetic"]  # the bonds really stretched
    assert abs(e1["energy_total" if "energy_total" in e1 else "total"] / e0["total"] - 1.0) < 1e-5
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * np.linalg.norm(p0)
    assert np.linalg.norm(sim.angular_momentum() - l0) <= 1e-10 * M * 1.0 * 2 * R


def rigid_body_kinetic_energy(sim):
    """Kinetic energy of the trimer moving as a rigid body with its current momentum and angular momentum."""
    s = sim.state.particles
    m_tot = s.mass.sum()
    com = (s.mass[:, None] * s.x).sum(0) / m_tot
    p_tot = sim.momentum()
    rel = s.x - com
    l_cm = (s.inertia[:, None] * s.w + np.cross(rel, s.mass[:, None] * (s.v - p_tot / m_tot))).sum(0)
    inertia = sum(s.mass[i] * (np.dot(rel[i], rel[i]) * np.eye(3) - np.outer(rel[i], rel[i])) + s.inertia[i] * np.eye(3)
                  for i in range(sim.n))
    omega = np.linalg.solve(inertia, l_cm)
    return p_tot @ p_tot / (2 * m_tot) + 0.5 * omega @ l_cm


@pytest.mark.parametrize("k_bond, gamma", [(0.01, 2e-10), (1e3, 1.25e-8)])
def test_damped_trimer_relaxes_to_rigid_body(k_bond, gamma):
    sim, (e0, p0, l0) = trimer(k_bond, gamma, 1e-14, 1e-7 if k_bond < 1 else 2e-9)
    ke = sim.energies()["kinetic"]
    assert ke == pytest.approx(rigid_body_kinetic_energy(sim), rel=1e-2)
    assert ke < e0["kinetic"]
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * np.linalg.norm(p0)
    assert np.linalg.norm(sim.angular_momentum() - l0) <= 1e-9 * M * 1.0 * 2 * R


def test_bonded_cube_keeps_its_shape_and_moves_its_centre_exactly():
    """libgran alt_sintered_test: 3x3x3 touching cube, fully necked (spanning tree), two layers moving."""
    from sootdem_cli.scene.necks import insert_necks

    g = np.array([(i, j, k) for i in range(3) for j in range(3) for k in range(3)], float) * 2 * R
    v = np.zeros_like(g)
    v[g[:, 1] == 0] = [0.0, 0.0, 5.0]
    v[np.isclose(g[:, 1], 4 * R)] = [0.0, 5.0, 0.0]
    k = 1e3
    gn = 2 * math.sqrt(2 * M * k)
    neck = {f"k_{m}_bond": k for m in "ntro"}
    neck.update(gamma_n_bond=gn, gamma_t_bond=0.2 * gn, gamma_r_bond=0.05 * gn, gamma_o_bond=0.05 * gn)
    necks = insert_necks(g, np.full(27, R), 1e-9).necks
    assert len(necks) == 26
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "contact": {}, "neck": neck}, g, v=v, necks=necks))
    com0 = sim.state.particles.x.mean(0)
    sim.run(int(round(1e-7 / 5e-14)))
    x = sim.state.particles.x
    rg = math.sqrt(((x - x.mean(0)) ** 2).sum(1).mean())
    assert rg == pytest.approx(2 * math.sqrt(2) * R, rel=1e-2)
    assert np.linalg.norm(x.mean(0) - com0) == pytest.approx(np.linalg.norm([0, 5 / 3, 5 / 3]) * 1e-7, rel=1e-9)


def facet_scene(z0, vz, dt=1e-13, dashpot="predicted", A=0.0, contact=None, soft_interval=1):
    tables = {"run": {"dt": dt, "dashpot": dashpot, "soft_interval": soft_interval},
              "substrate": {"A": A, **(contact or {})}}
    tri = np.array([[[-50 * R, -50 * R, 0], [50 * R, -50 * R, 0], [50 * R, 50 * R, 0]],
                    [[50 * R, 50 * R, 0], [-50 * R, 50 * R, 0], [-50 * R, -50 * R, 0]]])
    return Simulation(make_scene(tables, [[0.3 * R, -0.2 * R, z0]], v=[[0.0, 0.0, vz]], substrate_tris=tri))


def test_sphere_dropped_on_a_facet_rebounds_with_the_wall_restitution():
    # At dt = 1e-13 s the contact lasts 44 steps and the error of the step in which contact starts (it
    # depends on where in the step it falls) is ~1.5 %; at 2e-14 s it is below 0.5 %.
    sim = facet_scene(R + 1e-11, -0.5, dt=2e-14)
    sim.run(int(1e-10 / 2e-14))
    e_an = analytic_restitution(1e4, 5e-9, M)
    assert e_an == pytest.approx(0.56, abs=0.01)
    assert sim.state.particles.v[0, 2] / 0.5 == pytest.approx(e_an, rel=1e-2)
    assert abs(sim.state.particles.v[0, 0]) < 1e-9 and abs(sim.state.particles.v[0, 1]) < 1e-9


def test_sphere_on_substrate_with_vdw_settles_at_the_equilibrium_overlap():
    from sootdem_cli.engine.kernels.facets import surface_hamaker_force

    A = 1e-19
    sim = facet_scene(R, 0.0, dt=5e-14, dashpot="lagged", A=A)
    sim.run(200000)
    delta = R - sim.state.particles.x[0, 2]
    expected = surface_hamaker_force(0.0, R, A, 1e-9) / 1e4  # k_n delta = F_vdW(h0)
    assert expected == pytest.approx(2.18e-14, rel=1e-2)
    assert delta == pytest.approx(expected, rel=1e-2)
    assert abs(sim.state.particles.v[0, 2]) < 1e-6


def test_multiple_time_stepping_of_the_substrate_attraction():
    """run.soft_interval = 10: the surface van der Waals force acts as a 10-fold impulse every 10th step, the
    contact every step. A primary released 6 nm above the substrate is pulled down and settles at the same
    equilibrium overlap as with every-step forces (measured: 4e-5 m/s left at the end, against up to 5.6e-3 m/s
    for one impulse); while it is off the substrate, the contact-only steps skip it."""
    from sootdem_cli.engine.kernels.facets import surface_hamaker_force

    A = 1e-19
    expected = surface_hamaker_force(0.0, R, A, 1e-9) / 1e4
    settled = {}
    for k in (1, 10):
        sim = facet_scene(R + 6e-9, 0.0, dt=5e-14, dashpot="lagged", A=A, soft_interval=k)
        sim.run(200000)
        settled[k] = R - sim.state.particles.x[0, 2]
        assert settled[k] == pytest.approx(expected, rel=1e-2)
        # At rest the impulses keep it trembling, within one impulse k dt F / m (5.6e-3 m/s at k = 10).
        assert abs(sim.state.particles.v[0, 2]) < (1e-5 if k == 1 else k * 5e-14 * 1e4 * expected / M)
        if k > 1:
            assert sim.counters()["substrate"] < 200000
    assert settled[10] == pytest.approx(settled[1], rel=1e-3)


def test_tip_force_under_multiple_time_stepping_is_the_force_not_the_impulse():
    """The force curve records the force the primaries exert on the tip. With run.soft_interval = 5 the tip's
    van der Waals force is applied as an impulse every 5th step, but the recorded force carries its last
    evaluated value at every step: a resting tip over a fixed primary reads the same force as without MTS."""
    from sootdem_cli.scene.geometry import tip_triangles

    x = np.array([[0.0, 0.0, 0.0]])
    apex = x[0] + [0.0, 0.0, R + 3e-9]
    readings = {}
    for k in (1, 5):
        tables = {"run": {"dt": 5e-14, "soft_interval": k}, "tip": {"A": 1e-18, "v_afm": 0.0}}
        scene = make_scene(tables, x, fixed=[1], tip_tris=tip_triangles(apex, R), tip_apex_z=apex[2])
        sim = Simulation(scene)
        forces = []
        for _ in range(12):
            sim.run(1)
            forces.append(sim.state.bodies.tip_state[p.TS_F_RAW])
        readings[k] = np.array(forces)
    assert readings[1][0] < 0.0  # adhesion pulls the tip down
    np.testing.assert_allclose(readings[5], readings[1], rtol=1e-12)


def test_absent_effects_are_never_evaluated():
    x = np.array([[0.0, 0.0, 0.0], [2.0001 * R, 0.0, 0.0], [0.0, 2.0001 * R, 0.0]])
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "contact": {}}, x, v=[[1, 0, 0], [0, 0, 0], [0, 0, 0]]))
    sim.run(500)
    c = sim.counters()
    assert c["contact"] > 0
    for name in ("necks", "vdw", "coating_pair", "substrate", "tip", "coating_substrate", "coating_sphere",
                 "applied_force", "walls"):
        assert c[name] == 0, name
    sim = Simulation(make_scene({"run": {"dt": 5e-14, "r_verlet": 70e-9}, "vdw": {}}, x))
    sim.run(100)
    c = sim.counters()
    assert c["vdw"] > 0 and c["contact"] == 0 and c["coating_pair"] == 0
    assert sim.scene.active_effects() == ["van der Waals"]


def test_pair_forces_match_a_naive_all_pairs_sum():
    """vdW + coating forces of the compiled half list against a plain numpy double loop."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-60e-9, 60e-9, size=(40, 3))
    keep = [0]
    for i in range(1, 40):
        if np.min(np.linalg.norm(x[keep] - x[i], axis=1)) > 2.05 * R:
            keep.append(i)
    x = x[keep]
    rc, A, h0 = 70e-9, 1e-19, 1e-9
    fmax, dc, rate = 1e-11, 56e-9, 1.78571429e8
    tables = {"run": {"dt": 5e-14, "r_verlet": rc}, "vdw": {"A": A, "h0": h0},
              "coating": {"f_coat_max": fmax, "f_coat_cutoff": dc, "f_coat_drop_rate": rate}}
    sim = Simulation(make_scene(tables, x))
    f = np.zeros_like(x)
    for i in range(len(x)):
        for j in range(len(x)):
            if i == j:
                continue
            d = np.linalg.norm(x[j] - x[i])
            if d < rc:
                mag = hamaker_force(d, R, R, A, h0) + 0.5 * fmax * (1 - math.tanh(rate * (d - dc)))
                f[i] += mag * (x[j] - x[i]) / d
    np.testing.assert_allclose(sim.state.particles.f, f, rtol=1e-10, atol=1e-12 * np.abs(f).max())


def test_history_is_carried_across_neighbour_list_rebuilds():
    """A rolling, sliding contact gives the same trajectory with a tiny skin (many rebuilds) and a large one."""
    x = np.array([[0.0, 0.0, 0.0], [2 * R - 1e-11, 0.0, 0.0]])
    v = np.array([[0.0, 0.3, 0.0], [0.0, -0.3, 0.0]])
    w = np.array([[0.0, 0.0, 1e7], [0.0, 0.0, -2e7]])
    vdw = {"A": 1e-19, "h0": 1e-9}
    runs = []
    for skin in (1e-11, 5e-9):
        sim = Simulation(make_scene({"run": {"dt": 5e-14, "skin": skin}, "contact": {}, "vdw": vdw}, x, v=v, w=w))
        sim.run(4000)
        runs.append(sim)
    assert runs[0].counters()["neighbor_rebuilds"] > 20
    assert runs[1].counters()["neighbor_rebuilds"] == 0
    np.testing.assert_allclose(runs[0].state.particles.x, runs[1].state.particles.x, rtol=0, atol=1e-20)
    np.testing.assert_allclose(runs[0].state.particles.w, runs[1].state.particles.w, rtol=1e-12)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 24))
def test_random_configurations_conserve_momentum(seed, n):
    """Newton's third law by construction: total momentum changes only by round-off."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-40e-9, 40e-9, size=(n, 3))
    v = rng.normal(size=(n, 3))
    w = rng.normal(scale=1e8, size=(n, 3))
    from sootdem_cli.scene.necks import insert_necks

    necks = insert_necks(x, np.full(n, R), 3e-9, "allow").necks
    # Random starts overlap deeply and fling primaries apart fast: no runaway limit in a momentum test.
    tables = {"run": {"dt": 2e-14, "r_verlet": 70e-9, "max_speed": 0.0}, "contact": {}, "neck": {}, "vdw": {},
              "coating": {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 1.78e8}}
    sim = Simulation(make_scene(tables, x, v=v, w=w, necks=necks))
    p0 = sim.momentum()
    sim.run(200)
    scale = (sim.state.particles.mass[:, None] * np.abs(sim.state.particles.v)).sum() + np.abs(p0).sum()
    assert np.all(np.isfinite(sim.state.particles.x))
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * scale


def test_energy_ledger_error_shrinks_as_dt_squared():
    """Damped bonded trimer with second-order dashpots: the ledger's balance error falls as dt^2."""
    errors = []
    for dt in (4e-14, 2e-14, 1e-14):
        sim, (e0, _, _) = trimer(1e3, 1.25e-8, dt, 4e-11, dashpot="predicted")
        e = sim.energies()
        assert e["dissipated"] > 0.1 * e0["total"]
        errors.append(abs(e["total"] - e0["total"]) / e0["total"])
    assert errors[0] < 1e-3
    for coarse, fine in zip(errors, errors[1:]):
        assert 3.0 < coarse / fine < 5.5  # second order: halving dt divides the error by ~4


def test_nonfinite_state_stops_with_a_diagnostic():
    from sootdem_cli.errors import RunError

    # a neck of 1e7 N/m at dt = 5e-13 s is far beyond its critical step: the run must stop, not go on with NaN
    x = np.array([[0.0, 0.0, 0.0], [2 * R + 1e-10, 0.0, 0.0]])
    neck = {f"k_{m}_bond": 1e7 for m in "ntro"}
    neck.update({f"gamma_{m}_bond": 0.0 for m in "ntro"})
    sim = Simulation(make_scene({"run": {"dt": 5e-13}, "neck": neck}, x, necks=np.array([[0, 1]])))
    with pytest.raises(RunError, match=r"primary [01] (became non-finite|ran away) at step \d+"):
        sim.run(100000)
    assert sim.step < 1000
    assert sim.state.scratch.status[0] in (p.ST_NONFINITE, p.ST_RUNAWAY)
    assert np.all(np.isfinite(sim.state.particles.x))  # stopped while the state could still be written


def test_tabulated_soft_forces_match_the_exact_kernels():
    """run.soft_table: the vdW + coating force interpolated on a d^2 grid stays within the stated error."""
    from sootdem_cli.errors import DeckError

    rng = np.random.default_rng(5)
    x = [np.zeros(3)]
    while len(x) < 40:
        c = rng.uniform(-80e-9, 80e-9, 3)
        if min(np.linalg.norm(np.array(x) - c, axis=1)) > 2.0 * R:
            x.append(c)
    x = np.array(x)
    tables = {"run": {"dt": 5e-14, "r_verlet": 70e-9}, "vdw": {},
              "coating": {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 1.78571429e8}}
    exact = Simulation(make_scene(tables, x)).state.particles.f
    tables["run"]["soft_table"] = 65536
    scene = make_scene(tables, x)
    assert scene.has(p.SOFT_TABLE)
    table = Simulation(scene).state.particles.f
    assert np.abs(table - exact).max() <= 1e-6 * np.abs(exact).max()
    with pytest.raises(DeckError, match="equal radii"):
        make_scene(tables, x, radius=np.linspace(R, 1.1 * R, len(x)))


def hamaker_approach(soft_interval, steps=10000, samples=12):
    """Particle 0 free, particle 1 fixed 2.5 r away, attracted by van der Waals only: the gap closes from 7 nm to
    1.4 nm (just above h0) in 1.2e5 steps. Returns the simulation and its samples (distance, KE, -dU)."""
    A, h0, rc = 1e-19, 1e-9, 1e-6
    x = np.array([[0.0, 0.0, 0.0], [0.0, 2.5 * R, 0.0]])
    # The unsplit impulse integrator (run.soft_split = 0): the split would take the last nanometres of the
    # approach out of the impulses (tests/test_soft_split.py).
    sim = Simulation(make_scene({"run": {"dt": 1e-13, "soft_interval": soft_interval, "soft_split": 0.0},
                                 "contact": {}, "vdw": {"A": A, "h0": h0, "cutoff": rc}}, x, fixed=[0, 1]))
    u0 = hamaker_energy(2.5 * R, R, R, A, h0, rc)
    out = []
    for _ in range(samples):
        sim.run(steps)
        d = float(np.linalg.norm(sim.state.particles.x[1] - sim.state.particles.x[0]))
        out.append((d, sim.energies()["kinetic"], u0 - hamaker_energy(d, R, R, A, h0, rc)))
    return sim, np.array(out)


def test_multiple_time_stepping_of_soft_forces():
    """run.soft_interval = k: the soft force acts every k-th step as a k-fold impulse (impulse r-RESPA).

    It is evaluated k times less often; the energy exchanged between the Hamaker potential and the motion
    and the trajectory both stay within errors that are second order in k dt (measured: KE/-dU off by 1.9e-7
    at k = 5, 7.7e-7 at k = 10; the distance off by 1.1e-8 and 4.5e-8 of the distance travelled).
    """
    exact, ref = hamaker_approach(1)
    assert ref[-1, 0] - 2 * R < 2e-9 and ref[-1, 0] - 2 * R > 1e-9  # closed to just above h0
    assert exact.counters()["vdw"] == 1 + 12 * 10000
    errors = {}
    for k in (5, 10):
        sim, mts = hamaker_approach(k)
        assert sim.counters()["vdw"] == 1 + 12 * 10000 // k
        energy_error = np.abs(mts[:, 1] / mts[:, 2] - 1.0).max()
        path_error = np.abs(mts[:, 0] - ref[:, 0]).max() / np.abs(ref[:, 0] - ref[0, 0]).max()
        assert energy_error < 1e-5 and path_error < 1e-6
        errors[k] = (energy_error, path_error)
    for coarse, fine in zip(errors[10], errors[5]):
        assert 3.0 < coarse / fine < 5.5  # doubling k multiplies the error by ~4: second order


def test_contact_steps_skip_only_pairs_that_cannot_touch():
    """Steps without soft forces read only the pairs within the skin at the last rebuild (neighbors.NEAR).

    A primary shot along a row of spaced primaries (gaps of 2 r, far beyond the 0.2 r skin; elastic contacts, a
    Newton's cradle with gaps) hits each in turn,
    over many skin-tested rebuilds: the trajectory is bit for bit that of a list rebuilt every step, where
    every pair is read.
    """
    x = np.array([[4.0 * R * k, 0.0, 0.0] for k in range(6)])
    v = np.zeros_like(x)
    v[0, 0] = 50.0
    runs = {}
    for label, run in (("skin", {}), ("every step", {"neighbor_update_period": 1})):
        sim = Simulation(make_scene({"run": {"dt": 5e-14, **run}, "contact": dict(UNDAMPED)}, x, v=v))
        sim.run(80000)
        runs[label] = sim
    skin, every = runs["skin"], runs["every step"]
    assert skin.counters()["neighbor_rebuilds"] > 10
    assert skin.counters()["contact"] > 0
    assert np.abs(skin.state.particles.x[5] - x[5]).max() > R  # the momentum reached the end of the row
    np.testing.assert_array_equal(skin.state.particles.x, every.state.particles.x)
    np.testing.assert_array_equal(skin.state.particles.v, every.state.particles.v)


def test_the_list_holds_each_pair_within_its_own_reach_and_history_only_where_it_can_touch():
    """Polydisperse primaries: a pair is listed while its centre distance is below max(soft cutoff,
    r_i + r_j) + skin (not the largest radii's reach), and only the pairs within the skin of contact (or
    touching) hold a row of shear-spring history; under a fixed rebuild period every pair holds one."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(7)
    radius = R * np.exp(0.4 * rng.standard_normal(400))
    x = rng.uniform(0.0, 6e-7, size=(400, 3))
    rc = 42e-9
    for period in (None, 20):
        tables = {"run": {"dt": 1e-14, "r_verlet": rc, "neighbor_update_period": period}, "contact": {},
                  "vdw": {"A": 1e-19, "h0": 1e-9}}
        sim = Simulation(make_scene(tables, x, radius), threads=1)
        pairs = sim.state.pairs
        skin = sim.state.params.P[p.SKIN]
        i = np.repeat(np.arange(len(x)), np.diff(pairs.row_start))
        j = pairs.nbr
        every = cKDTree(x).query_pairs(2 * radius.max() + rc + skin, output_type="ndarray")
        d = np.linalg.norm(x[every[:, 0]] - x[every[:, 1]], axis=1)
        rsum = radius[every[:, 0]] + radius[every[:, 1]]
        within = every[d < np.maximum(rc, rsum) + skin]
        assert len(within) < len(every)  # the largest radii's reach would list more
        assert sorted(map(tuple, np.sort(within, axis=1))) == sorted(zip(i.tolist(), j.tolist()))
        gap = np.linalg.norm(x[i] - x[j], axis=1) - radius[i] - radius[j]
        has_row = pairs.hslot >= 0
        if period is None:
            np.testing.assert_array_equal(has_row, gap < skin)
            assert 0 < has_row.sum() < len(j)
        else:
            assert has_row.all()
        assert len(pairs.hist) == has_row.sum()
        assert sorted(pairs.hslot[has_row]) == list(range(len(pairs.hist)))


def test_a_contact_without_a_history_row_stops_the_run():
    """A touching pair without a row of history (the skin test makes it impossible) stops the run with a
    diagnostic instead of stepping on without the contact's springs."""
    from sootdem_cli.errors import RunError

    x = np.array([[0.0, 0.0, 0.0], [2 * R - 1e-10, 0.0, 0.0]])
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "contact": {}}, x), threads=1)
    sim.run(10)
    assert sim.state.pairs.hslot[0] == 0 and sim.counters()["contact"] > 0
    sim.state.pairs.hslot[0] = -1
    with pytest.raises(RunError, match=r"primary 0 became non-finite"):
        sim.run(10)


def test_parallel_path_matches_the_serial_one():
    """Above PARALLEL_MIN_PARTICLES the engine splits the work into per-thread chunks (forces into private
    buffers, integration and state checks by ranges): the same run on one and on two threads agrees to
    round-off (the force sums are added in another order) and evaluates exactly the same kernels."""
    import numba

    from sootdem_cli.engine.simulation import PARALLEL_MIN_PARTICLES
    from sootdem_cli.scene.necks import insert_necks

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one thread available: no parallel path to compare")
    rng = np.random.default_rng(3)
    side = int(np.ceil(PARALLEL_MIN_PARTICLES ** (1 / 3))) + 1
    grid = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = grid * 2.0 * R
    necks = insert_necks(x, np.full(len(x), R), 1e-12).necks
    necks = necks[rng.random(len(necks)) < 0.5]
    v = rng.normal(0.0, 0.5, x.shape)
    # ... a field effect too: the anchor ties the last primary, which only the last thread's range holds
    tables = {"run": {"dt": 2e-14, "r_verlet": 50e-9}, "contact": {}, "neck": {}, "vdw": {},
              "anchor": {"primary": len(x) - 1, "k": 0.05, "point_z": -1e-9}}
    runs = []
    for threads in (1, 2):
        sim = Simulation(make_scene(tables, x, v=v, necks=necks), threads=threads)
        assert sim.threads == threads and sim.use_parallel == (threads > 1)
        sim.run(300)
        runs.append(sim)
    serial, parallel = runs
    assert serial.counters() == parallel.counters()
    assert serial.counters()["contact"] > 0 and serial.counters()["necks"] > 0
    assert serial.counters()["anchor"] == 301
    scale = np.abs(serial.state.particles.x - x).max()
    assert scale > 1e-12
    assert np.abs(serial.state.particles.x - parallel.state.particles.x).max() < 1e-9 * scale
    assert np.abs(serial.state.particles.v - parallel.state.particles.v).max() < 1e-9 * np.abs(serial.state.particles.v).max()
    e1, e2 = serial.energies(), parallel.energies()
    assert e2["total"] == pytest.approx(e1["total"], rel=1e-9)


def _listed_pairs(x, radius, soft_cut, skin):
    from sootdem_cli.engine import neighbors

    n = len(x)
    empty_i, empty_f = np.zeros(0, np.int64), np.zeros((0, 3, 3))
    row_start, nbr, *_ = neighbors.build(
        x, radius, neighbors.list_radius(soft_cut, radius.max(), skin), soft_cut, skin, skin, -1.0,
        np.zeros(1, np.int64), empty_i, empty_f, np.zeros(0, np.int32), np.zeros(0, np.uint8),
        np.zeros((0, 2), np.int64), np.zeros(0, np.uint8), 1)
    rows = np.split(nbr, row_start[1:-1])
    assert all((np.diff(row) > 0).all() for row in rows)  # sorted rows: slots are found by binary search
    return {(i, int(j)) for i, row in enumerate(rows) for j in row}


@pytest.mark.parametrize("shape", ["line x", "line y", "line z", "two far clusters", "cell boundaries",
                                   "duplicates", "one primary"])
def test_the_cell_scan_lists_every_pair_within_reach_in_awkward_geometries(shape):
    """The scan walks the occupied cells and takes the three cells along z of each neighbouring column as one
    run of keys: columns at the grid's edges, grids one cell thick, far apart clusters with many empty cells,
    points on cell faces and coincident points all give cKDTree's pairs."""
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    soft_cut, skin = 40e-9, 4e-9
    reach = soft_cut + skin
    if shape.startswith("line"):
        x = np.zeros((60, 3))
        x[:, "xyz".index(shape[-1])] = np.cumsum(rng.uniform(0.3, 1.2, 60)) * reach
    elif shape == "two far clusters":
        x = np.concatenate([rng.uniform(0, 3 * reach, (80, 3)), rng.uniform(0, 3 * reach, (80, 3)) + 1e-4])
    elif shape == "cell boundaries":
        x = rng.integers(0, 5, (150, 3)) * reach + rng.choice([0.0, 1e-12, -1e-12], (150, 3))
    elif shape == "duplicates":
        x = np.repeat(rng.uniform(0, 4 * reach, (30, 3)), 3, axis=0)
    else:
        x = np.zeros((1, 3))
    radius = np.full(len(x), 14e-9)
    expected = {tuple(map(int, q)) for q in cKDTree(x).query_pairs(reach * (1 - 1e-12), output_type="ndarray")}
    listed = _listed_pairs(x, radius, soft_cut, skin)
    # Pairs at exactly the reach may fall either way by round-off; none other may differ.
    d = {q: np.linalg.norm(x[q[0]] - x[q[1]]) for q in listed ^ expected}
    assert all(abs(dist - reach) < 1e-9 * reach for dist in d.values()), d
    assert len(expected) > 0 or shape == "one primary"

