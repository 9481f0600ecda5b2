"""Morphology metrics over frames: one :class:`~sootdem_cli.analysis.base.FrameAnalysis` per metric.

Each metric class declares

* ``keys``: the names of the values it produces for one frame (unique across all metrics, they become the
  columns of ``sootdem analyze``);
* ``options``: which of :func:`analyze_frames`' options (``k0``, ``gap``) its constructor takes;
* ``measure(frame) -> dict``: those values for one frame dict.

After ``run()``, ``results[key]`` is an array over the analysed frames (first axis = frame). Adding a
metric is writing one class and appending it to :data:`METRICS`.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from . import morphology as morph
from .base import FrameAnalysis, frame_indices

__all__ = [
    "Metric",
    "RadiusOfGyration",
    "FractalDimension",
    "Coordination",
    "NeckCount",
    "Convexity3D",
    "Convexity2D",
    "BoundingBox",
    "METRICS",
    "count_necks",
    "analyze_frames",
]


def count_necks(necks) -> int:
    """Number of real necks in a (K, 2) array; rows holding a negative index are fill rows."""
    if necks is None:
        return 0
    nk = np.asarray(necks).reshape(-1, 2)
    return int(np.count_nonzero(np.all(nk >= 0, axis=1)))


class Metric(FrameAnalysis):
    """A frame analysis whose per-frame output is the dict ``measure(frame)`` with keys ``keys``."""

    keys: ClassVar[tuple[str, ...]] = ()
    options: ClassVar[tuple[str, ...]] = ()

    def measure(self, frame: dict) -> dict:
        raise NotImplementedError

    def _prepare(self) -> None:
        self._rows = {k: [] for k in self.keys}

    def _single_frame(self, frame: dict) -> None:
        values = self.measure(frame)
        for k in self.keys:
            self._rows[k].append(values[k])

    def _conclude(self) -> None:
        for k in self.keys:
            self.results[k] = np.asarray(self._rows[k])


class RadiusOfGyration(Metric):
    """Radius of gyration (m) in both definitions of :func:`morphology.radius_of_gyration`.

    Results: ``rg_centres`` (unweighted centres, no self-term: the reference's), ``rg_spheres`` (mass
    weighted solid spheres with the 3/5 r^2 term).
    """

    keys = ("rg_centres", "rg_spheres")

    def measure(self, frame):
        x, r = frame["positions"], frame["radius"]
        return {
            "rg_centres": morph.radius_of_gyration(x, r, "centres"),
            "rg_spheres": morph.radius_of_gyration(x, r, "spheres"),
        }


class FractalDimension(Metric):
    """Fractal dimension from N = k0 (Rg / r)^Df at a fixed prefactor ``k0`` (default 1.3).

    ``definition`` picks the Rg ("centres", default, as the fractal-law literature and the reference).
    Results: ``n`` (number of primaries), ``df`` (NaN where Rg <= mean r), ``k0`` (the prefactor used).
    """

    keys = ("n", "df", "k0")
    options = ("k0",)

    def __init__(self, source, k0: float = 1.3, definition: str = "centres"):
        super().__init__(source)
        self.k0 = float(k0)
        self.definition = definition

    def measure(self, frame):
        x = np.asarray(frame["positions"])
        r = np.broadcast_to(np.asarray(frame["radius"], dtype=np.float64), (x.shape[0],))
        rg = morph.radius_of_gyration(x, r, self.definition)
        return {"n": int(x.shape[0]), "df": morph.fractal_dimension(x.shape[0], rg, float(r.mean()), self.k0), "k0": self.k0}


class Coordination(Metric):
    """Coordination number 2 (pairs with surface gap <= gap) / N.

    ``gap`` (m) defaults per frame to mean(r) / 10 (the reference GUI). Results: ``coordination`` and
    ``coordination_gap`` (the gap used, m).
    """

    keys = ("coordination", "coordination_gap")
    options = ("gap",)

    def __init__(self, source, gap: float | None = None):
        super().__init__(source)
        self.gap = gap

    def measure(self, frame):
        r = frame["radius"]
        gap = morph.default_gap(r) if self.gap is None else float(self.gap)
        return {"coordination": morph.coordination_number(frame["positions"], r, gap), "coordination_gap": gap}


class NeckCount(Metric):
    """Number of necks and necking fraction (necks over the necks the deck inserted).

    The inserted count is ``n_initial`` if given, else the one the source records (a sootdem trajectory's
    ``necks_inserted``), else the neck count of the source's frame 0 (an aggregate file, an older
    trajectory). Results: ``n_necks``, ``neck_fraction`` (0 when no neck was inserted).
    """

    keys = ("n_necks", "neck_fraction")

    def __init__(self, source, n_initial: int | None = None):
        super().__init__(source)
        self.n_initial = n_initial

    def _initial_count(self) -> int:
        if self.n_initial is None:
            self.n_initial = getattr(self.source, "necks_inserted", None)
        if self.n_initial is None:
            # Read once: frame 0 may be expensive to load from a trajectory file.
            self.n_initial = count_necks(self.source.frame(0).get("necks"))
        return int(self.n_initial)

    def measure(self, frame):
        n = count_necks(frame.get("necks"))
        return {"n_necks": n, "neck_fraction": morph.neck_fraction(n, self._initial_count())}


class Convexity3D(Metric):
    """3-D convexity, aggregate volume over the convex hull of the spheres (:func:`morphology.convexity_3d`).

    Results: ``convexity_3d``.
    """

    keys = ("convexity_3d",)

    def __init__(self, source, method: str = "auto", n_points: int = 2048, subtract_overlaps: bool = True):
        super().__init__(source)
        self.method, self.n_points, self.subtract_overlaps = method, n_points, subtract_overlaps

    def measure(self, frame):
        c = morph.convexity_3d(
            frame["positions"], frame["radius"], method=self.method, n_points=self.n_points, subtract_overlaps=self.subtract_overlaps
        )
        return {"convexity_3d": c}


class Convexity2D(Metric):
    """2-D convexity of the projections on xy, xz and yz and their mean (:func:`morphology.convexity_2d`).

    Results: ``convexity_2d_xy``, ``convexity_2d_xz``, ``convexity_2d_yz``, ``convexity_2d_mean``.
    """

    keys = ("convexity_2d_xy", "convexity_2d_xz", "convexity_2d_yz", "convexity_2d_mean")

    def __init__(self, source, n_boundary: int = 512):
        super().__init__(source)
        self.n_boundary = n_boundary

    def measure(self, frame):
        c = morph.convexity_2d_all(frame["positions"], frame["radius"], n_boundary=self.n_boundary)
        return {f"convexity_2d_{k}": v for k, v in c.items()}


class BoundingBox(Metric):
    """Axis-aligned box around the spheres (m). Results: ``bbox_min``, ``bbox_max``, ``bbox_extent`` (F, 3)."""

    keys = ("bbox_min", "bbox_max", "bbox_extent")

    def measure(self, frame):
        b = morph.bounding_box(frame["positions"], frame["radius"])
        return {"bbox_min": b["min"], "bbox_max": b["max"], "bbox_extent": b["extent"]}


#: Every metric, in the order of ``analyze_frames``' columns.
METRICS: list[type[Metric]] = [
    RadiusOfGyration,
    FractalDimension,
    Coordination,
    NeckCount,
    Convexity3D,
    Convexity2D,
    BoundingBox,
]


def _plain(v):
    """numpy scalars and arrays to Python numbers and lists, so a row prints and serialises as is."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def analyze_frames(source, k0: float = 1.3, gap: float | None = None, frames=None, metrics=None) -> list[dict]:
    """Every metric on every selected frame, reading each frame once.

    Returns one dict per frame with ``frame`` (index), ``time`` (s) and the keys of every metric in
    ``metrics`` (default :data:`METRICS`): n, rg_centres, rg_spheres, df, k0, coordination,
    coordination_gap, n_necks, neck_fraction, convexity_3d, convexity_2d_xy/xz/yz/mean, bbox_min,
    bbox_max, bbox_extent. Values are plain Python floats, ints and lists (SI units).
    """
    options = {"k0": k0, "gap": gap}
    instances = [cls(source, **{o: options[o] for o in cls.options}) for cls in (METRICS if metrics is None else metrics)]
    idx = frame_indices(int(source.n_frames), frames=frames) if frames is not None else frame_indices(int(source.n_frames))
    times = np.asarray(source.times, dtype=np.float64)
    for m in instances:
        m._prepare()
    rows = []
    for k in idx:
        frame = source.frame(int(k))
        row = {"frame": int(k), "time": float(times[k])}
        for m in instances:
            row.update({key: _plain(val) for key, val in m.measure(frame).items()})
        rows.append(row)
    return rows
