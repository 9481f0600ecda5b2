"""Simulation: owns an EngineState and advances it in compiled chunks between the outputs that are due."""

from __future__ import annotations

import os
import time

import numba
import numpy as np

from sootdem_cli.engine import ordering
from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects import COUNTER_NAMES, EFFECTS, FIELD_EFFECTS
from sootdem_cli.engine.effects.neck import neck_energies
from sootdem_cli.engine.energy import STORED_NAMES, stored_energies
from sootdem_cli.engine.loop import advance, evaluate_forces, rebuild_lists, soft_weight_at
from sootdem_cli.engine import neighbors
from sootdem_cli.engine.records import Pairs
from sootdem_cli.engine.state import EngineState
from sootdem_cli.engine.sync import SYNC_VERDICT, VERDICT_ALONE
from sootdem_cli.errors import RunError

# Below this many primaries one thread beats the threads of a persistent region (measured: benchmarks/engine.py).
PARALLEL_MIN_PARTICLES = 100
# From this many primaries the engine holds them in cache order (engine/ordering.py) where the scene's order
# is poor; smaller scenes keep the scene's order, bit for bit. Measured (benchmarks/ordering.py,
# docs/performance.md): a shuffled aggregate steps as fast as a sorted one at 10^3 primaries (the state fits
# in the caches), 35 % slower at 10^4 and about 2x slower at 10^5, 3-4x at 10^6.
CACHE_ORDER_MIN_PARTICLES = 10_000
# Steps between two looks at whether the cache order has decayed (at multiples of this step, so that
# the order never depends on how a run was cut into chunks: resumed and uninterrupted runs agree).
CACHE_ORDER_CHECK_STEPS = 5000
# The order is renewed when the pairs' mean memory distance has grown to this multiple of its value
# after the last sort.
CACHE_ORDER_DECAY = 2.0
# A new order is taken only where it brings the pairs' mean memory distance down this many times: the
# generated aggregates' own order (mean 44 at 10^6 primaries) stepped as fast as the sorted one (18), while a
# shuffled one (3.3e5) stepped 3-4x slower.
CACHE_ORDER_GAIN = 10.0
# The parameter slots (of P) that hold a primary's index: what ``parameter`` gives back in the scene's order.
_PRIMARY_P_SLOTS = frozenset(slot for effect in EFFECTS for vector, slot in getattr(effect, "PRIMARY_INDEX", ())
                             if vector == "P")


def available_cores() -> int:
    """Threads numba may start, capped by the cores this process may run on (a batch scheduler's or taskset's
    affinity mask): more threads than cores would make the region's spin barriers wait for descheduled threads."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(numba.config.NUMBA_NUM_THREADS, cores))


def choose_threads(n: int, requested: int = 0) -> int:
    """Threads for n primaries: ``requested`` (run.threads) when it is set, capped by the available cores;
    else one below PARALLEL_MIN_PARTICLES and every available core above."""
    available = available_cores()
    if requested > 0:
        return min(requested, available)
    return 1 if n < PARALLEL_MIN_PARTICLES else available


def new_order(sim) -> np.ndarray | None:
    """The cache order of ``sim``'s primaries: reverse Cuthill-McKee on its neighbour list
    (ordering.graph_order), or None where the present order already keeps the pairs CACHE_ORDER_GAIN times
    closer in memory (an aggregate generated primary by primary is often in a good order already)."""
    pairs = sim.state.pairs
    if len(pairs.nbr) == 0:
        return None
    order = ordering.graph_order(pairs)
    if ordering.pair_spread(pairs, order) * CACHE_ORDER_GAIN > ordering.pair_spread(pairs):
        return None
    return order


class ExecutorChoice:
    """Which executor runs the next steps of a state split into chunks: the persistent region with a thread a
    chunk (the team, loop.team_steps) or the chunks one after the other on this thread. Both give the same
    bits (tests/test_threads.py), so the choice changes only the speed, and a busy machine can change it: with
    another process on one of 2 cores, the team's spin barriers wait for a descheduled thread and the
    150-primary restructuring scene ran at 0.26x one thread (2026-12-18). The executor that was faster on the
    last pieces runs the next piece (PIECE_S seconds of steps, at least one step); the other gets a short probe
    (PROBE_S, at least one step) once the faster one has run PROBE_EVERY pieces' worth of time for every PROBE_S
    the probe takes, so that cores that become busy or free again are noticed within seconds and probing costs
    at most PROBE_S / (PROBE_EVERY * PIECE_S) of the time whatever a step takes. (Counted in pieces, the probes
    of a 10^6-primary scene, one step of 0.3 s each, ran 1 step in 8 on one thread.)

    - An executor's first piece is one step and is not timed: it pays the one-time costs (the machine code
      loaded from numba's cache, the region's threads started). Timed, the team's first step of the
      150-primary scene took 86-96 ms, 10 steps a second against 27,000 alone, and the choice then kept the
      team idle for the next 7 s (2026-12-25).
    - The pieces after it grow from one step eightfold until one lasts PROBE_S or reaches FIRST_PIECE_STEPS: a
      rate is taken only from a piece that long, and a large scene's first piece is one step, not
      FIRST_PIECE_STEPS of them on the team.
    - An executor's rate is the better of its last SAMPLES timed pieces, so one piece slowed by a hiccup of
      the machine does not hand the run to the slower executor for a whole probe period; a lasting change
      shows in two pieces in a row and is followed. The slower executor is probed at once until it has
      SAMPLES of them: one slow first probe of the team had kept it idle for a whole 2-second benchmark run
      (2026-12-25).
    """

    PIECE_S = 0.2
    PROBE_S = 0.02
    PROBE_EVERY = 8
    FIRST_PIECE_STEPS = 200
    SAMPLES = 2

    def __init__(self):
        self.steps: dict[bool, int] = {True: 0, False: 0}
        self._samples: dict[bool, list[float]] = {True: [], False: []}  # steps per second of the last pieces
        self._since_probe = 0.0  # seconds the faster executor ran since the last probe
        self._probing = False
        self._first_steps = 1     # the next piece while no rate is known

    @property
    def rate(self) -> dict[bool, float | None]:
        """Steps per second, by "team": the better of the last SAMPLES timed pieces (None before one)."""
        return {team: max(samples) if samples else None for team, samples in self._samples.items()}

    def next_piece(self, remaining: int) -> tuple[bool, int]:
        """(run on the team?, how many steps) for the next piece of ``remaining`` steps."""
        rate = self.rate
        if rate[True] is None or rate[False] is None:
            team, probe = rate[True] is None, rate[True] is not None
        else:
            faster = rate[True] >= rate[False]
            probe_s = max(self.PROBE_S, 1.0 / rate[not faster])
            probe = self._since_probe >= self.PROBE_EVERY * self.PIECE_S * probe_s / self.PROBE_S \
                or len(self._samples[not faster]) < self.SAMPLES
            team = faster != probe
        self._probing = probe
        if self.steps[team] == 0:
            return team, 1  # its untimed first step
        known = rate[team] or rate[not team]
        steps = self._first_steps if known is None else int(known * (self.PROBE_S if probe else self.PIECE_S))
        return team, max(1, min(remaining, steps))

    def measured(self, team: bool, steps: int, seconds: float) -> None:
        """What the piece that next_piece gave out did."""
        first = self.steps[team] == 0
        self.steps[team] += steps
        if first:
            return
        if not self._samples[True] and not self._samples[False] and seconds < self.PROBE_S \
                and steps < self.FIRST_PIECE_STEPS:
            self._first_steps = min(8 * max(steps, 1), self.FIRST_PIECE_STEPS)
        elif steps > 0 and seconds > 0.0:
            samples = self._samples[team]
            samples.append(steps / seconds)
            del samples[:-self.SAMPLES]
        self._since_probe = 0.0 if self._probing else self._since_probe + seconds


class Simulation:
    """A scene being integrated. ``run(n)`` advances n steps; ``energies()`` gives the ledger.

    ``cache_order`` (default: from CACHE_ORDER_MIN_PARTICLES primaries on) lets the engine hold the primaries
    in its own order (engine/ordering.py). Everything this class gives out, and everything it takes, is in
    the scene's order and names primaries by their index in the scene, whatever order the engine keeps.
    """

    def __init__(self, scene, threads: int = 0, cache_order: bool | None = None, *, state: EngineState | None = None):
        """``state``: an engine state of this scene to take as it is (``companion`` makes one; the caller then
        sets the step and the order that go with it) instead of one built from the scene."""
        self.scene = scene
        self.threads = choose_threads(scene.n, threads)
        # The state is split into a chunk a thread; the chunks fix the arithmetic, whichever executor runs them.
        self.use_parallel = self.threads > 1
        self.executors = ExecutorChoice()
        numba.set_num_threads(self.threads)
        self.state = EngineState.from_scene(scene, self.threads) if state is None else state
        self.step = 0
        self.wall_time = 0.0
        # Engine place k holds the scene's primary _order[k] (_place is the inverse); None: the scene's order.
        self._order = None
        self._place = None
        self._neck_swapped = None  # per neck: its two primaries trade places in the engine
        self._spread0 = 0.0        # the pairs' mean memory distance after the last sort
        self.cache_order = scene.n >= CACHE_ORDER_MIN_PARTICLES if cache_order is None else bool(cache_order)
        if state is not None:
            return
        self._rebuild()
        if self.cache_order and scene.n > 1:
            self._sort(fresh=True)
        if scene.IP[p.FLAGS] & p.REF_FIRST_STEP:
            self._reference_start()
        else:
            # The first evaluation gives a_0 and must not advance any spring (it is not a step).
            self._evaluate(0.0)

    def companion(self) -> "Simulation":
        """A simulation in this one's present state, stepped on its own from here (deform's unloaded twin):
        what a Simulation of the scene restored from this one's ``checkpoint_arrays()`` is, bit for bit,
        without building a state for the scene and a copy of this one's first. It shares this one's constant
        and scratch arrays (EngineState.companion), so the two must be stepped one after the other, never at
        the same time."""
        twin = Simulation(self.scene, threads=self.threads, cache_order=self.cache_order,
                          state=self.state.companion())
        twin.step = self.step
        if self._order is not None:
            twin._order = self._order.copy()
            twin._place = self._place.copy()
            twin._neck_swapped = self._neck_swapped.copy()
            twin._spread0 = self._spread0
        return twin

    @property
    def time(self) -> float:
        return self.step * self.scene.dt

    @property
    def n(self) -> int:
        return self.scene.n

    def _rebuild(self):
        s = self.state
        s.pairs = rebuild_lists(s.particles, s.pairs, s.necks, s.params, s.scratch)

    # -- the engine's order of the primaries ----------------------------------------------------------
    def _sort(self, fresh: bool = False):
        """Put the primaries in cache order (new_order), unless the present order is as good. ``fresh``: the
        list has no history yet (set-up), so it is built again instead of carried over."""
        s = self.state
        order = new_order(self)
        if order is None:
            if self._order is None:
                # Kept as it is, but watched like a sorted order (and given out through the same path).
                self._order = np.arange(self.n)
                self._place = self._order.copy()
                self._neck_swapped = np.zeros(len(s.necks.ij), bool)
            self._spread0 = ordering.pair_spread(s.pairs)
            return
        if fresh:
            s.pairs = Pairs(*neighbors.empty_list(self.n, self.threads))
        swapped = ordering.relabel(s, order)
        if fresh:
            self._rebuild()
        if self._order is None:
            self._order = order
            self._neck_swapped = swapped
        else:
            self._order = self._order[order]
            self._neck_swapped = self._neck_swapped ^ swapped
        self._place = np.empty_like(self._order)
        self._place[self._order] = np.arange(len(self._order))
        self._spread0 = ordering.pair_spread(s.pairs)

    def _check_order(self):
        """Sort again where the primaries have moved so far that the pairs' memory distance has grown
        CACHE_ORDER_DECAY-fold (called at multiples of CACHE_ORDER_CHECK_STEPS only)."""
        if self._spread0 > 0.0 and ordering.pair_spread(self.state.pairs) > CACHE_ORDER_DECAY * self._spread0:
            self._sort()

    def _user(self, array: np.ndarray) -> np.ndarray:
        """A per-primary engine array in the scene's order (read-only)."""
        return _read_only(array if self._order is None else array[self._place])

    def _user_necks(self, ij: np.ndarray) -> np.ndarray:
        """Neck primaries as the scene gave them, from the engine's."""
        if self._order is None:
            return ij
        out = self._order[ij]
        out[self._neck_swapped] = out[self._neck_swapped][:, ::-1]
        return out

    def _reference_start(self):
        """The published leapfrog's first call (model.md §10, model.first_step = "reference"): a_0 from
        (x_0, v_0), v_-1/2 = v_0 - a_0 dt/2, and a_0' again from (x_0, v_-1/2); each evaluation advances the
        springs by a full dt, so with the first step's own they move three times. The stored velocity is set
        so that the first half-kick lands on the reference's v_1/2 = v_-1/2 + a_0' dt."""
        q = self.state.particles
        dt = self.scene.dt
        self._evaluate(dt, weight=0.0)
        q.v[:] -= 0.5 * dt * q.f * q.inv_mass[:, None]
        q.w[:] -= 0.5 * dt * q.tq * q.inv_inertia[:, None]
        self._evaluate(dt)
        q.v[:] += 0.5 * dt * q.f * q.inv_mass[:, None]
        q.w[:] += 0.5 * dt * q.tq * q.inv_inertia[:, None]

    def _evaluate(self, dt_springs: float, weight: float = 0.5):
        s = self.state
        evaluate_forces(self.use_parallel, s.particles, s.pairs, s.necks, s.bodies, s.params, s.books, s.scratch,
                        s.particles.v, s.particles.w, self.time, dt_springs,
                        soft_weight_at(self.step, s.params.IP[p.SOFT_INTERVAL]), weight)

    def run(self, n_steps: int) -> int:
        """Advance ``n_steps`` steps (fewer if the AFM record is full). Raises RunError on a non-finite state."""
        if n_steps <= 0:
            return 0
        t0 = time.perf_counter()
        if self._order is None:
            done = self._advance(n_steps)
        else:
            done = 0
            while done < n_steps:
                if self.step % CACHE_ORDER_CHECK_STEPS == 0 and self.step > 0:
                    self._check_order()
                to_check = CACHE_ORDER_CHECK_STEPS - self.step % CACHE_ORDER_CHECK_STEPS
                n = min(n_steps - done, to_check)
                ran = self._advance(n)
                done += ran
                if self._stopped_short(ran, n):
                    break
        self.wall_time += time.perf_counter() - t0
        return done

    def load_time_loop(self) -> float:
        """Load (or, on a cold cache, compile) the compiled time loop without stepping, so that the stepping
        time a run reports excludes it; returns the seconds it took."""
        t0 = time.perf_counter()
        self._advance(0)
        return time.perf_counter() - t0

    def _advance(self, n_steps: int) -> int:
        if not self.use_parallel or n_steps == 0:
            return self._advance_on(n_steps, self.use_parallel)
        done = 0
        while done < n_steps:
            team, piece = self.executors.next_piece(n_steps - done)
            t0 = time.perf_counter()
            got = self._advance_on(piece, team)
            self.executors.measured(team, got, time.perf_counter() - t0)
            done += got
            if self._stopped_short(got, piece):
                break
        return done

    def _stopped_short(self, ran: int, asked: int) -> bool:
        """Whether the steps stopped before ``asked`` were done (a full force record can stop them at the
        last one)."""
        return ran < asked or self.state.scratch.status[0] == p.ST_RECORD_FULL

    def _advance_on(self, n_steps: int, team: bool) -> int:
        """``n_steps`` steps on the team (its threads; when they turn out not to run together advance finishes
        on this thread, sync.VERDICT_ALONE) or on this thread."""
        s = self.state
        # Set for each piece, both ways: numba's thread count is one per thread, and another Simulation made or
        # stepped since may have left it at its own count (a region of 2 chunks on 1 thread fails its handshake).
        numba.set_num_threads(self.threads if team else 1)
        try:
            s.pairs = advance(n_steps, self.step, team, s.particles, s.pairs, s.necks, s.bodies, s.params, s.books,
                              s.scratch)
        finally:
            numba.set_num_threads(self.threads)
        status = s.scratch.status
        done = int(status[1])
        self.step += done
        if status[0] in (p.ST_NONFINITE, p.ST_RUNAWAY, p.ST_CRUSHED):
            i = int(status[2])
            if self._order is not None and i >= 0:
                i = int(self._order[i])
            raise RunError(self.nonfinite_message(i, int(status[3]), int(status[0])))
        return done

    def team_alone(self) -> bool:
        """Whether the last region's threads did not run at the same time (see advance)."""
        return bool(self.state.scratch.sync[SYNC_VERDICT] == VERDICT_ALONE)

    def nonfinite_message(self, i: int, step: int, code: int = p.ST_NONFINITE) -> str:
        """What went wrong with primary i (the scene's index) at ``step``, and what to do."""
        from types import SimpleNamespace

        s = SimpleNamespace(x=self.positions, v=self.velocities, w=self.angular_velocities,
                            f=self._user(self.state.particles.f))
        t = step * self.scene.dt
        finite = np.isfinite(s.x).all(1) & np.isfinite(s.v).all(1) & np.isfinite(s.w).all(1)
        bad = np.nonzero(~finite)[0]
        fix = ("The time step is probably too large for the stiffest spring or the start overlaps too much: run "
               "`sootdem check` for the safe dt, or reduce run.dt")
        if code == p.ST_CRUSHED:
            what = (f"primary {i} was pressed into a rigid body (substrate or tip) by more than half its radius at "
                    f"step {step} (t = {t:.4e} s)")
            fix = "The tip is driven too far: reduce tip.v_afm or tip.t_reversal, or start the tip higher"
        elif code == p.ST_RUNAWAY:
            what = (f"primary {i} ran away at step {step} (t = {t:.4e} s): speed {np.linalg.norm(s.v[i]):.3e} m/s "
                    f"above run.max_speed = {self.parameter(p.MAX_SPEED):.3g} m/s")
        else:
            listed = ", ".join(str(k) for k in bad[:10]) + (f" and {len(bad) - 10} more" if len(bad) > 10 else "")
            what = (f"the state of primary {listed if len(bad) else i} became non-finite at step {step} "
                    f"(t = {t:.4e} s)")
        near = ""
        ok = np.nonzero(finite)[0]
        if finite[i] and len(ok) > 1:
            with np.errstate(over="ignore", invalid="ignore"):
                d = np.linalg.norm(s.x[ok] - s.x[i], axis=1)
            d[ok == i] = np.inf
            if np.isfinite(d).any():
                j = int(ok[np.argmin(d)])
                near = f"; its nearest primary is {j} at centre distance {d.min():.3e} m"
        with np.errstate(over="ignore", invalid="ignore"):
            fmag = float(np.linalg.norm(s.f[i]))
        return f"{what}: force {fmag:.3e} N{near}. {fix}"

    # -- observables -----------------------------------------------------------------------------------
    def energies(self) -> dict:
        s = self.state
        stored = stored_energies(s.particles, s.pairs, s.necks, s.bodies, s.params)
        off = {effect.ENERGIES[0] for effect in self._field_effects_off()}
        out = {name: float(val) for name, val in zip(STORED_NAMES, stored) if name not in off}
        ledger = s.books.ledger
        for k, name in enumerate(p.LEDGER_NAMES):
            out[name] = float(ledger[k])
        # The last evaluation's force has had one of its two half-kicks: so has its power.
        half = 0.5 * self.scene.dt
        out["dissipated_damping"] -= half * float(ledger[p.L_DAMPING_POWER])
        out["work_external"] -= half * float(ledger[p.L_WORK_POWER])
        out["work_tip"] -= half * float(ledger[p.L_TIP_POWER])
        kinetic = out["kinetic_translational"] + out["kinetic_rotational"]
        potential = sum(out.get(k, 0.0) for k in STORED_NAMES[2:])
        dissipated = out["dissipated_damping"] + out["dissipated_friction"] + out["dissipated_fracture"]
        work = out["work_external"] + out["work_tip"]
        out["kinetic"] = kinetic
        out["potential"] = potential
        out["dissipated"] = dissipated
        out["work"] = work
        out["total"] = kinetic + potential + dissipated - work
        return out

    def neck_energies(self) -> np.ndarray:
        s = self.state
        return neck_energies(s.particles, s.necks, s.params)

    def _field_effects_off(self) -> list:
        """The registry's field effects this scene does not have: they get no entry in the energies and
        counters (a line that is zero in every run without them)."""
        return [effect for effect in FIELD_EFFECTS if not self.has(effect.BITS[0])]

    def counters(self) -> dict:
        """Kernel evaluations per effect (a field effect that is off has no entry, as in energies)."""
        off = {effect.COUNTERS[0] for effect in self._field_effects_off()}
        return {name: int(self.state.books.counters[k]) for k, name in enumerate(COUNTER_NAMES) if name not in off}

    def alive_necks(self) -> np.ndarray:
        necks = self.state.necks
        return self._user_necks(necks.ij)[necks.alive > 0]

    # -- what the modes read and do: the engine's arrays and slots stay the engine's --------------------
    # Read-only views (no copy per frame); a writer outside the engine would desynchronise its books.
    @property
    def positions(self) -> np.ndarray:
        return self._user(self.state.particles.x)

    @property
    def velocities(self) -> np.ndarray:
        return self._user(self.state.particles.v)

    @property
    def angular_velocities(self) -> np.ndarray:
        return self._user(self.state.particles.w)

    @property
    def radii(self) -> np.ndarray:
        return self._user(self.state.particles.radius)

    @property
    def fixed(self) -> np.ndarray:
        """1 for a primary held in place, else 0 (uint8)."""
        return self._user(self.state.particles.fixed)

    @property
    def necks(self) -> np.ndarray:
        """Every neck the scene inserted, alive or broken: (K, 2) primary indices, the order of all per-neck
        arrays (``neck_alive``, ``neck_strengths``, ``neck_breaks``, ``neck_energies``)."""
        return _read_only(self._user_necks(self.state.necks.ij))

    @property
    def neck_alive(self) -> np.ndarray:
        return self.state.necks.alive > 0

    @property
    def neck_strengths(self) -> np.ndarray:
        """Breaking energy of every neck (J; inf where it cannot break)."""
        return _read_only(self.state.necks.strength)

    @property
    def neck_history(self) -> np.ndarray:
        """The neck springs' elongations (K, 3, 3): tangential, rolling and torsion, each a vector (m), as the
        neck's first primary sees them."""
        hist = self.state.necks.hist
        if self._order is not None and self._neck_swapped.any():
            hist = hist.copy()
            ordering.swap_springs(hist, self._neck_swapped)
        return _read_only(hist)

    def neck_breaks(self) -> tuple[np.ndarray, np.ndarray]:
        """(step, mode code) of every neck's fracture; step -1 for a neck that holds."""
        necks = self.state.necks
        return _read_only(necks.break_step), _read_only(necks.break_mode)

    @property
    def substrate_triangles(self) -> np.ndarray:
        return _read_only(self.state.bodies.sub_tris)

    @property
    def tip_triangles(self) -> np.ndarray:
        """The tip's facets where the scene placed them; the tip has since moved by ``tip_offset`` along z."""
        return _read_only(self.state.bodies.tip_tris)

    @property
    def tip_offset(self) -> float:
        return float(self.state.bodies.tip_state[p.TS_OFFSET])

    @property
    def tip_apex_height(self) -> float:
        return self.parameter(p.TIP_Z0) + self.tip_offset

    def tip_force(self) -> tuple[float, float]:
        """(force through the cantilever's transfer function, raw force on the tip) of the last step, N."""
        ts = self.state.bodies.tip_state
        return float(ts[p.TS_F_APP]), float(ts[p.TS_F_RAW])

    @property
    def cantilever_work(self) -> float:
        return float(self.state.bodies.tip_state[p.TS_CANTILEVER_WORK])

    def parameter(self, slot: int) -> float:
        """A packed parameter (engine/params.py) as the scene set it."""
        value = float(self.state.params.P[slot])
        if self._order is not None and slot in _PRIMARY_P_SLOTS and 0 <= value < len(self._order):
            value = float(self._order[int(value)])
        return value

    def has(self, bit: int) -> bool:
        """Whether an effect or behaviour bit (engine/params.py) is on now."""
        return bool(self.state.params.IP[p.FLAGS] & bit)

    def switch_on(self, bit: int) -> None:
        """Evaluate an effect from the next step on whose parameters the scene packed (deform's load, applied
        once the aggregate has relaxed)."""
        self.state.params.IP[p.FLAGS] |= bit

    def memory_bytes(self) -> int:
        return self.state.memory_bytes()

    def momentum(self) -> np.ndarray:
        q = self.state.particles
        return (q.mass[:, None] * q.v).sum(axis=0)

    def angular_momentum(self) -> np.ndarray:
        q = self.state.particles
        return (q.inertia[:, None] * q.w + np.cross(q.x, q.mass[:, None] * q.v)).sum(axis=0)

    def force_record(self) -> np.ndarray:
        bodies = self.state.bodies
        return bodies.record[: int(bodies.record_n[0])].copy()

    # -- exact checkpoints -----------------------------------------------------------------------------
    def checkpoint_arrays(self) -> dict:
        """The engine's state as it is (in its order of the primaries, with that order: a resumed run
        continues bit for bit)."""
        arrays = {k: np.array(v, copy=True) for k, v in self.state.arrays().items()}
        arrays["_step"] = np.array(self.step, np.int64)
        if self._order is not None:
            arrays["_order"] = self._order.copy()
            arrays["_neck_swapped"] = self._neck_swapped.copy()
            arrays["_order_spread0"] = np.array(self._spread0)
        return arrays

    def restore(self, arrays: dict):
        """The state of ``checkpoint_arrays``; engine.state.IncompleteState if an array is missing."""
        self.state.restore(arrays)
        self.step = int(arrays["_step"])
        if "_order" in arrays:
            self._order = np.ascontiguousarray(arrays["_order"], np.int64)
            self._neck_swapped = np.ascontiguousarray(arrays["_neck_swapped"], bool)
            self._spread0 = float(arrays["_order_spread0"])
            self._place = np.empty_like(self._order)
            self._place[self._order] = np.arange(len(self._order))
            if len(self._order) != self.n:
                raise ValueError(f"the saved order has {len(self._order)} primaries, the scene {self.n}")
        else:
            self._order = self._place = self._neck_swapped = None
            self._spread0 = 0.0


def _read_only(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.flags.writeable = False
    return view


def default_threads() -> int:
    return int(os.environ.get("SOOTDEM_THREADS", "0"))
