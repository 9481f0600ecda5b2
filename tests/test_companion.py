"""Simulation.companion, deform's unloaded twin: bit for bit the simulation a checkpoint restore into a
simulation of the scene gives (what deform built before), while it shares the constants of the primaries and
the force buffers of the state it copies; and stepping the two one after the other changes neither."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from sootdem_cli.engine import params as p
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.scene.build import make_scene
from sootdem_cli.scene.geometry import substrate_triangles
from tests.test_threads import aggregate, restructure_scene

THREADS = [1] + ([2] if numba.config.NUMBA_NUM_THREADS >= 2 else [])


def assert_same_state(a: Simulation, b: Simulation):
    assert a.step == b.step
    got, want = a.checkpoint_arrays(), b.checkpoint_arrays()
    assert sorted(got) == sorted(want)
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    assert a.energies() == b.energies()


@pytest.mark.parametrize("threads", THREADS)
@pytest.mark.parametrize("cache_order", [False, True])
def test_companion_steps_as_the_restored_twin_and_leaves_the_loaded_run_alone(threads, cache_order):
    scene = restructure_scene()
    loaded = Simulation(scene, threads=threads, cache_order=cache_order)
    loaded.run(40)
    # What deform did before: a simulation of the scene, restored from the loaded one's checkpoint, and a
    # loaded run that has no companion.
    restored = Simulation(scene, threads=threads, cache_order=cache_order)
    restored.restore(loaded.checkpoint_arrays())
    alone = Simulation(scene, threads=threads, cache_order=cache_order)
    alone.restore(loaded.checkpoint_arrays())
    twin = loaded.companion()
    assert_same_state(twin, restored)
    q, t = loaded.state.particles, twin.state.particles
    assert t.mass is q.mass and t.radius is q.radius and t.x is not q.x and t.f is not q.f
    if threads > 1:
        assert twin.state.scratch.fbuf is loaded.state.scratch.fbuf
        assert twin.state.scratch.aligned is not loaded.state.scratch.aligned
    for sim in (loaded, alone):
        sim.switch_on(p.EFF_APPLIED)
    for chunk in (7, 60, 1, 33):
        loaded.run(chunk)
        twin.run(chunk)
        restored.run(chunk)
        alone.run(chunk)
    assert loaded.has(p.EFF_APPLIED) and not twin.has(p.EFF_APPLIED)  # the twin's parameters are its own
    assert_same_state(twin, restored)
    assert_same_state(loaded, alone)
    # The load moved the loaded run away from its twin (the comparison above is not of two idle states).
    assert np.abs(loaded.positions - twin.positions).max() > 0.0


def test_a_scene_without_a_tip_holds_the_substrate_histories_only():
    x, necks = aggregate()
    x = x - [*x[:, :2].mean(0), x[:, 2].min() - 14e-9 + 1e-11]  # the lowest primary 0.01 nm into it
    tri = substrate_triangles(7e-7)
    tables = {"run": {"dt": 5e-14}, "contact": {}, "vdw": {}, "neck": {}, "substrate": {}}
    sim = Simulation(make_scene(tables, x, necks=necks, substrate_tris=tri, v=np.tile([0.0, 0.0, -2.0], (len(x), 1))))
    assert sim.state.bodies.hist.shape == (1, len(x), 3, 3) and sim.state.bodies.touch.shape == (1, len(x))
    sim.run(300)
    assert sim.state.bodies.touch[0].any()  # the substrate's histories are the ones the run used
