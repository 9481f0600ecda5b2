"""The persistent parallel region of the time loop (loop.team_steps): the same physics as the serial loop on
every branch of a step, reproducible bit for bit, and a fallback to one thread when its threads do not run
together."""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
import pytest

from sootdem_cli.engine import params as p
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.io.aggregates import read_aggregate
from sootdem_cli.scene.build import make_scene
from sootdem_cli.scene.geometry import tip_triangles
from sootdem_cli.scene.necks import insert_necks

R = 14e-9
AGGREGATE = Path(__file__).resolve().parents[1] / "inputs/data/example_aggregate_150.txt"

pytestmark = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="one thread available: no region")


def aggregate():
    x = read_aggregate(AGGREGATE, "mackowski", r_part=R).positions
    return x, insert_necks(x, np.full(len(x), R), 1e-9).necks


def afm_scene(record_capacity=10_000):
    """An AFM-like press: the tip comes down on the aggregate resting on a substrate, and pulls back; necks
    break (low per-mode thresholds), the soft forces are impulses every 3rd step, the force curve is recorded."""
    x, necks = aggregate()
    x = x - [0.0, 0.0, x[:, 2].min() - R]
    apex = [x[np.argmax(x[:, 2]), 0], x[np.argmax(x[:, 2]), 1], x[:, 2].max() + R + 1e-9]
    side = 20 * R
    tri = np.array([[[-side, -side, 0.0], [side, -side, 0.0], [side, side, 0.0]],
                    [[side, side, 0.0], [-side, side, 0.0], [-side, -side, 0.0]]])
    tables = {"run": {"dt": 5e-14, "soft_interval": 3}, "contact": {}, "vdw": {},
              "neck": {"psi_n": 1e-19, "psi_t": 1e-19, "psi_r": 1e-18, "psi_o": 1e-18},
              "substrate": {}, "tip": {"v_afm": 20.0, "t_reversal": 1.5e-10}}
    return make_scene(tables, x, necks=necks, substrate_tris=tri, tip_tris=tip_triangles(apex, R),
                      tip_apex_z=apex[2], record_period=7, record_capacity=record_capacity)


def restructure_scene():
    """The restructuring physics with the effects the AFM scene lacks: the coating pair law, the anchor (a field
    effect), the applied load and box walls close enough to be hit."""
    x, necks = aggregate()
    rng = np.random.default_rng(5)
    tables = {"run": {"dt": 5e-14}, "contact": {}, "neck": {}, "vdw": {},
              "coating": {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 178571429.0},
              "anchor": {"primary": 0, "k": 0.05, "point_z": 2e-9}}
    x = x - x.mean(0)
    box = 2.0 * (np.abs(x).max() + R) + 2e-10
    v = rng.normal(0.0, 2.0, x.shape)
    outer, axis = np.unravel_index(np.argmax(np.abs(x)), x.shape)
    v[outer, axis] = 20.0 * np.sign(x[outer, axis])  # towards the wall it is nearest
    return make_scene(tables, x, v=v, necks=necks[::2], box=box, applied_load=(2e-9, 3, 97))


def run(scene, threads, steps, chunk):
    sim = Simulation(scene, threads=threads)
    if scene.IP[p.APPLIED_I] != scene.IP[p.APPLIED_J]:
        sim.switch_on(p.EFF_APPLIED)
    done = []
    for _ in range(steps // chunk):
        done.append(sim.run(chunk))
    return sim, done


def assert_same_physics(serial, team, x0):
    """Counters (every kernel call) equal; the state equal up to the round-off of the force sums, which add the
    threads' buffers in another order than the serial loop adds the pairs."""
    assert serial.counters() == team.counters()
    scale = np.abs(serial.state.particles.x - x0).max()
    assert scale > 1e-12
    assert np.abs(serial.state.particles.x - team.state.particles.x).max() < 1e-9 * scale
    assert np.abs(serial.state.particles.v - team.state.particles.v).max() < 1e-9 * np.abs(
        serial.state.particles.v).max()
    e1, e2 = serial.energies(), team.energies()
    for name in e1:
        assert e2[name] == pytest.approx(e1[name], rel=1e-9, abs=1e-12 * abs(e1["kinetic"]) + 1e-30), name


def test_region_follows_the_serial_loop_through_contacts_breaking_and_the_tip():
    scene = afm_scene()
    serial, _ = run(scene, 1, 6000, 1500)
    team, _ = run(scene, 2, 6000, 1500)
    assert team.use_parallel and not serial.use_parallel and team.executors.steps[True] > 0
    c = serial.counters()
    assert c["necks_broken"] > 0 and c["tip"] > 0 and c["substrate"] > 0 and c["neighbor_rebuilds"] > 0
    assert_same_physics(serial, team, scene.x)
    np.testing.assert_array_equal(serial.state.necks.alive, team.state.necks.alive)
    np.testing.assert_array_equal(serial.state.necks.break_step, team.state.necks.break_step)
    np.testing.assert_allclose(team.force_record(), serial.force_record(), rtol=1e-9, atol=1e-9 * np.abs(
        serial.force_record()[:, 2]).max())


def test_region_stops_where_the_serial_loop_stops_when_the_force_record_is_full():
    scene = afm_scene(record_capacity=40)
    serial, done_serial = run(scene, 1, 600, 200)
    team, done_team = run(scene, 2, 600, 200)
    assert done_serial == done_team and done_serial[0] == 200 and done_serial[1] < 200
    assert len(team.force_record()) == 40
    assert_same_physics(serial, team, scene.x)


def test_region_stops_at_a_full_force_record_within_one_long_piece():
    """One piece on the region that runs past the record's room: it stops at the same step as the serial loop
    and writes no row past the end (numba hoisted the region's read of the row count out of its loop, and
    such a piece wrote rows past the buffer)."""
    scene = afm_scene(record_capacity=40)
    serial, team = Simulation(scene, threads=1), Simulation(scene, threads=2)
    done_serial = serial._advance_on(600, False)
    done_team = team._advance_on(600, True)
    assert done_team == done_serial < 600
    assert int(team.state.bodies.record_n[0]) == int(serial.state.bodies.record_n[0]) == 40
    assert team.state.scratch.status[0] == p.ST_RECORD_FULL
    assert_same_physics(serial, team, scene.x)


def test_region_follows_the_serial_loop_with_the_coating_anchor_load_and_walls():
    scene = restructure_scene()
    serial, _ = run(scene, 1, 3000, 1000)
    team, _ = run(scene, 2, 3000, 1000)
    c = serial.counters()
    assert c["walls"] > 0 and c["anchor"] == 3001 and c["applied_force"] > 0 and c["coating_pair"] > 0
    assert_same_physics(serial, team, scene.x)


def test_region_is_reproducible_bit_for_bit():
    """Every buffer has one writer and the sums run in thread order: the threads' timing changes nothing."""
    scene = afm_scene()
    first, _ = run(scene, 2, 3000, 1000)
    second, _ = run(scene, 2, 3000, 1000)
    for name, array in first.state.arrays().items():
        np.testing.assert_array_equal(array, second.state.arrays()[name], err_msg=name)


def test_one_thread_runs_the_chunks_with_the_regions_arithmetic():
    """A state split into two chunks gives the same bits on the team (the region, two threads) and on one
    thread running the chunks one after the other, which the run switches to when the team is slower (a
    busy core); so the switch never changes a result."""
    scene = afm_scene()
    team, _ = run(scene, 2, 3000, 1000)
    alone = Simulation(scene, threads=2)
    for _ in range(3):
        alone._advance_on(1000, team=False)
    assert team.executors.steps[True] > 0 and alone.counters()["necks_broken"] > 0
    for name, array in team.state.arrays().items():
        np.testing.assert_array_equal(array, alone.state.arrays()[name], err_msg=name)


def test_region_falls_back_to_one_thread_when_its_threads_do_not_run_together(monkeypatch):
    """With one numba thread the region's two iterations run one after the other: the first would wait at its
    first barrier for ever. The handshake sees that and the steps run on this thread, with the same bits.
    (Simulation sets numba's thread count for each piece, so the count of 1 is held by making that a no-op.)"""
    scene = restructure_scene()
    team, _ = run(scene, 2, 400, 200)
    sim = Simulation(scene, threads=2)
    sim.switch_on(p.EFF_APPLIED)
    set_num_threads = numba.set_num_threads
    try:
        set_num_threads(1)
        monkeypatch.setattr(numba, "set_num_threads", lambda n: None)
        assert sim._advance_on(200, team=True) == 200
    finally:
        monkeypatch.undo()
        set_num_threads(2)
    assert sim.team_alone()
    assert sim.run(200) == 200
    for name, array in team.state.arrays().items():
        np.testing.assert_array_equal(array, sim.state.arrays()[name], err_msg=name)


def test_neck_chunks_follow_the_rows_of_the_pair_chunks():
    """Necks in the order of their first primary are split where the pair chunks' rows are, so that a chunk
    writes no row before its first one; a list in another order gets equal shares."""
    from sootdem_cli.engine.neighbors import align_neck_chunks

    scene = restructure_scene()
    sim = Simulation(scene, threads=2)
    state = sim.state
    assert state.scratch.aligned[0] == 1
    first = state.necks.ij.min(axis=1)
    rows, chunks = state.pairs.chunk_rows, state.necks.chunks
    for c in range(2):
        assert np.all((first[chunks[c]:chunks[c + 1]] >= rows[c]) & (first[chunks[c]:chunks[c + 1]] < rows[c + 1]))
    shuffled = np.ascontiguousarray(state.necks.ij[::-1])
    out = np.zeros(3, np.int64)
    assert align_neck_chunks(shuffled, rows, out) == 0
    assert list(out) == [0, len(shuffled) // 2, len(shuffled)]


def test_aligned_neck_chunks_skip_only_zeros():
    """With the necks aligned, a chunk clears and the sums read only the rows and buffers that can hold a force:
    the same bits as clearing and summing every buffer."""
    scene = restructure_scene()
    runs = []
    for aligned in (1, 0):
        sim = Simulation(scene, threads=2)
        sim.switch_on(p.EFF_APPLIED)
        sim.state.scratch.aligned[0] = aligned
        rebuilds = sim.counters()["neighbor_rebuilds"]
        sim._advance_on(20, team=False)
        assert sim.counters()["neighbor_rebuilds"] == rebuilds  # no rebuild: the flag held for all 20 steps
        runs.append(sim)
    for name, array in runs[0].state.arrays().items():
        np.testing.assert_array_equal(array, runs[1].state.arrays()[name], err_msg=name)


@pytest.mark.parametrize("n_chunks", [2, 3, 4])
def test_chunks_share_the_modelled_work_evenly(n_chunks):
    """neighbors._chunks: contiguous row ranges whose work (pairs, necks in the row of their first primary,
    primaries, the sums of lower chunks' buffers) is the least largest share; necks in another order move
    nothing."""
    from sootdem_cli.engine import neighbors as nb

    rng = np.random.default_rng(3)
    n = 400
    pairs_per_row = rng.integers(0, 12, n)
    pairs_per_row[:100] = 0  # work crowded into the later rows
    row_start = np.concatenate([[0], np.cumsum(pairs_per_row)]).astype(np.int64)
    first = np.sort(rng.integers(0, n, 300))
    ij = np.stack([first, first + 1], axis=1).astype(np.int64)
    alive = np.ones(len(ij), np.uint8)
    bounds = nb._chunks(row_start, ij, alive, n_chunks)
    assert bounds[0] == 0 and bounds[-1] == n and np.all(np.diff(bounds) >= 0)

    necks_here = np.bincount(first, minlength=n)
    row_work = pairs_per_row + nb.CHUNK_COST_NECK * necks_here + nb.CHUNK_COST_PRIMARY

    def work(b):
        return [row_work[b[c]:b[c + 1]].sum() + nb.CHUNK_COST_SUM * c * (b[c + 1] - b[c]) for c in range(n_chunks)]

    shares = work(bounds)
    # No split is better: moving any one boundary by a row does not lower the largest share.
    for c in range(1, n_chunks):
        for step in (-1, 1):
            moved = bounds.copy()
            moved[c] += step
            if np.all(np.diff(moved) >= 0):
                assert max(work(moved)) >= max(shares) - 1e-9
    assert max(shares) - min(shares) <= 2 * row_work.max() + nb.CHUNK_COST_SUM * n

    shuffled = np.ascontiguousarray(ij[::-1])
    no_necks = nb._chunks(row_start, np.zeros((0, 2), np.int64), np.zeros(0, np.uint8), n_chunks)
    np.testing.assert_array_equal(nb._chunks(row_start, shuffled, alive, n_chunks), no_necks)


def test_a_simulation_runs_on_its_own_thread_count_whatever_another_left():
    """numba's thread count is one setting for the whole thread: a one-thread Simulation made after a
    two-thread one must not leave the second's region on one thread (its handshake would fail every piece)."""
    scene = restructure_scene()
    two = Simulation(scene, threads=2)
    Simulation(scene, threads=1)
    assert numba.get_num_threads() == 1
    assert two._advance_on(50, team=True) == 50
    assert not two.team_alone()


def test_the_bonded_pass_prefetch_changes_no_bit(monkeypatch):
    """effects/neck.py prefetches the necks' rows ahead from NECK_PREFETCH_MIN_PRIMARIES primaries on; a hint
    only: a copy of the pass that prefetches on this small scene gives the engine's forces, torques and
    springs (which it does not prefetch for), bit for bit."""
    from sootdem_cli.engine.effects import neck

    sim = Simulation(restructure_scene(), threads=1)
    sim.run(50)
    s = sim.state
    assert s.particles.x.shape[0] < neck.NECK_PREFETCH_MIN_PRIMARIES and s.necks.alive.sum() > 20

    def bonded_pass(kernel):
        f, tq, hist = np.zeros_like(s.particles.f), np.zeros_like(s.particles.tq), s.necks.hist.copy()
        pt = s.particles
        kernel(0, len(s.necks.ij), pt.x, pt.v, pt.w, pt.vp, pt.wp, pt.radius, s.necks.ij, hist, s.necks.alive,
               s.params.P, s.params.IP[p.FLAGS], s.params.P[p.DT], f, tq, s.scratch.acc[0].copy(),
               s.scratch.cnt[0].copy())
        return f, tq, hist

    engine = bonded_pass(neck.neck_range)  # compiled (or loaded) before the threshold is changed below
    monkeypatch.setattr(neck, "NECK_PREFETCH_MIN_PRIMARIES", 1)
    prefetching = bonded_pass(numba.njit(error_model="numpy", fastmath={"contract"})(neck.neck_range.py_func))
    assert np.any(engine[0] != 0.0)
    for a, b in zip(engine, prefetching):
        np.testing.assert_array_equal(a, b)
