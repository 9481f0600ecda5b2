"""Frame analyses: one life cycle for every metric, after MDAnalysis's ``AnalysisBase``.

A *frame source* is any object with

* ``n_frames`` (int),
* ``times`` (sequence of ``n_frames`` simulated times, s),
* ``frame(k) -> dict`` with at least ``"positions"`` ((N, 3) m), ``"radius"`` ((N,) m or a scalar) and
  ``"necks"`` ((K, 2) int pairs; rows holding a negative index are fill rows and mean "no neck").

The H5MD trajectory reader is one; :class:`ArrayFrames` turns a single in-memory aggregate into a
one-frame source, so every analysis runs on a plain aggregate file too.

An analysis subclasses :class:`FrameAnalysis` and fills three hooks: ``_prepare()`` (allocate),
``_single_frame(frame)`` (once per selected frame, in order) and ``_conclude()`` (finish). ``run()`` drives
them and leaves the output in ``self.results`` with the analysed frame indices in ``self.frames`` and
their times in ``self.times``.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

__all__ = ["Results", "FrameAnalysis", "ArrayFrames", "frame_indices"]


class Results(dict):
    """A dict whose keys are also attributes: ``results.rg`` is ``results["rg"]``."""

    def __getattr__(self, name: str) -> Any:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(f"no result named {name!r}; available: {sorted(self)}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        self[name] = value

    def __delattr__(self, name: str) -> None:
        try:
            del self[name]
        except KeyError:
            raise AttributeError(name) from None

    def __dir__(self):
        return list(super().__dir__()) + [k for k in self if isinstance(k, str)]


def frame_indices(n_frames: int, start=None, stop=None, step=None, frames: Iterable[int] | None = None) -> np.ndarray:
    """The frame indices a run visits: a slice ``start:stop:step`` of ``range(n_frames)``, or ``frames``.

    ``frames`` (explicit indices, negative ones counted from the end, visited in the given order) excludes
    the slice arguments, as in MDAnalysis.
    """
    if frames is not None:
        if start is not None or stop is not None or step is not None:
            raise ValueError("give either frames or start/stop/step, not both")
        idx = np.asarray(list(frames), dtype=np.int64).reshape(-1)
        if np.any((idx < -n_frames) | (idx >= n_frames)):
            raise IndexError(f"frame index out of range for a source with {n_frames} frames: {idx.tolist()}")
        return np.where(idx < 0, idx + n_frames, idx)
    return np.arange(n_frames, dtype=np.int64)[slice(start, stop, step)]


def _check_source(source) -> None:
    missing = [a for a in ("n_frames", "times", "frame") if not hasattr(source, a)]
    if missing:
        raise TypeError(f"{type(source).__name__} is not a frame source: it lacks {', '.join(missing)}")


class FrameAnalysis:
    """Base class of every per-frame analysis.

    Parameters
    ----------
    source
        A frame source (see the module docstring).

    Attributes
    ----------
    results : Results
        What the analysis computed; each subclass documents its keys.
    frames : numpy.ndarray
        Indices of the analysed frames (after ``run``).
    times : numpy.ndarray
        Their simulated times in s (after ``run``).
    n_frames : int
        Number of analysed frames (after ``run``).

    Subclasses implement ``_single_frame(frame)`` and may implement ``_prepare()`` and ``_conclude()``.
    During ``_single_frame`` the current frame's index in the source is ``self._frame_index`` and its
    position in this run is ``self._index``.
    """

    def __init__(self, source):
        _check_source(source)
        self._source = source
        self.results = Results()
        self.frames = np.empty(0, dtype=np.int64)
        self.times = np.empty(0)
        self.n_frames = 0

    @property
    def source(self):
        return self._source

    def run(self, start=None, stop=None, step=None, frames=None):
        """Analyse the frames ``start:stop:step`` (default all) or the explicit ``frames``; returns self."""
        idx = frame_indices(int(self._source.n_frames), start, stop, step, frames)
        all_times = np.asarray(self._source.times, dtype=np.float64)
        self.frames = idx
        self.times = all_times[idx] if idx.size else np.empty(0)
        self.n_frames = int(idx.size)
        self.results = Results()
        self._prepare()
        for i, k in enumerate(idx):
            self._index = i
            self._frame_index = int(k)
            self._single_frame(self._source.frame(int(k)))
        self._conclude()
        return self

    def _prepare(self) -> None:
        """Set up before the first frame (``self.frames`` and ``self.times`` are already known)."""

    def _single_frame(self, frame: dict) -> None:
        raise NotImplementedError(f"{type(self).__name__} must implement _single_frame(frame)")

    def _conclude(self) -> None:
        """Finish after the last frame (normalise, convert lists to arrays...)."""


class ArrayFrames:
    """One in-memory aggregate as a one-frame source.

    Parameters
    ----------
    positions : (N, 3) array, m
    radius : (N,) array or scalar, m
    necks : (K, 2) int array, optional (default: no necks)
    time : float, s (default 0)

    ``frame(0)`` (or ``frame(-1)``) returns ``{"positions", "radius", "necks", "time"}`` as read-only arrays,
    so an analysis cannot alter the aggregate it was given.
    """

    def __init__(self, positions, radius, necks=None, time: float = 0.0):
        pos = np.array(positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3:
            raise ValueError(f"positions must have shape (N, 3), got {pos.shape}")
        rad = np.array(radius, dtype=np.float64)
        if rad.ndim == 0:
            rad = np.full(pos.shape[0], float(rad))
        if rad.shape != (pos.shape[0],):
            raise ValueError(f"radius must be a scalar or have shape ({pos.shape[0]},), got {rad.shape}")
        nk = np.empty((0, 2), dtype=np.int64) if necks is None else np.array(necks, dtype=np.int64).reshape(-1, 2)
        for a in (pos, rad, nk):
            a.flags.writeable = False
        self._frame = {"positions": pos, "radius": rad, "necks": nk, "time": float(time)}
        self.n_frames = 1
        self.times = np.array([float(time)])

    def frame(self, k: int) -> dict:
        if k not in (0, -1):
            raise IndexError(f"ArrayFrames has one frame; asked for frame {k}")
        return dict(self._frame)

    def __len__(self) -> int:
        return 1
