"""An independent plain-numpy transcription of model.md §3 (frictional contact), §5.1 (the neck law) and §10
(the rotational leapfrog), written from the equations, not from the engine.

The engine with model.physics = "reference" must follow it to 1e-10 on the validation setups of model.md
§14.1 (head-on, damped, oblique, spinning; a bonded trimer); the engine in its default mode must follow the
same transcription with the fixes of docs/differences.md applied (torsion on the normal, clamped Coulomb load,
rolling torque arm r', spring advanced before the force, a start that advances no spring, velocity Verlet).

The transcription is deliberately literal: every ordered pair (i, j) is evaluated on its own with its own
history, as the published code does, and returns i's acceleration; nothing is shared with the engine but the
numbers of the setup.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.scene.build import make_scene

R = 14e-9
RHO = 1700.0
MASS = 4.0 / 3.0 * math.pi * R ** 3 * RHO
INERTIA = 0.4 * MASS * R ** 2

# §3.3 frictional defaults; the validation cases set gamma_n and derive the others from it (§14.1).
CONTACT = dict(k_n=1e4, gamma_n=5e-9, k_t=1e4, gamma_t=1e-9, mu_t=1.0, phi_t=1.0, k_r=1e4, gamma_r=2.5e-10,
               mu_r=0.1, phi_r=1.0, k_o=1e4, gamma_o=2.5e-10, mu_o=0.1, phi_o=1.0)
UNDAMPED = dict(CONTACT, gamma_n=0.0, gamma_t=0.0, gamma_r=0.0, gamma_o=0.0)

REFERENCE = dict(torsion_projected=True, signed_load=True, rolling_arm_r=True, force_before_increment=True,
                 leapfrog_start=True)
CORRECTED = {k: False for k in REFERENCE}


class Transcription:
    """model.md §1, §3.2, §5.1 and §10 for identical spheres, all pairs (the validation programs' system)."""

    def __init__(self, x, v, w, contact, bonds=(), bond=None, fixes=REFERENCE, normal_by_inverse=False):
        self.x = np.array(x, float)
        self.v = np.array(v, float)        # half-step velocity after every step (the leapfrog's state)
        self.w = np.array(w, float)
        n = len(self.x)
        self.c = contact
        self.b = bond
        self.bonded = np.zeros((n, n), bool)
        for i, j in bonds:
            self.bonded[i, j] = self.bonded[j, i] = True
        self.q = fixes
        # n = d / |d| rounded as one division, or as d * (1/|d|) (the engine's): equal to within an ulp, which
        # only the published Coulomb rule can tell apart (test_reference_q2_head_on_depends_on_round_off).
        self.normal_by_inverse = normal_by_inverse
        # One (xi_t, xi_r, xi_o) per ordered pair (§3.1), and a separate store for the bonds (§5.1).
        self.hist = np.zeros((n, n, 3, 3))
        self.bond_hist = np.zeros((n, n, 3, 3))

    # -- §3.2 step 7: one shear mode ---------------------------------------------------------------------
    def shear(self, xi, n, vm, k, g, mu, phi, f_n, dt, torsion, limited):
        q = self.q
        length = math.sqrt(xi @ xi)
        if length > 0.0:
            if torsion and not q["torsion_projected"]:
                # the fix: the torsion spring stays on the normal, with its signed length
                xi = math.copysign(length, xi @ n) * n
            else:
                xi = xi - (xi @ n) * n
                plen = math.sqrt(xi @ xi)
                xi = xi * (length / plen) if plen > 0.0 else np.zeros(3)
        if q["force_before_increment"]:
            f0 = -k * xi - g * vm
            advanced = xi + vm * dt
        else:
            advanced = xi + vm * dt
            f0 = -k * advanced - g * vm
        if not limited:
            return f0, advanced
        load = f_n if q["signed_load"] else max(f_n, 0.0)
        f_s = mu * load
        fmag = math.sqrt(f0 @ f0)
        if fmag <= f_s:
            return f0, advanced
        f_d = mu * phi * load
        t_hat = f0 / fmag if fmag > 0.0 else np.zeros(3)
        f = f_d * t_hat
        return f, -(f + g * vm) / k

    # -- §3.2 / §5.1: the acceleration of i due to j -----------------------------------------------------
    def pair(self, i, j, dt):
        d_vec = self.x[i] - self.x[j]
        d = math.sqrt(d_vec @ d_vec)
        n = d_vec * (1.0 / d) if self.normal_by_inverse else d_vec / d
        delta = 2.0 * R - d
        bonded = self.bonded[i, j]
        if not bonded and delta <= 0.0:
            self.hist[i, j] = 0.0
            return np.zeros(3), np.zeros(3)
        p = self.b if bonded else self.c
        store = self.bond_hist if bonded else self.hist
        arm = R - 0.5 * delta
        v_n = -((self.v[i] - self.v[j]) @ n)
        f_n = p["k_n"] * delta + p["gamma_n"] * v_n
        v_c = self.v[i] - self.v[j] + arm * np.cross(n, self.w[i]) + arm * np.cross(n, self.w[j])
        v_t = v_c - (v_c @ n) * n
        v_r = -arm * (np.cross(n, self.w[i]) - np.cross(n, self.w[j]))
        v_o = R * ((self.w[i] - self.w[j]) @ n) * n
        out = []
        for m, (vm, key) in enumerate(((v_t, "t"), (v_r, "r"), (v_o, "o"))):
            f, store[i, j, m] = self.shear(store[i, j, m].copy(), n, vm, p[f"k_{key}"], p[f"gamma_{key}"],
                                           p.get(f"mu_{key}", 0.0), p.get(f"phi_{key}", 1.0), f_n, dt,
                                           key == "o", not bonded)
            out.append(f)
        f_t, f_r, f_o = out
        roll_arm = R if self.q["rolling_arm_r"] else arm
        force = f_n * n + f_t
        torque = -arm * np.cross(n, f_t) + roll_arm * np.cross(n, f_r) + R * f_o
        return force / MASS, torque / INERTIA

    def accelerations(self, dt):
        n = len(self.x)
        a = np.zeros((n, 3))
        alpha = np.zeros((n, 3))
        for i in range(n):
            for j in range(n):
                if i != j:
                    ai, al = self.pair(i, j, dt)
                    a[i] += ai
                    alpha[i] += al
        return a, alpha

    # -- §10: rotational_velocity_verlet_half ------------------------------------------------------------
    def run(self, steps, dt):
        if self.q["leapfrog_start"]:
            a, alpha = self.accelerations(dt)
            self.v -= 0.5 * dt * a
            self.w -= 0.5 * dt * alpha
            a, alpha = self.accelerations(dt)
        else:
            # the fix: a_0 from a start that advances no spring, then velocity Verlet's first half-kick
            a, alpha = self.accelerations(0.0)
            self.v -= 0.5 * dt * a
            self.w -= 0.5 * dt * alpha
        for _ in range(steps):
            self.v += a * dt
            self.x += self.v * dt
            self.w += alpha * dt
            a, alpha = self.accelerations(dt)
        self.a, self.alpha = a, alpha


def engine_run(x, v, w, contact, steps, dt, physics, bonds=None, bond=None):
    tables = {"run": {"dt": dt}, "contact": contact, "model": {"physics": physics}}
    kw = {}
    if bonds is not None:
        tables["neck"] = {f"{k}_bond": val for k, val in bond.items()}
        kw["necks"] = np.array(bonds)
    sim = Simulation(make_scene(tables, np.array(x, float), v=np.array(v, float), w=np.array(w, float),
                                r_part=R, rho=RHO, **kw), threads=1)
    sim.run(steps)
    s = sim.state.particles
    # The engine stores full-step velocities; the leapfrog's half-step ones are half a kick behind.
    v_half = s.v - 0.5 * dt * s.f / s.mass[:, None]
    w_half = s.w - 0.5 * dt * s.tq / s.inertia[:, None]
    return s.x.copy(), v_half, w_half


def _rel(a, b, scale):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(scale)))


TWO = dict(x=[[0.0, 0.0, 0.0], [0.0, 2.00001 * R, 0.0]])
SETUPS = {
    # validation 01-04: particle 0 hits particle 1 at rest; 1e-11 s covers the whole contact (3.1 ps)
    "01_head_on": dict(TWO, v=[[0, 1, 0], [0, 0, 0]], w=[[0, 0, 0], [0, 0, 0]], contact=UNDAMPED, dt=1e-13,
                       steps=100),
    "02_damped": dict(TWO, v=[[0, 1, 0], [0, 0, 0]], w=[[0, 0, 0], [0, 0, 0]], contact=CONTACT, dt=1e-13,
                      steps=100),
    "03_oblique": dict(TWO, v=[[1 / math.sqrt(2), 1 / math.sqrt(2), 0], [0, 0, 0]], w=[[0, 0, 0], [0, 0, 0]],
                       contact=CONTACT, dt=1e-13, steps=100),
    "04_spinning": dict(TWO, v=[[0, 1, 0], [0, 0, 0]], w=[[0, 0, 1e8], [0, 0, 0]], contact=CONTACT, dt=1e-13,
                        steps=100),
    # validation 06/09: the L-shaped trimer, necks 0-1 and 1-2, here with k_bond = 1e3 so that 2000 steps of
    # 1e-14 s span a period; undamped (06's gamma = 0) and damped (09's gamma_n_bond = 1.25e-8)
    "06_trimer": dict(x=[[0, 0, 0], [0, 2 * R, 0], [2 * R, 2 * R, 0]], v=[[1, 0, 0], [0, 0, 0], [0, 1, 0]],
                      w=np.zeros((3, 3)), contact=CONTACT, dt=1e-14, steps=2000, bonds=[[0, 1], [1, 2]],
                      bond=dict(k_n=1e3, gamma_n=0.0, k_t=1e3, gamma_t=0.0, k_r=1e3, gamma_r=0.0, k_o=1e3,
                                gamma_o=0.0)),
    "09_trimer_damped": dict(x=[[0, 0, 0], [0, 2 * R, 0], [2 * R, 2 * R, 0]],
                             v=[[1, 0, 0], [0, 0, 0], [0, 1, 0]], w=np.zeros((3, 3)), contact=CONTACT,
                             dt=1e-14, steps=2000, bonds=[[0, 1], [1, 2]],
                             bond=dict(k_n=1e3, gamma_n=1.25e-8, k_t=1e3, gamma_t=2.5e-9, k_r=1e3,
                                       gamma_r=6.25e-10, k_o=1e3, gamma_o=6.25e-10)),
}


def _transcribe(setup, fixes, normal_by_inverse=False):
    t = Transcription(setup["x"], setup["v"], setup["w"], setup["contact"], setup.get("bonds", ()),
                      setup.get("bond"), fixes, normal_by_inverse)
    t.run(setup["steps"], setup["dt"])
    return t


@pytest.mark.parametrize("name", sorted(SETUPS))
@pytest.mark.parametrize("physics", ["reference", "corrected"])
def test_engine_matches_the_transcription(name, physics):
    if (name, physics) == ("02_damped", "reference"):
        pytest.skip("round-off decides the published code's result here: test_reference_q2_head_on_depends_on_round_off")
    setup = SETUPS[name]
    t = _transcribe(setup, REFERENCE if physics == "reference" else CORRECTED)
    x, v, w = engine_run(setup["x"], setup["v"], setup["w"], setup["contact"], setup["steps"], setup["dt"],
                         physics, setup.get("bonds"), setup.get("bond"))
    x0 = np.array(setup["x"], float)
    assert _rel(x - x0, t.x - x0, t.x - x0) < 1e-10
    assert _rel(v, t.v, t.v) < 1e-10
    if np.any(t.w):
        assert _rel(w, t.w, t.w) < 1e-10
    else:
        assert not np.any(w)


@pytest.mark.parametrize("name", ["03_oblique", "04_spinning"])
def test_the_two_physics_differ_on_oblique_and_spinning_impacts(name):
    # Otherwise the test above could not tell them apart: the published and the corrected model part by
    # far more than its tolerance wherever friction and rotation act (issue 19: up to 37 % in E_rot).
    setup = SETUPS[name]
    ref = _transcribe(setup, REFERENCE)
    fixed = _transcribe(setup, CORRECTED)
    e_rot = [0.5 * INERTIA * float(np.sum(t.w ** 2)) for t in (ref, fixed)]
    assert abs(e_rot[0] / e_rot[1] - 1.0) > 1e-3


def test_reference_q2_head_on_depends_on_round_off():
    """The published Coulomb rule (Q2) on the damped head-on impact (validation 02) is ill-conditioned.

    As the contact ends, the damped normal force turns negative. The sliding velocity of a head-on impact is
    zero up to round-off in n, yet the published rule returns mu phi f_n t_hat, a force of full size
    |mu f_n| along the direction t_hat of a round-off-sized trial force. So the result depends on the last
    bit of n: two transcriptions of the same equation, n = d/|d| as one division or as d * (1/|d|), part by
    0.5 % in the final positions. The engine (which multiplies by the inverse) follows the second to 1e-10,
    and with the Coulomb load clamped (model.coulomb_limit = "corrected") the ambiguity is gone.
    """
    setup = SETUPS["02_damped"]
    by_division = _transcribe(setup, REFERENCE)
    by_inverse = _transcribe(setup, REFERENCE, normal_by_inverse=True)
    x0 = np.array(setup["x"], float)
    assert _rel(by_division.x - x0, by_inverse.x - x0, by_division.x - x0) > 1e-3
    x, v, w = engine_run(setup["x"], setup["v"], setup["w"], setup["contact"], setup["steps"], setup["dt"],
                         "reference")
    assert _rel(x - x0, by_inverse.x - x0, by_inverse.x - x0) < 1e-10
    assert _rel(v, by_inverse.v, by_inverse.v) < 1e-10
    clamped = dict(REFERENCE, signed_load=False)
    t = _transcribe(setup, clamped)
    tables = {"run": {"dt": setup["dt"]}, "contact": setup["contact"],
              "model": {"physics": "reference", "coulomb_limit": "corrected"}}
    sim = Simulation(make_scene(tables, x0, v=np.array(setup["v"], float), r_part=R, rho=RHO), threads=1)
    sim.run(setup["steps"])
    assert _rel(sim.state.particles.x - x0, t.x - x0, t.x - x0) < 1e-10
