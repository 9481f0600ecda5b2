"""make_plots on synthetic output folders written with the project's own writers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sootdem_cli.analysis.afm_features import synthetic_sawtooth
from sootdem_cli.analysis.plots import PLOTS, make_plots, render_snapshot
from sootdem_cli.errors import DeckError
from sootdem_cli.io.h5md import TrajectoryReader, TrajectoryWriter

FD_HEADER = "displacement_m,force_N,tip_z_m,time_s,force_raw_N"
ALL = [f"{name}.png" for name in PLOTS]


def _chain(n, rng):
    step = rng.normal(size=(n, 3))
    step /= np.linalg.norm(step, axis=1, keepdims=True)
    return np.cumsum(step * 27e-9, axis=0)


def _write_trajectory(path, n=12, frames=3, *, energies=True, morphology=True, neck_data=True, necks=True):
    rng = np.random.default_rng(7)
    x0 = _chain(n, rng)
    pairs = np.column_stack([np.arange(n - 1), np.arange(1, n)])
    with TrajectoryWriter(path, n, parameters_toml='mode = "deform"\n', version="test", seed=1,
                          command_line="sootdem run deck.toml") as w:
        for k in range(frames):
            obs = {}
            if energies:
                kin, pot = 1e-18 * np.exp(-k), -1e-18 * (1.0 - np.exp(-k))
                obs.update(kinetic=kin, potential=pot, vdw_potential=pot, neck_elastic=0.0, dissipated=2e-19 * k,
                           work=0.0, energy_total=kin + pot + 2e-19 * k, energy_balance_error=1e-5 * k)
            if morphology:
                obs.update(radius_of_gyration=6e-8 + 1e-9 * k, coordination_number=2.0 * (n - 1) / n,
                           neck_count=float(n - 1))
            data = None
            if neck_data:
                tensile = rng.lognormal(-46.0, 1.0, n - 1)
                shear = rng.lognormal(-44.0, 1.5, n - 1)
                tensile[:2] = 0.0  # unloaded necks: excluded from the log histogram, counted in its legend
                shear[0] = 0.0
                data = {"energy_tensile": tensile, "energy_shear": shear}
            w.append_frame(10 * k, 1e-10 * k, x0 + 1e-9 * k * rng.normal(size=(n, 3)), radius=np.full(n, 14e-9),
                           ids=np.arange(n), necks=pairs if necks else None, neck_data=data,
                           observables=obs or None)


def _write_force_curve(path, noise=0.005e-9):
    z, f = synthetic_sawtooth([(60e-9, -0.8e-9), (110e-9, -0.5e-9), (160e-9, -0.3e-9)], slope=0.005,
                              noise=noise, rng=3)
    t = np.arange(z.size) * 1e-6
    np.savetxt(path, np.column_stack([z, f, z + 2e-9, t, f * 1.05]), delimiter=",", header=FD_HEADER,
               comments="")


def _full_run(outdir, **kw):
    outdir.mkdir(parents=True, exist_ok=True)
    _write_trajectory(outdir / "trajectory.h5", **kw)
    _write_force_curve(outdir / "force_displacement.csv")
    (outdir / "summary.json").write_text(json.dumps({"mode": "afm", "variant": "bare", "status": "completed"}))
    return outdir


def _check_png(path):
    import matplotlib.image as mpimg

    assert path.is_file() and path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200 and img.shape[2] in (3, 4)
    # A blank canvas is one colour; a drawn figure has axes, text and curves.
    assert float(np.ptp(img[..., :3])) > 0.2
    rgb = np.round(img[..., :3] * 255).astype(np.int32)
    packed = (rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]
    assert np.unique(packed).size > 10


def test_every_plot(tmp_path):
    out = _full_run(tmp_path / "run")
    paths = make_plots(out)
    assert [p.name for p in paths] == ALL
    for p in paths:
        assert p.parent == out / "plots"
        _check_png(p)
    assert not list((out / "plots").glob("*.part"))


def test_which_selects_and_validates(tmp_path):
    out = _full_run(tmp_path / "run", n=6, frames=2)
    paths = make_plots(out, which=["force_displacement.png", "energies"])
    assert [p.name for p in paths] == ["energies.png", "force_displacement.png"]
    assert sorted(p.name for p in (out / "plots").iterdir()) == ["energies.png", "force_displacement.png"]
    assert [p.name for p in make_plots(out, which="morphology")] == ["morphology.png"]
    with pytest.raises(DeckError, match="unknown plot"):
        make_plots(out, which=["energy"])


def test_empty_or_missing_folder_raises(tmp_path):
    with pytest.raises(DeckError, match="neither trajectory.h5 nor summary.json") as info:
        make_plots(tmp_path)
    assert info.value.exit_code == 2
    with pytest.raises(DeckError):
        make_plots(tmp_path / "does_not_exist")
    (tmp_path / "force_displacement.csv").write_text(FD_HEADER + "\n")
    with pytest.raises(DeckError):  # a stray CSV does not make a run folder
        make_plots(tmp_path)


def test_summary_only_makes_nothing(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"mode": "generate"}))
    assert make_plots(tmp_path) == []
    assert not (tmp_path / "plots").exists() or not list((tmp_path / "plots").iterdir())


def test_missing_inputs_are_skipped(tmp_path):
    # A trajectory without observables or neck data, and no force curve: only the snapshots can be drawn.
    out = tmp_path / "bare"
    out.mkdir()
    _write_trajectory(out / "trajectory.h5", n=5, frames=2, energies=False, morphology=False, neck_data=False)
    paths = make_plots(out)
    assert [p.name for p in paths] == ["snapshot_first.png", "snapshot_last.png"]
    for p in paths:
        _check_png(p)

    # Energies but no morphology; no necks at all.
    out = tmp_path / "energies_only"
    out.mkdir()
    _write_trajectory(out / "trajectory.h5", n=4, frames=2, morphology=False, neck_data=False, necks=False)
    assert [p.name for p in make_plots(out)] == ["energies.png", "snapshot_first.png", "snapshot_last.png"]

    # A force curve and a summary, no trajectory (a run stopped before its first frame was kept).
    out = tmp_path / "csv_only"
    out.mkdir()
    _write_force_curve(out / "force_displacement.csv")
    (out / "summary.json").write_text("{}")
    paths = make_plots(out)
    assert [p.name for p in paths] == ["force_displacement.png"]
    _check_png(paths[0])


def test_neck_energies_from_csv(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"mode": "deform"}))
    rng = np.random.default_rng(0)
    tensile, shear = rng.lognormal(-46, 1, 50), rng.lognormal(-44, 2, 50)
    tensile[:5] = 0.0
    rows = np.column_stack([np.arange(50), np.arange(1, 51), tensile, shear])
    np.savetxt(tmp_path / "neck_energies.csv", rows, delimiter=",", header="i,j,energy_tensile,energy_shear",
               comments="")
    paths = make_plots(tmp_path)
    assert [p.name for p in paths] == ["neck_energies.png"]
    _check_png(paths[0])


def test_all_zero_neck_energies_still_plot(tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    np.savetxt(tmp_path / "neck_energies.csv", np.zeros((4, 2)), delimiter=",", header="energy_tensile,energy_shear",
               comments="")
    paths = make_plots(tmp_path, which="neck_energies")
    _check_png(paths[0])


def test_unreadable_inputs_warn_and_skip(tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    (tmp_path / "trajectory.h5").write_bytes(b"not hdf5")
    (tmp_path / "force_displacement.csv").write_text("time_s,other\n1,2\n")
    with pytest.warns(RuntimeWarning):
        assert make_plots(tmp_path) == []


def test_force_curve_without_peaks(tmp_path):
    # Pure compression (no tension, so no peak): the curve is drawn without feature marks.
    (tmp_path / "summary.json").write_text("{}")
    d = np.linspace(-20e-9, 0.0, 50)
    f = -0.01 * d
    np.savetxt(tmp_path / "force_displacement.csv", np.column_stack([d, f, d, d, f]), delimiter=",",
               header=FD_HEADER, comments="")
    _check_png(make_plots(tmp_path)[0])


def test_large_snapshot_is_subsampled(tmp_path):
    import time

    n = 6000
    path = tmp_path / "trajectory.h5"
    _write_trajectory(path, n=n, frames=1, energies=False, morphology=False)
    with TrajectoryReader(path) as r:
        frame = r.frame(0)
    t0 = time.perf_counter()
    fig = render_snapshot(frame, title="big")
    ax = fig.axes[0]
    assert "5000 primaries drawn" in ax.get_title(loc="left")
    fig.savefig(tmp_path / "big.png")
    assert time.perf_counter() - t0 < 10.0
    _check_png(tmp_path / "big.png")


def test_snapshot_scatter_matches_radius(tmp_path):
    """Markers are sized from the radius in display units: a sphere drawn as a marker spans its diameter."""
    import matplotlib.image as mpimg

    frame = {"positions": np.array([[0.0, 0.0, 0.0], [2e-7, 0.0, 0.0]]), "radius": np.array([5e-8, 5e-8]),
             "necks": None, "neck_data": {}, "step": 0, "time": 0.0}
    widths = []
    for surface_max in (10, 0):
        fig = render_snapshot(frame, surface_max=surface_max)
        fig.axes[0].set_axis_off()
        fig.axes[0].set_title("")
        png = tmp_path / f"s{surface_max}.png"
        fig.savefig(png)
        img = mpimg.imread(png)[..., :3]
        drawn = np.flatnonzero((img.min(axis=2) < 0.95).any(axis=0))
        widths.append(drawn[-1] - drawn[0])
    # The same two spheres as facetted surfaces and as markers cover the same width within a few percent.
    assert abs(widths[0] - widths[1]) < 0.06 * widths[0]


def test_kinetic_energy_has_its_own_log_panel(tmp_path):
    from sootdem_cli.analysis.plots import _plot_energies, _Run

    out = tmp_path / "run"
    out.mkdir()
    _write_trajectory(out / "trajectory.h5")  # kinetic 1e-18 * e^-k next to potentials of the same order
    fig = _plot_energies(_Run(out))
    kinetic_axes = [ax for ax in fig.axes if ax.get_ylabel() == "kinetic energy (J)"]
    assert len(kinetic_axes) == 1 and kinetic_axes[0].get_yscale() == "log"
    assert [line.get_label() for line in kinetic_axes[0].get_lines()] == ["kinetic"]
    linear = [ax for ax in fig.axes if ax.get_ylabel().startswith("energy (")]
    assert linear and "kinetic" not in [line.get_label() for line in linear[0].get_lines()]


def test_generate_morphology_shows_the_cluster_count(tmp_path):
    from sootdem_cli.analysis.plots import _plot_morphology, _Run

    out = tmp_path / "gen"
    out.mkdir()
    n = 8
    rng = np.random.default_rng(1)
    with TrajectoryWriter(out / "trajectory.h5", n, parameters_toml='mode = "generate"\n', version="test", seed=1,
                          command_line="sootdem run gen.toml") as w:
        for k, clusters in enumerate((8, 5, 2, 1)):
            w.append_frame(10 * k, 1e-10 * k, rng.normal(size=(n, 3)) * 1e-7, radius=np.full(n, 14e-9),
                           observables={"radius_of_gyration": 1e-7, "coordination_number": 0.5 * k,
                                        "neck_count": 0.0, "n_clusters": float(clusters)})
    fig = _plot_morphology(_Run(out))
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "number of clusters" in labels and "neck count" not in labels
    ax = fig.axes[labels.index("number of clusters")]
    assert ax.get_lines()[0].get_ydata().tolist() == [8, 5, 2, 1]
