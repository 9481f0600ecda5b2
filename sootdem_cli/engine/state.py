"""EngineState: every array the compiled loop reads or writes, as one plain record (structure of arrays).

An exact checkpoint is this record saved whole (plus the step): positions, velocities, forces of the last
evaluation, contact and neck histories, neighbour list, tip and filter state, ledger and counters.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from sootdem_cli.engine import neighbors
from sootdem_cli.engine import params as p
from sootdem_cli.engine.forces import N_ACC


@dataclass
class EngineState:
    x: np.ndarray
    v: np.ndarray
    w: np.ndarray
    vp: np.ndarray
    wp: np.ndarray
    f: np.ndarray
    tq: np.ndarray
    # Soft forces (van der Waals, coating) of their last evaluation, without the impulse weight: the velocity
    # predicted across a multiple-time-stepping impulse needs them (loop.kick_drift).
    fs: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    inv_mass: np.ndarray
    inv_inertia: np.ndarray
    fixed: np.ndarray
    x_ref: np.ndarray
    row_start: np.ndarray
    nbr: np.ndarray
    hist: np.ndarray
    pstate: np.ndarray
    chunk_rows: np.ndarray
    neck_ij: np.ndarray
    neck_hist: np.ndarray
    neck_alive: np.ndarray
    neck_strength: np.ndarray
    neck_break_step: np.ndarray
    neck_break_mode: np.ndarray
    neck_chunks: np.ndarray
    sub_tris: np.ndarray
    tip_tris: np.ndarray
    body_hist: np.ndarray
    body_touch: np.ndarray
    tip_state: np.ndarray
    record: np.ndarray
    record_n: np.ndarray
    P: np.ndarray
    IP: np.ndarray
    ledger: np.ndarray
    counters: np.ndarray
    fbuf: np.ndarray
    tqbuf: np.ndarray
    fsbuf: np.ndarray
    acc: np.ndarray
    cnt: np.ndarray
    status: np.ndarray

    # Scratch buffers that are rebuilt, not restored.
    SCRATCH = ("fbuf", "tqbuf", "fsbuf", "acc", "cnt", "status")

    @classmethod
    def from_scene(cls, scene, n_chunks: int) -> "EngineState":
        n = scene.n
        mass = scene.mass
        inertia = scene.inertia
        k = len(scene.necks)
        n_body = 2
        # Facet histories exist only in scenes that have a substrate or a tip.
        nb = n if scene.IP[p.FLAGS] & (p.EFF_SUBSTRATE | p.EFF_TIP) else 0
        buf_n = n if n_chunks > 1 else 0
        neck_chunks = np.array([(k * c) // n_chunks for c in range(n_chunks + 1)], np.int64)
        row_start, nbr, hist, pstate, chunk_rows = neighbors.empty_list(n, n_chunks)
        return cls(
            x=scene.x.copy(), v=scene.v.copy(), w=scene.w.copy(), vp=scene.v.copy(), wp=scene.w.copy(), f=np.zeros((n, 3)), tq=np.zeros((n, 3)), fs=np.zeros((n, 3)),
            radius=scene.radius.copy(), mass=mass, inertia=inertia,
            inv_mass=np.where(scene.fixed > 0, 0.0, 1.0 / mass), inv_inertia=np.where(scene.fixed > 0, 0.0,
                                                                                       1.0 / inertia),
            fixed=scene.fixed.copy(), x_ref=scene.x.copy(),
            row_start=row_start, nbr=nbr, hist=hist, pstate=pstate, chunk_rows=chunk_rows,
            neck_ij=scene.necks.copy(), neck_hist=np.zeros((k, 3, 3)), neck_alive=np.ones(k, np.uint8),
            neck_strength=np.asarray(scene.neck_strength, np.float64).copy(),
            neck_break_step=np.full(k, -1, np.int64), neck_break_mode=np.zeros(k, np.int64),
            neck_chunks=neck_chunks, sub_tris=scene.substrate_tris.copy(), tip_tris=scene.tip_tris.copy(),
            body_hist=np.zeros((n_body, nb, 3, 3)), body_touch=np.zeros((n_body, nb), np.uint8),
            tip_state=np.zeros(p.N_TS), record=np.zeros((max(scene.record_capacity, 1), 4)),
            record_n=np.zeros(1, np.int64), P=scene.P.copy(), IP=scene.IP.copy(),
            ledger=np.zeros(p.N_LEDGER), counters=np.zeros(p.N_COUNTERS, np.int64),
            fbuf=np.zeros((n_chunks, buf_n, 3)), tqbuf=np.zeros((n_chunks, buf_n, 3)),
            fsbuf=np.zeros((n_chunks, buf_n, 3)),
            acc=np.zeros((n_chunks, N_ACC)), cnt=np.zeros((n_chunks, p.N_COUNTERS), np.int64),
            status=np.zeros(4, np.int64),
        )

    def arrays(self) -> dict:
        """The persistent arrays (what an exact checkpoint stores)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in self.SCRATCH}

    def memory_bytes(self) -> int:
        return sum(getattr(self, f.name).nbytes for f in fields(self))
