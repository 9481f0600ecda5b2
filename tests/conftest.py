"""Shared test fixtures: tiny aggregates of touching primaries, written where a deck can load them."""

from __future__ import annotations

import numpy as np
import pytest

from sootdem_cli.io.aggregates import Aggregate, write_aggregate

R_PART = 14e-9


class TinyAggregates:
    """Builders of small aggregates (positions in m, radius R_PART); ``write`` stores one as an HDF5 state."""

    r = R_PART

    def __init__(self, folder):
        self.folder = folder

    def write(self, name: str, x, **fields) -> str:
        path = self.folder / f"{name}.h5"
        agg = Aggregate(positions=x, radii=np.full(len(x), self.r), **fields)
        write_aggregate(path, agg, type="h5", r_part=self.r)
        return str(path)

    def chain(self, n: int) -> np.ndarray:
        """n touching primaries along x, centred on the origin."""
        x = np.zeros((n, 3))
        x[:, 0] = 2.0 * self.r * np.arange(n)
        return x - x.mean(axis=0)

    def bent_chain(self, n_arm: int) -> np.ndarray:
        """An L of 2 n_arm + 1 primaries: n_arm necks along x up to the corner (index n_arm), n_arm along y."""
        d = 2.0 * self.r
        arm_x = [(d * k, 0.0, 0.0) for k in range(n_arm + 1)]
        arm_y = [(d * n_arm, d * k, 0.0) for k in range(1, n_arm + 1)]
        x = np.array(arm_x + arm_y)
        return x - x.mean(axis=0)

    def cube(self, m: int = 3) -> np.ndarray:
        """m x m x m simple cubic lattice of touching primaries: a contact graph full of loops."""
        g = 2.0 * self.r * np.arange(m)
        x = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
        return x - x.mean(axis=0)

    def random_chain(self, n: int, seed: int) -> np.ndarray:
        """A self-avoiding random chain: each primary touches the previous one in a random direction and keeps
        a gap of at least 2 nm from all others, so the chain's own contacts are the only neck candidates (an
        open, floppy shape that depends on numpy's generator alone)."""
        rng = np.random.default_rng(seed)
        x = np.zeros((n, 3))
        k = 1
        while k < n:
            u = rng.normal(size=3)
            c = x[k - 1] + 2.0 * self.r * u / np.linalg.norm(u)
            if k < 2 or np.min(np.linalg.norm(x[: k - 1] - c, axis=1)) >= 2.0 * self.r + 2e-9:
                x[k] = c
                k += 1
        return x - x.mean(axis=0)

    def tunable(self, n: int, seed: int, df: float = 1.78, k0: float = 1.3) -> np.ndarray:
        from sootdem_cli.scene.tunable import tunable_aggregate

        x, _, _ = tunable_aggregate(n, df, k0, self.r, rng=seed)
        return x


@pytest.fixture
def aggregates(tmp_path) -> TinyAggregates:
    return TinyAggregates(tmp_path)
