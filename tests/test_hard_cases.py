"""Hard cases that must stay stable, or stop at once with a diagnostic (issue 7).

Each test states the behaviour it must show: either the run stays stable (finite state, energy ledger
bounded, no primary flying off) or it stops, before or during the run, with a message that names the
primaries, the step and the fix. Systems are a few primaries and a few thousand steps; the one long run
(10^6 steps of an undamped chain) is marked ``physics``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass

import numpy as np
import pytest
import tomli_w
from click.testing import CliRunner

from sootdem_cli.cli import main
from sootdem_cli.deck.derived import stability_report
from sootdem_cli.deck.load import load_deck
from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.vdw import hamaker_force
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.errors import DeckError, RunError
from sootdem_cli.io.aggregates import Aggregate, write_aggregate
from sootdem_cli.io.h5md import TrajectoryReader
from sootdem_cli.modes import run_deck, run_scene
from sootdem_cli.scene.build import make_scene
from sootdem_cli.scene.checks import check_time_step
from sootdem_cli.scene.geometry import substrate_triangles, tip_triangles
from sootdem_cli.scene.necks import insert_necks

R = 14e-9
RHO = 1700.0
M = 4.0 / 3.0 * math.pi * R ** 3 * RHO
F_VDW_H0 = hamaker_force(2 * R + 1e-9, R, R, 1e-19, 1e-9)  # default A, h0: the saturated pair attraction
UNDAMPED_BOND = {f"gamma_{m}_bond": 0.0 for m in "ntro"}
VDW = {"A": 1e-19, "h0": 1e-9, "cutoff": 70e-9}
SUBSTRATE = substrate_triangles(7e-7)


def bond(k: float, damped: bool = False) -> dict:
    neck = {f"k_{m}_bond": k for m in "ntro"}
    if not damped:
        neck.update(UNDAMPED_BOND)
    return neck


def chain(n: int) -> np.ndarray:
    x = np.zeros((n, 3))
    x[:, 0] = 2 * R * np.arange(n)
    return x - x.mean(axis=0)


def chain_necks(n: int) -> np.ndarray:
    return np.array([[i, i + 1] for i in range(n - 1)], np.int64).reshape(-1, 2)


def fcc_cluster(cells: int = 2) -> np.ndarray:
    """Touching primaries on an fcc lattice, ``cells`` unit cells a side: every inner primary has 12 contacts."""
    a = 2 * R * math.sqrt(2)
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    pts = [(np.array([i, j, k]) + b) * a for i in range(cells + 1) for j in range(cells + 1)
           for k in range(cells + 1) for b in basis]
    pts = np.array([q for q in pts if (q <= cells * a * (1 + 1e-9)).all()])
    x = np.unique(np.round(pts / 1e-13) * 1e-13, axis=0)
    return x - x.mean(axis=0)


def random_motion(n: int, seed: int, speed: float = 1.0, spin: float = 1e8):
    """Random velocities with zero total momentum and random spins: every mode of every spring is excited."""
    rng = np.random.default_rng(seed)
    v = speed * rng.normal(size=(n, 3))
    v -= v.mean(axis=0)
    return v, spin * rng.normal(size=(n, 3))


def energy_scale(e: dict) -> float:
    """The largest energy in play: kinetic + |each stored potential| + dissipated + |work| (as the driver)."""
    stored = ("contact_elastic", "neck_elastic", "vdw_potential", "coating_potential", "substrate_elastic",
              "substrate_vdw_potential", "tip_elastic", "tip_vdw_potential", "substrate_coating_potential")
    return e["kinetic"] + sum(abs(e[k]) for k in stored) + e["dissipated"] + abs(e["work"])


@dataclass
class Watch:
    ledger_error: float   # worst |E_total - E_total(0)| over the run, relative to the largest energy scale
    max_speed: float      # m/s, over the samples
    max_reach: float      # m, largest distance of a primary from the initial centre of mass
    first: dict
    last: dict


def watch(sim: Simulation, n_steps: int, samples: int = 40, each=None) -> Watch:
    """Run ``n_steps`` in ``samples`` chunks, asserting a finite state at each, and keep the worst numbers;
    ``each(sim)`` is called after every chunk for the case's own checks."""
    e0 = sim.energies()
    com = sim.state.particles.x.mean(axis=0)
    scale = energy_scale(e0)
    worst = 0.0
    vmax = float(np.linalg.norm(sim.state.particles.v, axis=1).max())
    reach = float(np.linalg.norm(sim.state.particles.x - com, axis=1).max())
    done = 0
    e = e0
    for k in range(samples):
        n = (n_steps * (k + 1)) // samples - done
        sim.run(n)
        done += n
        s = sim.state.particles
        assert np.isfinite(s.x).all() and np.isfinite(s.v).all() and np.isfinite(s.w).all()
        e = sim.energies()
        assert all(math.isfinite(val) for val in e.values())
        scale = max(scale, energy_scale(e))
        worst = max(worst, abs(e["total"] - e0["total"]))
        vmax = max(vmax, float(np.linalg.norm(s.v, axis=1).max()))
        reach = max(reach, float(np.linalg.norm(s.x - com, axis=1).max()))
        if each is not None:
            each(sim)
    return Watch(worst / scale, vmax, reach, e0, e)


def write_agg(folder, name: str, x, **fields) -> str:
    path = folder / f"{name}.h5"
    write_aggregate(path, Aggregate(positions=x, radii=np.full(len(x), R), **fields), type="h5", r_part=R)
    return str(path)


def write_deck(folder, name: str, data: dict):
    path = folder / f"{name}.toml"
    path.write_text(tomli_w.dumps(data))
    return load_deck(path)


def restructure_deck(agg_path: str, run: dict, **tables) -> dict:
    """A restructure deck (no VTU frames, to keep the runs short) around the aggregate file ``agg_path``."""
    data = {"mode": "restructure", "run": {"dt": 5e-14, "t_tot": 5e-11, "n_dumps": 5, **run},
            "aggregate": {"path": agg_path}, "output": {"vtu": False}}
    data.update(tables)
    return data


def named_primaries(message: str) -> set[int]:
    """Every primary index a run error names: "primary 3", "primaries 3, 4 and 7", "nearest primary is 2"."""
    found = set()
    for group in re.findall(r"primar(?:y|ies)(?: is)? (\d+(?:(?:, | and )\d+)*)", message):
        found.update(int(v) for v in re.findall(r"\d+", group))
    return found


def named_step(message: str) -> int:
    return int(re.search(r"at step (\d+)", message).group(1))


# -- starts that can only blow up are refused before running ------------------------------------------

def test_start_overlap_of_30_percent_is_refused_naming_the_pair(tmp_path):
    """Two primaries overlapping by 30 % of r: refused before running (exit 2), naming the pair, the overlap
    and the fix; nothing is integrated and no trajectory is written."""
    x = np.array([[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0], [2 * R + 1.7 * R, 0.0, 0.0]])
    agg = write_agg(tmp_path, "overlap", x)
    data = restructure_deck(agg, {}, contact={})
    deck = write_deck(tmp_path, "overlap", data)
    with pytest.raises(DeckError) as err:
        run_deck(deck, tmp_path / "out", quiet=True)
    text = str(err.value)
    assert "1 and 2 (30.0 %)" in text and "fix:" in text and "overlap.h5" in text
    assert not (tmp_path / "out" / "trajectory.h5").exists()
    result = CliRunner().invoke(main, ["run", str(tmp_path / "overlap.toml"), "-o", str(tmp_path / "cli"),
                                       "--quiet"])
    assert result.exit_code == 2
    assert result.stderr.count("\n") == 1 and "1 and 2 (30.0 %)" in result.stderr


def test_centres_closer_than_a_thousandth_of_r_are_refused_naming_the_pair(tmp_path):
    """Centres 1e-3 r apart (an overlap of ~2 r: a km/s explosion): refused before running, naming the pair."""
    x = np.array([[0.0, 0.0, 0.0], [4 * R, 0.0, 0.0], [4 * R + 1e-3 * R, 0.0, 0.0]])
    deck = write_deck(tmp_path, "close", restructure_deck(write_agg(tmp_path, "close", x), {}, contact={}))
    with pytest.raises(DeckError, match=r"1 and 2 \(199\.9 %\).*fix:"):
        run_deck(deck, tmp_path / "out", quiet=True)


def test_coincident_centres_are_refused_naming_both_particles(tmp_path):
    """Two primaries on the same centre (a duplicated line): refused while reading, naming both and the fix."""
    x = np.array([[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0], [2 * R, 0.0, 0.0]])
    deck = write_deck(tmp_path, "dup", restructure_deck(write_agg(tmp_path, "dup", x), {}, contact={}))
    with pytest.raises(DeckError, match=r"particle 1.*particle 2.*same centre.*fix: remove the duplicated"):
        run_deck(deck, tmp_path / "out", quiet=True)


# -- contact at and below the saturation gap --------------------------------------------------------------

@pytest.mark.parametrize("gap", [0.5e-9, 0.0], ids=["gap_half_h0", "gap_zero"])
def test_gap_below_h0_or_zero_settles_at_the_vdw_equilibrium_overlap(gap):
    """A pair whose surface gap is below the saturation distance h0 (or zero) feels the saturated
    attraction: it closes, rings down and settles at k_n delta = F_vdW(h0), with a balanced ledger."""
    x = np.array([[0.0, 0.0, 0.0], [2 * R + gap, 0.0, 0.0]])
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "contact": {}, "vdw": VDW}, x))
    w = watch(sim, 60000, samples=20)
    overlap = 2 * R - np.linalg.norm(sim.state.particles.x[1] - sim.state.particles.x[0])
    assert overlap == pytest.approx(F_VDW_H0 / 1e4, rel=1e-6)
    assert w.max_speed < 5.0 and w.ledger_error < 2e-3
    assert np.abs(sim.state.particles.v).max() < 1e-6


# -- time steps near the stability limit ----------------------------------------------------------------

def dt_warnings(deck) -> list[str]:
    """The run's time-step verdict on its own scene (scene/checks.py, as the driver and `sootdem check` give it)."""
    return check_time_step(run_scene(deck), deck.get("run", "dt_check", "warn"), file=deck.path)


def pair_at_fraction_of_critical_dt(tmp_path, fraction: float, n: int = 2):
    """A deck of n necked primaries in a row (undamped, k = 1e5 N/m) at ``fraction`` of its critical step."""
    v, w = random_motion(n, seed=1, speed=0.1, spin=1e7)
    agg = write_agg(tmp_path, f"row{n}", chain(n), velocities=v, angular_velocities=w)
    data = restructure_deck(agg, {"t_tot": 1e-9, "max_speed": 0.0}, neck=bond(1e5))
    probe = write_deck(tmp_path, "probe", data)
    dt_crit = stability_report(probe)["dt_crit_min"]
    data["run"].update(dt=fraction * dt_crit, t_tot=4000 * fraction * dt_crit, n_dumps=4)
    return write_deck(tmp_path, f"dt{fraction}", data), dt_crit


def test_dt_at_0_9_of_the_critical_step_is_accepted_and_a_necked_pair_stays_bounded(tmp_path):
    """dt = 0.9 of the critical step of the stiffest spring: accepted with a warning; an undamped necked pair
    with every spring excited (omega dt = 1.8 in the stiffest mode) stays finite, bounded and together."""
    deck, dt_crit = pair_at_fraction_of_critical_dt(tmp_path, 0.9)
    warnings = dt_warnings(deck)
    assert len(warnings) == 1 and "omega dt = 1.80" in warnings[0] and "accurate dt <=" in warnings[0]
    v, w = random_motion(2, seed=1, speed=0.1, spin=1e7)
    sim = Simulation(make_scene({"run": {"dt": 0.9 * dt_crit, "max_speed": 0.0}, "neck": bond(1e5)}, chain(2), v=v,
                                w=w, necks=chain_necks(2)))
    early = watch(sim, 10000, samples=50)
    late = watch(sim, 10000, samples=50)
    # Verlet's energy at omega dt = 1.8 swings by a few times the exact value, but it must not grow.
    assert early.ledger_error < 5.0 and late.ledger_error < 1.5 * early.ledger_error + 0.1
    assert late.max_reach < 1.2 * R and late.max_speed < 10 * early.max_speed


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_dt_at_0_9_of_the_pair_critical_step_is_refused_for_a_necked_row_of_three(tmp_path):
    """dt = 0.9 of the two-body critical step passes the deck check, but the middle primary of a necked row of
    three vibrates sqrt(3/2) faster (omega dt = 2.2): the scene check refuses it before any step, naming that
    primary and a safe dt."""
    deck, _ = pair_at_fraction_of_critical_dt(tmp_path, 0.9, n=3)
    with pytest.raises(DeckError) as err:
        run_deck(deck, tmp_path / "out", quiet=True)
    text = str(err.value)
    assert "stability limit of this aggregate" in text and "primary 1 (2 necks" in text and "use dt <=" in text
    assert not (tmp_path / "out" / "trajectory.h5").exists()


def test_dt_at_1_1_of_the_critical_step_is_refused_before_running(tmp_path):
    """dt = 1.1 of the critical step: refused before running (DeckError, exit 2) with run.dt, the primary
    whose mode is unstable and the safe dt in the message; no trajectory is written."""
    deck, dt_crit = pair_at_fraction_of_critical_dt(tmp_path, 1.1)
    with pytest.raises(DeckError) as err:
        run_deck(deck, tmp_path / "out", quiet=True)
    text = str(err.value)
    assert "run.dt" in text and "stable only for dt <" in text and "around primary" in text
    assert "fix: use dt <=" in text
    assert not (tmp_path / "out" / "trajectory.h5").exists()
    result = CliRunner().invoke(main, ["run", str(tmp_path / "dt1.1.toml"), "-o", str(tmp_path / "cli"), "--quiet"])
    assert result.exit_code == 2 and "beyond the stability limit" in result.stderr


def test_dt_at_1_1_of_the_critical_step_forced_through_stops_with_a_diagnostic():
    """Bypassing the check (engine-level scene at 1.1 dt_crit): the unstable mode grows by ~2.4 per step and
    the run stops within a few dozen steps, naming a primary of the pair, the step and the fix."""
    dt_crit = 2.0 / math.sqrt(7 * 1e5 / M)
    v, w = random_motion(2, seed=1, speed=0.1, spin=1e7)
    sim = Simulation(make_scene({"run": {"dt": 1.1 * dt_crit}, "neck": bond(1e5)}, chain(2), v=v, w=w,
                                necks=chain_necks(2)))
    with pytest.raises(RunError) as err:
        sim.run(10000)
    text = str(err.value)
    assert sim.step < 100
    assert named_primaries(text) == {0, 1} and named_step(text) == sim.step - 1
    assert "reduce run.dt" in text


def test_necks_of_1e7_n_per_m_at_5e_15_s_stay_stable():
    """Necks of 1e7 N/m (the reference's stiffest) at dt = 5e-15 s (0.15 of the critical step): an undamped bent
    chain with every spring excited keeps its shape, and its energy swings by no more than Verlet's
    (omega dt)^2 / 8 ~ 1 % without growing."""
    x = np.array([[0, 0, 0], [2 * R, 0, 0], [4 * R, 0, 0], [4 * R, 2 * R, 0], [4 * R, 2 * R, 2 * R]], float)
    v, w = random_motion(5, seed=3)
    sim = Simulation(make_scene({"run": {"dt": 5e-15}, "contact": {}, "neck": bond(1e7)}, x, v=v, w=w,
                                necks=chain_necks(5)))
    assert 2.0 / math.sqrt(7 * 1e7 / M) / 5e-15 > 6.0
    early = watch(sim, 10000)
    late = watch(sim, 10000)
    assert early.ledger_error < 2e-2 and late.ledger_error < 2e-2
    assert late.last["neck_elastic"] > 1e-3 * early.first["kinetic"]  # the necks really work
    d = np.linalg.norm(np.diff(sim.state.particles.x, axis=0), axis=1)
    assert np.abs(d - 2 * R).max() < 1e-3 * R


def test_stiff_neck_deck_is_accepted_without_a_warning(tmp_path):
    """The deck of the case above passes the dt check silently: dt is below 0.3 of the critical step."""
    agg = write_agg(tmp_path, "row", chain(3))
    deck = write_deck(tmp_path, "stiff", restructure_deck(agg, {"dt": 5e-15}, contact={}, neck=bond(1e7)))
    assert dt_warnings(deck) == []
    assert stability_report(deck)["dt_ratio_max"] < 0.3


# -- impacts at 100 m/s ---------------------------------------------------------------------------------

def test_impact_at_100_m_s_on_a_primary_rebounds_with_momentum_conserved():
    """A primary at 100 m/s hits one at rest, off-centre and spinning: the contact (~60 steps) resolves, the
    pair separates with exact momentum and less kinetic energy, and the ledger balances to 1e-3."""
    x = np.array([[0.0, 0.0, 0.0], [2 * R + 1e-10, 0.5 * R, 0.0]])
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "contact": {}, "vdw": VDW}, x, v=[[100.0, 0, 0], [0, 0, 0]],
                                w=[[0, 0, 1e9], [0, 0, 0]]))
    p0, l0 = sim.momentum(), sim.angular_momentum()
    result = watch(sim, 2000)
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * M * 100
    assert np.linalg.norm(sim.angular_momentum() - l0) <= 1e-10 * np.linalg.norm(l0)
    assert result.ledger_error < 1e-3
    assert result.max_speed < 100.1  # vdW adds a few cm/s on the way in
    assert result.last["kinetic"] < result.first["kinetic"] and result.last["contact_elastic"] == 0.0
    assert sim.state.particles.x[1, 0] - sim.state.particles.x[0, 0] > 2 * R  # they separated


def test_impact_at_100_m_s_on_the_substrate_rebounds_above_it():
    """A primary hits the substrate at 100 m/s, obliquely: the overlap stays below 2 % of r, it rebounds
    slower with the friction turning sliding into spin, and the ledger balances to 1e-3."""
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "substrate": {}}, [[0.0, 0.0, R + 1e-10]],
                                v=[[0.0, 30.0, -100.0]], substrate_tris=SUBSTRATE))
    e0 = sim.energies()
    lowest = np.inf
    for _ in range(40):
        sim.run(50)
        lowest = min(lowest, sim.state.particles.x[0, 2])
    assert R - lowest < 0.02 * R
    e = sim.energies()
    assert 0 < sim.state.particles.v[0, 2] < 100.0 and np.abs(sim.state.particles.w[0]).max() > 1e8
    assert abs(e["total"] - e0["total"]) < 1e-3 * energy_scale(e)
    assert e["dissipated"] > 0.1 * e0["kinetic"]


def test_impact_at_100_m_s_on_a_necked_chain_keeps_the_chain_whole():
    """A free primary at 100 m/s hits the end of a five-primary necked chain: the chain takes the momentum,
    the necks hold (extension below 1e-3 r), nothing flies off faster than the projectile came."""
    x = np.vstack([chain(5), [chain(5)[0] - [2 * R + 1e-10, -0.3 * R, 0.0]]])
    v = np.zeros((6, 3))
    v[5] = [100.0, 0.0, 0.0]
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "contact": {}, "neck": {}, "vdw": VDW}, x, v=v,
                                necks=chain_necks(5)))
    p0 = sim.momentum()
    result = watch(sim, 20000)
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * np.linalg.norm(p0)
    assert result.ledger_error < 1e-3 and result.max_speed < 100.1
    ext = np.linalg.norm(np.diff(sim.state.particles.x[:5], axis=0), axis=1) - 2 * R
    assert np.abs(ext).max() < 1e-3 * R
    assert sim.state.particles.v[:5, 0].mean() > 5.0  # the chain moves off with the momentum it received


# -- long undamped run ------------------------------------------------------------------------------------

@pytest.mark.physics
def test_undamped_bonded_chain_for_a_million_steps_has_no_energy_drift():
    """10^6 steps of an undamped necked chain with every spring excited: the energy ledger drifts by less than
    1e-6 of the energy (mean of the first tenth against the last) and never strays by more than 5e-6."""
    n = 4
    v, w = random_motion(n, seed=1)
    sim = Simulation(make_scene({"run": {"dt": 5e-15}, "neck": bond(1e3)}, chain(n), v=v, w=w,
                                necks=chain_necks(n)))
    e0 = sim.energies()["total"]
    p0 = sim.momentum()
    totals = []
    for _ in range(100):
        sim.run(10_000)
        totals.append(sim.energies()["total"])
    assert sim.step == 1_000_000
    rel = np.array(totals) / e0 - 1.0
    assert abs(rel[-10:].mean() - rel[:10].mean()) < 1e-6
    assert np.abs(rel).max() < 5e-6
    assert sim.energies()["neck_elastic"] > 0.01 * e0
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * M * n


# -- compact and compressed aggregates ------------------------------------------------------------------

def test_jammed_compact_aggregate_stays_put():
    """An fcc cluster of 63 touching primaries (240 contacts) held by vdW and a coating, shaken at 1 m/s: the
    contacts ring down, no primary moves by more than r/10, the ledger balances to 1e-3."""
    x = fcc_cluster(2)
    assert len(x) == 63
    v, _ = random_motion(len(x), seed=0, spin=0.0)
    coating = {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 1.78571429e8}
    sim = Simulation(make_scene({"run": {"dt": 5e-14, "r_verlet": 70e-9}, "contact": {}, "vdw": {},
                                 "coating": coating}, x, v=v))
    result = watch(sim, 10000, samples=10)
    assert np.linalg.norm(sim.state.particles.x - x, axis=1).max() < 0.1 * R
    assert result.ledger_error < 1e-3
    assert result.last["kinetic"] < 0.1 * result.first["kinetic"]
    assert result.max_speed < 10.0


def tip_over_primary(v_afm: float, t_reversal: float, sharpness: float):
    """One primary on the substrate, the tip apex 0.5 r above it (as mode afm places it)."""
    x = np.array([[0.0, 0.0, R]])
    apex = x[0] + [0.0, 0.0, 1.5 * R]
    tables = {"run": {"dt": 5e-14}, "substrate": {},
              "tip": {"v_afm": v_afm, "t_reversal": t_reversal, "reversal_sharpness": sharpness}}
    scene = make_scene(tables, x, substrate_tris=SUBSTRATE, tip_tris=tip_triangles(apex, R), tip_apex_z=apex[2])
    return Simulation(scene)


def test_tip_presses_a_primary_into_the_substrate_and_lets_it_go():
    """The tip squeezes a primary against the substrate until the apex is ~1.36 r above it (overlaps ~0.3 r on
    each side, tens of uN), then retracts: the primary stays on the axis under it, never moves faster than
    the tip can drag it, and the ledger (tip work = stored + dissipated + kinetic) balances to 1e-3."""
    sim = tip_over_primary(20.0, 0.8e-9, 1e11)
    seen = {"apex": np.inf, "force": 0.0}

    def on_axis(sim):
        s = sim.state
        seen["apex"] = min(seen["apex"], s.params.P[p.TIP_Z0] + s.bodies.tip_state[p.TS_OFFSET])
        seen["force"] = max(seen["force"], s.bodies.tip_state[p.TS_F_RAW])
        assert abs(s.particles.x[0, 0]) < 1e-3 * R and abs(s.particles.x[0, 1]) < 1e-3 * R

    result = watch(sim, 48000, samples=96, each=on_axis)
    assert seen["apex"] < 1.45 * R and seen["force"] > 2e-5
    assert result.max_speed < 3 * 20.0
    assert result.ledger_error < 1e-3
    assert sim.state.bodies.tip_state[p.TS_OFFSET] > 0.0  # the tip came back up


def test_tip_squeezing_a_primary_by_more_than_half_its_radius_stops_with_a_diagnostic():
    """The same squeeze driven deeper (apex down to 0.82 r, overlaps ~0.6 r): the contact model has no meaning
    there, so the run stops in that step, naming primary 0, the step and the fix."""
    sim = tip_over_primary(20.0, 1.19e-9, 1e11)
    with pytest.raises(RunError) as err:
        sim.run(48000)
    text = str(err.value)
    assert "primary 0 was pressed into a rigid body" in text and "reduce tip.v_afm" in text
    assert named_step(text) == sim.step - 1
    assert np.all(np.isfinite(sim.state.particles.x))


def test_tip_driven_through_a_primary_into_the_substrate_stops_or_holds_it(tmp_path):
    """The tip driven down through a primary into the substrate (t_reversal never reached): the run must
    refuse, or stop with a diagnostic naming primary 0 and the step, or keep the primary from flying off."""
    agg = write_agg(tmp_path, "one", np.array([[0.0, 0.0, R]]))
    deck = write_deck(tmp_path, "crush", {
        "mode": "afm", "run": {"dt": 5e-14, "t_tot": 2e-9, "n_dumps": 10}, "aggregate": {"path": agg},
        "output": {"vtu": False}, "contact": {}, "substrate": {},
        "tip": {"v_afm": 20.0, "t_reversal": 1.0, "n_force_pts": 100}})
    try:
        run_deck(deck, tmp_path / "out", quiet=True)
    except (DeckError, RunError) as err:
        assert 0 in named_primaries(str(err)) or "tip" in str(err)
        return
    frames = TrajectoryReader(tmp_path / "out" / "trajectory.h5")
    speeds = [np.linalg.norm(f["velocities"], axis=1).max() for f in frames.frames()]
    assert max(speeds) < 100.0


def test_coating_ten_times_the_vdw_force_folds_a_chain_without_flying_off():
    """A capillary coating of 10 F_vdW(h0) on a bent chain of seven (two necks): the chain folds up (Rg falls),
    the collisions stay slow (< 100 m/s), nobody leaves, and the ledger balances to 1e-3."""
    from sootdem_cli.analysis.morphology import radius_of_gyration

    d = 2 * R
    x = np.array([(0, 0, 0), (d, 0, 0), (2 * d, 0, 0), (3 * d, 0, 0), (3 * d, d, 0), (3 * d, 2 * d, 0),
                  (3 * d, 3 * d, 0)], float)
    coating = {"f_coat_max": 10 * F_VDW_H0, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 1.78571429e8}
    sim = Simulation(make_scene({"run": {"dt": 5e-14, "r_verlet": 70e-9}, "contact": {}, "neck": {}, "vdw": {},
                                 "coating": coating}, x, necks=np.array([[0, 1], [5, 6]])))
    result = watch(sim, 60000, samples=30)
    assert radius_of_gyration(sim.state.particles.x) < 0.9 * radius_of_gyration(x)
    assert result.max_speed < 100.0 and result.max_reach < 5 * R
    assert result.ledger_error < 1e-3
    assert sim.state.necks.alive.all()


# -- necks breaking ---------------------------------------------------------------------------------------

def cube_with_necks_that_break_at_once(dt: float, contact: bool = True):
    g = 2 * R * np.arange(3)
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    necks = insert_necks(x, np.full(len(x), R), 1e-9).necks
    v, w = random_motion(len(x), seed=2)
    # Zero strength: any strain at all breaks a neck, so every neck goes at the first step.
    neck = {"strengths": "energy", **UNDAMPED_BOND}
    tables = {"run": {"dt": dt}, "neck": neck, **({"contact": {}} if contact else {})}
    sim = Simulation(make_scene(tables, x, v=v, w=w, necks=necks, neck_strength=np.zeros(len(necks))))
    return sim, necks


def test_every_neck_breaking_in_one_step_leaves_a_stable_loose_cube():
    """All 26 necks of a 3x3x3 cube break in the first step: the cube falls apart into a contact pile without
    a jump (finite, momentum exact, nobody faster than the start, nobody gone)."""
    sim, necks = cube_with_necks_that_break_at_once(2.5e-14)
    v_start = float(np.linalg.norm(sim.state.particles.v, axis=1).max())
    p0 = sim.momentum()
    sim.run(1)
    s = sim.state
    assert s.necks.alive.sum() == 0 and (s.necks.break_step == 1).all() and (s.necks.break_mode == 5).all()
    assert sim.counters()["necks_broken"] == len(necks) == 26
    assert sim.energies()["dissipated_fracture"] > 0.0
    result = watch(sim, 10000, samples=10)
    assert result.max_speed < 1.5 * v_start and result.max_reach < 6 * R
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * M * sim.n


def test_energy_ledger_balances_when_every_neck_breaks_in_one_step():
    """The same cube without contact forces: the elastic energy of the broken necks goes into
    dissipated_fracture and the ledger (kinetic + stored + dissipated) still balances to 1e-3 after the break
    (it is off by 8e-5 after the breaking step itself)."""
    sim, _ = cube_with_necks_that_break_at_once(2.5e-14, contact=False)
    e0 = sim.energies()["total"]
    errors = []
    for _ in range(3):
        sim.run(1)
        errors.append(abs(sim.energies()["total"] / e0 - 1.0))
    assert max(errors) < 1e-3


# -- geometry: the box, one primary, disconnected parts --------------------------------------------------

def test_primary_heading_out_of_the_generate_box_is_kept_in(tmp_path):
    """The closed box of mode generate, one of its primaries sent at 1 km/s into a corner: it bounces off the
    three walls; no surface ever passes a wall by more than one step's travel, and kinetic energy is kept."""
    from sootdem_cli.modes.generate import GenerateRun

    deck = write_deck(tmp_path, "gen", {"mode": "generate", "run": {"dt": 5e-14, "t_tot": 1e-10, "n_dumps": 2},
                                        "generate": {"n_part": 4, "box_size": 3e-7, "v0_part": 100.0}})
    scene = GenerateRun(deck, tmp_path / "out", quiet=True).build_scene()
    half = 0.5 * 3e-7
    assert scene.P[p.BOX_HALF] == half and scene.has(p.EFF_WALLS)
    scene.v[0] = 1000.0 / math.sqrt(3) * np.sign(scene.x[0] + 1e-30)
    sim = Simulation(scene)
    e0 = sim.energies()["kinetic"]
    slack = 1000.0 * 5e-14
    for _ in range(400):
        sim.run(10)
        assert (np.abs(sim.state.particles.x) + R <= half + slack).all()
    assert sim.counters()["walls"] >= 3
    assert sim.energies()["kinetic"] == pytest.approx(e0, rel=1e-12)


def test_single_primary_with_every_pair_effect_moves_ballistically():
    """One primary, every pair effect on (contact, neck table, vdW, coating): no pair, no force; it moves in
    a straight line at constant speed and spin, exactly."""
    coating = {"f_coat_max": 1e-11, "f_coat_cutoff": 56e-9, "f_coat_drop_rate": 1.78571429e8}
    tables = {"run": {"dt": 5e-14, "r_verlet": 70e-9}, "contact": {}, "neck": {}, "vdw": {}, "coating": coating}
    sim = Simulation(make_scene(tables, [[1e-9, 2e-9, 3e-9]], v=[[3.0, -4.0, 12.0]], w=[[1e8, 0.0, 0.0]]))
    e0 = sim.energies()
    sim.run(5000)
    t = 5000 * 5e-14
    np.testing.assert_allclose(sim.state.particles.x[0], [1e-9 + 3 * t, 2e-9 - 4 * t, 3e-9 + 12 * t], rtol=1e-12)
    assert sim.state.particles.v[0].tolist() == [3.0, -4.0, 12.0] and sim.state.particles.w[0].tolist() == [1e8, 0.0, 0.0]
    assert sim.energies()["total"] == e0["total"] and not sim.state.particles.f.any()


def test_single_primary_deck_runs_to_completion(tmp_path):
    """A deck whose aggregate is one primary (restructure, every effect table): it runs, writes every output
    and reports completed; morphology of one primary is defined (Rg = 0, no necks)."""
    agg = write_agg(tmp_path, "one", np.zeros((1, 3)), velocities=[[1.0, 0.0, 0.0]])
    coating = {"f_coat_max": 1e-11, "f_coat_cutoff": 5.6e-8}
    deck = write_deck(tmp_path, "one", restructure_deck(agg, {}, contact={}, neck={}, vdw={}, coating=coating))
    summary = run_deck(deck, tmp_path / "out", quiet=True)
    assert summary["status"] == "completed" and summary["n_particles"] == 1
    assert summary["results"]["necks"]["necks"] == 0
    assert summary["results"]["morphology_final"]["radius_of_gyration"] == 0.0
    frames = TrajectoryReader(tmp_path / "out" / "trajectory.h5")
    assert frames.n_frames == 6
    assert frames.frame(-1)["positions"][0, 0] == pytest.approx(1.0 * 5e-11, rel=1e-9)


def two_parts(separation: float) -> np.ndarray:
    """Two bent trimers ``separation`` apart along the diagonal."""
    part = np.array([[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0], [2 * R, 2 * R, 0.0]])
    return np.vstack([part, part + separation / math.sqrt(3)])


def test_two_disconnected_parts_a_millimetre_apart_each_stay_whole():
    """An aggregate in two parts 1 mm apart (10^5 list cells along the diagonal), necked, spinning apart: the
    neighbour list copes with the extent, each part keeps its necks and shape, momentum is exact."""
    x = two_parts(1e-3)
    necks = insert_necks(x, np.full(6, R), 1e-9)
    assert len(necks.necks) == 4 and necks.n_components == 2
    v = np.zeros((6, 3))
    v[:3] = [0.0, 0.0, 5.0]
    v[3:] = [0.0, 0.0, -5.0]
    w = np.zeros((6, 3))
    w[:3] = [1e8, 0.0, 0.0]
    sim = Simulation(make_scene({"run": {"dt": 5e-14, "r_verlet": 70e-9}, "contact": {}, "neck": {}, "vdw": {}},
                                x, v=v, w=w, necks=necks.necks))
    p0 = sim.momentum()
    result = watch(sim, 20000, samples=10)
    assert sim.state.necks.alive.all() and result.ledger_error < 1e-3
    for part in (slice(0, 3), slice(3, 6)):
        d = np.linalg.norm(sim.state.particles.x[part][:, None] - sim.state.particles.x[part][None], axis=-1)
        d0 = np.linalg.norm(x[part][:, None] - x[part][None], axis=-1)
        assert np.abs(d - d0).max() < 1e-2 * R
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-12 * M * 30


def test_two_disconnected_parts_deck_reports_two_components(tmp_path):
    """The same two parts 1 um apart as a restructure deck with inserted necks: the placement reports two
    components and four necks, the run completes, both parts stay where they were."""
    x = two_parts(1e-6)
    agg = write_agg(tmp_path, "two", x)
    deck = write_deck(tmp_path, "two", restructure_deck(agg, {"r_verlet": 70e-9}, contact={}, neck={}, vdw={}))
    summary = run_deck(deck, tmp_path / "out", quiet=True)
    necks = summary["results"]["necks"]
    assert summary["status"] == "completed"
    assert necks["components"] == 2 and necks["necks"] == 4 and necks["broken"] == 0
    final = TrajectoryReader(tmp_path / "out" / "trajectory.h5").frame(-1)["positions"]
    assert np.abs(final - x).max() < 1e-2 * R


# -- non-finite states ------------------------------------------------------------------------------------

def test_infinite_velocity_is_caught_in_the_step_it_appears_naming_the_primary():
    """An infinite velocity put into primary 3 (of five, far apart) between two runs: the next run stops in its
    first step, and the message names primary 3, that step, and the fix."""
    x = np.array([[100e-9 * k, 0.0, 0.0] for k in range(5)])
    sim = Simulation(make_scene({"run": {"dt": 5e-14, "r_verlet": 70e-9}, "contact": {}, "vdw": {}}, x,
                                v=np.ones((5, 3))))
    sim.run(100)
    sim.state.particles.v[3, 1] = np.inf
    with pytest.raises(RunError) as err:
        sim.run(100)
    text = str(err.value)
    assert sim.step == 101 and named_step(text) == 100
    assert "non-finite" in text and re.search(r"primar(?:y|ies) (\d+)", text).group(1) == "3"
    assert "sootdem check" in text
    assert np.isfinite(np.delete(sim.state.particles.x, 3, axis=0)).all()


def chain_with_a_nan(where: str):
    """A necked chain of six, run 50 steps, then a NaN put into a position, a spin or a neck's history."""
    n = 6
    v, w = random_motion(n, seed=4)
    sim = Simulation(make_scene({"run": {"dt": 5e-14}, "contact": {}, "neck": {}}, chain(n), v=v, w=w,
                                necks=chain_necks(n)))
    sim.run(50)
    if where == "position":
        sim.state.particles.x[4, 2] = np.nan
        return sim, {4}
    if where == "spin":
        sim.state.particles.w[2, 0] = np.nan
        return sim, {2}
    sim.state.necks.hist[1, 1, 0] = np.nan  # neck 1 joins primaries 1 and 2
    return sim, {1, 2}


@pytest.mark.parametrize("where", ["position", "spin", "neck_history"])
def test_nan_in_a_bonded_chain_is_caught_in_the_step_it_appears(where):
    """A NaN put into a position, a spin or a neck's spring history of a necked chain: the next run stops in
    its first step, naming that step and a primary whose state is indeed non-finite."""
    sim, _ = chain_with_a_nan(where)
    with pytest.raises(RunError) as err:
        sim.run(1000)
    text = str(err.value)
    assert sim.step == 51 and named_step(text) == 50
    s = sim.state.particles
    assert any(not np.isfinite(np.concatenate([s.x[i], s.v[i], s.w[i]])).all() for i in named_primaries(text))


@pytest.mark.parametrize("where", ["position", "spin", "neck_history"])
def test_nan_in_a_bonded_chain_diagnostic_names_the_primaries_it_reached(where):
    """The diagnostic of the same runs names the primaries that went non-finite, so the primary the NaN was
    put into (or, for the neck, both primaries of the neck) is among those named."""
    sim, expected = chain_with_a_nan(where)
    with pytest.raises(RunError) as err:
        sim.run(1000)
    assert expected <= named_primaries(str(err.value))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_overflowed_row_diagnostic_never_names_a_primary_as_its_own_neighbour():
    """A necked row of three blowing up (0.9 of the pair's critical step, runaway limit off): the message
    names the primary and a different one as its nearest."""
    dt = 0.9 * 2.0 / math.sqrt(7 * 1e5 / M)
    v, w = random_motion(3, seed=1, speed=0.1, spin=1e7)
    sim = Simulation(make_scene({"run": {"dt": dt, "max_speed": 0.0}, "neck": bond(1e5)}, chain(3), v=v, w=w,
                                necks=chain_necks(3)))
    with pytest.raises(RunError) as err:
        sim.run(1000)
    text = str(err.value)
    first = int(re.search(r"primary (\d+)", text).group(1))
    near = re.search(r"nearest primary is (\d+)", text)
    assert near is None or int(near.group(1)) != first


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_nan_growing_out_of_an_unstable_step_is_caught_in_the_step_it_appears():
    """With the runaway limit off (run.max_speed = 0), a necked pair at 1.5 dt_crit grows until its state
    overflows: stepping one step at a time, every step before the error left a finite state, and the error
    names the step that produced the first non-finite value."""
    dt = 1.5 * 2.0 / math.sqrt(7 * 1e5 / M)
    v, w = random_motion(2, seed=1, speed=0.1, spin=1e7)
    sim = Simulation(make_scene({"run": {"dt": dt, "max_speed": 0.0}, "neck": bond(1e5)}, chain(2), v=v, w=w,
                                necks=chain_necks(2)))
    with pytest.raises(RunError) as err:
        for _ in range(10000):
            s = sim.state.particles
            assert np.isfinite(s.x).all() and np.isfinite(s.v).all() and np.isfinite(s.w).all()
            sim.run(1)
    text = str(err.value)
    assert "became non-finite" in text and named_step(text) == sim.step - 1
    assert named_primaries(text) == {0, 1}


def test_runaway_primary_stops_the_run_before_its_state_turns_non_finite():
    """With the default runaway limit (1e4 m/s) the same unstable pair stops while its state is still finite,
    with a message that names the primary, the step, its speed and the fix."""
    dt = 1.5 * 2.0 / math.sqrt(7 * 1e5 / M)
    v, w = random_motion(2, seed=1, speed=0.1, spin=1e7)
    sim = Simulation(make_scene({"run": {"dt": dt}, "neck": bond(1e5)}, chain(2), v=v, w=w, necks=chain_necks(2)))
    with pytest.raises(RunError, match=r"primary [01] ran away at step \d+ .*max_speed.*reduce run.dt"):
        sim.run(10000)
    s = sim.state.particles
    assert np.isfinite(s.x).all() and np.isfinite(s.v).all()
    assert np.linalg.norm(s.v, axis=1).max() > 1e4


def blowing_up_deck(tmp_path, max_speed: float):
    """A necked pair at 1.1 dt_crit with the dt check off, written every second step: its unstable mode
    grows by ~2.4 per step from a slow start until it runs away (or overflows) after a few dozen steps."""
    v, w = random_motion(2, seed=5, speed=1e-3, spin=1e5)
    agg = write_agg(tmp_path, "pair", chain(2), velocities=v, angular_velocities=w)
    dt = 1.1 * 2.0 / math.sqrt(7 * 1e5 / M)
    run = {"dt": dt, "t_tot": 400 * dt, "n_dumps": 200, "dt_check": "off", "max_speed": max_speed}
    data = restructure_deck(agg, run, contact={}, neck=bond(1e5), vdw={})
    return write_deck(tmp_path, "boom", data)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("max_speed", [0.0, 1e4], ids=["nan", "runaway"])
def test_failed_deck_run_leaves_a_readable_trajectory_and_a_failed_summary(tmp_path, max_speed):
    """A deck run that goes non-finite (or runs away) stops with RunError; trajectory.h5 opens and every frame
    written before holds finite positions; summary.json says failed, with the message and the steps done."""
    deck = blowing_up_deck(tmp_path, max_speed)
    with pytest.raises(RunError) as err:
        run_deck(deck, tmp_path / "out", quiet=True)
    step = named_step(str(err.value))
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["message"] == str(err.value)
    assert summary["steps_done"] == step + 1
    frames = TrajectoryReader(tmp_path / "out" / "trajectory.h5")
    assert frames.n_frames >= 3 and frames.steps[-1] <= step
    for frame in frames.frames():
        assert np.isfinite(frame["positions"]).all() and np.isfinite(frame["velocities"]).all()


def test_failed_run_on_the_command_line_exits_1_with_a_one_line_diagnostic(tmp_path):
    """The same blow-up from `sootdem run`: exit status 1, one error line naming the primary, the step and the
    fix, plus the hint that partial results are in the output folder."""
    blowing_up_deck(tmp_path, 1e4)
    result = CliRunner().invoke(main, ["run", str(tmp_path / "boom.toml"), "-o", str(tmp_path / "cli"), "--quiet"])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert lines[0].startswith("error: primary ") and "at step" in lines[0] and "reduce run.dt" in lines[0]
    assert lines[1].startswith("hint:") and len(lines) == 2
    assert "Traceback" not in result.output
    assert json.loads((tmp_path / "cli" / "summary.json").read_text())["status"] == "failed"
