"""The effects registry (sootdem_cli/engine/effects/) and the engine agree: every effect bit, kernel counter
and energy name is owned by exactly one effect (or shared on purpose), every effect table of the schema has
its module, and a deck switches on exactly the bits of the effects whose tables it has."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sootdem_cli.deck.schema import EFFECT_TABLES
from sootdem_cli.engine.effects import (COUNTER_NAMES, EFFECT_NAMES, EFFECTS, FIELD_EFFECTS, LOOP_COUNTERS,
                                       SHARED_ENERGIES, pack_effects)
from sootdem_cli.engine import params as p
from sootdem_cli.engine.energy import STORED_NAMES
from sootdem_cli.scene.build import make_scene, pack_parameters
from sootdem_cli.scene.scene import new_parameter_vectors


def owners(attribute: str) -> dict:
    found: dict = {}
    for effect in EFFECTS:
        for item in getattr(effect, attribute):
            found.setdefault(item, []).append(effect.__name__.rsplit(".", 1)[1])
    return found


def test_every_effect_bit_has_one_owner():
    by_bit = owners("BITS")
    assert all(len(o) == 1 for o in by_bit.values()), {EFFECT_NAMES[b]: o for b, o in by_bit.items() if len(o) > 1}
    # ... none of them is a behaviour bit of the run (dashpots, soft table, the [model] switches)
    behaviour = [v for k, v in vars(p).items() if k.startswith("REF_") or k in ("LAGGED_DASHPOTS", "SOFT_TABLE")]
    assert not set(by_bit) & set(behaviour)
    assert all(bin(bit).count("1") == 1 for bit in by_bit)


def test_registry_only_effects_take_free_extension_slots_and_bits():
    """A field effect picks its parameter slots and bit from params.EXTENSION_*: never one another's, never a
    named slot of the engine."""
    taken: set = set()
    for effect in FIELD_EFFECTS:
        assert set(effect.SLOTS) <= set(p.EXTENSION_SLOTS) and not set(effect.SLOTS) & taken, effect.__name__
        taken |= set(effect.SLOTS)
        assert effect.BITS[0] in p.EXTENSION_BITS
        assert len(effect.COUNTERS) == 1 and len(effect.ENERGIES) == 1
    named = [v for k, v in vars(p).items() if k.isupper() and isinstance(v, int) and v < p.N_P and k[:2] not in
             ("K_", "G_", "MU", "PH") and k not in ("BLOCK", "CONTACT", "BOND", "SUBSTRATE", "TIP")]
    assert max(named) < p.EXTENSION_SLOTS.start


def test_every_counter_has_one_owner():
    by_name = owners("COUNTERS")
    assert set(by_name) | set(LOOP_COUNTERS) == set(COUNTER_NAMES)
    assert not set(by_name) & set(LOOP_COUNTERS)
    assert all(len(o) == 1 for o in by_name.values()), by_name


def test_every_energy_has_one_owner_or_is_shared():
    by_name = owners("ENERGIES")
    assert set(by_name) | set(SHARED_ENERGIES) == set(STORED_NAMES) | set(p.LEDGER_NAMES)
    assert not set(by_name) & set(SHARED_ENERGIES)
    assert all(len(o) == 1 for o in by_name.values()), by_name


def test_every_effect_table_has_its_module():
    tables = [effect.TABLE for effect in EFFECTS if effect.TABLE is not None]
    assert sorted(tables) == sorted(EFFECT_TABLES)
    # The effects without a table are placed by the scene from a mode's arguments.
    assert all(hasattr(effect, "place") for effect in EFFECTS if effect.TABLE is None)


TABLES = {"contact": {}, "neck": {"psi_n": 1e-16}, "vdw": {}, "coating": {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9,
          "f_coat_drop_rate": 178571429.0, "wet_substrate": True}, "substrate": {}, "tip": {},
          "anchor": {"primary": 1, "k": 0.05}}


@pytest.mark.parametrize("table", sorted(TABLES))
def test_a_table_switches_on_only_its_own_effects_bits(table):
    """Each effect alone: its table sets its main bit and no bit of another module; an absent table writes
    nothing."""
    effect = next(e for e in EFFECTS if e.TABLE == table)
    P, IP = new_parameter_vectors()
    P0, IP0 = P.copy(), IP.copy()
    assert pack_effects({"run": {}}, P, IP, 14e-9, 70e-9) == 0
    assert np.array_equal(P, P0) and np.array_equal(IP, IP0)
    flags = pack_effects({table: TABLES[table]}, P, IP, 14e-9, 70e-9)
    own = 0
    for bit in effect.BITS:
        own |= bit
    assert flags & effect.BITS[0] and not flags & ~own
    assert not np.array_equal(P, P0)


def test_registry_packing_is_the_scene_packing():
    """The scene's vectors are the effects' slices plus the run-level slots; the mode-placed effects
    (walls, applied load, tip apex) reach their slots through make_scene's arguments."""
    tables = {"run": {"dt": 5e-14}, **TABLES}
    P, IP = pack_parameters(tables, 14e-9)
    Q, IQ = new_parameter_vectors()
    flags = pack_effects(tables, Q, IQ, 14e-9, 5 * 14e-9)
    assert IP[p.FLAGS] & flags == flags and IP[p.FLAGS] & p.EFF_SURF_COAT
    x = [[0.0, 0.0, 20e-9], [30e-9, 0.0, 20e-9]]
    scene = make_scene(tables, x, box=3e-7, tip_apex_z=5e-8, record_period=7, applied_load=(2e-9, 0, 1))
    assert scene.has(p.EFF_WALLS) and scene.P[p.BOX_HALF] == 1.5e-7 and scene.P[p.TIP_Z0] == 5e-8
    assert scene.IP[p.RECORD_PERIOD] == 7 and scene.P[p.APPLIED_F] == 2e-9
    assert (scene.IP[p.APPLIED_I], scene.IP[p.APPLIED_J]) == (0, 1)
    # The applied load is switched on by the run when it is due (Simulation.switch_on), not by the scene.
    assert not scene.has(p.EFF_APPLIED)


# -- the same physics checks for every effect ---------------------------------------------------------

R = 14e-9
PAIR_LAWS = [e for e in EFFECTS if hasattr(e, "pair_force")]
RUN = {"dt": 5e-14, "r_verlet": 70e-9}


def _name(effect) -> str:
    return effect.__name__.rsplit(".", 1)[1]


def numpy_pair_force(effect, d, P):
    """The published laws written out with numpy (model.md §7.1, §9.1), independently of the kernels."""
    if _name(effect) == "vdw":
        A, h0 = P[p.VDW_A], P[p.VDW_H0]
        d = np.maximum(d, 2 * R + h0)
        return 32.0 / 3.0 * A * d * R ** 6 / ((d ** 2 - 4 * R ** 2) ** 2 * d ** 4)
    fmax, dc, rate = P[p.COAT_FMAX], P[p.COAT_CUT], P[p.COAT_RATE]
    return fmax * (1.0 - np.tanh(rate * (d - dc))) / 2.0


def test_the_effects_with_a_pair_potential():
    assert sorted(_name(e) for e in PAIR_LAWS) == ["coating", "vdw"]


@pytest.mark.parametrize("effect", PAIR_LAWS, ids=_name)
def test_pair_force_is_minus_the_gradient_of_its_potential_and_the_numpy_law(effect):
    P, _ = pack_parameters({"run": RUN, effect.TABLE: TABLES[effect.TABLE]}, R)
    rc = P[effect.CUTOFF_SLOT]
    h = 1e-13
    for d in np.linspace(2 * R + 1.5e-9, rc - 1e-9, 30):
        force = effect.pair_force(d, R, R, P)
        # Attractive magnitude: F = +dU/dd (the potential rises towards zero with the distance).
        slope = (effect.pair_energy(d + h, R, R, P) - effect.pair_energy(d - h, R, R, P)) / (2 * h)
        assert slope == pytest.approx(force, rel=1e-5)
        assert force == pytest.approx(numpy_pair_force(effect, d, P), rel=1e-12)
    assert effect.pair_energy(rc, R, R, P) == pytest.approx(0.0, abs=1e-30)


def pair_simulation(table: str, d: float, **motion):
    from sootdem_cli.engine.simulation import Simulation

    x = [[0.0, 0.0, 0.0], [d, 0.0, 0.0]]
    necks = [[0, 1]] if table == "neck" else None
    return Simulation(make_scene({"run": RUN, table: TABLES[table]}, x, necks=necks, **motion))


@pytest.mark.parametrize("table", ["contact", "neck", "vdw", "coating"])
def test_pair_effects_obey_newtons_third_law(table):
    """Each pair effect alone on two primaries (touching and moving for the springs, 5 nm apart for the soft
    forces): equal and opposite forces."""
    d = 2 * R - 0.5e-9 if table in ("contact", "neck") else 2 * R + 5e-9
    sim = pair_simulation(table, d, v=[[0.0, 0.3, 0.0], [0.0, -0.2, 0.1]], w=[[1e7, 0.0, 2e7], [0.0, 0.0, 0.0]])
    f = sim.state.particles.f
    assert np.abs(f[0]).max() > 0
    np.testing.assert_allclose(f[0], -f[1], rtol=0, atol=1e-12 * np.abs(f[0]).max())


@pytest.mark.parametrize("effect", PAIR_LAWS, ids=_name)
def test_pair_effects_vanish_beyond_their_cutoff(effect):
    P, _ = pack_parameters({"run": RUN, effect.TABLE: TABLES[effect.TABLE]}, R)
    rc = P[effect.CUTOFF_SLOT]
    inside = pair_simulation(effect.TABLE, rc - 1e-9).state.particles.f
    outside = pair_simulation(effect.TABLE, rc + 1e-9).state.particles.f
    assert np.abs(inside).max() > 0 and not np.any(outside)


def test_the_spring_effects_are_those_of_the_deck_report():
    """The time-step check assembles the springs of the effects that declare SPRINGS; `sootdem check`'s
    per-spring report (deck/derived.py, below the registry) lists the same tables."""
    from sootdem_cli.deck.derived import SPRING_TABLES

    springs = {effect.TABLE: effect.SPRINGS for effect in EFFECTS if hasattr(effect, "SPRINGS")}
    assert set(springs) == set(SPRING_TABLES)
    assert {where for _, where in springs.values()} == {"touching", "necks", "wall"}


@pytest.mark.parametrize("table", sorted(TABLES))
def test_registry_and_dispatch_agree(table):
    """Each effect alone, stepped: the force evaluation runs the kernels the registry says it owns (its first
    counter grows) and no other effect's (their counters stay 0)."""
    from sootdem_cli.engine.simulation import Simulation
    from sootdem_cli.scene.geometry import substrate_triangles, tip_triangles

    effect = next(e for e in EFFECTS if e.TABLE == table)
    x = np.array([[0.0, 0.0, R + 1e-9], [2 * R - 0.2e-9, 0.0, R + 1e-9]])
    tables = {"run": RUN, table: TABLES[table]}
    if table == "coating":  # the wetted substrate needs its substrate: that effect's counter may grow too
        tables[table] = {k: v for k, v in TABLES[table].items() if k != "wet_substrate"}
    bodies = {"substrate_tris": substrate_triangles(7e-7)} if table == "substrate" else {}
    if table == "tip":
        bodies = {"tip_tris": tip_triangles(x[0] + [0.0, 0.0, R + 0.5e-9], R), "tip_apex_z": x[0, 2] + R + 0.5e-9}
    sim = Simulation(make_scene(tables, x, necks=[[0, 1]] if table == "neck" else None, **bodies))
    sim.run(20)
    counters = sim.counters()
    assert counters[effect.COUNTERS[0]] > 0, counters
    others = {name for e in EFFECTS if e is not effect for name in e.COUNTERS}
    # (a field effect that is off has no counter at all)
    assert all(counters.get(name, 0) == 0 for name in others), {k: v for k, v in counters.items() if k in others and v}


# -- field effects: the kernels of an effect that plugs in through the registry alone --------------------

def numpy_field(effect, x, P):
    """The anchor's law written out with numpy: F = -k (x_i - a) on the tied primary, U = k |x_i - a|^2 / 2."""
    assert _name(effect) == "anchor"
    i, k, a = int(P[effect.PRIMARY]), P[effect.K], P[effect.POINT:effect.POINT + 3]
    f = np.zeros_like(x)
    f[i] = -k * (x[i] - a)
    return f, 0.5 * k * np.sum((x[i] - a) ** 2)


@pytest.mark.parametrize("effect", FIELD_EFFECTS, ids=_name)
def test_field_force_is_minus_the_gradient_of_its_energy_and_the_numpy_law(effect):
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 30e-9, (5, 3))
    scene = make_scene({"run": RUN, effect.TABLE: TABLES[effect.TABLE]}, x)
    P = scene.P
    radius = scene.radius
    f = np.zeros_like(x)
    # Split into two ranges of primaries as two threads would: each primary gets its force once.
    n_eval = effect.field_force(0, 2, x, radius, P, f) + effect.field_force(2, 5, x, radius, P, f)
    assert n_eval >= 1
    expected, energy = numpy_field(effect, x, P)
    np.testing.assert_allclose(f, expected, rtol=1e-13, atol=0.0)
    assert effect.field_energy(x, radius, P) == pytest.approx(energy, rel=1e-13)
    h = 1e-12
    for i in range(len(x)):
        for c in range(3):
            up, down = x.copy(), x.copy()
            up[i, c] += h
            down[i, c] -= h
            slope = (effect.field_energy(up, radius, P) - effect.field_energy(down, radius, P)) / (2 * h)
            assert -slope == pytest.approx(f[i, c], rel=1e-6, abs=1e-9 * np.abs(f).max())


def test_the_anchor_conserves_energy_and_enters_the_time_step_check():
    """A primary oscillating on its anchor (beside a free one): the ledger balances, and the
    time-step check sees the spring (omega = sqrt(k / m) of a lone tied primary)."""
    from sootdem_cli.engine.simulation import Simulation
    from sootdem_cli.scene.checks import time_step_limits

    x = [[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0]]
    tables = {"run": RUN, "anchor": {"primary": 0, "k": 0.05, "point_x": -2e-9}}
    scene = make_scene(tables, x)
    assert scene.active_effects() == ["anchor spring"]
    assert scene.P[EFFECTS[-1].POINT:EFFECTS[-1].POINT + 3].tolist() == [-2e-9, 0.0, 0.0]   # y, z: the start
    omega = time_step_limits(scene).omega_max
    assert omega == pytest.approx(np.sqrt(0.05 / scene.mass[0]), rel=1e-6)
    sim = Simulation(scene)
    e0 = sim.energies()
    assert e0["anchor_elastic"] == pytest.approx(0.5 * 0.05 * 4e-18, rel=1e-12)
    sim.run(4000)
    e1 = sim.energies()
    assert sim.counters()["anchor"] == 4001   # every step and the evaluation before the first
    assert abs(e1["total"] - e0["total"]) < 1e-6 * e0["anchor_elastic"]
    assert e1["kinetic"] > 0.01 * e0["anchor_elastic"]


def test_an_anchor_on_a_primary_the_aggregate_lacks_is_a_deck_error():
    from sootdem_cli.errors import DeckError

    with pytest.raises(DeckError, match="anchor.primary"):
        make_scene({"run": RUN, "anchor": {"primary": 2, "k": 0.05}}, [[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0]])


def test_a_deck_with_an_anchor_runs_end_to_end(tmp_path):
    """`[anchor]` in a deck, through the same code path as `sootdem run`: the summary lists the effect and its
    counter, the trajectory records its energy in J, and the ledger balances."""
    import shutil

    import h5py

    from sootdem_cli import api

    repo = Path(__file__).resolve().parents[1]
    (tmp_path / "data").mkdir()
    shutil.copy(repo / "inputs" / "data" / "example_aggregate_150.txt", tmp_path / "data")
    deck = (repo / "inputs" / "restructure_example.toml").read_text() + "\n[anchor]\nprimary = 3\nk = 0.05\n"
    (tmp_path / "anchored.toml").write_text(deck)
    run = api.run(api.load_deck(tmp_path / "anchored.toml", ["run.t_tot=2e-12", "run.n_dumps=2"]),
                  tmp_path / "out")
    summary = run.summary
    assert "anchor spring" in summary["active_effects"]
    assert summary["counters"]["anchor"] == 41   # 40 steps and the first evaluation
    assert summary["energies"]["anchor_elastic"] >= 0.0 and summary["units"]["energies.anchor_elastic"] == "J"
    with h5py.File(run.trajectory_path) as h5:
        assert h5["observables/anchor_elastic/value"].attrs["unit"] == "J"
    assert abs(summary["energy_balance_error"]) < 1e-6
