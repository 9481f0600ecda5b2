"""[model]: each switch brings back exactly the published code's behaviour it names, and nothing else.

Every test runs one setup twice, corrected and with one switch set to "reference", and checks both that the
named behaviour changed as model.md describes and that a setup which never exercises it is bit-identical.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sootdem_cli.deck.schema import MODEL_SWITCHES, TABLES, model_behaviour
from sootdem_cli.engine import params as p
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.scene.build import REFERENCE_BITS, make_scene
from sootdem_cli.scene.geometry import substrate_triangles

R = 14e-9


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


# An oblique line of centres: along an axis the projection of a spring parallel to n can be exactly zero,
# the reference's rare degenerate case (model.md §3.4 Q1) that wipes the spring instead of turning it.
N_OBLIQUE = _unit([1.0, 0.3, 0.2])


def _run(tables, x, v=None, w=None, steps=200, **kw):
    sim = Simulation(make_scene(tables, x, v=v, w=w, **kw), threads=1)
    sim.run(steps)
    return sim


def _with_model(tables, **switches):
    out = {k: dict(v) for k, v in tables.items()}
    out["model"] = dict(switches)
    return out


def test_switches_default_to_physics_and_each_has_a_bit():
    assert set(REFERENCE_BITS) == set(MODEL_SWITCHES)
    assert TABLES["model"].params["physics"].default == "corrected"
    assert model_behaviour({}, "torsion") == "corrected"
    assert model_behaviour({"model": {"physics": "reference"}}, "torsion") == "reference"
    assert model_behaviour({"model": {"physics": "reference", "torsion": "corrected"}}, "torsion") == "corrected"
    bits = list(REFERENCE_BITS.values())
    assert len(set(bits)) == len(bits)
    IP = make_scene({"run": {"dt": 1e-13}, "model": {"physics": "reference"}}, np.zeros((1, 3))).IP
    assert all(IP[p.FLAGS] & b for b in bits)
    IP = make_scene({"run": {"dt": 1e-13}}, np.zeros((1, 3))).IP
    assert not any(IP[p.FLAGS] & b for b in bits)


# --- model.torsion (model.md §3.4 Q1, §17 item 1) ---------------------------------------------------------

def _twisted_neck(torsion):
    """Two necked primaries on an oblique axis, primary 0 spinning about it; the relative spin about the
    axis (w0 - w1) . axis, sampled every 10 steps over 4 periods of the torsional mode (omega = sqrt(5 k/m))."""
    x = np.array([[0.0, 0.0, 0.0], 2.0 * R * N_OBLIQUE])
    w = np.zeros((2, 3))
    w[0] = -1e8 * N_OBLIQUE
    tables = {"run": {"dt": 1e-14}, "neck": {"gamma_n_bond": 0.0, "gamma_t_bond": 0.0, "gamma_r_bond": 0.0,
                                             "gamma_o_bond": 0.0}, "model": {"torsion": torsion}}
    sim = Simulation(make_scene(tables, x, w=w, necks=np.array([[0, 1]])), threads=1)
    spin = []
    for _ in range(50):
        sim.run(10)
        spin.append(np.dot(sim.state.particles.w[0] - sim.state.particles.w[1], N_OBLIQUE))
    return sim, np.array(spin)


def test_torsion_reference_turns_the_neck_torsion_spring_into_bending():
    n = -N_OBLIQUE   # the contact normal, from 1 to 0
    fixed, spin_fixed = _twisted_neck("corrected")
    ref, spin_ref = _twisted_neck("reference")
    xi_fixed = fixed.state.necks.hist[0, 2]
    xi_ref = ref.state.necks.hist[0, 2]
    # Corrected: the torsion spring lies on the normal, and the twist oscillates (the spin reverses).
    assert np.linalg.norm(np.cross(xi_fixed, n)) < 1e-9 * np.linalg.norm(xi_fixed)
    assert spin_fixed.max() > 0.5e8
    # Reference: the spring was projected into the tangent plane and rescaled, so apart from the last step's
    # increment along n it is perpendicular to n, and its torque r f_o bends the neck: nothing twists
    # primary 0 back.
    assert np.linalg.norm(xi_ref) > 0.0
    assert abs(np.dot(xi_ref, n)) < 0.1 * np.linalg.norm(xi_ref)
    assert spin_ref.max() < 0.0


def test_torsion_reference_spring_length_only_grows():
    lengths = []
    sim = Simulation(make_scene({"run": {"dt": 1e-13}, "neck": {"gamma_o_bond": 0.0},
                                 "model": {"torsion": "reference"}},
                                np.array([[0.0, 0.0, 0.0], 2.0 * R * N_OBLIQUE]),
                                w=np.array([-1e8 * N_OBLIQUE, [0.0, 0.0, 0.0]]), necks=np.array([[0, 1]])),
                     threads=1)
    for _ in range(60):
        sim.run(5)
        lengths.append(np.linalg.norm(sim.state.necks.hist[0, 2]))
    # (up to round-off once the damped twist has stopped)
    assert np.all(np.diff(lengths) >= -1e-12 * lengths[-1])
    assert lengths[-1] > 1.001 * lengths[0]


def test_torsion_reference_acts_on_contacts_and_facets_too():
    # A frictional contact: two overlapping primaries, one spinning about the line of centres.
    x = np.array([[0.0, 0.0, 0.0], (2.0 * R - 5e-10) * N_OBLIQUE])
    w = np.array([1e7 * N_OBLIQUE, [0.0, 0.0, 0.0]])
    for torsion, on_normal in (("corrected", True), ("reference", False)):
        sim = _run({"run": {"dt": 1e-13}, "contact": {}, "model": {"torsion": torsion}}, x, w=w, steps=5)
        pairs = sim.state.pairs
        slot = pairs.row_start[0] + int(np.nonzero(pairs.nbr[pairs.row_start[0]:pairs.row_start[1]] == 1)[0][0])
        xi = pairs.hist[pairs.hslot[slot], 2]
        assert np.linalg.norm(xi) > 0.0
        sin = np.linalg.norm(np.cross(xi, N_OBLIQUE)) / np.linalg.norm(xi)
        assert (sin < 1e-9) if on_normal else (sin > 0.5), sin
    # A primary pressed on the substrate's edge (x = size/2), spinning about the oblique contact normal. (On
    # the interior the normal is exactly z: the degenerate case, where the reference wipes the spring.)
    n_edge = _unit([0.6, 0.0, 0.8])
    for torsion, on_normal in (("corrected", True), ("reference", False)):
        sim = _run({"run": {"dt": 1e-13}, "substrate": {"A": 0.0}, "model": {"torsion": torsion}},
                   (np.array([3.5e-7, 0.0, 0.0]) + (R - 5e-10) * n_edge)[None, :], w=(1e7 * n_edge)[None, :],
                   steps=5, substrate_tris=substrate_triangles(7e-7))
        xi = sim.state.bodies.hist[0, 0, 2]
        assert np.linalg.norm(xi) > 0.0
        sin = np.linalg.norm(np.cross(xi, n_edge)) / np.linalg.norm(xi)
        assert (sin < 1e-9) if on_normal else (sin > 0.5), sin


def test_torsion_reference_leaves_motion_without_twist_bit_identical():
    # Oblique impact in the xy plane with spin about z (validation 03/04 geometry): no relative spin about
    # the normal, so the torsion spring stays zero and both modes take the same trajectory bit for bit.
    x = np.array([[0.0, 0.0, 0.0], [0.0, 2.00001 * R, 0.0]])
    v = np.array([[1 / math.sqrt(2), 1 / math.sqrt(2), 0.0], [0.0, 0.0, 0.0]])
    w = np.array([[0.0, 0.0, 1e8], [0.0, 0.0, 0.0]])
    a = _run({"run": {"dt": 1e-13}, "contact": {}}, x, v=v, w=w, steps=100)
    b = _run({"run": {"dt": 1e-13}, "contact": {}, "model": {"torsion": "reference"}}, x, v=v, w=w, steps=100)
    assert np.array_equal(a.state.particles.x, b.state.particles.x)
    assert np.array_equal(a.state.particles.w, b.state.particles.w)
    assert np.array_equal(a.state.pairs.hist, b.state.pairs.hist)


# --- model.coulomb_limit and model.spring_order: the shared shear routine ------------------------------

def _shear(f_load, spring_first=True, signed_load=False, xi0=(2e-12, 0.0, 0.0), v=(1.0, 0.0, 0.0)):
    from sootdem_cli.engine.kernels.shear import shear_mode

    hist = np.zeros((1, 3, 3))
    hist[0, 0] = xi0
    k, g, dt = 1e4, 1e-9, 1e-13
    out = shear_mode(hist, 0, 0, 0.0, 0.0, 1.0, *v, *v, *v, k, g, 1.0, 1.0, f_load, dt, False, True, spring_first,
                     signed_load)
    return np.array(out[:3]), hist[0, 0].copy()


def test_coulomb_limit_reference_reverses_friction_under_a_negative_load():
    trial = -1e4 * (np.array([2e-12, 0, 0]) + np.array([1e-13, 0, 0])) - 1e-9 * np.array([1.0, 0, 0])
    f_fixed, _ = _shear(-1e-9)
    f_ref, xi_ref = _shear(-1e-9, signed_load=True)
    assert np.all(f_fixed == 0.0)                                   # mu max(f_n, 0) = 0: no friction
    assert np.dot(f_ref, trial) < 0.0                                # mu f_n < 0: friction pushes
    assert np.linalg.norm(f_ref) == pytest.approx(1e-9, rel=1e-12)   # |mu phi f_n|
    # A positive load never sees the switch.
    for load in (1e-9, 1e-6):
        a = _shear(load)
        b = _shear(load, signed_load=True)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_spring_order_reference_uses_the_spring_before_its_increment():
    k, g, dt = 1e4, 1e-9, 1e-13
    xi0 = np.array([2e-12, 0.0, 0.0])
    v = np.array([1.0, 0.0, 0.0])
    f_fixed, xi_fixed = _shear(1e-6)
    f_ref, xi_ref = _shear(1e-6, spring_first=False)
    assert np.allclose(f_fixed, -k * (xi0 + v * dt) - g * v, rtol=1e-14, atol=0)
    assert np.allclose(f_ref, -k * xi0 - g * v, rtol=1e-14, atol=0)
    # Both leave the stick spring advanced by v dt.
    assert np.array_equal(xi_fixed, xi_ref)
    assert np.allclose(xi_ref, xi0 + v * dt, rtol=1e-14, atol=0)
    # Slip: the spring is set to match the limited force, in both orders.
    f_slip, xi_slip = _shear(1e-9, spring_first=False)
    assert np.linalg.norm(f_slip) == pytest.approx(1e-9, rel=1e-12)
    assert np.allclose(xi_slip, -(f_slip + g * v) / k, rtol=1e-12, atol=0)


# --- model.rolling_arm ----------------------------------------------------------------------------------

def test_rolling_arm_reference_scales_only_the_rolling_torque():
    delta = 1e-9
    x = np.array([[0.0, 0.0, 0.0], (2.0 * R - delta) * N_OBLIQUE])
    w = np.array([[0.0, 0.0, 3e7], [1e7, 0.0, 0.0]])
    only_rolling = {"k_n": 1e4, "gamma_n": 0.0, "k_t": 0.0, "gamma_t": 0.0, "k_r": 0.0, "gamma_r": 2.5e-10,
                    "k_o": 0.0, "gamma_o": 0.0}
    a = Simulation(make_scene({"run": {"dt": 1e-13}, "contact": only_rolling}, x, w=w), threads=1)
    b = Simulation(make_scene({"run": {"dt": 1e-13}, "contact": only_rolling, "model": {"rolling_arm": "reference"}},
                              x, w=w), threads=1)
    assert np.array_equal(a.state.particles.f, b.state.particles.f)
    assert np.linalg.norm(a.state.particles.tq[0]) > 0.0
    np.testing.assert_allclose(b.state.particles.tq, a.state.particles.tq * R / (R - 0.5 * delta), rtol=1e-13)
    # Sliding and torsion torques keep their arms.
    sliding = dict(only_rolling, gamma_r=0.0, gamma_t=1e-9, gamma_o=2.5e-10)
    a = Simulation(make_scene({"run": {"dt": 1e-13}, "contact": sliding}, x, w=w), threads=1)
    b = Simulation(make_scene({"run": {"dt": 1e-13}, "contact": sliding, "model": {"rolling_arm": "reference"}},
                              x, w=w), threads=1)
    assert np.array_equal(a.state.particles.tq, b.state.particles.tq)


# --- model.triangle_test ----------------------------------------------------------------------------------

def test_triangle_test_reference_sends_interior_points_to_the_edges():
    from sootdem_cli.engine.kernels.facets import closest_point_body

    tris = substrate_triangles(7e-7)[:1]
    rng = np.random.default_rng(1)
    a, b, c = tris[0]
    hits = 0
    n = 2000
    for _ in range(n):
        s, t = rng.uniform(size=2)
        if s + t > 1.0:
            s, t = 1.0 - s, 1.0 - t
        q = a + s * (b - a) + t * (c - a)
        p_ = q + np.array([0.0, 0.0, 1.3e-8])
        exact = closest_point_body(*p_, tris, 0.0, 0.0, 0.0, False)
        ref = closest_point_body(*p_, tris, 0.0, 0.0, 0.0, True)
        assert exact[3] == pytest.approx(1.3e-8, rel=1e-9)
        if abs(ref[3] - exact[3]) > 1e-15:
            hits += 1
            assert ref[3] > exact[3]     # an edge point, farther than the projection
    # model.md §8.1 measured about 17 % misclassified interior points of this triangle.
    assert 0.05 < hits / n < 0.4, hits / n


# --- model.facet_vdw ------------------------------------------------------------------------------------

def test_facet_vdw_reference_pulls_once_per_facet():
    tables = {"run": {"dt": 1e-13}, "substrate": {"A": 1e-19}}
    tris = substrate_triangles(7e-7)
    h = 3e-9
    # Above the shared diagonal both facets pull with the full force: twice the one-body pull.
    x = np.array([[1e-8, 1e-8, R + h]])
    a = Simulation(make_scene(tables, x, substrate_tris=tris), threads=1)
    b = Simulation(make_scene(_with_model(tables, facet_vdw="reference") | {"substrate": {"A": 1e-19}}, x,
                              substrate_tris=tris), threads=1)
    assert b.state.particles.fs[0, 2] == pytest.approx(2.0 * a.state.particles.fs[0, 2], rel=1e-12)
    # Away from the diagonal the other facet pulls sideways toward its nearest edge point.
    x = np.array([[2e-8, 0.0, R + h]])
    a = Simulation(make_scene(tables, x, substrate_tris=tris), threads=1)
    b = Simulation(make_scene(_with_model(tables, facet_vdw="reference") | {"substrate": {"A": 1e-19}}, x,
                              substrate_tris=tris), threads=1)
    fz = a.state.particles.fs[0, 2]
    assert np.all(np.abs(a.state.particles.fs[0, :2]) < 1e-12 * abs(fz))
    assert b.state.particles.fs[0, 0] < -1e-3 * abs(fz) and b.state.particles.fs[0, 1] > 1e-3 * abs(fz)   # toward the diagonal
    assert b.state.particles.fs[0, 2] < fz < 0.0
    # Contacts stay one per body: without van der Waals the switch changes nothing.
    x = np.array([[1e-8, 1e-8, R - 1e-10]])
    v = np.array([[0.3, 0.1, -0.5]])
    a = _run({"run": {"dt": 1e-13}, "substrate": {"A": 0.0}}, x, v=v, steps=50, substrate_tris=tris)
    b = _run({"run": {"dt": 1e-13}, "substrate": {"A": 0.0}, "model": {"facet_vdw": "reference"}}, x, v=v,
             steps=50, substrate_tris=tris)
    assert np.array_equal(a.state.particles.x, b.state.particles.x) and np.array_equal(a.state.particles.w, b.state.particles.w)


# --- model.first_step -----------------------------------------------------------------------------------

def test_first_step_reference_advances_the_springs_at_the_start():
    x = np.array([[0.0, 0.0, 0.0], (2.0 * R - 2e-10) * N_OBLIQUE])
    v = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.0]])
    tables = {"run": {"dt": 1e-13}, "contact": {}}
    a = Simulation(make_scene(tables, x, v=v), threads=1)
    b = Simulation(make_scene(_with_model(tables, first_step="reference") | {"contact": {}}, x, v=v), threads=1)
    assert not a.state.pairs.hist.any()
    # Two evaluations at x_0, each advancing the sliding spring by v dt: with v_0 and with v_-1/2.
    slot = b.state.pairs.hslot[b.state.pairs.row_start[0]]
    assert np.linalg.norm(b.state.pairs.hist[slot, 0]) > 1.9 * 0.5 * 1e-13 * (1 - N_OBLIQUE[2] ** 2) ** 0.5
    assert not np.array_equal(a.state.particles.v, b.state.particles.v)
    # Without any force at the start (a gap), the two starts are the same, bit for bit.
    x = np.array([[0.0, 0.0, 0.0], [0.0, 2.00001 * R, 0.0]])
    v = np.array([[0.3, 1.0, 0.0], [0.0, 0.0, 0.0]])
    a = _run(tables, x, v=v, steps=100)
    b = _run(_with_model(tables, first_step="reference") | {"contact": {}}, x, v=v, steps=100)
    assert np.array_equal(a.state.particles.x, b.state.particles.x) and np.array_equal(a.state.particles.v, b.state.particles.v)


# --- model.neck_reach -----------------------------------------------------------------------------------

def test_neck_reach_reference_drops_necks_beyond_r_verlet():
    tables = {"run": {"dt": 1e-13, "r_verlet": 3.0 * R}, "neck": {}}
    for d, acts in ((3.1 * R, False), (2.9 * R, True)):
        x = np.array([[0.0, 0.0, 0.0], d * N_OBLIQUE])
        a = Simulation(make_scene(tables, x, necks=np.array([[0, 1]])), threads=1)
        b = Simulation(make_scene(_with_model(tables, neck_reach="reference") | {"neck": {}}, x,
                                  necks=np.array([[0, 1]])), threads=1)
        assert np.linalg.norm(a.state.particles.f[0]) > 0.0
        if acts:
            assert np.array_equal(a.state.particles.f, b.state.particles.f)
        else:
            assert not b.state.particles.f.any()


# --- model.physics and the neck energy convention -------------------------------------------------------

def test_physics_reference_sets_every_switch_and_the_energy_convention():
    x = np.zeros((1, 3))
    ref = make_scene({"run": {"dt": 1e-13}, "neck": {}, "model": {"physics": "reference"}}, x)
    assert ref.P[p.BREAK_ENERGY_FACTOR] == 1.0
    assert make_scene({"run": {"dt": 1e-13}, "neck": {}}, x).P[p.BREAK_ENERGY_FACTOR] == 0.5
    explicit = make_scene({"run": {"dt": 1e-13}, "neck": {"energy_convention": "true"},
                           "model": {"physics": "reference", "torsion": "corrected"}}, x)
    assert explicit.P[p.BREAK_ENERGY_FACTOR] == 0.5
    assert not explicit.IP[p.FLAGS] & p.REF_TORSION
    assert explicit.IP[p.FLAGS] & p.REF_SPRING_ORDER


def test_loader_resolves_each_switch_from_physics(tmp_path):
    from sootdem_cli.deck.load import load_deck

    agg = tmp_path / "agg.txt"
    agg.write_text("0 0 0 1\n2 0 0 1\n")
    deck = tmp_path / "d.toml"
    deck.write_text('mode = "deform"\n[run]\ndt = 1e-13\nt_tot = 1e-10\n[aggregate]\npath = "agg.txt"\n'
                    '[neck]\n[model]\nphysics = "reference"\ntorsion = "corrected"\n')
    loaded = load_deck(deck)
    model = loaded.tables["model"]
    assert model["torsion"] == "corrected"
    assert all(model[k] == "reference" for k in MODEL_SWITCHES if k != "torsion")
    assert loaded.get("neck", "energy_convention") == "reference"
    assert loaded.source("model", "spring_order") == "default"
    deck.write_text(deck.read_text().replace('physics = "reference"\n', ""))
    loaded = load_deck(deck)
    assert all(v == "corrected" for k, v in loaded.tables["model"].items() if k != "physics")
    assert loaded.get("neck", "energy_convention") == "true"


def test_convert_says_which_physics_and_how_to_get_the_published_one(tmp_path):
    import shutil
    import tomllib
    from pathlib import Path

    from sootdem_cli.deck.convert import convert_xml

    src = Path(__file__).parent / "data" / "reference_decks"
    for f in src.glob("*.xml"):
        shutil.copy(f, tmp_path / f.name)
    text = convert_xml(tmp_path / "afm_necking_fraction_input.xml")
    head = text.split("\n\n", 1)[0]
    assert "sootdem's corrected model" in head and 'physics = "reference"' in head
    assert "--set model.physics=reference" in head
    assert "model" not in tomllib.loads(text)          # the default, not written
    text = convert_xml(tmp_path / "afm_necking_fraction_input.xml", overrides=["model.physics=reference"])
    head = text.split("\n\n", 1)[0]
    assert "published code's behaviour" in head and "corrected model" not in head
    assert tomllib.loads(text)["model"]["physics"] == "reference"
