"""Diagnostic plots of a run's output folder (``sootdem plot OUTDIR``).

:func:`make_plots` reads what a run left in OUTDIR (see ``docs/outputs.md``) and writes PNGs into
``OUTDIR/plots/``: ``energies.png``, ``morphology.png``, ``force_displacement.png``, ``neck_energies.png``,
``snapshot_first.png`` and ``snapshot_last.png``. A plot whose inputs the run did not write is skipped
without a word; an input that exists but cannot be read is skipped with a warning, so one damaged file
does not cost the other plots.

Figures are built on :class:`matplotlib.figure.Figure` with an Agg canvas rather than through pyplot:
that renders headless whatever backend the calling process selected, and leaves pyplot's global figure
registry (and an interactive session's backend) alone.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Iterable

import numpy as np

from sootdem_cli.errors import DeckError

__all__ = ["make_plots", "PLOTS", "SNAPSHOT_MAX_PRIMARIES", "SPHERE_SURFACE_MAX"]

PLOTS = ("energies", "morphology", "force_displacement", "neck_energies", "snapshot_first", "snapshot_last")

# Above this many primaries a snapshot draws a random subset: a 3-D scatter sorts its markers by depth on
# every draw, and past a few thousand markers the picture is a blob anyway.
SNAPSHOT_MAX_PRIMARIES = 5000
# Up to this many primaries a snapshot draws shaded sphere surfaces (72 facets each); beyond, depth-sorting
# the facets costs seconds, and scatter markers sized to the radius look the same at that density.
SPHERE_SURFACE_MAX = 300

DPI = 120

_KINETIC_PARTS = ("kinetic_translational", "kinetic_rotational")
_POTENTIAL_PARTS = ("contact_elastic", "neck_elastic", "vdw_potential", "coating_potential", "substrate_elastic",
                    "substrate_vdw_potential", "tip_elastic", "tip_vdw_potential", "substrate_coating_potential")
_DISSIPATED_PARTS = ("dissipated_damping", "dissipated_friction", "dissipated_fracture")
_WORK_PARTS = ("work_external", "work_tip")
_SHEAR_PARTS = ("energy_tangential", "energy_rolling", "energy_torsional")

_PREFIXES = ((1e-21, "z"), (1e-18, "a"), (1e-15, "f"), (1e-12, "p"), (1e-9, "n"), (1e-6, "µ"), (1e-3, "m"),
             (1.0, ""))


# -------------------------------------------------------------------------------------------------------
# helpers


def _figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    # Written next to the target and renamed, so a viewer never sees a half-written PNG.
    tmp = path.with_name(path.name + ".part")
    fig.savefig(tmp, dpi=DPI, format="png")
    tmp.replace(path)
    return path


def _prefix(values, unit: str) -> tuple[float, str]:
    """Scale factor and prefixed unit that put the largest magnitude of ``values`` between 1 and 1000."""
    v = np.asarray(values, dtype=np.float64)
    v = np.abs(v[np.isfinite(v)])
    big = float(v.max()) if v.size else 0.0
    if big == 0.0:
        return 1.0, unit
    factor, prefix = _PREFIXES[0]
    for f, p in _PREFIXES:
        if big >= f:
            factor, prefix = f, p
    return factor, prefix + unit


def _fmt(value: float, unit: str) -> str:
    factor, label = _prefix([value], unit)
    return f"{value / factor:.3g} {label}"


def _warn(path: Path, exc: Exception) -> None:
    warnings.warn(f"sootdem plot: skipping {path.name}: {exc}", RuntimeWarning, stacklevel=3)


class _Run:
    """What one output folder holds, each input opened at most once and only when a plot asks for it."""

    def __init__(self, outdir: Path):
        self.outdir = outdir
        self.traj_path = outdir / "trajectory.h5"
        self.summary_path = outdir / "summary.json"
        self._reader = None
        self._reader_failed = False
        self._frames: dict[int, dict | None] = {}
        self.summary: dict = {}
        if self.summary_path.is_file():
            try:
                self.summary = json.loads(self.summary_path.read_text())
            except (OSError, ValueError) as exc:
                _warn(self.summary_path, exc)

    @property
    def reader(self):
        if self._reader is None and not self._reader_failed:
            if not self.traj_path.is_file():
                self._reader_failed = True
                return None
            from sootdem_cli.io.h5md import TrajectoryReader

            try:
                self._reader = TrajectoryReader(self.traj_path)
            except (OSError, ValueError) as exc:
                _warn(self.traj_path, exc)
                self._reader_failed = True
        return self._reader

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()

    def title(self, what: str) -> str:
        mode = self.summary.get("mode")
        variant = self.summary.get("variant")
        tag = "/".join(str(x) for x in (mode, variant) if x)
        return f"{what}: {self.outdir.name}" + (f" ({tag})" if tag else "")

    def observables(self, names: Iterable[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """name -> (time, value) for the scalar observables among ``names`` that the trajectory holds."""
        r = self.reader
        if r is None:
            return {}
        have = set(r.observable_names())
        out = {}
        for name in names:
            if name not in have:
                continue
            _, t, v = r.observable(name)
            if v.ndim == 1 and v.size:
                out[name] = (np.asarray(t, dtype=np.float64), np.asarray(v, dtype=np.float64))
        return out

    def frame(self, k: int) -> dict | None:
        r = self.reader
        if r is None or r.n_frames == 0 or r.n_particles == 0:
            return None
        k = k % r.n_frames
        if k not in self._frames:
            fr = r.frame(k)
            if fr["positions"] is None:
                self._frames[k] = None
            else:
                if fr["radius"] is None:
                    fr["radius"] = self._radius_at(fr["step"])
                self._frames[k] = fr
        return self._frames[k]

    def _radius_at(self, step: int):
        # A run may write the radius once (or only when it changes): use the latest sample not after
        # this frame, else the first one.
        group = self.reader.file.get("particles/primaries/radius")
        if group is None or group["step"].shape[0] == 0:
            return None
        steps = group["step"][()]
        j = max(int(np.searchsorted(steps, step, side="right")) - 1, 0)
        return group["value"][j]

    def last_neck_frame(self) -> dict | None:
        """The last frame that carries neck data (the last neck sample may trail the last positions)."""
        r = self.reader
        if r is None or r.n_frames == 0:
            return None
        group = r.file.get("connectivity/necks")
        if group is None or group["step"].shape[0] == 0:
            return None
        k = int(np.searchsorted(r.steps, int(group["step"][-1])))
        if k >= r.n_frames or int(r.steps[k]) != int(group["step"][-1]):
            return None
        return self.frame(k)


def _shear(neck_data: dict) -> np.ndarray | None:
    if "energy_shear" in neck_data:
        return np.asarray(neck_data["energy_shear"], dtype=np.float64)
    parts = [neck_data[p] for p in _SHEAR_PARTS if p in neck_data]
    if parts:
        return np.sum(np.asarray(parts, dtype=np.float64), axis=0)
    return None


def _csv_columns(path: Path, wanted: Iterable[str]) -> dict[str, np.ndarray]:
    """Columns of a headed CSV file, by name; columns that are absent are left out."""
    with open(path, "r", newline="") as fh:
        header = fh.readline()
    names = [h.strip() for h in header.strip().split(",")]
    cols = {name: names.index(name) for name in wanted if name in names}
    if not cols:
        return {}
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=list(cols.values()), ndmin=2, dtype=np.float64)
    return {name: data[:, j] for j, name in enumerate(cols)}


# -------------------------------------------------------------------------------------------------------
# the plots; each returns a Figure, or None when the run lacks its inputs


def _plot_energies(run: _Run):
    obs = run.observables(("kinetic", "potential", "dissipated", "work", "energy_total", "energy_balance_error")
                          + _KINETIC_PARTS + _POTENTIAL_PARTS + _DISSIPATED_PARTS + _WORK_PARTS)
    curves: list[tuple[str, tuple, dict]] = []

    def add(total: str, parts: tuple[str, ...], **style):
        # The sum when the run wrote it; otherwise its parts (skipping parts that never left zero).
        if total in obs:
            curves.append((total, obs[total], style))
            return
        for p in parts:
            if p in obs and np.any(obs[p][1] != 0.0):
                curves.append((p, obs[p], dict(style, ls="--")))

    # Kinetic energy gets its own log-scaled panel: next to a potential or dissipated energy it is often
    # several decades smaller and would lie flat on the zero line of a shared linear axis.
    kinetic = [(name, obs[name]) for name in ("kinetic",) + _KINETIC_PARTS
               if name in obs and np.any(obs[name][1] > 0.0)]
    # Potential components are what tells one effect from another, so they are drawn individually; the sum
    # only when no component is non-zero (or none was written).
    parts = [p for p in _POTENTIAL_PARTS if p in obs and np.any(obs[p][1] != 0.0)]
    for p in parts:
        curves.append((p, obs[p], dict(lw=1.0)))
    if not parts and "potential" in obs:
        curves.append(("potential", obs["potential"], dict(lw=1.4)))
    add("dissipated", _DISSIPATED_PARTS, lw=1.4)
    add("work", _WORK_PARTS, lw=1.4)
    if "energy_total" in obs:
        curves.append(("energy_total", obs["energy_total"], dict(lw=1.8, color="k", ls=":")))
    balance = obs.get("energy_balance_error")
    if not curves and not kinetic and balance is None:
        return None

    n_panels = int(bool(kinetic)) + int(bool(curves)) + int(balance is not None)
    fig = _figure((8.0, 1.6 + 2.4 * n_panels))
    axes = fig.subplots(n_panels, 1, sharex=True, squeeze=False)[:, 0]
    all_t = np.concatenate([c[1][0] for c in curves] + [tv[0] for _, tv in kinetic]
                           + ([balance[0]] if balance is not None else []))
    tf, tlabel = _prefix(all_t, "s")
    i = 0
    if kinetic:
        ax = axes[i]
        i += 1
        for k, (name, (t, v)) in enumerate(kinetic):
            positive = v > 0.0
            ax.plot(t[positive] / tf, v[positive], label=name, lw=1.4 if k == 0 else 1.0,
                    ls="-" if k == 0 else "--")
        ax.set_yscale("log")
        ax.set_ylabel("kinetic energy (J)")
        ax.legend(fontsize=7, loc="best", framealpha=0.8)
        ax.grid(alpha=0.3, which="both")
    if curves:
        ax = axes[i]
        i += 1
        ef, elabel = _prefix(np.concatenate([c[1][1] for c in curves]), "J")
        for name, (t, v), style in curves:
            ax.plot(t / tf, v / ef, label=name, **style)
        ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
        ax.set_ylabel(f"energy ({elabel})")
        ax.legend(fontsize=7, ncol=2, loc="best", framealpha=0.8)
        ax.grid(alpha=0.3)
    if balance is not None:
        ax = axes[i]
        t, v = balance
        ax.plot(t / tf, v, color="C3", lw=1.2)
        ax.axhline(0.0, color="0.6", lw=0.6, zorder=0)
        ax.set_ylabel("energy_balance_error")
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 3))
        finite = v[np.isfinite(v)]
        if finite.size:
            ax.set_title(f"final {finite[-1]:.2e}, max |.| {np.abs(finite).max():.2e}", fontsize=8, loc="right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(f"time ({tlabel})")
    axes[0].set_title(run.title("Energy ledger"), fontsize=10, loc="left")
    fig.tight_layout()
    return fig


_MORPHOLOGY = (("radius_of_gyration", "R_g (nm)", 1e-9), ("coordination_number", "coordination number", 1.0),
               ("n_clusters", "number of clusters", 1.0), ("neck_count", "neck count", 1.0),
               ("convexity_3d", "convexity 3-D", 1.0), ("convexity_2d_mean", "convexity 2-D (mean)", 1.0))


def _plot_morphology(run: _Run):
    obs = run.observables(name for name, _, _ in _MORPHOLOGY)
    if "n_clusters" in obs and "neck_count" in obs and not np.any(obs["neck_count"][1]):
        # generate: clusters stick without necks, so the neck count is a flat zero and the cluster count
        # is what tells how far the aggregation went.
        del obs["neck_count"]
    present = [m for m in _MORPHOLOGY if m[0] in obs]
    if not present:
        return None
    fig = _figure((7.5, 1.2 + 1.6 * len(present)))
    axes = fig.subplots(len(present), 1, sharex=True, squeeze=False)[:, 0]
    tf, tlabel = _prefix(np.concatenate([obs[m[0]][0] for m in present]), "s")
    for ax, (name, label, scale) in zip(axes, present):
        t, v = obs[name]
        ax.plot(t / tf, v / scale, lw=1.2, marker="." if t.size <= 50 else None)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel(f"time ({tlabel})")
    axes[0].set_title(run.title("Morphology"), fontsize=10, loc="left")
    fig.tight_layout()
    return fig


def _plot_force_displacement(run: _Run):
    from sootdem_cli.analysis.afm_features import extract_features

    path = run.outdir / "force_displacement.csv"
    if not path.is_file():
        return None
    try:
        cols = _csv_columns(path, ("displacement_m", "force_N", "force_raw_N"))
    except (OSError, ValueError) as exc:
        _warn(path, exc)
        return None
    if "displacement_m" not in cols or "force_N" not in cols:
        _warn(path, ValueError("needs the columns displacement_m and force_N"))
        return None
    d, f = cols["displacement_m"], cols["force_N"]
    ok = np.isfinite(d) & np.isfinite(f)
    if not ok.any():
        return None
    d, f = d[ok], f[ok]
    raw = cols.get("force_raw_N")
    raw = None if raw is None else raw[ok]
    try:
        feat = extract_features(d, f)
    except ValueError:
        feat = None

    fig = _figure((8.0, 5.0))
    ax = fig.add_subplot()
    # The axes follow the filtered force, what the cantilever measures: the raw force's contact spikes
    # (hundreds of nN, thousands of times the adhesion peaks) would flatten it to a line. They are clipped.
    lo, hi = float(min(f.min(), 0.0)), float(max(f.max(), 0.0))
    pad = 0.08 * (hi - lo) if hi > lo else max(abs(hi), 1e-12)
    ylim = ((lo - pad) * 1e9, (hi + pad) * 1e9)
    if raw is not None and np.any(np.isfinite(raw)) and not np.array_equal(raw, f):
        off = np.any((raw * 1e9 < ylim[0]) | (raw * 1e9 > ylim[1]))
        label = (f"raw (clipped; {np.nanmin(raw) * 1e9:.3g} to {np.nanmax(raw) * 1e9:.3g} nN)" if off else "raw")
        ax.plot(d * 1e9, raw * 1e9, color="0.75", lw=0.7, label=label, zorder=1)
    ax.plot(d * 1e9, f * 1e9, color="C0", lw=1.1, label="force (cantilever-filtered)", zorder=2)
    ax.axhline(0.0, color="0.5", lw=0.6, zorder=0)
    ax.set_ylim(*ylim)
    info = []
    if feat is not None and feat["n_peaks"]:
        peaks = feat["peaks"]
        px = np.array([d[p["index"]] for p in peaks]) * 1e9
        pf = np.array([p["force"] for p in peaks]) * 1e9
        # Each drop is drawn at its peak's abscissa: in a sawtooth the force jumps back almost vertically.
        ax.vlines(px, pf, np.array([p["trough_force"] for p in peaks]) * 1e9, colors="C3", lw=1.0, zorder=3)
        ax.plot(px, pf, "v", color="C3", ms=7, label=f"peaks ({feat['n_peaks']})", zorder=4)
        # Peaks are numbered (the values are in the box): labels with values would overlap on close peaks.
        for k, (x_k, f_k) in enumerate(zip(px, pf), start=1):
            ax.annotate(str(k), (x_k, f_k), xytext=(0, -11), textcoords="offset points", fontsize=7,
                        color="C3", ha="center", va="top")
        info.append(f"peaks: {feat['n_peaks']}")
        info.append(f"F_max = {feat['F_max'] * 1e9:.3g} nN")
        info.append(f"dF_final = {feat['dF_final'] * 1e9:.3g} nN")
        if feat["dF"]:
            info.append(f"dF (median) = {np.median(feat['dF']) * 1e9:.3g} nN")
        info.append(f"dx_initial = {feat['dx_initial'] * 1e9:.3g} nm")
    if feat is not None and feat["zero_z"] is not None:
        ax.plot([feat["zero_z"] * 1e9], [0.0], "o", mfc="white", mec="k", ms=7, label="zero displacement", zorder=5)
    elif d.min() <= 0.0 <= d.max():
        order = np.argsort(d, kind="stable")
        ax.plot([0.0], [np.interp(0.0, d[order], f[order]) * 1e9], "o", mfc="white", mec="k", ms=7,
                label="displacement 0", zorder=5)
    if feat is not None and feat["E_total"] is not None:
        info.append(f"E_total = {feat['E_total']:.3g} J")
    if feat is not None and not feat["n_peaks"]:
        info.append("no peak above the noise")
    if info:
        ax.text(0.99, 0.02, "\n".join(info), transform=ax.transAxes, ha="right", va="bottom", fontsize=8,
                bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    ax.set_xlabel("displacement (nm)")
    ax.set_ylabel("force on tip (nN), tension < 0")
    ax.set_title(run.title("Force-displacement"), fontsize=10, loc="left")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _neck_energy_source(run: _Run):
    path = run.outdir / "neck_energies.csv"
    if path.is_file():
        try:
            cols = _csv_columns(path, ("energy_tensile", "energy_shear") + _SHEAR_PARTS)
        except (OSError, ValueError) as exc:
            _warn(path, exc)
            cols = {}
        tensile, shear = cols.get("energy_tensile"), _shear(cols)
        if tensile is not None or shear is not None:
            return tensile, shear, "neck_energies.csv"
    fr = run.last_neck_frame()
    if fr is None or not fr["neck_data"]:
        return None
    data = fr["neck_data"]
    tensile, shear = data.get("energy_tensile"), _shear(data)
    if tensile is None and shear is None:
        return None
    return tensile, shear, f"trajectory.h5, step {fr['step']}"


def _plot_neck_energies(run: _Run):
    src = _neck_energy_source(run)
    if src is None:
        return None
    tensile, shear, where = src
    series = [(label, np.asarray(v, dtype=np.float64)[np.isfinite(v)], color)
              for label, v, color in (("tensile", tensile, "C0"), ("shear", shear, "C3")) if v is not None]
    series = [s for s in series if s[1].size]
    if not series:
        return None
    positive = np.concatenate([v[v > 0.0] for _, v, _ in series])
    fig = _figure((7.5, 4.6))
    ax = fig.add_subplot()
    if positive.size:
        lo, hi = float(positive.min()), float(positive.max())
        if hi <= lo * 1.0001:
            lo, hi = lo / 2.0, hi * 2.0
        n_bins = int(np.clip(np.sqrt(positive.size) * 2, 10, 60))
        # One set of bins for both, so the two distributions can be compared bar by bar.
        bins = np.logspace(np.log10(lo), np.log10(hi), n_bins + 1)
        for label, v, color in series:
            pos = v[v > 0.0]
            n_zero = int(v.size - pos.size)
            text = f"{label}: {pos.size} necks" + (f" ({n_zero} zero, not shown)" if n_zero else "")
            if pos.size:
                text += f", max {float(pos.max()):.3g} J"
            ax.hist(pos, bins=bins, histtype="stepfilled", alpha=0.35, color=color)
            ax.hist(pos, bins=bins, histtype="step", lw=1.4, color=color, label=text)
        ax.set_xscale("log")
    else:
        ax.text(0.5, 0.5, "every neck energy is zero", transform=ax.transAxes, ha="center", va="center")
        for label, v, color in series:
            ax.plot([], [], color=color, label=f"{label}: {v.size} necks, all zero")
    ax.set_xlabel("neck elastic energy (J)")
    ax.set_ylabel("necks")
    ax.set_title(run.title("Neck energies") + f"\n{where}", fontsize=10, loc="left")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    return fig


def _unit_sphere(n_lon: int = 12, n_lat: int = 7):
    """Quads (Q, 4, 3) tiling the unit sphere, and their outward unit normals (Q, 3)."""
    lon = np.linspace(0.0, 2.0 * np.pi, n_lon + 1)
    lat = np.linspace(0.0, np.pi, n_lat + 1)
    lo, la = np.meshgrid(lon, lat, indexing="ij")
    p = np.stack([np.cos(lo) * np.sin(la), np.sin(lo) * np.sin(la), np.cos(la)], axis=-1)
    quads = np.stack([p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]], axis=2).reshape(-1, 4, 3)
    normals = quads.mean(axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return quads, normals


def _display_scale(fig, ax, centre) -> float:
    """Display points per data unit of the (orthographic, equal-aspect) 3-D axes."""
    from mpl_toolkits.mplot3d import proj3d

    fig.canvas.draw()  # fixes the axes' final position and projection
    h = 1.0
    pts = np.array([centre, centre + [h, 0, 0], centre + [0, h, 0], centre + [0, 0, h]])
    x2, y2, _ = proj3d.proj_transform(pts[:, 0], pts[:, 1], pts[:, 2], ax.get_proj())
    disp = ax.transData.transform(np.column_stack([x2, y2]))
    jac = (disp[1:] - disp[0]).T / h  # (2, 3): data -> display pixels
    # An orthographic view maps the screen-parallel plane isotropically: its scale is the largest singular
    # value of the projection's Jacobian.
    return float(np.linalg.svd(jac, compute_uv=False)[0]) * 72.0 / fig.dpi


def _plot_snapshot(run: _Run, which: str):
    fr = run.frame(0 if which == "first" else -1)
    if fr is None:
        return None
    return render_snapshot(fr, title=run.title(f"{which.capitalize()} frame"))


def render_snapshot(frame: dict, *, title: str = "Snapshot", max_primaries: int = SNAPSHOT_MAX_PRIMARIES,
                    surface_max: int = SPHERE_SURFACE_MAX):
    """A 3-D view of one trajectory frame (a dict as :meth:`TrajectoryReader.frame` returns); a Figure."""
    import matplotlib as mpl
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    x = np.asarray(frame["positions"], dtype=np.float64) * 1e9
    n = x.shape[0]
    radius = frame.get("radius")
    if radius is None:
        # No radius anywhere in the file: half the median nearest-neighbour distance keeps touching
        # primaries touching in the picture.
        from scipy.spatial import cKDTree

        r0 = 0.5 * float(np.median(cKDTree(x).query(x, k=2)[0][:, 1])) if n > 1 else 1.0
        r = np.full(n, r0 if r0 > 0 else 1.0)
    else:
        r = np.asarray(radius, dtype=np.float64) * 1e9
    shown = np.arange(n)
    note = ""
    if n > max_primaries:
        shown = np.sort(np.random.default_rng(0).choice(n, max_primaries, replace=False))
        note = f"; {max_primaries} primaries drawn (random subset)"
    necks = frame.get("necks")
    necks = np.zeros((0, 2), np.int64) if necks is None else np.asarray(necks, dtype=np.int64).reshape(-1, 2)
    good = np.all((necks >= 0) & (necks < n), axis=1)
    shear = _shear(frame.get("neck_data") or {})
    if shear is not None and shear.shape[0] == necks.shape[0]:
        shear = shear[good]
    else:
        shear = None
    necks = necks[good]

    lo = (x - r[:, None]).min(axis=0)
    hi = (x + r[:, None]).max(axis=0)
    centre = 0.5 * (lo + hi)
    half = 0.5 * float((hi - lo).max()) * 1.02 or 1.0

    fig = _figure((7.2, 6.4))
    ax = fig.add_subplot(projection="3d")
    ax.set_proj_type("ortho")  # marker sizes in display units are exact only without perspective
    ax.computed_zorder = False  # necks drawn over the primaries: they mostly lie inside the spheres
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1), zoom=0.95)
    for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
        axis.set_major_locator(mpl.ticker.MaxNLocator(5))  # the default crowds the labels of a 3-D box
    ax.set_xlabel("x (nm)")
    ax.set_ylabel("y (nm)")
    ax.set_zlabel("z (nm)")

    neck_colors = "C1"
    if necks.shape[0] and shear is not None and np.any(np.isfinite(shear)):
        cmap = mpl.colormaps["viridis"].with_extremes(under="0.55", bad="0.55")
        s = np.where(np.isfinite(shear), shear, np.nan)
        pos = s[s > 0.0]
        if pos.size and pos.max() > 10.0 * pos.min():
            norm = mpl.colors.LogNorm(vmin=pos.min(), vmax=pos.max())
        elif pos.size:
            norm = mpl.colors.Normalize(vmin=0.0, vmax=pos.max())
        else:
            norm = mpl.colors.Normalize(vmin=0.0, vmax=1.0)
        # Zero shear (LogNorm cannot place it) shows in the colour map's grey "under" colour.
        neck_colors = cmap(norm(np.where(s > 0.0, s, -np.inf)))
        sm = mpl.cm.ScalarMappable(norm=norm, cmap=cmap)
        label = "neck shear energy (J)" + ("" if pos.size else ": all zero")
        fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.1, label=label, extend="min" if pos.size < s.size else "neither")

    xs, rs = x[shown], r[shown]
    base = np.array(mpl.colors.to_rgb("#a9b4c2"))
    if shown.size <= surface_max:
        quads, normals = _unit_sphere()
        verts = xs[:, None, None, :] + rs[:, None, None, None] * quads[None]
        light = np.array([0.4, -0.5, 0.77])
        light /= np.linalg.norm(light)
        shade = 0.35 + 0.65 * np.clip(normals @ light, 0.0, 1.0)
        colours = np.clip(base[None, :] * shade[:, None], 0.0, 1.0)
        colours = np.tile(colours, (shown.size, 1))
        poly = Poly3DCollection(verts.reshape(-1, 4, 3), facecolors=colours, edgecolors=colours,
                                linewidths=0.1, zorder=1)
        ax.add_collection3d(poly)
    else:
        scale = _display_scale(fig, ax, centre)
        ax.scatter(xs[:, 0], xs[:, 1], xs[:, 2], s=(2.0 * rs * scale) ** 2, c=[base], edgecolors="0.35",
                   linewidths=0.2, depthshade=True, zorder=1)
    if necks.shape[0]:
        segs = np.stack([x[necks[:, 0]], x[necks[:, 1]]], axis=1)
        ax.add_collection3d(Line3DCollection(segs, colors=neck_colors, linewidths=1.6 if n <= 2000 else 0.8,
                                             zorder=2))
    time = frame.get("time")
    when = f"step {frame.get('step')}" + ("" if time is None else f", t = {_fmt(float(time), 's')}")
    ax.set_title(f"{title}\n{when}; {n} primaries, {necks.shape[0]} necks{note}", fontsize=9, loc="left")
    return fig


_BUILDERS = {
    "energies": _plot_energies,
    "morphology": _plot_morphology,
    "force_displacement": _plot_force_displacement,
    "neck_energies": _plot_neck_energies,
    "snapshot_first": lambda run: _plot_snapshot(run, "first"),
    "snapshot_last": lambda run: _plot_snapshot(run, "last"),
}


def _selection(which) -> list[str]:
    if which is None:
        return list(PLOTS)
    names = [which] if isinstance(which, str) else list(which)
    out = []
    for name in names:
        key = str(name).strip()
        key = key[:-4] if key.endswith(".png") else key
        if key not in _BUILDERS:
            raise DeckError(f"unknown plot {name!r}", key="which", fix=f"choose among {', '.join(PLOTS)}")
        if key not in out:
            out.append(key)
    return [p for p in PLOTS if p in out]


def make_plots(outdir, *, which=None) -> list[Path]:
    """Write the run's diagnostic PNGs into ``OUTDIR/plots/`` and return their paths (in :data:`PLOTS` order).

    ``which`` limits the plots to the names given (a name or an iterable of names from :data:`PLOTS`,
    ``.png`` optional). A plot whose inputs OUTDIR does not hold is skipped. Raises
    :class:`~sootdem_cli.errors.DeckError` if OUTDIR holds neither ``trajectory.h5`` nor ``summary.json``
    (not a run's output folder) or ``which`` names an unknown plot.
    """
    outdir = Path(outdir)
    selected = _selection(which)
    if not ((outdir / "trajectory.h5").is_file() or (outdir / "summary.json").is_file()):
        raise DeckError("not a sootdem output folder: it holds neither trajectory.h5 nor summary.json",
                        file=str(outdir), fix="pass the OUTDIR of a run")
    run = _Run(outdir)
    made: list[Path] = []
    try:
        for name in selected:
            fig = _BUILDERS[name](run)
            if fig is not None:
                made.append(_save(fig, outdir / "plots" / f"{name}.png"))
    finally:
        run.close()
    return made
