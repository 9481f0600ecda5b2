"""Where real scenes become unstable, and where the time-step check refuses (scene/checks.py).

dt ladders around the limit the check computes (the largest dt at which the scene's fastest spring and
dashpot modes are stable under the engine's step) on the published decks' scenes, built from the dense test
aggregates of tests/data/dense (primaries touching up to six others and carrying up to six necks): a
restructuring scene (necks, contacts, coating), a deposition scene (every contact necked, a substrate) and an
AFM scene (98 % necked, substrate and tip), with lagged and predicted dashpots, plus small scenes of primaries
with 1 to 6 springs of one kind (necked rows and stars, a row of touching contacts). Each run starts from
random velocities and spins (every mode excited) and is called unstable when it stops on non-finite state or
its kinetic energy grows a hundredfold.

Measured on the shared 2-core machine (2026-12-18), ladder 0.90, 0.97, 1.03, 1.10, 1.25 of the computed limit:
every scene, small or published, lagged or predicted, is stable at 0.97 and blows up at 1.03. The limit is
exact to the ladder's +-3 %, so the check refuses above REFUSE_FRACTION = 1 of it (a stated margin of 3 %
either way: a run between 1 and 1.03 may be refused though stable, one between 0.97 and 1 accepted though
unstable, where the engine stops it with a diagnostic). The published dt = 5e-14 s is 0.82 (restructuring),
0.86 (deposition) and 0.88 (AFM) of the limit on these aggregates with lagged dashpots, as published; with
predicted dashpots it is 1.56-1.66 of it, and refused.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from sootdem_cli.deck.load import load_deck
from sootdem_cli.engine import params as p
from sootdem_cli.engine.simulation import Simulation
from sootdem_cli.errors import DeckError, RunError
from sootdem_cli.scene.build import make_scene
from sootdem_cli.scene.checks import REFUSE_FRACTION, check_time_step, time_step_limits

DATA = Path(__file__).parent / "data"
R = 14e-9
BOND = {"k_n_bond": 1e5, "k_t_bond": 1e5, "k_r_bond": 1e5, "k_o_bond": 1e5, "gamma_n_bond": 1.25e-7,
        "gamma_t_bond": 2.5e-8, "gamma_r_bond": 6.25e-9, "gamma_o_bond": 6.25e-9}
LADDER = (0.90, 0.97, 1.03, 1.10, 1.25)


def published_scene(tmp_path: Path, deck_name: str, aggregate: str = "dense_150.vtk"):
    """The scene `sootdem run` builds from a published deck on a dense test aggregate."""
    from sootdem_cli.modes import run_scene

    for f in (DATA / "reference_decks").glob("*.xml"):
        shutil.copy(f, tmp_path / f.name)
    (tmp_path / "run").mkdir(exist_ok=True)
    shutil.copy(DATA / "dense" / aggregate, tmp_path / "example_aggregate.vtk")
    shutil.copy(DATA / "dense" / aggregate.replace(".vtk", "_on_substrate.vtk"), tmp_path / "run" / "particles_499.vtk")
    deck = load_deck(tmp_path / deck_name, ["run.t_tot=2e-9"])
    return deck, run_scene(deck)


def star(z: int):
    """A primary necked to z others placed around it in 3D (octahedron directions), undamped-free."""
    dirs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)[:z]
    x = np.vstack([[0, 0, 0], 2 * R * dirs])
    return x, np.array([[0, k + 1] for k in range(z)])


def small_scene(kind: str, dashpot: str):
    if kind.startswith("row"):
        n = int(kind[3:])
        x = np.zeros((n, 3))
        x[:, 0] = 2 * R * np.arange(n)
        necks = np.array([[k, k + 1] for k in range(n - 1)])
    elif kind.startswith("star"):
        x, necks = star(int(kind[4:]))
    else:  # "contacts": a row of 4 touching primaries, contact springs only (overlap 0.1 nm)
        x = np.zeros((4, 3))
        x[:, 0] = (2 * R - 1e-10) * np.arange(4)
        return make_scene({"run": {"dt": 1e-14, "dashpot": dashpot},
                           "contact": {"k_n": 1e5, "k_t": 1e5, "k_r": 1e5, "k_o": 1e5, "gamma_n": 1.25e-7,
                                       "gamma_t": 2.5e-8, "gamma_r": 6.25e-9, "gamma_o": 6.25e-9}}, x)
    return make_scene({"run": {"dt": 1e-14, "dashpot": dashpot}, "neck": BOND}, x, necks=necks)


def kinetic_history(scene, dt: float, steps: int, seed: int = 0) -> list[float] | None:
    """Kinetic energy every steps/10 from random velocities and spins; None if the run stops on a non-finite
    or runaway state."""
    rng = np.random.default_rng(seed)
    scene.P[p.DT] = dt
    scene.v = rng.normal(scale=0.05, size=scene.x.shape)
    scene.w = rng.normal(scale=0.05 / R, size=scene.x.shape)
    sim = Simulation(scene, threads=1)
    out = []
    try:
        for _ in range(10):
            sim.run(steps // 10)
            out.append(sim.energies()["kinetic"])
    except RunError:
        return None
    return out if all(math.isfinite(e) for e in out) else None


def onset(scene, steps: int) -> tuple[float | None, float | None]:
    """(largest stable, smallest unstable) fraction of the computed limit on LADDER. Unstable: the run stops
    on a non-finite or runaway state, or its kinetic energy exceeds a hundred times the largest of a run at
    half the limit (a real scene's own motion, released contact energy or coating pull, is not growth)."""
    lim = time_step_limits(scene)
    x0, v0, w0 = scene.x.copy(), scene.v.copy(), scene.w.copy()

    def history(frac):
        scene.x, scene.v, scene.w = x0.copy(), v0.copy(), w0.copy()
        return kinetic_history(scene, frac * lim.dt_stable, steps)

    reference = history(0.5)
    assert reference is not None, "unstable at half the computed limit"
    ceiling = 100 * max(reference)
    stable, unstable = None, None
    for frac in LADDER:
        energies = history(frac)
        if energies is None or max(energies) > ceiling:
            unstable = frac
            break
        stable = frac
    return stable, unstable


@pytest.mark.parametrize("kind", ["row2", "row3", "row5", "star3", "star4", "star6", "contacts"])
@pytest.mark.parametrize("dashpot", ["lagged", "predicted"])
def test_small_scenes_blow_up_just_above_the_computed_limit(kind, dashpot):
    stable, unstable = onset(small_scene(kind, dashpot), steps=4000)
    assert stable is not None and stable >= 0.97, f"{kind}: unstable below 0.97 of the computed limit"
    assert unstable is not None and unstable <= 1.03, f"{kind}: stable at {stable}, above the limit"


@pytest.mark.physics
@pytest.mark.parametrize("deck_name", ["restructuring_input.xml", "deposition_input.xml",
                                       "afm_necking_fraction_input.xml"])
@pytest.mark.parametrize("dashpot", ["lagged", "predicted"])
def test_published_scenes_blow_up_just_above_the_computed_limit(tmp_path, deck_name, dashpot):
    _, scene = published_scene(tmp_path, deck_name)
    if dashpot == "predicted":
        scene.IP[p.FLAGS] &= ~p.LAGGED_DASHPOTS
    stable, unstable = onset(scene, steps=3000)
    assert stable is not None and stable >= 0.97
    assert unstable is not None and unstable <= 1.03


@pytest.mark.parametrize("deck_name", ["restructuring_input.xml", "deposition_input.xml",
                                       "afm_necking_fraction_input.xml"])
def test_published_decks_pass_the_check_on_dense_aggregates(tmp_path, deck_name):
    """The published dt = 5e-14 s on primaries with up to six necks: below the limit, accepted."""
    deck, scene = published_scene(tmp_path, deck_name)
    lim = time_step_limits(scene)
    assert int(lim.n_necks.max()) >= 5 and scene.dt == 5e-14
    assert scene.dt < REFUSE_FRACTION * lim.dt_stable
    check_time_step(scene, "warn")


def test_refusal_names_the_limit_and_the_fix(tmp_path):
    deck, scene = published_scene(tmp_path, "deposition_input.xml")
    lim = time_step_limits(scene)
    scene.P[p.DT] = 1.05 * lim.dt_stable
    with pytest.raises(DeckError) as err:
        check_time_step(scene, "warn")
    text = str(err.value)
    assert "beyond the stability limit of this aggregate" in text and f"use dt <= {lim.dt_stable:.3g} s" in text


def random_psd(rng, dim: int, blocks: int):
    """A sparse symmetric PSD matrix: a sum of random rank-one 12-dof blocks, like the springs' B^T B."""
    from sootdem_cli.scene.checks import _SymmetricMatrix

    rows, cols, vals = [], [], []
    for _ in range(blocks):
        dofs = rng.choice(dim, size=12, replace=False)
        b = rng.normal(size=(3, 12)) * rng.uniform(0.1, 10.0)
        rows.append(np.repeat(dofs, 12))
        cols.append(np.tile(dofs, 12))
        vals.append((b.T @ b).ravel())
    return _SymmetricMatrix(dim, np.concatenate(rows), np.concatenate(cols), np.concatenate(vals))


@pytest.mark.parametrize("seed", range(4))
def test_lanczos_gives_the_dense_largest_eigenpair(seed):
    from sootdem_cli.scene.checks import _largest_eigenpair

    rng = np.random.default_rng(seed)
    dim = int(rng.integers(61, 400))
    a = random_psd(rng, dim, int(rng.integers(5, 3 * dim)))
    lam, vec = _largest_eigenpair(a, dim)
    want, vecs = np.linalg.eigh(a.toarray())
    assert lam == pytest.approx(want[-1], rel=1e-10)
    assert np.linalg.norm(a @ vec - lam * vec) <= 1e-8 * lam
    if want[-1] - want[-2] > 1e-6 * want[-1]:
        assert abs(vec @ vecs[:, -1]) == pytest.approx(1.0, abs=1e-8)


@pytest.mark.parametrize("deck_name", ["restructuring_input.xml", "deposition_input.xml",
                                       "afm_necking_fraction_input.xml"])
def test_numpy_lanczos_limits_are_arpack_limits(tmp_path, deck_name, monkeypatch):
    """The check's own Lanczos (numpy) and ARPACK (scipy, still used above _ARPACK_ABOVE degrees of freedom)
    give the same limits, the same primaries and so the same verdicts on the published scenes."""
    from sootdem_cli.scene import checks

    _, scene = published_scene(tmp_path, deck_name)
    ours = time_step_limits(scene)
    monkeypatch.setattr(checks, "_ARPACK_ABOVE", 0)
    arpack = time_step_limits(scene)
    assert ours.dt_stable == pytest.approx(arpack.dt_stable, rel=1e-9)
    assert ours.omega_max == pytest.approx(arpack.omega_max, rel=1e-9)
    assert ours.nu_max == pytest.approx(arpack.nu_max, rel=1e-9)
    assert (ours.omega_primary, ours.nu_primary, ours.mode_primary) == \
        (arpack.omega_primary, arpack.nu_primary, arpack.mode_primary)
    assert ours.describe() == arpack.describe()


def test_time_step_limits_do_not_depend_on_the_assembly_blocks(monkeypatch):
    # The check assembles its sparse matrices a block of pairs at a time (memory O(block), not 27 KB a
    # pair); blocks of 5 pairs, necks and substrate walls included, give the same limit as one block.
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from scenes import scenes

    from sootdem_cli.scene import checks

    scene = dict(scenes(1))["deposition"]
    whole = time_step_limits(scene)
    monkeypatch.setattr(checks, "_PAIR_CHUNK", 5)
    blocked = time_step_limits(scene)
    assert blocked.dt_stable == pytest.approx(whole.dt_stable, rel=1e-12)
    assert blocked.omega_max == pytest.approx(whole.omega_max, rel=1e-12)
    assert blocked.mode_primary == whole.mode_primary


def operator_scenes():
    """The benchmark scenes (necks, contacts, substrate; tip), one with a stiff anchor spring (a point spring
    that sets the stiffest mode) and a few fixed primaries (zero rows of M^-1/2)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from scenes import scenes

    from sootdem_cli.scene.geometry import substrate_triangles

    out = dict(scenes(1))
    base = out["deposition"]
    fixed = np.zeros(base.n, np.int8)
    fixed[[5, 17, 60]] = 1
    tables = {"run": {"dt": 5e-14, "r_verlet": 42e-9}, "contact": {}, "neck": {}, "vdw": {"A": 1e-19, "h0": 1e-9},
              "substrate": {"A": 1e-19, "h0": 1e-9}, "anchor": {"primary": 7, "k": 1e7}}
    out["anchored"] = make_scene(tables, base.x, base.radius, necks=base.necks, fixed=fixed,
                                 substrate_tris=substrate_triangles(7e-7))
    return out


def test_spring_products_are_the_assembled_matrices(monkeypatch):
    """The large scenes' matrix-free K~ and G~ (scene/spring_operator.py) equal the numpy path's assembled
    matrices, products of K~, G~ and of a K~ + b G~ alike, on scenes with every kind of spring."""
    from sootdem_cli.scene import checks
    from sootdem_cli.scene.spring_operator import ScaledSprings, SpringOperator

    rng = np.random.default_rng(3)
    for name, scene in operator_scenes().items():
        captured = {}
        real = checks._spring_matrices

        def capture(*args):
            captured["args"] = args
            return real(*args)

        with monkeypatch.context() as m:
            m.setattr(checks, "_spring_matrices", capture)
            time_step_limits(scene)
        x, radius, inv_sqrt, sets, points = captured["args"]
        assembled = checks._assemble(len(inv_sqrt), checks._spring_entries(x, radius, inv_sqrt, sets, points))
        springs = SpringOperator(x, radius, inv_sqrt, [(w[:, 0] if wall else w, wall, k, g)
                                                      for w, wall, k, g in sets], points)
        k_op, g_op = ScaledSprings(springs, 1.0, 0.0), ScaledSprings(springs, 0.0, 1.0)
        assert not k_op.is_zero and not g_op.is_zero
        k_dense, g_dense = assembled["k"].toarray(), assembled["g"].toarray()
        for _ in range(3):
            v = rng.normal(size=len(inv_sqrt))
            for op, dense in ((k_op, k_dense), (g_op, g_dense), (k_op.combined(2.5e-27, g_op, 3e-14),
                                                              2.5e-27 * k_dense + 3e-14 * g_dense)):
                want = dense @ v
                assert np.allclose(op @ v, want, rtol=0.0, atol=1e-13 * np.abs(want).max()), name


def test_matrix_free_limits_are_the_assembled_matrices_limits(monkeypatch):
    """What the check reports on a large scene (ARPACK on the matrix-free products) equals what ARPACK on the
    assembled sparse matrices gave (the check before it went matrix-free: scipy's CSR matrices and
    alpha K + beta G as an operator), to round-off: the limits to 1e-12, the same primaries."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.linalg import LinearOperator

    from sootdem_cli.scene import checks

    class Assembled(LinearOperator):
        def __init__(self, mats, a, b):
            super().__init__(np.dtype(np.float64), mats["k"].shape)
            self.mats, self.a, self.b = mats, a, b
            self.is_zero = (a == 0.0 or mats["k"].nnz == 0) and (b == 0.0 or mats["g"].nnz == 0)

        def _matvec(self, v):
            return self.a * (self.mats["k"] @ v) + self.b * (self.mats["g"] @ v)

        def combined(self, alpha, other, beta):
            return Assembled(self.mats, alpha * self.a + beta * other.a, alpha * self.b + beta * other.b)

    def assembled(x, radius, inv_sqrt, sets, points):
        dim = len(inv_sqrt)
        parts = checks._spring_entries(x, radius, inv_sqrt, sets, points)
        mats = {what: csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                 shape=(dim, dim)) for what, (rows, cols, vals) in parts.items()}
        return {"k": Assembled(mats, 1.0, 0.0), "g": Assembled(mats, 0.0, 1.0)}

    monkeypatch.setattr(checks, "_ARPACK_ABOVE", 0)
    for name, scene in operator_scenes().items():
        products = time_step_limits(scene)
        with monkeypatch.context() as m:
            m.setattr(checks, "_spring_matrices", assembled)
            matrices = time_step_limits(scene)
        for key in ("dt_stable", "omega_max", "nu_max", "dt_accurate"):
            assert getattr(products, key) == pytest.approx(getattr(matrices, key), rel=1e-12, abs=0.0), (name, key)
        assert (products.omega_primary, products.nu_primary, products.mode_primary) == \
            (matrices.omega_primary, matrices.nu_primary, matrices.mode_primary), name
