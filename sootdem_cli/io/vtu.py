"""VTU frames and .pvd collections for ParaView, written through meshio.

Layout under the output folder::

    frames.pvd                      collection of the particle frames, each with its simulated time (s)
    frames/particles_00000.vtu      primaries as vertex cells, necks as line cells, in one mesh
    <mesh>.pvd                      one collection per facet mesh (substrate, tip)
    frames/<mesh>_00000.vtu         triangle cells

Frame files are numbered by frame index (0, 1, ...), which is what ParaView's file-series grouping expects;
the step and time are stored in each particle file's field data (``step``, ``time``; meshio does not write
field data, so they are added to its output) so that a resumed run can find where to cut. Each file, and each collection after every frame, is written to a temporary file and
renamed, so an interrupted run leaves a collection that ParaView opens.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from sootdem_cli.io.atomic import atomic_path, atomic_write_text

__all__ = ["FrameSeries", "read_pvd"]

PARTICLES = "particles"
_RESERVED = {PARTICLES, "frames"}


@dataclass
class _Entry:
    index: int
    step: int
    time: float
    file: str  # relative to the output folder, with forward slashes


def read_pvd(path: str | os.PathLike) -> list[tuple[float, str]]:
    """The (timestep, file) pairs of a .pvd collection, in file order."""
    root = ET.parse(path).getroot()
    out = []
    for ds in root.iter("DataSet"):
        out.append((float(ds.get("timestep", "0")), ds.get("file", "")))
    return out


_GRID_TAG = b"<UnstructuredGrid>"
_STEP_RE = re.compile(rb'Name="step"[^>]*>\s*(-?\d+)\s*<')


def _add_field_data(path: Path, step: int, time: float) -> None:
    data = path.read_bytes()
    at = data.find(_GRID_TAG)
    if at < 0:  # pragma: no cover - meshio always writes the tag
        return
    at += len(_GRID_TAG)
    block = ("\n<FieldData>\n"
             f'<DataArray type="Int64" Name="step" NumberOfTuples="1" format="ascii">{int(step)}</DataArray>\n'
             f'<DataArray type="Float64" Name="time" NumberOfTuples="1" format="ascii">{float(time)!r}</DataArray>\n'
             "</FieldData>").encode()
    path.write_bytes(data[:at] + block + data[at:])


def _read_step(path: Path) -> int | None:
    with open(path, "rb") as handle:
        head = handle.read(4096)
    match = _STEP_RE.search(head)
    return None if match is None else int(match.group(1))


def _pvd_text(entries: list[_Entry]) -> str:
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
             "  <Collection>"]
    for e in entries:
        lines.append(f'    <DataSet timestep="{float(e.time)!r}" group="" part="0" file="{e.file}"/>')
    lines += ["  </Collection>", "</VTKFile>"]
    return "\n".join(lines) + "\n"


class FrameSeries:
    """Write one VTU per dump plus the .pvd collections that give ParaView the time axis.

    ``append=True`` picks up the collections already in ``outdir`` (a resumed run; follow with
    :meth:`truncate_after`). Otherwise frames listed by earlier collections in ``outdir`` are removed first,
    so that a new run never shows stale frames of an older one.
    """

    def __init__(self, outdir: str | os.PathLike, *, append: bool = False, binary: bool = True):
        self.outdir = Path(outdir)
        self.frames_dir = self.outdir / "frames"
        self.binary = binary
        self._series: dict[str, list[_Entry]] = {PARTICLES: []}
        self.outdir.mkdir(parents=True, exist_ok=True)
        self.frames_dir.mkdir(exist_ok=True)
        if append:
            self._load_existing()
        else:
            self._remove_previous()

    # ---------------------------------------------------------------------------------------------------

    def _pvd_path(self, name: str) -> Path:
        return self.outdir / ("frames.pvd" if name == PARTICLES else f"{name}.pvd")

    def _own_collections(self) -> dict[str, list[tuple[float, str, int]]]:
        """Collections in outdir that only list our own frame files: name -> [(time, file, index)]."""
        found = {}
        for pvd in sorted(self.outdir.glob("*.pvd")):
            name = PARTICLES if pvd.name == "frames.pvd" else pvd.stem
            pattern = re.compile(rf"^frames/{re.escape(name)}_(\d+)\.vtu$")
            try:
                items = read_pvd(pvd)
            except (ET.ParseError, OSError, ValueError):
                continue
            matches = [pattern.match(f) for _, f in items]
            if all(matches):
                found[name] = [(t, f, int(m.group(1))) for (t, f), m in zip(items, matches)]
        return found

    def _remove_previous(self) -> None:
        for name, items in self._own_collections().items():
            for _, file, _ in items:
                (self.outdir / file).unlink(missing_ok=True)
            self._pvd_path(name).unlink(missing_ok=True)

    def _load_existing(self) -> None:
        collections = self._own_collections()
        steps_by_index: dict[int, int] = {}
        for t, file, index in collections.get(PARTICLES, []):
            path = self.outdir / file
            if not path.exists():
                continue
            step = _read_step(path)
            if step is None:
                raise ValueError(f"{path} carries no step field: it was not written by sootdem")
            steps_by_index[index] = step
            self._series[PARTICLES].append(_Entry(index, step, t, file))
        for name, items in collections.items():
            if name == PARTICLES:
                continue
            self._series[name] = [_Entry(i, steps_by_index[i], t, f) for t, f, i in items
                                  if i in steps_by_index and (self.outdir / f).exists()]

    @property
    def n_frames(self) -> int:
        return len(self._series[PARTICLES])

    @property
    def steps(self) -> list[int]:
        return [e.step for e in self._series[PARTICLES]]

    @property
    def times(self) -> list[float]:
        return [e.time for e in self._series[PARTICLES]]

    def _next_index(self) -> int:
        entries = self._series[PARTICLES]
        return entries[-1].index + 1 if entries else 0

    def _write_mesh(self, relpath: str, mesh, step: int | None = None, time: float | None = None) -> None:
        import meshio

        # Frames are new files, renamed into place: a killed run cannot leave half of one; not synced (fsync
        # per frame cost more than writing it), the collections are synced when the series closes.
        with atomic_path(self.outdir / relpath, durable=False) as tmp:
            meshio.write(tmp, mesh, file_format="vtu", binary=self.binary)
            if step is not None:
                _add_field_data(tmp, step, time)

    def _write_collections(self, names, durable: bool = False) -> None:
        for name in names:
            atomic_write_text(self._pvd_path(name), _pvd_text(self._series[name]), durable=durable)

    # ---------------------------------------------------------------------------------------------------

    def write(self, step: int, time: float, positions, radius, velocity=None, angular_velocity=None, ids=None,
              point_data: Mapping[str, np.ndarray] | None = None, necks=None,
              neck_data: Mapping[str, np.ndarray] | None = None,
              meshes: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None) -> Path:
        """Write one frame (SI units, time in s) and update the collections; returns the particle file path."""
        import meshio

        entries = self._series[PARTICLES]
        if entries and int(step) <= entries[-1].step:
            raise ValueError(f"step {step} does not come after the last frame's step {entries[-1].step} "
                             "(resuming? call truncate_after first)")
        for name in meshes or {}:
            if name in _RESERVED or not re.fullmatch(r"[A-Za-z0-9_\-]+", name):
                raise ValueError(f"invalid mesh name {name!r} (letters, digits, _ and -; not "
                                 f"{' or '.join(sorted(_RESERVED))})")
        x = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = x.shape[0]
        pdata: dict[str, np.ndarray] = {"radius": np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)).copy()}
        if velocity is not None:
            pdata["velocity"] = np.asarray(velocity, dtype=np.float64).reshape(n, 3)
        if angular_velocity is not None:
            pdata["angular_velocity"] = np.asarray(angular_velocity, dtype=np.float64).reshape(n, 3)
        id_arr = np.arange(n, dtype=np.int64) if ids is None else np.asarray(ids, dtype=np.int64).reshape(n)
        pdata["id"] = id_arr
        for name, values in (point_data or {}).items():
            arr = np.asarray(values)
            if arr.shape[0] != n:
                raise ValueError(f"point data '{name}' has {arr.shape[0]} rows for {n} particles")
            pdata[name] = arr.astype(np.float64) if arr.dtype == bool else arr

        cells = [("vertex", np.arange(n, dtype=np.int64).reshape(-1, 1))]
        pairs = np.zeros((0, 2), dtype=np.int64) if necks is None else np.asarray(necks, dtype=np.int64).reshape(-1, 2)
        k = pairs.shape[0]
        if k:
            cells.append(("line", pairs))
        # meshio wants every cell array on every block; the value that cannot apply to a block (a neck
        # strength on a primary, a particle id on a neck) is NaN for reals and -1 for the id.
        cdata: dict[str, list[np.ndarray]] = {"id": [id_arr] + ([np.full(k, -1, dtype=np.int64)] if k else [])}
        for name, values in (neck_data or {}).items():
            arr = np.asarray(values, dtype=np.float64).reshape(-1)
            if arr.size != k:
                raise ValueError(f"neck data '{name}' has {arr.size} values for {k} necks")
            cdata[name] = [np.full(n, np.nan)] + ([arr] if k else [])
        mesh = meshio.Mesh(x, cells, point_data=pdata, cell_data=cdata)
        index = self._next_index()
        rel = f"frames/{PARTICLES}_{index:05d}.vtu"
        self._write_mesh(rel, mesh, step, time)
        changed = [PARTICLES]
        for name, (points, triangles) in (meshes or {}).items():
            tri_mesh = meshio.Mesh(np.asarray(points, dtype=np.float64).reshape(-1, 3),
                                   [("triangle", np.asarray(triangles, dtype=np.int64).reshape(-1, 3))])
            mrel = f"frames/{name}_{index:05d}.vtu"
            self._write_mesh(mrel, tri_mesh)
            self._series.setdefault(name, []).append(_Entry(index, int(step), float(time), mrel))
            changed.append(name)
        entries.append(_Entry(index, int(step), float(time), rel))
        self._write_collections(changed)
        return self.outdir / rel

    def truncate_after(self, step: int) -> None:
        """Forget (and delete) every frame whose step is greater than ``step``."""
        for name, entries in self._series.items():
            keep = [e for e in entries if e.step <= step]
            for e in entries:
                if e.step > step:
                    (self.outdir / e.file).unlink(missing_ok=True)
            self._series[name] = keep
        self._write_collections(list(self._series))

    def close(self) -> None:
        # Collections are complete after every frame; closing writes them once more, synced to disk.
        if self.n_frames:
            self._write_collections(list(self._series), durable=True)

    def __enter__(self) -> "FrameSeries":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
