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
        spin.append(np.dot(sim.state.w[0] - sim.state.w[1], N_OBLIQUE))
    return sim, np.array(spin)


def test_torsion_reference_turns_the_neck_torsion_spring_into_bending():
    n = -N_OBLIQUE   # the contact normal, from 1 to 0
    fixed, spin_fixed = _twisted_neck("corrected")
    ref, spin_ref = _twisted_neck("reference")
    xi_fixed = fixed.state.neck_hist[0, 2]
    xi_ref = ref.state.neck_hist[0, 2]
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
        lengths.append(np.linalg.norm(sim.state.neck_hist[0, 2]))
    # (up to round-off once the damped twist has stopped)
    assert np.all(np.diff(lengths) >= -1e-12 * lengths[-1])
    assert lengths[-1] > 1.001 * lengths[0]


def test_torsion_reference_acts_on_contacts_and_facets_too():
    # A frictional contact: two overlapping primaries, one spinning about the line of centres.
    x = np.array([[0.0, 0.0, 0.0], (2.0 * R - 5e-10) * N_OBLIQUE])
    w = np.array([1e7 * N_OBLIQUE, [0.0, 0.0, 0.0]])
    for torsion, on_normal in (("corrected", True), ("reference", False)):
        sim = _run({"run": {"dt": 1e-13}, "contact": {}, "model": {"torsion": torsion}}, x, w=w, steps=5)
        slot = int(np.nonzero(sim.state.nbr[sim.state.row_start[0]:sim.state.row_start[1]] == 1)[0][0])
        xi = sim.state.hist[sim.state.row_start[0] + slot, 2]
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
        xi = sim.state.body_hist[0, 0, 2]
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
    assert np.array_equal(a.state.x, b.state.x)
    assert np.array_equal(a.state.w, b.state.w)
    assert np.array_equal(a.state.hist, b.state.hist)
