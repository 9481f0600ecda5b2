"""The engine's cache order of the primaries (engine/ordering.py) is invisible: a run with it equals the run
without it, after the order is undone, up to the round-off of summing each primary's forces in another order;
a resumed run continues bit for bit; the outputs name the scene's primaries."""

from __future__ import annotations

import numpy as np
import pytest

from sootdem_cli.deck.load import load_deck
from sootdem_cli.engine import ordering, simulation
from sootdem_cli.engine.effects import anchor
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.io.aggregates import Aggregate, write_aggregate
from sootdem_cli.modes import run_deck
from sootdem_cli.scene.build import make_scene
from sootdem_cli.scene.geometry import substrate_triangles
from sootdem_cli.scene.necks import insert_necks, keep_fraction
from tests.test_resume import _datasets

R = 14e-9
EPS = np.finfo(float).eps
TABLES = {"run": {"dt": 5e-14, "r_verlet": 70e-9}, "contact": {}, "neck": {}, "vdw": {"A": 1e-19, "h0": 1e-9},
          "coating": {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 178571429.0}}


def shuffled_aggregate(n=60, seed=4):
    """A tunable aggregate in a random order, so that the cache order is far from the identity."""
    from sootdem_cli.scene.tunable import tunable_aggregate

    x, _, _ = tunable_aggregate(n, 1.78, 1.3, R, rng=seed)
    return x[np.random.default_rng(seed).permutation(len(x))]


def scene_with_everything(substrate=False):
    """Contacts, necks (with breaking strengths), van der Waals, coating, an anchor spring and a load pushing
    two primaries apart: every per-primary array and every index the engine holds."""
    x = shuffled_aggregate()
    x = x - x.mean(axis=0)
    r = np.full(len(x), R)
    necks = keep_fraction(insert_necks(x, r, 1e-9).necks, 0.7, np.random.default_rng(1))
    tables = {**TABLES, "anchor": {"primary": 7, "k": 0.05, "point_x": float(x[7, 0]) + 2e-9}}
    kwargs = {}
    if substrate:
        tables["substrate"] = {"A": 1e-19, "h0": 1e-9}
        x[:, 2] += 1.05 * R - x[:, 2].min()
        kwargs["substrate_tris"] = substrate_triangles(2e-6)
    scene = make_scene(tables, x, r, necks=necks, neck_strength=np.full(len(necks), 2e-19),
                       applied_load=(2e-9, 3, 41), **kwargs)
    scene.v[:] = np.random.default_rng(2).normal(scale=0.3, size=scene.v.shape)
    return scene


def test_relabel_and_back_is_the_identity():
    """Sorting a running state and then undoing the sort restores every array bit for bit: list, history
    (signs of the swapped pairs' springs), necks, bodies, index slots."""
    sim = Simulation(scene_with_everything(substrate=True), cache_order=False)
    sim.switch_on(simulation.p.EFF_APPLIED)
    sim.run(300)
    before = {k: v.copy() for k, v in sim.state.arrays().items()}
    assert (sim.state.pairs.hist != 0).any() and (sim.state.necks.hist != 0).any()
    order = ordering.graph_order(sim.state.pairs)
    assert (order != np.arange(len(order))).any()
    swapped = ordering.relabel(sim.state, order)
    assert swapped.any()
    assert int(sim.state.params.IP[simulation.p.APPLIED_I]) == int(np.nonzero(order == 3)[0][0])
    assert int(sim.state.params.P[anchor.PRIMARY]) == int(np.nonzero(order == 7)[0][0])
    back = np.empty_like(order)
    back[order] = np.arange(len(order))
    ordering.relabel(sim.state, back)
    after = sim.state.arrays()
    assert before.keys() == after.keys()
    for name in before:
        if name == "necks.ij":
            continue
        np.testing.assert_array_equal(before[name], after[name], err_msg=name)
    # Every array keeps the layout the compiled kernels were specialised for.
    for name, array in sim.state.arrays().items():
        assert array.flags.c_contiguous, name
    # Swapped twice: the necks are back in their own orientation.
    np.testing.assert_array_equal(before["necks.ij"], after["necks.ij"])


# Roundings in one pair term's arithmetic that the other order of a pair (i, j) -> (j, i) may change (the
# relative velocities, the spring's rotation and the force: a generous count of the operations in
# kernels/pair.py spring_pair and kernels/shear.py shear_mode on one spring component).
ROUNDINGS = 16


def _bounds(sim, steps, peak_force):
    """How far two runs may drift apart in ``steps`` steps when each evaluation sums every primary's forces
    in another order: (positions, velocities, springs, stored and booked energies), each relative to its
    largest magnitude; to first order in the feedback of the differences through the springs.

    - A force component of a primary is a sum of m terms; in any order its error is at most gamma_m = m eps /
      (1 - m eps) times the sum of their magnitudes (Higham, Accuracy and Stability of Numerical
      Algorithms, §4.2): at most gamma_m F, F the largest force of the run (``peak_force``), plus
      ROUNDINGS eps F for a term computed from a swapped pair.
    - The drift x + v dt may round the other way: one ulp a step, steps eps |x| in all; through the stiffest
      spring k of the scene that is a force error k steps eps |x|.
    - A primary of mass M gains a velocity error of at most dt / M times these a step (``steps`` of them),
      and its position that times dt a step; a spring integrates its relative velocity (two velocities and
      two spins, each at most that error) and ROUNDINGS roundings a step that may differ.
    - A stored or booked energy adds up to one term per pair or primary each step (ROUNDINGS roundings each),
      and moves with the state by at most twice the relative error of a velocity, spring or position.

    It assumes the dynamics does not amplify a difference beyond this first feedback: a short run at a
    stable step, no contact that opens in one run and not the other."""
    q = sim.state.particles
    P = sim.state.params.P
    p = simulation.p
    per_primary = np.diff(sim.state.pairs.row_start) + np.bincount(sim.state.pairs.nbr, minlength=sim.n)
    per_primary += np.bincount(sim.state.necks.ij.ravel(), minlength=sim.n)
    m = int(per_primary.max()) + 4  # + the field forces: substrate, applied load, anchor, coating sphere
    gamma = m * EPS / (1 - m * EPS) + ROUNDINGS * EPS
    k_max = max(float(P[block + k]) for block in (p.CONTACT, p.BOND, p.SUBSTRATE, p.TIP)
                for k in (p.K_N, p.K_T, p.K_R, p.K_O))
    x_max = float(np.abs(q.x).max())
    v_max = float(np.abs(q.v).max())
    xi_max = float(np.abs(sim.state.necks.hist).max())
    dt = sim.scene.dt
    rounding = steps * EPS * x_max
    dv = steps * dt * (gamma * peak_force + k_max * rounding) / float(q.mass.min())
    dx = rounding + steps * dt * dv
    dxi = steps * ROUNDINGS * EPS * xi_max + steps * dt * 4 * dv
    terms = len(sim.state.pairs.nbr) + sim.n
    energies = (steps + terms) * ROUNDINGS * EPS + 2 * (dv / v_max + dxi / xi_max + dx / x_max)
    return dx / x_max, dv / v_max, dxi / xi_max, energies


@pytest.fixture
def any_gain(monkeypatch):
    """Take the cache order whenever it is better at all (a small aggregate gains less than a large one)."""
    monkeypatch.setattr(simulation, "CACHE_ORDER_GAIN", 1.0)


@pytest.mark.parametrize("substrate", [False, True])
@pytest.mark.parametrize("threads", [1, 2])
def test_cache_order_equals_the_scene_order(substrate, threads, any_gain):
    steps = 400
    plain = Simulation(scene_with_everything(substrate), threads=threads, cache_order=False)
    sorted_ = Simulation(scene_with_everything(substrate), threads=threads, cache_order=True)
    assert sorted_._order is not None and (sorted_._order != np.arange(sorted_.n)).any()
    peak_force = 0.0
    for k in range(0, steps, 50):
        if k == steps // 2:
            for sim in (plain, sorted_):
                sim.switch_on(simulation.p.EFF_APPLIED)
        for sim in (plain, sorted_):
            sim.run(50)
        peak_force = max(peak_force, float(np.abs(plain.state.particles.f).max()))
    bound_x, bound_v, bound_springs, bound_sums = _bounds(plain, steps, peak_force)
    assert np.abs(sorted_.positions - plain.positions).max() <= bound_x * np.abs(plain.positions).max()
    assert np.abs(sorted_.velocities - plain.velocities).max() <= bound_v * np.abs(plain.velocities).max()
    assert (np.abs(sorted_.neck_history - plain.neck_history).max()
            <= bound_springs * np.abs(plain.neck_history).max())
    # The neck and pair bookkeeping is integer: the same necks, in the same order, named by the same primaries.
    np.testing.assert_array_equal(sorted_.necks, plain.necks)
    np.testing.assert_array_equal(sorted_.neck_alive, plain.neck_alive)
    np.testing.assert_array_equal(sorted_.neck_breaks()[0], plain.neck_breaks()[0])
    np.testing.assert_array_equal(sorted_.radii, plain.radii)
    assert sorted_.parameter(anchor.PRIMARY) == 7
    assert sorted_.counters() == plain.counters()
    e_plain, e_sorted = plain.energies(), sorted_.energies()
    scale = max(abs(v) for v in e_plain.values())
    for name in e_plain:
        assert abs(e_sorted[name] - e_plain[name]) <= bound_sums * scale, name


def test_resumed_sorted_run_continues_bit_for_bit(monkeypatch):
    """Renewed orders included: every check sorts again here (decay threshold 0), each time into an order that
    depends on the positions at the picometre scale, so that every renewal permutes again."""
    monkeypatch.setattr(simulation, "CACHE_ORDER_CHECK_STEPS", 70)
    monkeypatch.setattr(simulation, "CACHE_ORDER_DECAY", 0.0)
    monkeypatch.setattr(simulation, "new_order",
                        lambda sim: np.argsort(np.modf(sim.state.particles.x[:, 0] / 1e-13)[0], kind="stable"))
    whole = Simulation(scene_with_everything(), cache_order=True)
    first = whole._order.copy()
    whole.run(300)
    assert (whole._order != first).any()  # sorted again on the way
    saved = whole.checkpoint_arrays()
    whole.run(250)
    # A fresh simulation of the same scene, even one that would keep the scene's order, takes the saved order.
    for cache_order in (True, False):
        resumed = Simulation(scene_with_everything(), cache_order=cache_order)
        resumed.restore({k: v.copy() for k, v in saved.items()})  # restore takes the arrays, not copies
        resumed.run(100)
        resumed.run(150)
        np.testing.assert_array_equal(resumed.positions, whole.positions)
        np.testing.assert_array_equal(resumed.velocities, whole.velocities)
        np.testing.assert_array_equal(resumed.neck_history, whole.neck_history)
        assert resumed.energies() == whole.energies()


def test_small_scenes_keep_the_scene_order():
    sim = Simulation(scene_with_everything())
    assert sim._order is None and not sim.cache_order
    assert "_order" not in sim.checkpoint_arrays()
    assert sim.positions.base is sim.state.particles.x  # a view, not a copy


DECK = """
mode = "{mode}"
[run]
dt = 5e-14
t_tot = {t_tot}
n_dumps = 4
r_verlet = 70e-9
rng_seed = 3
[aggregate]
path = "{agg}"
[contact]
[neck]
frac_necks = 0.7
[vdw]
{extra}
"""
EXTRA = {
    "restructure": "[coating]\nf_coat_max = 1e-10\nf_coat_cutoff = 56e-9\nf_coat_drop_rate = 178571429.0\n",
    "deform": "[deform]\napplied_force_magnitude = 2e-9\nrelax_time = 5e-12\n",
}


@pytest.mark.physics
@pytest.mark.parametrize("mode", ["restructure", "deform"])
def test_outputs_name_the_scene_primaries(tmp_path, monkeypatch, any_gain, mode):
    """A whole run with the cache order (forced on for a small aggregate) writes the outputs of the run
    without it: the same primaries in the same rows, the same necks, the same pulled pair."""
    agg = tmp_path / "agg.h5"
    write_aggregate(agg, Aggregate(positions=shuffled_aggregate(), radii=np.full(60, R)), type="h5")
    deck = tmp_path / "deck.toml"
    deck.write_text(DECK.format(mode=mode, agg=agg, t_tot=1e-11 if mode == "restructure" else 2e-11,
                                extra=EXTRA[mode]))
    sims = []
    init = Simulation.__init__

    def remember(self, *args, **kwargs):
        init(self, *args, **kwargs)
        sims.append(self)

    monkeypatch.setattr(Simulation, "__init__", remember)
    run_deck(load_deck(deck), tmp_path / "plain", quiet=True)
    plain = sims[0]  # the run's own (deform then starts the unloaded twin)
    monkeypatch.setattr(simulation, "CACHE_ORDER_MIN_PARTICLES", 2)
    first = len(sims)
    run_deck(load_deck(deck), tmp_path / "sorted", quiet=True)
    sorted_ = sims[first]
    assert plain._order is None and (sorted_._order != np.arange(sorted_.n)).any()
    # The largest force at the end stands in for the run's largest (the aggregate only relaxes).
    bound_x, bound_v, _, bound_energies = _bounds(plain, plain.step, float(np.abs(plain.state.particles.f).max()))
    a, b = _datasets(tmp_path / "plain/trajectory.h5"), _datasets(tmp_path / "sorted/trajectory.h5")
    assert a.keys() == b.keys()
    counts = ("coordination_number", "neck_count")
    energy_scale = max(np.abs(a[name]).max() for name in a if name.startswith("observables/")
                       and name.endswith("/value") and not any(c in name for c in (*counts, "radius_of_gyration",
                                                                                 "energy_balance_error")))
    neck_scale = np.abs(a.get("connectivity/neck_data/strain_energy/value", np.zeros(1))).max()
    for name in a:
        if a[name].dtype.kind in "iub" or any(c in name for c in counts) or not name.endswith("/value"):
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
            continue
        if name.startswith("particles/"):
            tol = (bound_x if "position" in name or "radius" in name else bound_v) * np.abs(a[name]).max()
        elif "radius_of_gyration" in name:
            tol = bound_x * np.abs(a[name]).max()
        elif "energy_balance_error" in name:
            tol = bound_energies
        elif name.startswith("connectivity/neck_data/"):
            tol = bound_energies * neck_scale
        else:
            tol = bound_energies * energy_scale
        assert np.abs(b[name] - a[name]).max() <= tol, name
