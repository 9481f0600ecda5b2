"""The engine's arrays, grouped into the records the compiled entry points take (numba passes a named tuple
of arrays as one argument): a kernel's signature names the records it reads instead of 30-44 arrays.

Each record is a structure of arrays; EngineState holds one of each, and an exact checkpoint stores every
field of every record except ``Scratch`` as ``record.field``. Records are immutable tuples, their arrays are
not: a kernel writes into the arrays, and only the neighbour-list rebuild, which reallocates, returns a new
``Pairs``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class Particles(NamedTuple):
    """Per primary: positions, velocities (full step, and ``vp``/``wp`` predicted at the end of the step,
    which the dashpots see), forces and torques of the last evaluation, ``fs`` the soft forces of their last
    evaluation without the impulse weight (multiple time stepping), the constants of each primary (zero
    inverse mass and inertia for a fixed one), and ``x_ref``, the positions of the last list rebuild."""
    x: np.ndarray
    v: np.ndarray
    w: np.ndarray
    vp: np.ndarray
    wp: np.ndarray
    f: np.ndarray
    fs: np.ndarray
    tq: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    inv_mass: np.ndarray
    inv_inertia: np.ndarray
    fixed: np.ndarray
    x_ref: np.ndarray


class Pairs(NamedTuple):
    """The half neighbour list (rows ``row_start``, partners ``nbr``), the shear-spring histories of the pairs
    that can touch (``hist``, one row each) and each pair's row there (``hslot``, -1 for a pair that cannot
    touch before the next rebuild), each pair's state bits (neighbors.NEAR, BONDED, TOUCHING), and the rows
    of each thread's chunk."""
    row_start: np.ndarray
    nbr: np.ndarray
    hist: np.ndarray
    hslot: np.ndarray
    pstate: np.ndarray
    chunk_rows: np.ndarray


class Necks(NamedTuple):
    """Every neck the scene inserted, alive or broken, in one order: its primaries, spring history, whether
    it holds, its breaking energy, the step and mode of its fracture, and each thread's range of necks."""
    ij: np.ndarray
    hist: np.ndarray
    alive: np.ndarray
    strength: np.ndarray
    break_step: np.ndarray
    break_mode: np.ndarray
    chunks: np.ndarray


class Bodies(NamedTuple):
    """The rigid bodies: substrate and tip facets, per primary and body the contact history and touch bit,
    the tip's motion and force-filter state (params.TS_*), and the force curve recorded so far."""
    sub_tris: np.ndarray
    tip_tris: np.ndarray
    hist: np.ndarray
    touch: np.ndarray
    tip_state: np.ndarray
    record: np.ndarray
    record_n: np.ndarray


class Params(NamedTuple):
    """The packed parameters (params.py slots) and integer settings with the effect bits; the scene writes
    them, the engine only reads them (deform switches an effect on through Simulation.switch_on)."""
    P: np.ndarray
    IP: np.ndarray


class Books(NamedTuple):
    """What the loop accumulates across steps: the energy ledger (params.L_*) and the kernel counters."""
    ledger: np.ndarray
    counters: np.ndarray


class Scratch(NamedTuple):
    """Rebuilt, never restored: per-thread force buffers, per-chunk accumulators and counters, the status
    the loop returns (code, steps done, primary, step), what the threads of a persistent parallel region
    synchronise with (engine/sync.py) and post for each other (params.TM_*), and whether each chunk's necks lie
    in the rows of its pairs (``aligned[0]``, neighbors.align_neck_chunks: then a chunk writes no row before its
    own, and the force sums skip the buffers that cannot hold anything for a row)."""
    fbuf: np.ndarray
    tqbuf: np.ndarray
    fsbuf: np.ndarray
    acc: np.ndarray
    cnt: np.ndarray
    status: np.ndarray
    sync: np.ndarray
    team: np.ndarray
    aligned: np.ndarray


# The records an exact checkpoint stores, by the EngineState attribute that holds them.
PERSISTENT = {"particles": Particles, "pairs": Pairs, "necks": Necks, "bodies": Bodies, "params": Params,
              "books": Books}
