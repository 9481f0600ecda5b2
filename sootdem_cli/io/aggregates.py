"""Aggregate files: the reference's particle VTK, Mackowski text, FLAGE XML, plain tables and our HDF5 state;
the reference's neck VTK; ASCII STL facet meshes.

Everything returned is in SI units (metres). The reference formats store lengths in units of the primary
radius ``r_part``; the reader multiplies by it (``units="r_part"``, the default for those formats) unless the
caller says the file is already in metres (``units="m"``).

Bad input raises :class:`sootdem_cli.errors.DeckError` naming the file, the line where one is known, what was
wrong and how to fix it: these files come from users and from other programs, so a traceback is no answer.
"""

from __future__ import annotations

import math
import os
import re
import xml.parsers.expat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sootdem_cli.errors import DeckError
from sootdem_cli.io.atomic import atomic_path, atomic_write_pieces, atomic_write_text
from sootdem_cli.pairs import pairs_within

__all__ = [
    "Aggregate",
    "AGGREGATE_TYPES",
    "check_aggregate",
    "guess_type",
    "read_aggregate",
    "write_aggregate",
    "read_neck_vtk",
    "write_neck_vtk",
    "write_stl",
]

AGGREGATE_TYPES = ("vtk", "mackowski", "flage", "table", "h5")
_WRITABLE_TYPES = ("vtk", "mackowski", "flage", "table", "h5")
_DEFAULT_UNITS = {"vtk": "r_part", "mackowski": "r_part", "flage": "r_part", "table": "m", "h5": "m"}
# Centres closer than this fraction of the smaller radius count as one point: no physical overlap is that
# deep, and a duplicated line in a file (the usual cause) lands exactly on it.
_COINCIDENT_RTOL = 1e-6

STATE_FORMAT = "sootdem-state"
STATE_VERSION = 1


# --------------------------------------------------------------------------------------------------------
# The in-memory aggregate
# --------------------------------------------------------------------------------------------------------

@dataclass
class Aggregate:
    """Primary particles of one aggregate, SI units.

    ``necks`` rows are ``(i, j)`` with ``i < j`` (normalised on construction); ``neck_strengths`` is aligned
    with them. Optional arrays are ``None`` when the source had none.
    """

    positions: np.ndarray
    radii: np.ndarray
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None
    fixed: np.ndarray | None = None
    necks: np.ndarray | None = None
    neck_strengths: np.ndarray | None = None

    def __post_init__(self) -> None:
        # Shape errors here are programming errors (file readers check their input first), hence ValueError.
        self.positions = np.array(self.positions, dtype=np.float64, copy=True).reshape(-1, 3) \
            if np.size(self.positions) else np.zeros((0, 3))
        n = self.positions.shape[0]
        self.radii = np.array(self.radii, dtype=np.float64, copy=True)
        if self.radii.ndim == 0:
            self.radii = np.full(n, float(self.radii))
        if self.radii.shape != (n,):
            raise ValueError(f"radii has shape {self.radii.shape}, expected ({n},)")
        for name in ("velocities", "angular_velocities"):
            value = getattr(self, name)
            if value is not None:
                value = np.array(value, dtype=np.float64, copy=True)
                if value.shape != (n, 3):
                    raise ValueError(f"{name} has shape {value.shape}, expected ({n}, 3)")
                setattr(self, name, value)
        if self.fixed is not None:
            self.fixed = np.array(self.fixed, copy=True).astype(bool)
            if self.fixed.shape != (n,):
                raise ValueError(f"fixed has shape {self.fixed.shape}, expected ({n},)")
        if self.necks is not None:
            necks = np.array(self.necks, dtype=np.int64, copy=True)
            if necks.size == 0:
                necks = np.zeros((0, 2), dtype=np.int64)
            if necks.ndim != 2 or necks.shape[1] != 2:
                raise ValueError(f"necks has shape {necks.shape}, expected (K, 2)")
            self.necks = np.sort(necks, axis=1)
        if self.neck_strengths is not None:
            strengths = np.array(self.neck_strengths, dtype=np.float64, copy=True).reshape(-1)
            k = 0 if self.necks is None else self.necks.shape[0]
            if strengths.shape != (k,):
                raise ValueError(f"neck_strengths has {strengths.size} values for {k} necks")
            self.neck_strengths = strengths

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])


def check_aggregate(agg: Aggregate, file: str | os.PathLike | None = None,
                    lines: np.ndarray | None = None) -> None:
    """Raise DeckError unless ``agg`` is a usable aggregate (finite, positive radii, distinct centres, valid necks).

    ``lines`` optionally gives the file line of each particle, so that messages can point at it.
    """
    fname = None if file is None else str(file)

    def where(i: int) -> str:
        return f"particle {i}" + (f" (line {int(lines[i])})" if lines is not None else "")

    def line_of(i: int) -> int | None:
        return None if lines is None else int(lines[i])

    if agg.n == 0:
        raise DeckError("the aggregate has no particles", file=fname,
                        fix="check that the file is the aggregate you meant and that it is not empty")
    for name, unit in (("positions", "coordinate"), ("radii", "radius"), ("velocities", "velocity"),
                       ("angular_velocities", "angular velocity")):
        value = getattr(agg, name)
        if value is None:
            continue
        bad = ~np.isfinite(value)
        if bad.any():
            i = int(np.argwhere(bad)[0][0])
            raise DeckError(f"{where(i)} has a non-finite {unit} ({value[i]!r})", file=fname, line=line_of(i),
                            fix="replace NaN/inf values by numbers")
    bad = agg.radii <= 0
    if bad.any():
        i = int(np.argmax(bad))
        raise DeckError(f"{where(i)} has a non-positive radius ({agg.radii[i]!r})", file=fname, line=line_of(i),
                        fix="every radius must be > 0")
    if agg.n > 1:
        pairs = pairs_within(agg.positions, _COINCIDENT_RTOL * float(agg.radii.max()))
        if len(pairs):
            d = np.linalg.norm(agg.positions[pairs[:, 0]] - agg.positions[pairs[:, 1]], axis=1)
            tol = _COINCIDENT_RTOL * np.minimum(agg.radii[pairs[:, 0]], agg.radii[pairs[:, 1]])
            pairs = pairs[d <= tol]
        if len(pairs):
            i, j = (int(v) for v in pairs[0])
            raise DeckError(f"{where(i)} and {where(j)} have the same centre "
                            f"({', '.join(f'{c:.6g}' for c in agg.positions[i])} m)",
                            file=fname, line=line_of(j),
                            fix="remove the duplicated particle; two primaries cannot share a centre")
    if agg.necks is not None and len(agg.necks):
        necks = agg.necks
        if necks.min() < 0 or necks.max() >= agg.n:
            k = int(np.argmax((necks < 0).any(axis=1) | (necks >= agg.n).any(axis=1)))
            raise DeckError(f"neck {k} joins particles {necks[k, 0]} and {necks[k, 1]}, "
                            f"but the aggregate has {agg.n} particles (0..{agg.n - 1})", file=fname,
                            fix="the neck list must belong to this aggregate, in the same particle order")
        same = necks[:, 0] == necks[:, 1]
        if same.any():
            k = int(np.argmax(same))
            raise DeckError(f"neck {k} joins particle {necks[k, 0]} to itself", file=fname,
                            fix="remove the self-bond")
        _, first, counts = np.unique(necks, axis=0, return_index=True, return_counts=True)
        if (counts > 1).any():
            k = int(first[np.argmax(counts > 1)])
            raise DeckError(f"the neck between particles {necks[k, 0]} and {necks[k, 1]} is listed twice",
                            file=fname, fix="list every neck once")
    if agg.neck_strengths is not None and not np.isfinite(agg.neck_strengths).all():
        k = int(np.argmax(~np.isfinite(agg.neck_strengths)))
        raise DeckError(f"neck {k} has a non-finite strength", file=fname, fix="replace NaN/inf values")


# --------------------------------------------------------------------------------------------------------
# Small parsing helpers
# --------------------------------------------------------------------------------------------------------

_NUMBER_PREFIX = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)([A-Za-z_].*)$")


class _Tokens:
    """Whitespace tokens of a text with their line numbers, for formats whose line layout is not fixed."""

    def __init__(self, lines: list[str], file: str, first_line: int = 1):
        self.file = file
        self.toks: list[str] = []
        self.lines: list[int] = []
        for number, line in enumerate(lines, first_line):
            parts = line.split()
            self.toks.extend(parts)
            self.lines.extend([number] * len(parts))
        self.pos = 0
        self.last_line = first_line + len(lines) - 1

    def at_end(self) -> bool:
        return self.pos >= len(self.toks)

    def line(self) -> int:
        return self.lines[self.pos] if self.pos < len(self.toks) else self.last_line

    def peek(self) -> str | None:
        return self.toks[self.pos] if self.pos < len(self.toks) else None

    def next(self, what: str) -> str:
        if self.pos >= len(self.toks):
            raise DeckError(f"the file ends where {what} was expected", file=self.file, line=self.last_line,
                            fix="the file is truncated or not in the expected format")
        tok = self.toks[self.pos]
        self.pos += 1
        return tok

    def split_glued(self) -> bool:
        """Split a token like ``123energies`` (a number glued to the next keyword) in two, in place."""
        tok = self.toks[self.pos]
        match = _NUMBER_PREFIX.match(tok)
        if not match:
            return False
        self.toks[self.pos:self.pos + 1] = [match.group(1), match.group(2)]
        self.lines[self.pos:self.pos + 1] = [self.lines[self.pos]] * 2
        return True

    def integer(self, what: str) -> int:
        line = self.line()
        tok = self.next(what)
        try:
            return int(tok)
        except ValueError:
            raise DeckError(f"expected {what} (an integer), found '{tok}'", file=self.file, line=line,
                            fix="the file is not in the expected format") from None

    def numbers(self, count: int, what: str, integer: bool = False) -> np.ndarray:
        """Read ``count`` numbers; a shortfall is a truncated file, named with the line where it stopped."""
        out = np.empty(count, dtype=np.int64 if integer else np.float64)
        convert = int if integer else float
        start = self.line()
        for k in range(count):
            if self.pos >= len(self.toks):
                raise DeckError(f"{what}: expected {count} numbers (from line {start}) but the file ends after "
                                f"{k}", file=self.file, line=self.last_line,
                                fix="the file is truncated; write it again or check the declared count")
            tok = self.toks[self.pos]
            try:
                out[k] = convert(tok)
            except ValueError:
                if self.split_glued():
                    tok = self.toks[self.pos]
                    out[k] = convert(tok)
                else:
                    kind = "an integer" if integer else "a number"
                    raise DeckError(f"{what}: expected {count} numbers but value {k + 1} is '{tok}', "
                                    f"not {kind}", file=self.file, line=self.lines[self.pos],
                                    fix="the file is truncated or holds fewer values than its header declares"
                                    ) from None
            self.pos += 1
        return out


def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DeckError("aggregate file not found", file=path,
                        fix="check the path (relative paths resolve against the deck that names them)") from None
    except IsADirectoryError:
        raise DeckError("is a folder, not an aggregate file", file=path, fix="name the file itself") from None
    except OSError as exc:
        raise DeckError(f"cannot read the file: {exc.strerror}", file=path) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        try:
            return data.decode("latin-1")
        except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes every byte
            raise DeckError("not a text file", file=path) from None


def _fmt(value: float) -> str:
    # repr is the shortest text that reads back to the same float, so written aggregates round-trip exactly.
    return repr(float(value))


def _split_fields(line: str) -> list[str]:
    return [tok for tok in re.split(r"[,;\s]+", line.strip()) if tok]


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _strip_comment(line: str) -> str:
    cut = line.find("#")
    return line if cut < 0 else line[:cut]


def _check_units(units: str | None, kind: str, path: Path) -> str:
    if units is None:
        return _DEFAULT_UNITS[kind]
    if units not in ("r_part", "m"):
        raise DeckError(f"unknown units '{units}'", file=path, key="aggregate.units",
                        fix="use \"r_part\" (lengths in primary radii) or \"m\" (metres)")
    return units


# --------------------------------------------------------------------------------------------------------
# Type detection
# --------------------------------------------------------------------------------------------------------

_TABLE_COLUMNS = ("x", "y", "z", "r", "vx", "vy", "vz", "wx", "wy", "wz", "fixed")
_COLUMN_ALIASES = {"radius": "r", "omegax": "wx", "omegay": "wy", "omegaz": "wz",
                   "omega_x": "wx", "omega_y": "wy", "omega_z": "wz"}


def _header_names(tokens: list[str]) -> list[str] | None:
    names = [_COLUMN_ALIASES.get(t.lower(), t.lower()) for t in tokens]
    return names if names and all(n in _TABLE_COLUMNS for n in names) else None


def _sniff_text(path: Path) -> str:
    """Tell a Mackowski file (4 numeric columns, no header) from a table (a header line naming columns)."""
    text = _read_text(path)
    last_comment: list[str] | None = None
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            last_comment = _split_fields(stripped.lstrip("#"))
            continue
        fields = _split_fields(_strip_comment(stripped))
        if not fields:
            continue
        if not all(_is_number(f) for f in fields):
            return "table"
        if last_comment is not None and _header_names(last_comment):
            return "table"
        if len(fields) == 4:
            return "mackowski"
        raise DeckError(f"cannot tell the format: the first line has {len(fields)} numbers and there is no "
                        "header line", file=path,
                        fix="add a header line naming the columns (e.g. 'x y z r') for a table, or use the "
                            "Mackowski layout 'r x y z', or set the type explicitly")
    raise DeckError("the aggregate has no particles (the file is empty)", file=path,
                    fix="check that the file is the aggregate you meant")


def guess_type(path: str | os.PathLike) -> str:
    """The aggregate type implied by the file name (and, for .txt/.dat, by the first lines)."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".vtk":
        return "vtk"
    if suffix in (".h5", ".hdf5", ".hdf"):
        return "h5"
    if suffix == ".xml":
        return "flage"
    if suffix in (".csv", ".tsv"):
        return "table"
    if suffix in (".txt", ".dat", ".xyz"):
        return _sniff_text(p)
    raise DeckError(f"cannot tell the aggregate type from the suffix '{p.suffix}'", file=p, key="aggregate.type",
                    fix="set type to one of: " + ", ".join(AGGREGATE_TYPES))


def _guess_write_type(path: Path) -> str:
    suffix = path.suffix.lower()
    table = {".vtk": "vtk", ".h5": "h5", ".hdf5": "h5", ".hdf": "h5", ".xml": "flage", ".csv": "table",
             ".tsv": "table", ".txt": "mackowski", ".dat": "mackowski"}
    if suffix not in table:
        raise ValueError(f"cannot tell the aggregate type from the suffix of {path}; pass type=")
    return table[suffix]


# --------------------------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------------------------

def read_aggregate(path: str | os.PathLike, type: str | None = None, units: str | None = None,
                   r_part: float = 14e-9) -> Aggregate:
    """Read an aggregate file into SI units.

    ``type``: vtk | mackowski | flage | table | h5 (default: from the suffix, see :func:`guess_type`).
    ``units``: "r_part" or "m" for the lengths in the file (default r_part for vtk/mackowski/flage, m for
    table/h5). Velocities in a table scale like lengths (a table in r_part units holds r_part/s); angular
    velocities are never scaled. Particles without a radius get ``r_part``.
    """
    p = Path(path)
    if not p.exists():
        raise DeckError("aggregate file not found", file=p,
                        fix="check the path (relative paths resolve against the deck that names them)")
    kind = guess_type(p) if type is None else str(type).lower()
    if kind not in AGGREGATE_TYPES:
        raise DeckError(f"unknown aggregate type '{type}'", file=p, key="aggregate.type",
                        fix="use one of: " + ", ".join(AGGREGATE_TYPES))
    unit_name = _check_units(units, kind, p)
    if not (r_part > 0 and math.isfinite(r_part)):
        raise DeckError(f"r_part must be a positive length, got {r_part!r}", key="material.r_part")
    scale = r_part if unit_name == "r_part" else 1.0
    reader = {"vtk": _read_vtk, "mackowski": _read_mackowski, "flage": _read_flage,
              "table": _read_table, "h5": _read_h5}[kind]
    agg, lines = reader(p, scale, r_part)
    check_aggregate(agg, file=p, lines=lines)
    return agg


def _parse_vtk_data(toks: _Tokens, n_points: int, cells: dict | None = None) -> dict[str, np.ndarray]:
    """Parse the legacy-VTK sections after POINTS; returns the POINT_DATA arrays by name (flattened).

    ``cells``, if given, receives the cell lists (``"cells"``: list of index arrays, ``"types"``: VTK cell
    types of an unstructured grid) and the CELL_DATA arrays (``"data"``: name -> array).
    """
    arrays: dict[str, np.ndarray] = {}
    cell_arrays: dict[str, np.ndarray] = {}
    context_count = n_points
    in_points = True
    while not toks.at_end():
        key = toks.next("a section keyword")
        upper = key.upper()
        if upper in ("VERTICES", "LINES", "POLYGONS", "TRIANGLE_STRIPS", "CELLS"):
            count = toks.integer(f"the {upper} cell count")
            size = toks.integer(f"the {upper} size")
            flat = toks.numbers(size, f"{upper} connectivity", integer=True)
            if cells is not None:
                out, at = [], 0
                for _ in range(count):
                    m = int(flat[at]) if at < flat.size else 0
                    out.append(flat[at + 1:at + 1 + m])
                    at += 1 + m
                cells.setdefault("cells", []).extend(out)
        elif upper == "CELL_TYPES":
            count = toks.integer("the CELL_TYPES count")
            types = toks.numbers(count, "CELL_TYPES", integer=True)
            if cells is not None:
                cells["types"] = types
        elif upper in ("POINT_DATA", "CELL_DATA"):
            context_count = toks.integer(f"the {upper} count")
            in_points = upper == "POINT_DATA"
        elif upper == "FIELD":
            toks.next("the FIELD name")
            count = toks.integer("the FIELD array count")
            for _ in range(count):
                name = toks.next("a field array name")
                ncomp = toks.integer(f"the component count of '{name}'")
                ntup = toks.integer(f"the tuple count of '{name}'")
                dtype = toks.next(f"the data type of '{name}'").lower()
                integer = dtype in ("int", "long", "short", "char", "unsigned_int", "unsigned_long",
                                    "unsigned_short", "unsigned_char", "vtkidtype", "bit")
                values = toks.numbers(ncomp * ntup, f"field '{name}'", integer=integer)
                (arrays if in_points else cell_arrays)[name] = values.reshape(ntup, ncomp) if ncomp > 1 else values
        elif upper in ("SCALARS", "VECTORS", "NORMALS"):
            name = toks.next(f"the {upper} name")
            toks.next(f"the data type of '{name}'")
            ncomp = 3
            if upper == "SCALARS":
                ncomp = 1
                nxt = toks.peek()
                if nxt is not None and nxt.isdigit():
                    ncomp = int(toks.next("the component count"))
                if toks.peek() is not None and toks.peek().upper() == "LOOKUP_TABLE":
                    toks.next("LOOKUP_TABLE")
                    toks.next("the lookup table name")
            values = toks.numbers(ncomp * context_count, f"{upper.lower()} '{name}'")
            (arrays if in_points else cell_arrays)[name] = (values.reshape(context_count, ncomp) if ncomp > 1
                                                            else values)
        else:
            # The reference reader ignores everything after the points; so do we for what we do not know.
            break
    if cells is not None:
        cells["data"] = cell_arrays
    return arrays


def _vtk_points(path: Path, text: str) -> tuple[_Tokens, int, np.ndarray]:
    lines = text.splitlines()
    if len(lines) < 3:
        raise DeckError("too short to be a legacy VTK file (the header is 4 lines, then POINTS)", file=path,
                        fix="check the file; the reference writes '# vtk DataFile Version 4.0', a title, "
                            "'ASCII', 'DATASET POLYDATA', 'POINTS N FLOAT'")
    # Lines 1-2 are the version and the free-text title; the keyword search starts after them so that a
    # title containing "POINTS" cannot confuse it. The reference skips 4 lines; allowing the keyword
    # anywhere from line 3 on also accepts files whose DATASET line is missing or moved.
    toks = _Tokens(lines[2:], str(path), first_line=3)
    while True:
        if toks.at_end():
            raise DeckError("no POINTS section found", file=path,
                            fix="the particle VTK must contain 'POINTS N <type>' followed by 3N coordinates")
        tok = toks.peek()
        if tok.upper() == "BINARY":
            raise DeckError("binary legacy VTK is not supported", file=path, line=toks.line(),
                            fix="write the file as ASCII")
        if tok.upper() == "POINTS":
            toks.next("POINTS")
            break
        toks.pos += 1
    count_line = toks.line()
    count_tok = toks.next("the number of points")
    try:
        n = int(count_tok)
    except ValueError:
        raise DeckError(f"POINTS must be followed by the number of points, found '{count_tok}'", file=path,
                        line=count_line, fix="write 'POINTS N FLOAT'") from None
    if n < 0:
        raise DeckError(f"negative point count {n}", file=path, line=count_line)
    toks.next("the POINTS data type")
    coords = toks.numbers(3 * n, f"POINTS {n}")
    return toks, n, coords.reshape(n, 3)


def _read_vtk(path: Path, scale: float, r_part: float):
    text = _read_text(path)
    toks, n, coords = _vtk_points(path, text)
    start = toks.pos
    try:
        arrays = _parse_vtk_data(toks, n)
    except DeckError:
        # Reference files may carry anything after the points and its reader never looks; only a file
        # that claims to hold radii must have them readable.
        if any(t.lower() == "radius" for t in toks.toks[start:]):
            raise
        arrays = {}
    radii = np.full(n, r_part)
    if "radius" in arrays:
        r = np.asarray(arrays["radius"], dtype=np.float64).reshape(-1)
        if r.size != n:
            raise DeckError(f"the radius field has {r.size} values for {n} points", file=path,
                            fix="write one radius per point")
        radii = r * scale
    return Aggregate(positions=coords * scale, radii=radii), None


def _read_mackowski(path: Path, scale: float, r_part: float):
    text = _read_text(path)
    rows: list[list[float]] = []
    line_numbers: list[int] = []
    for number, line in enumerate(text.splitlines(), 1):
        fields = _strip_comment(line).split()
        if not fields:
            continue
        if len(fields) != 4:
            raise DeckError(f"expected 4 columns 'r x y z', found {len(fields)}", file=path, line=number,
                            fix="a Mackowski file has one monomer per line: radius, x, y, z (monomer radii)")
        values = []
        for k, tok in enumerate(fields):
            try:
                values.append(float(tok))
            except ValueError:
                raise DeckError(f"column {k + 1} is '{tok}', not a number", file=path, line=number,
                                fix="a Mackowski file holds only numbers (use type = \"table\" for a file "
                                    "with a header)") from None
        rows.append(values)
        line_numbers.append(number)
    data = np.array(rows, dtype=np.float64).reshape(-1, 4)
    lines = np.array(line_numbers, dtype=np.int64)
    agg = Aggregate(positions=data[:, 1:4] * scale, radii=data[:, 0] * scale)
    return agg, lines


class _FlageHandler:
    """expat callbacks collecting <geometry_complex>/<data_particle>/<particle>/<position> texts with lines."""

    def __init__(self, path: Path, parser):
        self.path = path
        self.parser = parser
        self.stack: list[str] = []
        self.text: list[str] = []
        self.positions: list[tuple[str, int]] = []
        self.radii: dict[int, tuple[str, int]] = {}
        self.particle_line = 0
        self.particle_index = -1
        self.particle_has_position = False
        self.leaf_line = 0

    def start(self, name, attrs):
        if not self.stack and name != "geometry_complex":
            raise DeckError(f"the root element is <{name}>, expected <geometry_complex>", file=self.path,
                            line=self.parser.CurrentLineNumber,
                            fix="a FLAGE file is <geometry_complex><data_particle><particle><position>")
        self.stack.append(name)
        if self.stack[-2:] == ["data_particle", "particle"]:
            self.particle_line = self.parser.CurrentLineNumber
            self.particle_index = len(self.positions)
            self.particle_has_position = False
        if len(self.stack) >= 2 and self.stack[-2] == "particle" and name in ("position", "radius"):
            self.text = []
            self.leaf_line = self.parser.CurrentLineNumber

    def end(self, name):
        if len(self.stack) >= 2 and self.stack[-2] == "particle":
            if name == "position":
                if self.particle_has_position:
                    raise DeckError("a <particle> has two <position> elements", file=self.path,
                                    line=self.leaf_line, fix="give every particle one position")
                self.positions.append(("".join(self.text), self.leaf_line))
                self.particle_has_position = True
            elif name == "radius":
                self.radii[self.particle_index] = ("".join(self.text), self.leaf_line)
        if self.stack[-2:] == ["data_particle", "particle"] and not self.particle_has_position:
            raise DeckError("a <particle> has no <position>", file=self.path, line=self.particle_line,
                            fix="give every particle a <position>x , y , z</position>")
        self.stack.pop()

    def chars(self, data):
        self.text.append(data)


def _read_flage(path: Path, scale: float, r_part: float):
    parser = xml.parsers.expat.ParserCreate()
    handler = _FlageHandler(path, parser)
    parser.StartElementHandler = handler.start
    parser.EndElementHandler = handler.end
    parser.CharacterDataHandler = handler.chars
    try:
        with open(path, "rb") as handle:
            parser.ParseFile(handle)
    except xml.parsers.expat.ExpatError as exc:
        raise DeckError(f"not well-formed XML: {xml.parsers.expat.errors.messages[exc.code]}", file=path,
                        line=exc.lineno, fix="check the XML syntax") from None
    positions = np.empty((len(handler.positions), 3))
    lines = np.empty(len(handler.positions), dtype=np.int64)
    for k, (text, line) in enumerate(handler.positions):
        # The reference reads number, separator token, number, separator token, number, whatever the
        # separators are; glued commas ("1.0, 2.0, 3.0") are accepted too.
        numbers = text.split()
        if len(numbers) == 5:
            numbers = numbers[0::2]
        elif len(numbers) != 3:
            numbers = _split_fields(text)
        if len(numbers) != 3 or not all(_is_number(t) for t in numbers):
            raise DeckError(f"a <position> must hold three numbers 'x , y , z', found '{text.strip()}'",
                            file=path, line=line, fix="write e.g. <position>1.0 , 2.0 , 3.0</position>")
        positions[k] = [float(t) for t in numbers]
        lines[k] = line
    radii = np.full(len(positions), r_part)
    for k, (text, line) in handler.radii.items():
        try:
            radii[k] = float(text) * scale
        except ValueError:
            raise DeckError(f"<radius> is '{text.strip()}', not a number", file=path, line=line) from None
    return Aggregate(positions=positions * scale, radii=radii), lines


def _read_table(path: Path, scale: float, r_part: float):
    text = _read_text(path)
    header: list[str] | None = None
    header_line = 0
    last_comment: tuple[list[str], int] | None = None
    rows: list[list[str]] = []
    line_numbers: list[int] = []
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if header is None:
                last_comment = (_split_fields(stripped.lstrip("#")), number)
            continue
        fields = _split_fields(_strip_comment(stripped))
        if not fields:
            continue
        if header is None:
            if all(_is_number(f) for f in fields):
                # numpy.savetxt writes the header as a comment; accept it when it names known columns.
                if last_comment is not None and _header_names(last_comment[0]):
                    header, header_line = last_comment
                else:
                    raise DeckError("the table has no header line naming its columns", file=path, line=number,
                                    fix="add a first line such as 'x y z r' (known columns: "
                                        + " ".join(_TABLE_COLUMNS) + ")")
            else:
                header, header_line = fields, number
                continue
        rows.append(fields)
        line_numbers.append(number)
    if header is None:
        raise DeckError("the aggregate has no particles (the file is empty)", file=path,
                        fix="check that the file is the aggregate you meant")
    names = [_COLUMN_ALIASES.get(h.lower(), h.lower()) for h in header]
    unknown = [h for h, n in zip(header, names) if n not in _TABLE_COLUMNS]
    if unknown:
        raise DeckError(f"unknown column{'s' if len(unknown) > 1 else ''} " + ", ".join(f"'{u}'" for u in unknown),
                        file=path, line=header_line,
                        fix="known columns: " + " ".join(_TABLE_COLUMNS))
    seen = set()
    for name in names:
        if name in seen:
            raise DeckError(f"column '{name}' appears twice", file=path, line=header_line,
                            fix="name every column once")
        seen.add(name)
    missing = [c for c in ("x", "y", "z") if c not in seen]
    if missing:
        raise DeckError("missing column" + ("s " if len(missing) > 1 else " ") + " ".join(missing), file=path,
                        line=header_line, fix="a table needs at least the columns x y z")
    for group in (("vx", "vy", "vz"), ("wx", "wy", "wz")):
        present = [c for c in group if c in seen]
        if present and len(present) != 3:
            raise DeckError(f"columns {' '.join(group)} must be given together (found {' '.join(present)})",
                            file=path, line=header_line, fix="give all three components or none")
    data = np.empty((len(rows), len(names)))
    for r, (fields, number) in enumerate(zip(rows, line_numbers)):
        if len(fields) != len(names):
            raise DeckError(f"{len(fields)} values, but the header names {len(names)} columns", file=path,
                            line=number, fix="give one value per column on every line")
        for c, tok in enumerate(fields):
            try:
                data[r, c] = float(tok)
            except ValueError:
                low = tok.lower()
                if names[c] == "fixed" and low in ("true", "false", "yes", "no"):
                    data[r, c] = 1.0 if low in ("true", "yes") else 0.0
                else:
                    raise DeckError(f"column '{header[c]}' is '{tok}', not a number", file=path, line=number,
                                    fix="every value must be a number") from None
    col = {name: data[:, k] for k, name in enumerate(names)}
    lines = np.array(line_numbers, dtype=np.int64)
    positions = np.column_stack([col["x"], col["y"], col["z"]]) * scale
    radii = col["r"] * scale if "r" in col else np.full(len(rows), r_part)
    velocities = np.column_stack([col["vx"], col["vy"], col["vz"]]) * scale if "vx" in col else None
    omegas = np.column_stack([col["wx"], col["wy"], col["wz"]]) if "wx" in col else None
    fixed = None
    if "fixed" in col:
        bad = ~np.isin(col["fixed"], (0.0, 1.0))
        if bad.any():
            i = int(np.argmax(bad))
            raise DeckError(f"'fixed' must be 0 or 1, found {col['fixed'][i]!r}", file=path, line=int(lines[i]),
                            fix="write 1 for a particle held in place, 0 otherwise")
        fixed = col["fixed"] != 0.0
    agg = Aggregate(positions=positions, radii=radii, velocities=velocities, angular_velocities=omegas,
                    fixed=fixed)
    return agg, lines


_STATE_UNITS = {"positions": "m", "radii": "m", "velocities": "m s-1", "angular_velocities": "rad s-1",
                "neck_strengths": "J"}


def _read_h5(path: Path, scale: float, r_part: float):
    import h5py

    try:
        handle = h5py.File(path, "r")
    except OSError as exc:
        raise DeckError(f"not a readable HDF5 file ({exc})", file=path,
                        fix="use a state file written by sootdem, or another aggregate type") from None
    with handle as f:
        fmt = f.attrs.get("format")
        if isinstance(fmt, bytes):
            fmt = fmt.decode()
        if fmt != STATE_FORMAT:
            hint = " (this looks like an H5MD trajectory: extract a frame first)" if "h5md" in f else ""
            raise DeckError(f"not a sootdem state file (format attribute is {fmt!r}){hint}", file=path,
                            fix="write the aggregate with sootdem (HDF5 state files carry format='sootdem-state')")
        version = int(f.attrs.get("version", 0))
        if version > STATE_VERSION:
            raise DeckError(f"state file version {version} is newer than this sootdem understands "
                            f"({STATE_VERSION})", file=path, fix="upgrade sootdem")

        def get(name, required=False):
            if name not in f:
                if required:
                    raise DeckError(f"dataset '{name}' is missing", file=path,
                                    fix="a state file needs 'positions' and 'radii'")
                return None
            dset = f[name]
            unit = dset.attrs.get("unit")
            if isinstance(unit, bytes):
                unit = unit.decode()
            expected = _STATE_UNITS.get(name)
            if unit is not None and expected is not None and unit != expected:
                raise DeckError(f"dataset '{name}' has unit '{unit}', expected '{expected}'", file=path,
                                fix="state files are in SI units")
            return dset[()]

        positions = np.asarray(get("positions", True), dtype=np.float64)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise DeckError(f"'positions' has shape {positions.shape}, expected (N, 3)", file=path)
        n = positions.shape[0]
        radii = np.asarray(get("radii", True), dtype=np.float64)
        if radii.shape != (n,):
            raise DeckError(f"'radii' has shape {radii.shape}, expected ({n},)", file=path)
        out = {}
        for name, shape in (("velocities", (n, 3)), ("angular_velocities", (n, 3)), ("fixed", (n,))):
            value = get(name)
            if value is not None and np.shape(value) != shape:
                raise DeckError(f"'{name}' has shape {np.shape(value)}, expected {shape}", file=path)
            out[name] = value
        necks = get("necks")
        strengths = get("neck_strengths")
        if necks is not None:
            necks = np.asarray(necks)
            if necks.size == 0:
                necks = np.zeros((0, 2), dtype=np.int64)
            if necks.ndim != 2 or necks.shape[1] != 2 or not np.issubdtype(necks.dtype, np.integer):
                raise DeckError(f"'necks' has shape {necks.shape} ({necks.dtype}), expected (K, 2) integers",
                                file=path)
        if strengths is not None:
            k = 0 if necks is None else necks.shape[0]
            if np.shape(strengths) != (k,):
                raise DeckError(f"'neck_strengths' has shape {np.shape(strengths)}, expected ({k},)", file=path)
    vel = out["velocities"]
    agg = Aggregate(positions=positions * scale, radii=radii * scale,
                    velocities=None if vel is None else np.asarray(vel) * scale,
                    angular_velocities=out["angular_velocities"],
                    fixed=None if out["fixed"] is None else np.asarray(out["fixed"]) != 0,
                    necks=necks, neck_strengths=strengths)
    return agg, None


# --------------------------------------------------------------------------------------------------------
# Writing
# --------------------------------------------------------------------------------------------------------

def write_aggregate(path: str | os.PathLike, agg: Aggregate, type: str | None = None,
                    r_part: float = 14e-9) -> None:
    """Write ``agg`` atomically. vtk, mackowski and flage lengths are in units of ``r_part``; table and h5 in m.

    Only h5 keeps necks, strengths and every per-particle array; vtk keeps radii (a ``radius`` field the
    reference reader skips), mackowski keeps radii, table keeps radii, velocities, angular velocities and
    ``fixed``.
    """
    p = Path(path)
    kind = _guess_write_type(p) if type is None else str(type).lower()
    if kind not in _WRITABLE_TYPES:
        raise ValueError(f"cannot write aggregate type {type!r}; use one of {_WRITABLE_TYPES}")
    if kind == "h5":
        _write_h5(p, agg)
        return
    if kind == "vtk":
        atomic_write_pieces(p, _vtk_text(p, agg, r_part))
        return
    text = {"mackowski": _mackowski_text, "flage": _flage_text, "table": _table_text}[kind](p, agg, r_part)
    atomic_write_text(p, text)


def _vtk_text(path: Path, agg: Aggregate, r_part: float):
    """The legacy VTK file of ``agg``, as pieces of text (atomic_write_pieces writes them as they come)."""
    from sootdem_cli import __version__

    n = agg.n
    # An unstructured grid, not the reference's POLYDATA: meshio reads only unstructured grids, and the
    # reference reader skips the DATASET line and stops after the coordinates, so it reads either.
    yield from _vtk_grid_head(f"sootdem {__version__} aggregate: {n} primaries, lengths in units of r_part = "
                              f"{r_part!r} m", agg.positions / r_part)
    # Vertex cells make ParaView draw the points without a Glyph filter.
    yield from _vtk_cells(np.arange(n).reshape(-1, 1), 1)
    fields = [("radius", 1, agg.radii / r_part)]
    if agg.velocities is not None:
        fields += [("v", 1, np.linalg.norm(agg.velocities, axis=1)), ("velocity", 3, agg.velocities)]
    if agg.angular_velocities is not None:
        fields += [("omega", 1, np.linalg.norm(agg.angular_velocities, axis=1)),
                   ("angular_velocity", 3, agg.angular_velocities)]
    yield from _vtk_fields("POINT_DATA", n, fields)


# Rows (or values) of an array turned into text at once by the legacy VTK writers: a line (a Python string) a
# primary, all held until they were joined, was 0.7 KB a primary of a run's final files at 10^5 primaries.
_TEXT_ROWS = 4096


def _vtk_grid_head(title: str, points: np.ndarray):
    n = points.shape[0]
    yield f"# vtk DataFile Version 4.0\n{title}\nASCII\nDATASET UNSTRUCTURED_GRID\nPOINTS {n} double\n"
    for lo in range(0, n, _TEXT_ROWS):
        yield "".join(f"{_fmt(x)} {_fmt(y)} {_fmt(z)}\n" for x, y, z in points[lo:lo + _TEXT_ROWS].tolist())
    yield "\n"


def _vtk_cells(cells: np.ndarray, cell_type: int):
    """CELLS and CELL_TYPES of an unstructured grid whose (m, k) ``cells`` all have one type (1 vertex, 3 line)."""
    m, k = cells.shape
    yield f"CELLS {m} {m * (1 + k)}\n"
    for lo in range(0, m, _TEXT_ROWS):
        yield "".join(" ".join(map(str, (k, *row))) + "\n" for row in cells[lo:lo + _TEXT_ROWS].tolist())
    yield f"CELL_TYPES {m}\n"
    for lo in range(0, m, _TEXT_ROWS):
        yield f"{cell_type}\n" * min(_TEXT_ROWS, m - lo)
    yield "\n"


def _vtk_fields(section: str, count: int, fields: list):
    """A POINT_DATA or CELL_DATA section of (name, components, values) FIELD arrays (each on one line)."""
    if not fields:
        return
    yield f"{section} {count}\nFIELD FieldData {len(fields)}\n"
    for name, ncomp, values in fields:
        yield f"{name} {ncomp} {count} double\n"
        flat = np.asarray(values, dtype=np.float64).reshape(-1)
        for lo in range(0, len(flat), _TEXT_ROWS):
            yield (" " if lo else "") + " ".join(map(_fmt, flat[lo:lo + _TEXT_ROWS].tolist()))
        yield "\n"


def _mackowski_text(path: Path, agg: Aggregate, r_part: float) -> str:
    rows = np.column_stack([agg.radii, agg.positions]) / r_part
    return "".join(f"{_fmt(r):>6} {_fmt(x):>24} {_fmt(y):>24} {_fmt(z):>24}\n" for r, x, y, z in rows)


def _flage_text(path: Path, agg: Aggregate, r_part: float) -> str:
    out = ['<?xml version="1.0" encoding="UTF-8"?>', "<geometry_complex>", "  <data_particle>"]
    uniform = np.allclose(agg.radii, r_part, rtol=1e-12, atol=0.0)
    for (x, y, z), r in zip(agg.positions / r_part, agg.radii / r_part):
        radius = "" if uniform else f"<radius>{_fmt(r)}</radius>"
        out.append(f"    <particle><position>{_fmt(x)} , {_fmt(y)} , {_fmt(z)}</position>{radius}</particle>")
    out += ["  </data_particle>", "</geometry_complex>"]
    return "\n".join(out) + "\n"


def _table_text(path: Path, agg: Aggregate, r_part: float) -> str:
    sep = {".csv": ", ", ".tsv": "\t"}.get(path.suffix.lower(), " ")
    names = ["x", "y", "z", "r"]
    cols = [agg.positions, agg.radii[:, None]]
    if agg.velocities is not None:
        names += ["vx", "vy", "vz"]
        cols.append(agg.velocities)
    if agg.angular_velocities is not None:
        names += ["wx", "wy", "wz"]
        cols.append(agg.angular_velocities)
    if agg.fixed is not None:
        names.append("fixed")
        cols.append(agg.fixed.astype(np.float64)[:, None])
    data = np.hstack(cols)
    fixed_col = len(names) - 1 if agg.fixed is not None else -1
    out = ["# sootdem aggregate table, SI units: m, m s-1, rad s-1", sep.join(names)]
    for row in data:
        out.append(sep.join(str(int(v)) if k == fixed_col else _fmt(v) for k, v in enumerate(row)))
    return "\n".join(out) + "\n"


def _write_h5(path: Path, agg: Aggregate) -> None:
    import h5py

    from sootdem_cli import __version__

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = STATE_FORMAT
            f.attrs["version"] = STATE_VERSION
            f.attrs["units"] = "SI"
            f.attrs["sootdem_version"] = __version__

            def put(name, data, unit=None):
                dset = f.create_dataset(name, data=data)
                if unit is not None:
                    dset.attrs["unit"] = unit

            put("positions", agg.positions, "m")
            put("radii", agg.radii, "m")
            if agg.velocities is not None:
                put("velocities", agg.velocities, "m s-1")
            if agg.angular_velocities is not None:
                put("angular_velocities", agg.angular_velocities, "rad s-1")
            if agg.fixed is not None:
                put("fixed", agg.fixed.astype(np.uint8))
            if agg.necks is not None:
                put("necks", np.asarray(agg.necks, dtype=np.int64).reshape(-1, 2))
            if agg.neck_strengths is not None:
                put("neck_strengths", agg.neck_strengths, "J")


# --------------------------------------------------------------------------------------------------------
# Neck VTK (reference_io.md 6.2)
# --------------------------------------------------------------------------------------------------------

def _sorted_necks(necks) -> tuple[np.ndarray, np.ndarray]:
    """Necks as sorted unique (i<j) rows in row-major order, and the permutation from the input order."""
    arr = np.asarray(necks, dtype=np.int64).reshape(-1, 2)
    arr = np.sort(arr, axis=1)
    order = np.lexsort((arr[:, 1], arr[:, 0]))
    return arr[order], order


def write_neck_vtk(path: str | os.PathLike, positions: np.ndarray, necks: np.ndarray, r_part: float,
                   strengths: np.ndarray | None = None,
                   energies: np.ndarray | dict[str, np.ndarray] | None = None,
                   radii: np.ndarray | None = None) -> None:
    """Write the necks as line cells between the primary centres (legacy VTK unstructured grid).

    Points are the N primary centres in units of ``r_part`` (as in ``final.vtk``, so the two overlay), with
    point data ``radius`` (in r_part) when ``radii`` is given; each neck is one line cell with cell data
    ``normals`` (unit vectors from i to j), ``strengths`` (J) and the named ``energies`` (J). Necks are
    written in row-major (i<j) order and their data permuted with them. ``energies`` is one (K,) array
    (field ``energies``) or a dict of named (K,) arrays.

    Unlike the reference's neck dump (the K midpoints as points and the bond matrix in a ``connections``
    field, no cells), ParaView, meshio and pyvista draw and read these lines; :func:`read_neck_vtk`
    reads both layouts, the reference's own reader only its own (docs/differences.md).
    """
    from sootdem_cli import __version__

    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = positions.shape[0]
    pairs, order = _sorted_necks(necks)
    k = pairs.shape[0]
    if k and (pairs.min() < 0 or pairs.max() >= n):
        raise ValueError(f"neck indices out of range for {n} particles")
    if k and (pairs[:, 0] == pairs[:, 1]).any():
        raise ValueError("a neck joins a particle to itself")
    if k > 1 and (np.diff(pairs, axis=0) == 0).all(axis=1).any():
        raise ValueError("a neck is listed twice")
    d = positions[pairs[:, 1]] - positions[pairs[:, 0]]
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    normals = np.divide(d, norm, out=np.zeros_like(d), where=norm > 0)

    fields: list[tuple[str, int, np.ndarray]] = [("normals", 3, normals)]
    if strengths is not None:
        s = np.asarray(strengths, dtype=np.float64).reshape(-1)
        if s.size != k:
            raise ValueError(f"{s.size} strengths for {k} necks")
        fields.append(("strengths", 1, s[order]))
    if energies is not None:
        named = energies if isinstance(energies, dict) else {"energies": energies}
        for name, values in named.items():
            e = np.asarray(values, dtype=np.float64).reshape(-1)
            if e.size != k:
                raise ValueError(f"{e.size} values of '{name}' for {k} necks")
            fields.append((name, 1, e[order]))

    def pieces():
        yield from _vtk_grid_head(f"sootdem {__version__} necks: {k} bonds between {n} primaries, lengths in units "
                                  f"of r_part = {r_part!r} m", positions / r_part)
        yield from _vtk_cells(pairs.reshape(-1, 2), 3)
        yield from _vtk_fields("CELL_DATA", k, fields if k else [])
        if radii is not None:
            yield from _vtk_fields("POINT_DATA", n, [("radius", 1, np.broadcast_to(radii, (n,)) / r_part)])

    atomic_write_pieces(path, pieces())


def read_neck_vtk(path: str | os.PathLike, n_particles: int, *, fields: bool = False):
    """Read a reference neck VTK for an aggregate of ``n_particles`` (same particle order).

    Returns ``(necks (K,2) int64 with i<j in row-major order, strengths (K,) or None)``; with
    ``fields=True`` a third item, a dict of every other per-neck field (normals, energies, ...).
    The ``connections`` field holds the flat indices i*N+j of the symmetric bond matrix (both orders);
    parsing is by tokens, so the energy variant's missing newline does not matter.
    """
    p = Path(path)
    if not p.exists():
        raise DeckError("neck file not found", file=p, key="neck.necks_path",
                        fix="check the path (relative paths resolve against the deck that names them)")
    n = int(n_particles)
    text = _read_text(p)
    toks, k, _mid = _vtk_points(p, text)
    cells: dict = {}
    arrays = _parse_vtk_data(toks, k, cells)
    lines = [c for c in cells.get("cells", []) if len(c) == 2]
    if "cells" in cells and "connections" not in arrays:
        return _necks_from_cells(p, n, k, lines, cells["data"], fields)
    if "connections" not in arrays:
        raise DeckError("no 'connections' field", file=p,
                        fix="a neck VTK lists its bonds in a FIELD array 'connections 2 K int'")
    flat = np.asarray(arrays["connections"]).reshape(-1)
    if flat.size != 2 * k:
        raise DeckError(f"'connections' holds {flat.size} indices for {k} necks (expected {2 * k}: every "
                        "bond appears as i*N+j and j*N+i)", file=p,
                        fix="the file is damaged or was not written by soot-dem/sootdem")
    if flat.size:
        if not np.issubdtype(flat.dtype, np.integer):
            if not np.all(flat == np.round(flat)):
                raise DeckError("'connections' holds non-integer indices", file=p)
            flat = flat.astype(np.int64)
        bad = (flat < 0) | (flat >= n * n)
        if bad.any():
            v = int(flat[np.argmax(bad)])
            raise DeckError(f"connection index {v} is outside the {n}x{n} bond matrix of this aggregate "
                            f"(0..{n * n - 1})", file=p,
                            fix="load the neck file with the aggregate it was written for (same particle count)")
    i, j = np.divmod(flat.astype(np.int64), n) if n > 0 else (flat, flat)
    if (i == j).any():
        v = int(i[np.argmax(i == j)])
        raise DeckError(f"the bond matrix marks particle {v} as bonded to itself", file=p)
    pairs = np.unique(np.column_stack([np.minimum(i, j), np.maximum(i, j)]).reshape(-1, 2), axis=0)
    if pairs.shape[0] != k:
        raise DeckError(f"the connections decode to {pairs.shape[0]} distinct necks, but the file declares {k}",
                        file=p, fix="the file is damaged or belongs to an aggregate with a different particle count")
    strengths = None
    if "strengths" in arrays:
        strengths = np.asarray(arrays["strengths"], dtype=np.float64).reshape(-1)
        if strengths.size != k:
            raise DeckError(f"'strengths' has {strengths.size} values for {k} necks", file=p)
    pairs = pairs.astype(np.int64)
    if fields:
        extra = {name: np.asarray(v) for name, v in arrays.items() if name not in ("connections", "strengths")}
        return pairs, strengths, extra
    return pairs, strengths


def _necks_from_cells(p: Path, n: int, n_points: int, lines: list, data: dict, fields: bool):
    """The necks of a neck VTK written as line cells between the primary centres."""
    if n_points != n:
        raise DeckError(f"the neck file has {n_points} primary centres, the aggregate {n}", file=p,
                        fix="load the neck file with the aggregate it was written for (same particle count)")
    pairs = np.asarray(lines, dtype=np.int64).reshape(-1, 2)
    if pairs.size and (pairs.min() < 0 or pairs.max() >= n or (pairs[:, 0] == pairs[:, 1]).any()):
        raise DeckError("a neck line joins a point outside the aggregate, or a point to itself", file=p)
    pairs, order = _sorted_necks(pairs)
    k = pairs.shape[0]
    if k > 1 and (np.diff(pairs, axis=0) == 0).all(axis=1).any():
        raise DeckError("a neck is listed twice", file=p)
    cell_data = {name: np.asarray(v)[order] for name, v in data.items() if np.asarray(v).shape[:1] == (k,)}
    strengths = cell_data.pop("strengths", None)
    if strengths is not None or k == 0:  # zero necks have their (empty) strengths whatever was written
        strengths = np.asarray(strengths if strengths is not None else [], dtype=np.float64).reshape(-1)
    if fields:
        return pairs, strengths, cell_data
    return pairs, strengths


# --------------------------------------------------------------------------------------------------------
# STL
# --------------------------------------------------------------------------------------------------------

def write_stl(path: str | os.PathLike, triangles: np.ndarray, r_part: float) -> None:
    """ASCII STL as the reference writes it: coordinates divided by ``r_part``, solid named ``facet``."""
    tri = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3) / r_part
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, norm, out=np.zeros_like(normals), where=norm > 0)
    out = ["solid facet"]
    for t, nrm in zip(tri, normals):
        out.append("facet normal " + " ".join(_fmt(v) for v in nrm))
        out.append("\touter loop")
        out.extend("\t\tvertex " + " ".join(_fmt(v) for v in vertex) for vertex in t)
        out.append("\tendloop")
        out.append("endfacet")
    out.append("endsolid facet")
    atomic_write_text(path, "\n".join(out) + "\n")

