"""Multiple time stepping split by distance (run.soft_split): the soft forces within the split gap of contact
act at every step, the rest as run.soft_interval-fold impulses (forces.soft_split_weight)."""

from __future__ import annotations

import math

import numpy as np

from sootdem_cli.engine.forces import soft_split_weight
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.modes.driver import energy_scale
from sootdem_cli.scene.build import SOFT_SPLIT_R, make_scene

R = 14e-9
COATING = {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 1.78571429e8}


def test_split_weight_is_a_smooth_step_from_contact_to_the_split_gap():
    split = 2e-9
    assert soft_split_weight(-1e-9, split) == 1.0 and soft_split_weight(0.0, split) == 1.0
    assert soft_split_weight(split, split) == 0.0 and soft_split_weight(3 * split, split) == 0.0
    assert abs(soft_split_weight(0.5 * split, split) - 0.5) < 1e-15
    g = np.linspace(0.0, split, 2001)
    s = np.array([soft_split_weight(x, split) for x in g])
    assert np.all(np.diff(s) <= 0.0)
    # The switch is C2: its slope and curvature vanish at both ends, so the far share adds no kink to the force.
    h = g[1] - g[0]
    slope = np.diff(s) / h
    curvature = np.diff(s, 2) / h ** 2
    assert abs(slope[0]) * split < 1e-5 and abs(slope[-1]) * split < 1e-5
    # (Curvature 60 u (1 - u) (1 - 2 u) / split^2: 0.03 at the first grid point, 5.8 at its peak.)
    assert abs(curvature[0]) * split ** 2 < 0.05 and abs(curvature[-1]) * split ** 2 < 0.05
    assert abs(curvature).max() * split ** 2 > 5.0
    assert slope.min() * split > -1.9  # the steepest slope of the quintic step is 15/8


def dimer_with_neighbour(soft_interval, soft_split=None, steps=20000):
    """A necked dimer at rest and a free third primary 4 nm from it, pulled in by van der Waals and the
    coating; necks and contacts lagged-damped, as in the published decks. Returns the simulation and the
    ledger's balance error as the runs report it (against every energy the ledger holds)."""
    x = np.array([[0.0, 0.0, 0.0], [2.0 * R, 0.0, 0.0], [1.0 * R, 2.0 * R * math.sqrt(0.75) + 4e-9, 0.0]])
    run = {"dt": 5e-14, "soft_interval": soft_interval, "r_verlet": 70e-9}
    if soft_split is not None:
        run["soft_split"] = soft_split
    tables = {"run": run, "contact": {}, "neck": {}, "vdw": {"A": 1e-19, "h0": 1e-9}, "coating": dict(COATING)}
    sim = Simulation(make_scene(tables, x, necks=np.array([[0, 1]])))
    e0 = sim.energies()["total"]
    sim.run(steps)
    e = sim.energies()
    return sim, (e["total"] - e0) / energy_scale(e)


def test_default_split_gap_is_a_tenth_of_r_part():
    sim = Simulation(make_scene({"run": {"dt": 5e-14, "soft_interval": 5}, "vdw": {}}, np.zeros((1, 3))))
    from sootdem_cli.engine import params as p

    assert sim.scene.P[p.SOFT_SPLIT] == SOFT_SPLIT_R * R
    exact = Simulation(make_scene({"run": {"dt": 5e-14}, "vdw": {}}, np.zeros((1, 3))))
    assert exact.scene.P[p.SOFT_SPLIT] == 0.0  # soft_interval = 1: nothing to split, plain velocity Verlet


def test_split_removes_the_energy_error_of_impulses_on_necked_pairs():
    """Impulses of the soft forces that act across a neck (van der Waals saturated at h0, the coating at its
    plateau) jolt the stiff bond; the damping turns the jolt into heat that no force did work for, and the
    ledger's balance breaks by a share of the dissipation that grows with k. Within the split gap those
    forces act at every step, and the balance is that of plain velocity Verlet again."""
    _, exact = dimer_with_neighbour(1)
    _, unsplit = dimer_with_neighbour(10, soft_split=0.0)
    split_sim, split = dimer_with_neighbour(10, soft_split=0.1 * R)
    # Measured: 7e-10 at k = 1; at k = 10 3.6e-4 unsplit, 1.6e-6 split (the far pair's impulses are left).
    assert abs(exact) < 1e-8
    assert abs(unsplit) > 1e-4
    assert abs(split) < 0.02 * abs(unsplit)
    # The far pairs still get impulses only: van der Waals across the neck is evaluated at every step, between
    # the dimer and the third primary (4 nm away, beyond the 1.4 nm split gap) every 10th (and all three at the
    # evaluation before the first step).
    assert split_sim.counters()["vdw"] == 3 + 20000 + 2 * 2000


def test_soft_forces_within_the_split_gap_equal_those_of_every_step():
    """Touching and necked pairs are inside the split gap: a dimer with nothing farther away moves with
    soft_interval = 10 exactly as with 1, up to the order of the force sums."""
    x = np.array([[0.0, 0.0, 0.0], [2.0 * R, 0.0, 0.0]])
    v = np.array([[0.0, 3.0, 0.0], [1.0, 0.0, 0.0]])
    runs = []
    for k in (1, 10):
        tables = {"run": {"dt": 5e-14, "soft_interval": k, "r_verlet": 70e-9}, "neck": {}, "vdw": {},
                  "coating": dict(COATING)}
        sim = Simulation(make_scene(tables, x, v=v, necks=np.array([[0, 1]])))
        sim.run(5000)
        runs.append(sim)
    np.testing.assert_allclose(runs[1].state.particles.x, runs[0].state.particles.x, rtol=0, atol=1e-21)
    np.testing.assert_allclose(runs[1].state.particles.v, runs[0].state.particles.v, rtol=1e-9, atol=1e-12)


def test_a_primary_resting_on_the_substrate_no_longer_trembles():
    """Without the split, a primary resting on the substrate under multiple time stepping trembles by up to
    one impulse k dt F / m (docs/accuracy.md); in contact it is inside the split gap, so its van der Waals
    force acts at every step: released at contact, it settles as with soft_interval = 1, to round-off."""
    tri = np.array([[[-50 * R, -50 * R, 0], [50 * R, -50 * R, 0], [50 * R, 50 * R, 0]],
                    [[50 * R, 50 * R, 0], [-50 * R, 50 * R, 0], [-50 * R, -50 * R, 0]]])
    runs = {}
    for k, split in ((1, None), (10, 0.0), (10, None)):
        run = {"dt": 5e-14, "soft_interval": k}
        if split is not None:
            run["soft_split"] = split
        tables = {"run": run, "substrate": {"A": 1e-19}}
        sim = Simulation(make_scene(tables, [[0.3 * R, -0.2 * R, R]], substrate_tris=tri))
        sim.run(100000)
        runs[(k, split)] = sim.state.particles
    exact, unsplit, split = runs[(1, None)], runs[(10, 0.0)], runs[(10, None)]
    assert abs(unsplit.v[0, 2]) > 100.0 * abs(exact.v[0, 2])
    np.testing.assert_allclose(split.x, exact.x, rtol=0, atol=1e-22)
    np.testing.assert_allclose(split.v, exact.v, rtol=0, atol=1e-9 + 1e-3 * abs(exact.v[0, 2]))
