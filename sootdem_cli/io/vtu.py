"""VTU frames and .pvd collections for ParaView.

Layout under the output folder::

    frames.pvd                      collection of the particle frames, each with its simulated time (s)
    frames/particles_00000.vtu      primaries as vertex cells, necks as line cells, in one mesh
    <mesh>.pvd                      one collection per facet mesh (substrate, tip)
    frames/<mesh>_00000.vtu         triangle cells

Frame files are numbered by frame index (0, 1, ...), which is what ParaView's file-series grouping expects;
a mesh that has not moved since the previous frame (a substrate) is not written again: its collection lists
the file of the frame that last changed it at the new time, as .pvd collections allow (a static mesh's file
cost a third of the AFM deck's frame time);
the step and time are stored in each particle file's field data (``step``, ``time``) so that a resumed run can
find where to cut. Each file, and each collection after every frame, is written to a temporary file and
renamed, so an interrupted run leaves a collection that ParaView opens.

The files are VTK XML unstructured grids with base64 binary arrays (UInt64 headers, uncompressed), each
written here in one ``write`` call rather than through meshio, whose writer compressed every array and
reopened the file (see ``benchmarks/end_to_end.py`` for what a dump costs). ParaView, VTK, pyvista, meshio
and OVITO read them.
"""

from __future__ import annotations

import binascii
import contextlib
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from sootdem_cli.io.atomic import atomic_write_text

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


_STEP_RE = re.compile(rb'Name="step"[^>]*>\s*(-?\d+)\s*<')
_VTK_TYPE = {np.dtype(np.float64): "Float64", np.dtype(np.int64): "Int64", np.dtype(np.uint8): "UInt8",
             np.dtype(np.float32): "Float32", np.dtype(np.int32): "Int32"}
VERTEX, LINE, TRIANGLE = 1, 3, 5      # VTK cell type ids


# Bytes of an array encoded at once (a multiple of 3: base64 pieces of it concatenate to the whole's base64).
_BASE64_PIECE = 3 << 18


@dataclass(frozen=True)
class _Run:
    """``count`` values start, start + step, ... (step 0: a constant) of ``dtype``: part of an array that is
    made a piece at a time as it is written (the primaries' vertex cells, the NaN a neck field has on them)."""
    start: float
    step: float
    count: int
    dtype: type

    def pieces(self, limit: int):
        per = max(1, limit // np.dtype(self.dtype).itemsize)
        for lo in range(0, self.count, per):
            m = min(per, self.count - lo)
            if self.step == 0:
                block = np.full(m, self.start, self.dtype)
            else:
                block = (self.start + self.step * np.arange(lo, lo + m, dtype=self.dtype)).astype(self.dtype)
            yield block.astype(np.dtype(self.dtype).newbyteorder("<"), copy=False).view(np.uint8)


def _part_pieces(part, limit: int):
    """The little-endian bytes of an array or _Run, in pieces of at most ``limit``."""
    if isinstance(part, _Run):
        yield from part.pieces(limit)
        return
    raw = np.ascontiguousarray(part, part.dtype.newbyteorder("<")).reshape(-1).view(np.uint8)
    for lo in range(0, len(raw), limit):
        yield raw[lo:lo + limit]


def _as_parts(values) -> tuple[list, np.dtype, int]:
    """(parts, dtype, components: 0 for a scalar array) of an array, or of a list of 1-D arrays and _Runs of one
    dtype joined end to end."""
    if isinstance(values, list):
        dtypes = {np.dtype(p.dtype) for p in values}
        if len(dtypes) != 1:
            raise ValueError(f"the parts of an array have different types: {sorted(map(str, dtypes))}")
        return values, dtypes.pop(), 0
    values = np.asarray(values)
    if values.dtype not in _VTK_TYPE:
        values = values.astype(np.float64)
    return [values], values.dtype, values.shape[1] if values.ndim == 2 else 0


def vtu_chunks(points, cells: list[tuple[int, np.ndarray]], point_data: Mapping[str, np.ndarray] | None = None,
               cell_data: Mapping[str, np.ndarray] | None = None, field_data: str = ""):
    """The bytes of a VTK XML unstructured grid, piece by piece, in file order: arrays inline as base64 binary
    with UInt64 headers. ``cells``: (VTK cell type, (m, k) point indices) blocks in file order, or (VERTEX,
    m) for the vertex cells of points 0..m-1; ``cell_data`` arrays run over every block's cells in that order
    (an array, or a list of arrays and _Runs joined end to end). (Not raw appended data: meshio's reader of it
    renumbers offsets in place and can mistake one array for another.) The file is written as the pieces come,
    and what the cells and the joined arrays repeat is made a piece at a time: the whole document, as text
    and then as bytes besides its parts, was 0.7-1 KB a primary at 10^5, the peak of a run's dumps, and the
    joined cell arrays 160 B a primary at 10^6 (benchmarks/memory_stages.py)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    blocks = [(int(kind), conn if isinstance(conn, int) else np.asarray(conn, np.int64).reshape(len(conn), -1))
              for kind, conn in cells]
    n_cells = sum(c if isinstance(c, int) else len(c) for _, c in blocks)

    def array(name: str | None, values):
        parts, dtype, comps = _as_parts(values)
        total = sum((p.count * np.dtype(p.dtype).itemsize) if isinstance(p, _Run) else p.nbytes for p in parts)
        # A scalar array has no NumberOfComponents: readers (meshio) would make it an (n, 1) column.
        components = f' NumberOfComponents="{comps}"' if comps else ""
        label = f' Name="{name}"' if name else ""
        yield f'<DataArray type="{_VTK_TYPE[dtype]}"{label}{components} format="binary">'.encode()
        # The header and the parts' bytes as one base64 text: each piece encoded holds a multiple of 3 bytes,
        # the rest is carried into the next.
        carry = np.uint64(total).tobytes()
        for part in parts:
            for raw in _part_pieces(part, _BASE64_PIECE):
                data = carry + raw.tobytes()
                cut = len(data) - len(data) % 3
                yield binascii.b2a_base64(data[:cut], newline=False)
                carry = data[cut:]
        if carry:
            yield binascii.b2a_base64(carry, newline=False)
        yield b"</DataArray>\n"

    def cell_parts(vertex, other):
        return [vertex(c) if isinstance(c, int) else other(kind, c) for kind, c in blocks]

    yield ('<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" '
           'header_type="UInt64">\n<UnstructuredGrid>\n' + field_data
           + f'<Piece NumberOfPoints="{len(points)}" NumberOfCells="{n_cells}">\n<Points>\n').encode()
    yield from array(None, points)
    yield b"</Points>\n<Cells>\n"
    yield from array("connectivity", cell_parts(lambda m: _Run(0, 1, m, np.int64), lambda kind, c: c.reshape(-1))
                     or [np.zeros(0, np.int64)])
    ends = 0
    offsets = []
    for kind, c in blocks:
        m, width = (c, 1) if isinstance(c, int) else c.shape
        offsets.append(_Run(ends + width, width, m, np.int64))
        ends += m * width
    yield from array("offsets", offsets or [np.zeros(0, np.int64)])
    yield from array("types", cell_parts(lambda m: _Run(VERTEX, 0, m, np.uint8),
                                         lambda kind, c: _Run(kind, 0, len(c), np.uint8)) or [np.zeros(0, np.uint8)])
    yield b"</Cells>\n"
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        if data:
            yield f"<{tag}>\n".encode()
            for name, v in data.items():
                yield from array(name, v)
            yield f"</{tag}>\n".encode()
    yield b"</Piece>\n</UnstructuredGrid>\n</VTKFile>\n"


def _field_data(step: int, time: float) -> str:
    return ("<FieldData>\n"
            f'<DataArray type="Int64" Name="step" NumberOfTuples="1" format="ascii">{int(step)}</DataArray>\n'
            f'<DataArray type="Float64" Name="time" NumberOfTuples="1" format="ascii">{float(time)!r}</DataArray>\n'
            "</FieldData>\n")


def _read_step(path: Path) -> int | None:
    with open(path, "rb") as handle:
        head = handle.read(4096)
    match = _STEP_RE.search(head)
    return None if match is None else int(match.group(1))


_PVD_TAIL = "  </Collection>\n</VTKFile>\n"


def _pvd_line(e: _Entry) -> str:
    return f'    <DataSet timestep="{float(e.time)!r}" group="" part="0" file="{e.file}"/>\n'


def _pvd_text(entries: list[_Entry]) -> str:
    head = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            "  <Collection>\n")
    return head + "".join(_pvd_line(e) for e in entries) + _PVD_TAIL


def _extend_pvd(path: Path, line: str) -> bool:
    """Write ``line`` over the closing tags of the collection at ``path`` and put them back after it; False
    (nothing written) when the file is missing or does not end with them. A write that fails (a full disk)
    is undone by cutting the file back and restoring the tags."""
    tail = _PVD_TAIL.encode()
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return False
    try:
        at = os.fstat(fd).st_size - len(tail)
        if at < 0 or os.pread(fd, len(tail), at) != tail:
            return False
        try:
            os.pwrite(fd, line.encode() + tail, at)
        except OSError:
            os.ftruncate(fd, at)
            os.pwrite(fd, tail, at)
            raise
        return True
    finally:
        os.close(fd)


class FrameSeries:
    """Write one VTU per dump plus the .pvd collections that give ParaView the time axis.

    ``append=True`` picks up the collections already in ``outdir`` (a resumed run; follow with
    :meth:`truncate_after`). Otherwise frames listed by earlier collections in ``outdir`` are removed first,
    so that a new run never shows stale frames of an older one.
    """

    def __init__(self, outdir: str | os.PathLike, *, append: bool = False):
        self.outdir = Path(outdir)
        self.frames_dir = self.outdir / "frames"
        self._series: dict[str, list[_Entry]] = {PARTICLES: []}
        # Per mesh, the (points, triangles) last written and their file, so that an unchanged mesh is listed again.
        self._last_mesh: dict[str, tuple[np.ndarray, np.ndarray, str]] = {}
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
        frame_at: dict[float, _Entry] = {}
        for t, file, index in collections.get(PARTICLES, []):
            path = self.outdir / file
            if not path.exists():
                continue
            step = _read_step(path)
            if step is None:
                raise ValueError(f"{path} carries no step field: it was not written by sootdem")
            entry = _Entry(index, step, t, file)
            frame_at[t] = entry
            self._series[PARTICLES].append(entry)
        # A mesh entry belongs to the particle frame of its time (its file may be an earlier frame's).
        for name, items in collections.items():
            if name == PARTICLES:
                continue
            self._series[name] = [_Entry(frame_at[t].index, frame_at[t].step, t, f) for t, f, _ in items
                                  if t in frame_at and (self.outdir / f).exists()]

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

    def _write_file(self, relpath: str, pieces) -> None:
        # Frames are new files, renamed into place: a killed run cannot leave half of one; not synced (fsync
        # per frame cost more than writing it), the collections are synced when the series closes. The
        # temporary name is fixed (a run owns its folder, one writer) rather than atomic_path's random one:
        # 0.07 instead of 0.29 ms a file on the project's machine, two or three files a frame.
        target = os.path.join(self.outdir, relpath)
        head, name = os.path.split(target)
        tmp = os.path.join(head, f".{name}.tmp.vtu")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            try:
                for piece in pieces:
                    view = memoryview(piece)
                    while view:
                        view = view[os.write(fd, view):]
            finally:
                os.close(fd)
            os.replace(tmp, target)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def _write_collections(self, names, durable: bool = False) -> None:
        for name in names:
            atomic_write_text(self._pvd_path(name), _pvd_text(self._series[name]), durable=durable)

    def _append_to_collections(self, names) -> None:
        """Add each collection's newest entry in place: one write over the closing tags. Renaming a rewritten
        collection over the old one makes the file system flush it first (ext4's auto_da_alloc), a few ms a
        collection; a process killed mid-frame still leaves the write done or not done. A collection that is
        new, or not as this series left it, is written whole."""
        for name in names:
            entries = self._series[name]
            if len(entries) < 2 or not _extend_pvd(self._pvd_path(name), _pvd_line(entries[-1])):
                self._write_collections([name])

    # ---------------------------------------------------------------------------------------------------

    def write(self, step: int, time: float, positions, radius, velocity=None, angular_velocity=None, ids=None,
              point_data: Mapping[str, np.ndarray] | None = None, necks=None,
              neck_data: Mapping[str, np.ndarray] | None = None,
              meshes: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None) -> Path:
        """Write one frame (SI units, time in s) and update the collections; returns the particle file path."""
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
        pdata: dict[str, np.ndarray] = {"radius": np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))}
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

        pairs = np.zeros((0, 2), dtype=np.int64) if necks is None else np.asarray(necks, dtype=np.int64).reshape(-1, 2)
        k = pairs.shape[0]
        cells = [(VERTEX, n)] + ([(LINE, pairs)] if k else [])
        # Cell arrays run over the primaries' vertex cells, then the necks' line cells; the value that cannot
        # apply (a neck strength on a primary, a particle id on a neck) is NaN for reals and -1 for the id.
        cdata: dict[str, list] = {"id": [id_arr, _Run(-1, 0, k, np.int64)]}
        for name, values in (neck_data or {}).items():
            arr = np.asarray(values, dtype=np.float64).reshape(-1)
            if arr.size != k:
                raise ValueError(f"neck data '{name}' has {arr.size} values for {k} necks")
            cdata[name] = [_Run(np.nan, 0, n, np.float64), arr]
        index = self._next_index()
        rel = f"frames/{PARTICLES}_{index:05d}.vtu"
        self._write_file(rel, vtu_chunks(x, cells, pdata, cdata, _field_data(step, time)))
        changed = [PARTICLES]
        for name, (points, triangles) in (meshes or {}).items():
            points = np.asarray(points, np.float64).reshape(-1, 3)
            triangles = np.asarray(triangles, np.int64).reshape(-1, 3)
            last = self._last_mesh.get(name)
            if last is not None and np.array_equal(last[0], points) and np.array_equal(last[1], triangles):
                mrel = last[2]
            else:
                mrel = f"frames/{name}_{index:05d}.vtu"
                self._write_file(mrel, vtu_chunks(points, [(TRIANGLE, triangles)]))
                self._last_mesh[name] = (points.copy(), triangles.copy(), mrel)
            self._series.setdefault(name, []).append(_Entry(index, int(step), float(time), mrel))
            changed.append(name)
        entries.append(_Entry(index, int(step), float(time), rel))
        self._append_to_collections(changed)
        return self.outdir / rel

    def truncate_after(self, step: int) -> None:
        """Forget (and delete) every frame whose step is greater than ``step``."""
        dropped = {e.file for entries in self._series.values() for e in entries if e.step > step}
        for name, entries in self._series.items():
            self._series[name] = [e for e in entries if e.step <= step]
        # A mesh file that a kept frame still lists stays.
        kept = {e.file for entries in self._series.values() for e in entries}
        for file in dropped - kept:
            (self.outdir / file).unlink(missing_ok=True)
        self._last_mesh = {name: last for name, last in self._last_mesh.items() if last[2] in kept}
        self._write_collections(list(self._series))

    def close(self) -> None:
        # Collections are complete after every frame; closing writes them once more, synced to disk.
        if self.n_frames:
            self._write_collections(list(self._series), durable=True)

    def __enter__(self) -> "FrameSeries":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
