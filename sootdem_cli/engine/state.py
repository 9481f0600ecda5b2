"""EngineState: every array the compiled loop reads or writes, as one record of each kind (engine/records.py).

An exact checkpoint is this state saved whole (plus the step): positions, velocities, forces of the last
evaluation, contact and neck histories, neighbour list, tip and filter state, ledger and counters.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sootdem_cli.engine import neighbors
from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects import N_COUNTERS
from sootdem_cli.engine.records import PERSISTENT, Bodies, Books, Necks, Pairs, Params, Particles, Scratch
from sootdem_cli.engine.sync import new_sync


class IncompleteState(KeyError):
    """A saved state lacks an array of the records (written by another version of the engine)."""


@dataclass
class EngineState:
    particles: Particles
    pairs: Pairs
    necks: Necks
    bodies: Bodies
    params: Params
    books: Books
    scratch: Scratch

    @classmethod
    def from_scene(cls, scene, n_chunks: int) -> "EngineState":
        n = scene.n
        mass = scene.mass
        inertia = scene.inertia
        k = len(scene.necks)
        # Facet histories (72 B a primary and body) exist only for the bodies the scene has: the substrate's
        # are hist[0], the tip's hist[1] (a scene without a tip has no hist[1]; one without either has none).
        flags = scene.IP[p.FLAGS]
        n_body = 2 if flags & p.EFF_TIP else 1
        nb = n if flags & (p.EFF_SUBSTRATE | p.EFF_TIP) else 0
        buf_n = n if n_chunks > 1 else 0
        fixed = scene.fixed > 0
        particles = Particles(
            x=scene.x.copy(), v=scene.v.copy(), w=scene.w.copy(), vp=scene.v.copy(), wp=scene.w.copy(),
            f=np.zeros((n, 3)), fs=np.zeros((n, 3)), tq=np.zeros((n, 3)), radius=scene.radius.copy(), mass=mass,
            inertia=inertia, inv_mass=np.where(fixed, 0.0, 1.0 / mass),
            inv_inertia=np.where(fixed, 0.0, 1.0 / inertia), fixed=scene.fixed.copy(), x_ref=scene.x.copy())
        necks = Necks(
            ij=scene.necks.copy(), hist=np.zeros((k, 3, 3)), alive=np.ones(k, np.uint8),
            strength=np.asarray(scene.neck_strength, np.float64).copy(), break_step=np.full(k, -1, np.int64),
            break_mode=np.zeros(k, np.int64),
            chunks=np.array([(k * c) // n_chunks for c in range(n_chunks + 1)], np.int64))
        bodies = Bodies(
            sub_tris=scene.substrate_tris.copy(), tip_tris=scene.tip_tris.copy(),
            hist=np.zeros((n_body, nb, 3, 3)), touch=np.zeros((n_body, nb), np.uint8), tip_state=np.zeros(p.N_TS),
            record=np.zeros((max(scene.record_capacity, 1), 4)), record_n=np.zeros(1, np.int64))
        scratch = Scratch(
            fbuf=np.zeros((n_chunks, buf_n, 3)), tqbuf=np.zeros((n_chunks, buf_n, 3)),
            fsbuf=np.zeros((n_chunks, buf_n, 3)), acc=np.zeros((n_chunks, p.N_ACC)),
            cnt=np.zeros((n_chunks, N_COUNTERS), np.int64), status=np.zeros(4, np.int64), sync=new_sync(),
            team=np.zeros((n_chunks, p.N_TEAM)), aligned=np.zeros(1, np.int64))
        return cls(particles=particles, pairs=Pairs(*neighbors.empty_list(n, n_chunks)), necks=necks,
                   bodies=bodies, params=Params(P=scene.P.copy(), IP=scene.IP.copy()),
                   books=Books(ledger=np.zeros(p.N_LEDGER), counters=np.zeros(N_COUNTERS, np.int64)),
                   scratch=scratch)

    def companion(self) -> "EngineState":
        """A copy of this state for a second simulation that is stepped one after the other with this one,
        never at the same time (deform's unloaded twin): its own copy of every array the loop writes, the same
        arrays for what it only reads and for the force buffers. The constants of the primaries (radius, mass,
        inertia and their inverses, fixed) are written by nothing (a new order of the primaries, ordering.relabel,
        makes new arrays for the state it sorts), and the per-thread force buffers of Scratch hold nothing
        from one evaluation to the next (each clears the rows it reads before it writes them): sharing them
        saves 185 B a primary on 2 threads and changes no bit. The small per-chunk scratch (accumulators,
        counters, status, the region's synchronisation, whether the necks are aligned) is the copy's own."""
        q = self.particles
        shared = {"radius", "mass", "inertia", "inv_mass", "inv_inertia", "fixed"}
        particles = Particles(*[a if name in shared else a.copy() for name, a in q._asdict().items()])
        sc = self.scratch
        scratch = Scratch(fbuf=sc.fbuf, tqbuf=sc.tqbuf, fsbuf=sc.fsbuf, acc=sc.acc.copy(), cnt=sc.cnt.copy(),
                          status=sc.status.copy(), sync=new_sync(), team=sc.team.copy(), aligned=sc.aligned.copy())
        copy = lambda record: type(record)(*[a.copy() for a in record])  # noqa: E731
        return EngineState(particles=particles, pairs=copy(self.pairs), necks=copy(self.necks),
                           bodies=copy(self.bodies), params=copy(self.params), books=copy(self.books),
                           scratch=scratch)

    def arrays(self) -> dict:
        """The persistent arrays (what an exact checkpoint stores), named ``record.field``."""
        return {f"{name}.{field}": array for name in PERSISTENT
                for field, array in getattr(self, name)._asdict().items()}

    def restore(self, arrays: dict) -> None:
        """Take every persistent array from ``arrays`` (as ``arrays()`` names them); IncompleteState if one
        is missing."""
        for name, record in PERSISTENT.items():
            try:
                values = [np.ascontiguousarray(arrays[f"{name}.{field}"]) for field in record._fields]
            except KeyError as missing:
                raise IncompleteState(missing.args[0]) from None
            setattr(self, name, record(*values))
        # The chunks of the necks as this code splits them (the same as the saved ones when this code saved them).
        self.scratch.aligned[0] = neighbors.align_neck_chunks(self.necks.ij, self.pairs.chunk_rows, self.necks.chunks)

    def memory_bytes(self) -> int:
        """Bytes of the state's arrays, less chunk 0's force buffers: chunk 0 writes its forces into the primaries'
        own arrays (forces.pair_phase), so those buffers are never touched and their pages never mapped (at 10^6
        primaries on 2 threads, 72 B a primary)."""
        sc = self.scratch
        untouched = sc.fbuf[0].nbytes + sc.tqbuf[0].nbytes + sc.fsbuf[0].nbytes if sc.fbuf.shape[0] else 0
        return sum(array.nbytes for name in (*PERSISTENT, "scratch") for array in getattr(self, name)) - untouched
