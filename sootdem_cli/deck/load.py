"""Read a deck (TOML or the published XML), apply includes and --set overrides, validate -> Deck.

Every problem is a DeckError naming the file, the key (``table.key``) and, where it can be found, the
line, with a fix. Validation runs against ``schema.TABLES`` only, so a key added there is accepted, typed,
range-checked, defaulted and documented at once.
"""

from __future__ import annotations

import difflib
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from sootdem_cli.deck import schema
from sootdem_cli.deck.schema import MODES, TABLES, Param
from sootdem_cli.engine.effects.neck import energy_convention
from sootdem_cli.errors import DeckError

DEFAULT = "default"
OVERRIDE = "--set"

# Where a value came from: the declaring file (or "default" / "--set") and its line when known.
Origin = tuple[str, "int | None"]
Origins = dict[tuple[str, str], Origin]

# Suffix -> aggregate format, so that the resolved deck always names the reader that was used.
_SUFFIX_TYPES = {".vtk": "vtk", ".txt": "mackowski", ".csv": "table", ".tsv": "table", ".dat": "table",
                 ".h5": "h5", ".hdf5": "h5", ".xml": "flage"}
_UNIT_OF_TYPE = {"vtk": "r_part", "mackowski": "r_part", "flage": "r_part", "table": "m", "h5": "m"}


class Deck:
    """A validated deck: the mode, its tables with every default filled in, and where each value came from.

    ``tables`` holds exactly the effect tables the deck declares ([contact], [neck], [vdw], [coating],
    [substrate], [tip]); an absent one is not created, and its effect does not exist in the scene.
    """

    def __init__(self, path: Path, mode: str, variant: str | None, tables: dict[str, dict[str, Any]],
                 origins: Origins, files: list[str], warnings: list[str]):
        self.path = path
        self.mode = mode
        self.variant = variant
        self.tables = tables
        self.files = files
        self.warnings = warnings
        self._origins = origins

    def has(self, table: str) -> bool:
        return table in self.tables

    @property
    def effects(self) -> list[str]:
        """The effect tables present, i.e. the physical effects switched on, in schema order."""
        return [name for name in schema.EFFECT_TABLES if name in self.tables]

    def get(self, table: str, key: str, default: Any = None) -> Any:
        return self.tables.get(table, {}).get(key, default)

    def source(self, table: str, key: str) -> str | None:
        """The file that set a value, "default" if it was filled in, "--set" for an override."""
        if key not in self.tables.get(table, {}):
            return None
        return self._origins.get((table, key), (DEFAULT, None))[0]

    @property
    def n_steps(self) -> int:
        from sootdem_cli.deck.derived import n_steps
        return n_steps(self)

    def to_dict(self) -> dict[str, Any]:
        from sootdem_cli.deck.resolved import resolved_dict
        return resolved_dict(self)

    def to_toml(self) -> str:
        from sootdem_cli.deck.resolved import resolved_toml
        return resolved_toml(self)

    def __repr__(self) -> str:
        return f"Deck(path={str(self.path)!r}, mode={self.mode!r}, variant={self.variant!r})"


# --- reading --------------------------------------------------------------------------------------------

def _abs(path: str | os.PathLike) -> Path:
    return Path(os.path.abspath(path))


def _toml_fix(detail: str) -> str:
    """The fix for a TOML syntax error, from tomllib's message."""
    if detail.startswith("Cannot overwrite a value"):
        return "this key is set twice in its table: keep one of the two lines"
    if detail.startswith("Cannot declare") and "twice" in detail:
        return "this table is declared twice: merge the two [table] sections into one"
    return "strings need quotes, tables [brackets], one key = value per line"


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise DeckError("deck not found", file=path) from None
    except IsADirectoryError:
        raise DeckError("is a folder, not a deck", file=path) from None
    except OSError as exc:
        raise DeckError(f"unable to read the deck ({exc.strerror or exc})", file=path) from None
    # Editors on Windows may start UTF-8 files with a byte-order mark, which TOML does not allow.
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise DeckError("the deck is not UTF-8 text", file=path, fix="save the deck as UTF-8") from None
    except tomllib.TOMLDecodeError as exc:
        msg = str(exc)
        found = re.search(r"line (\d+)", msg)
        detail = re.sub(r"\s*\(at line \d+, column \d+\)", "", msg)
        column = re.search(r"column (\d+)", msg)
        where = f" at column {column.group(1)}" if column else ""
        raise DeckError(f"malformed TOML: {detail}{where}", file=path,
                        line=int(found.group(1)) if found else None, fix=_toml_fix(detail)) from None


def _resolve_paths(data: dict[str, Any], base: Path) -> None:
    for tname, values in data.items():
        table = TABLES.get(tname)
        if table is None or not isinstance(values, dict):
            continue
        for key, value in values.items():
            p = table.params.get(key)
            if p is not None and p.type == "path" and isinstance(value, str) and value:
                values[key] = os.path.abspath(os.path.join(base, os.path.expanduser(value)))


def _merge(into: dict, into_origins: Origins, data: dict, data_origins: Origins) -> None:
    """Values of `data` win; tables merge key by key."""
    for key, value in data.items():
        if isinstance(value, dict) and isinstance(into.get(key), dict):
            into[key].update(value)
        elif isinstance(value, dict):
            into[key] = dict(value)
        else:
            into[key] = value
    into_origins.update(data_origins)


# Deeper include chains than this are a mistake (a generated chain, a loop through links), not a deck.
MAX_INCLUDE_DEPTH = 32


def _load_tree(path: Path, chain: list[Path], files: list[str],
               memo: dict[Path, tuple[dict, Origins]] | None = None) -> tuple[dict, Origins]:
    # Each file is read and merged once, however often it is included: a "diamond" of includes stays linear.
    memo = {} if memo is None else memo
    if path in memo:
        return memo[path]
    data = _read_toml(path)
    files.append(str(path))
    includes = data.pop("include", [])
    if isinstance(includes, str):
        includes = [includes]
    if not isinstance(includes, list) or not all(isinstance(i, str) for i in includes):
        raise DeckError("`include` must be a list of file names", file=path, key="include",
                        line=find_line(str(path), "", "include"), fix='include = ["common.toml"]')
    merged: dict = {}
    origins: Origins = {}
    for name in includes:
        target = _abs(path.parent / os.path.expanduser(name))
        line = find_line(str(path), "", "include")
        if target in chain:
            cycle = " -> ".join(p.name for p in [*chain, target])
            raise DeckError(f"include cycle: {cycle}", file=path, key="include", line=line,
                            fix="remove one of the includes")
        if len(chain) >= MAX_INCLUDE_DEPTH:
            raise DeckError(f"includes nest deeper than {MAX_INCLUDE_DEPTH} files (from {chain[0].name})",
                            file=path, key="include", line=line,
                            fix="include the common files from one deck instead of chaining them")
        if target.suffix.lower() == ".xml":
            raise DeckError(f"included file {name} is XML; includes must be TOML", file=path, key="include",
                            line=line, fix=f"convert it first: sootdem convert {name} -o {target.stem}.toml")
        if not target.is_file():
            raise DeckError(f"included file not found: {name}", file=path, key="include", line=line,
                            fix="paths in include are relative to the including deck")
        sub, sub_origins = _load_tree(target, [*chain, target], files, memo)
        _merge(merged, origins, sub, sub_origins)
    _resolve_paths(data, path.parent)
    own: Origins = {}
    for key, value in data.items():
        if isinstance(value, dict):
            own.setdefault((key, ""), (str(path), None))
            for sub_key in value:
                own[(key, sub_key)] = (str(path), None)
        else:
            own[("", key)] = (str(path), None)
    # A table first declared in an include keeps that origin for its own messages.
    for key in list(own):
        if key[1] == "" and key in origins:
            own.pop(key)
    _merge(merged, origins, data, own)
    memo[path] = (merged, origins)
    return merged, origins


def parse_override(text: str) -> tuple[str, str, Any]:
    """'table.key=value' -> (table, key, value), the value read as TOML, else as a plain string.

    The table is "" for the top-level keys mode and variant.
    """
    if "=" not in text:
        raise DeckError(f"--set expects TABLE.KEY=VALUE, got '{text}'", file=OVERRIDE,
                        fix="e.g. --set contact.k_n=2e4")
    lhs, rhs = (part.strip() for part in text.split("=", 1))
    if "." in lhs:
        table, key = lhs.split(".", 1)
        if not table or not key or "." in key:
            raise DeckError(f"--set expects TABLE.KEY=VALUE, got '{text}'", file=OVERRIDE, key=lhs,
                            fix="e.g. --set contact.k_n=2e4")
    elif lhs in ("mode", "variant"):
        table, key = "", lhs
    else:
        raise DeckError(f"--set needs a table: '{lhs}'", file=OVERRIDE, key=lhs,
                        fix=_where_is(lhs) or "write TABLE.KEY=VALUE")
    try:
        value = tomllib.loads(f"v = {rhs}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs
    return table, key, value


def apply_overrides(raw: dict, origins: Origins, overrides: Iterable[str]) -> None:
    """Apply --set values to a raw deck; paths resolve against the current directory."""
    for text in overrides:
        table, key, value = parse_override(text)
        if table == "":
            raw[key] = value
            origins[("", key)] = (OVERRIDE, None)
            continue
        if not isinstance(raw.get(table, {}), dict):
            raise DeckError(f"`{table}` is not a table", file=OVERRIDE, key=f"{table}.{key}")
        p = TABLES.get(table, None)
        if p is not None and key in p.params and p.params[key].type == "path" and isinstance(value, str):
            value = os.path.abspath(os.path.expanduser(value))
        raw.setdefault(table, {})[key] = value
        origins.setdefault((table, ""), (OVERRIDE, None))
        origins[(table, key)] = (OVERRIDE, None)


def load_deck(path: str | os.PathLike, overrides: Iterable[str] = (), *, check_files: bool = True) -> Deck:
    """Read, merge and validate a deck; raises DeckError. `check_files=False` skips path existence."""
    path = _abs(path)
    files: list[str] = []
    notes: list[str] = []
    if path.suffix.lower() == ".xml":
        from sootdem_cli.deck.xml import read_xml

        if not path.is_file():
            raise DeckError("deck not found", file=path)
        xdeck = read_xml(path)
        raw, origins, files, notes = xdeck.raw, dict(xdeck.origins), xdeck.files, list(xdeck.notes)
    else:
        raw, origins = _load_tree(path, [path], files)
    apply_overrides(raw, origins, overrides)
    return _Validator(path, raw, origins, files, notes, check_files).run()


# --- error helpers --------------------------------------------------------------------------------------

_HEADER = re.compile(r"^\s*\[\s*([^\[\]]+?)\s*\]")
_ASSIGN = re.compile(r"""^\s*(["']?)([A-Za-z0-9_\-.]+)\1\s*=""")


def find_line(file: str | None, table: str, key: str) -> int | None:
    """Best-effort line of `key` in `[table]` (or of the [table] header when key is "") of a TOML file."""
    if not file or file in (DEFAULT, OVERRIDE) or not file.endswith(".toml"):
        return None
    try:
        lines = Path(file).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError):
        return None
    current = ""
    for number, line in enumerate(lines, 1):
        header = _HEADER.match(line)
        if header and not line.lstrip().startswith("[["):
            current = header.group(1).strip().strip('"')
            if key == "" and current == table:
                return number
            continue
        assign = _ASSIGN.match(line)
        if assign and key:
            name = assign.group(2)
            if (current == table and name == key) or (current == "" and name == f"{table}.{key}"):
                return number
    return None


def _where_is(name: str) -> str | None:
    """'did you mean run.dt?' for a bare reference id or a key placed in the wrong table."""
    from sootdem_cli.deck.xml import XML_IDS

    if name in XML_IDS:
        table, key = XML_IDS[name]
        return f"did you mean {table}.{key}?"
    hits = [f"{t.name}.{name}" for t in TABLES.values() if name in t.params]
    if hits:
        return "did you mean " + " or ".join(hits[:3]) + "?"
    return None


def _closest(name: str, candidates: Iterable[str]) -> str | None:
    """The candidate meant by a misspelt name: one equal but for case first, then the closest spelling."""
    candidates = [c for c in candidates if isinstance(c, str)]
    if not isinstance(name, str):
        return None
    for candidate in candidates:
        if candidate.lower() == name.lower():
            return candidate
    lowered = {c.lower(): c for c in candidates}
    close = difflib.get_close_matches(name.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[close[0]] if close else None


# --- validation -----------------------------------------------------------------------------------------

_STEPPING_KEYS = ("run.dt", "run.t_tot")


def _static_mode(mode: str, tables: dict[str, dict[str, Any]]) -> bool:
    """Modes that prepare an aggregate without integrating time need no dt and no t_tot."""
    return mode == "neck" or (mode == "generate" and tables.get("generate", {}).get("method") == "tunable")


# Files a run writes into its output folder, which a chained deck reads from there.
_RUN_OUTPUTS = ("state_final.h5", "final.vtk", "necks_final.vtk", "trajectory.h5")


def _missing_file_fix(value: str) -> str:
    """For a run's output that does not exist yet, the deck to run first (its default output folder is
    the deck's name next to it); otherwise how paths are resolved."""
    path = Path(value)
    if path.name in _RUN_OUTPUTS:
        maker = path.parent.parent / f"{path.parent.name}.toml"
        if maker.is_file():
            return f"it is written by another deck: run `sootdem run {maker}` first"
    return "paths are relative to the deck that declares them"


class _TablesView:
    """has/get over tables still being validated, for the derived numbers a fix text quotes."""

    def __init__(self, tables: dict[str, dict[str, Any]]):
        self.tables = tables

    def has(self, table: str) -> bool:
        return table in self.tables

    def get(self, table: str, key: str, default: Any = None) -> Any:
        return self.tables.get(table, {}).get(key, default)


def _dt_fix(tables: dict[str, dict[str, Any]]) -> str:
    """A time step of the right size: a tenth of the stiffest spring's critical step 2/omega."""
    from sootdem_cli.deck.derived import _springs, particle_mass

    view = _TablesView(tables)
    try:
        m = particle_mass(float(view.get("material", "r_part")), float(view.get("material", "rho")))
        stiffest = max(((math.sqrt(c * float(view.get(t, k)) / m), f"{t}.{k}") for t, k, _g, _kind, c in
                        _springs(view)), default=None)
    except (TypeError, ValueError, ZeroDivisionError):
        stiffest = None
    if stiffest is None or stiffest[0] <= 0:
        return "add dt = 5e-14 (s) to [run], the step of the published decks"
    dt_crit = 2.0 / stiffest[0]
    return (f"add dt = {float(f'{0.1 * dt_crit:.1g}'):g} (s) to [run]: a tenth of the critical step "
            f"2/omega = {dt_crit:.3g} s of the stiffest spring, {stiffest[1]}")


@dataclass
class _Validator:
    path: Path
    raw: dict
    origins: Origins
    files: list[str]
    warnings: list[str]
    check_files: bool

    def error(self, message: str, table: str, key: str, fix: str | None = None) -> DeckError:
        origin = self.origins.get((table, key)) or self.origins.get((table, "")) or (str(self.path), None)
        file, line = origin
        if file == DEFAULT:
            file, line = str(self.path), None
        if line is None:
            line = find_line(file, table, key) if key else find_line(file, table, "")
            if line is None and key:
                line = find_line(file, table, "")
        dotted = f"{table}.{key}" if table and key else (table or key)
        return DeckError(message, file=file, key=dotted, fix=fix, line=line)

    def run(self) -> Deck:
        mode, variant = self.mode()
        tables = self.tables()
        self.fill(mode, variant, tables)
        self.cross_check(mode, variant, tables)
        self.usage_warnings(mode, tables)
        return Deck(self.path, mode, variant, tables, self.origins, self.files, self.warnings)

    # top level
    def mode(self) -> tuple[str, str | None]:
        for key, value in self.raw.items():
            if isinstance(value, dict):
                if key not in TABLES:
                    close = _closest(key, TABLES)
                    hint = f"did you mean [{close}]?" if close else "known tables: " + ", ".join(TABLES)
                    raise self.error(f"unknown table [{key}]", key, "", hint)
                continue
            if key in TABLES:
                raise self.error(f"`{key}` must be a table, written [{key}]", "", key)
            if key not in ("mode", "variant"):
                hint = _where_is(key) or (f"did you mean `{c}`?" if (c := _closest(key, schema.TOP_LEVEL_KEYS))
                                          else "top-level keys are mode, variant and include")
                raise self.error(f"unknown top-level key `{key}`", "", key, hint)
        choices = ", ".join(MODES)
        name = self.raw.get("mode")
        if name is None:
            raise self.error("the deck has no `mode`", "", "mode",
                             f'add mode = "..." at the top, one of {choices}')
        if not isinstance(name, str):
            raise self.error(f"`mode` must be a string, got {name!r}", "", "mode", f"one of {choices}")
        resolved = schema.canonical_mode(name)
        if resolved is None:
            close = _closest(name, [*MODES, *schema.MODE_ALIASES])
            raise self.error(f"unknown mode '{name}'", "", "mode",
                             f"did you mean '{close}'?" if close else f"one of {choices}")
        mode, variant = resolved
        given = self.raw.get("variant")
        if given is not None:
            if not isinstance(given, str) or schema.MODE_ALIASES.get(given, ("",))[0] != mode:
                known = [a for a, (m, _v) in schema.MODE_ALIASES.items() if m == mode]
                raise self.error(f"variant {given!r} is not a variant of mode '{mode}'", "", "variant",
                                 "one of " + ", ".join(known) if known else "remove it")
            variant = given
        return mode, variant

    def tables(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for tname, values in self.raw.items():
            if not isinstance(values, dict):
                continue
            table = TABLES[tname]
            clean: dict[str, Any] = {}
            for key, value in values.items():
                p = table.params.get(key)
                if p is None:
                    raise self.error(f"unknown key `{key}` in [{tname}]", tname, key, self._key_hint(tname, key))
                clean[key] = self.coerce(p, value)
            out[tname] = clean
        return out

    def _key_hint(self, tname: str, key: str) -> str:
        close = _closest(key, TABLES[tname].params)
        if close:
            return f"did you mean {tname}.{close}?"
        for suffix in ("_substrate", "_tip", "_" + tname):
            if key.endswith(suffix) and key[: -len(suffix)] in TABLES[tname].params:
                return f"did you mean {tname}.{key[: -len(suffix)]}?"
        elsewhere = _where_is(key)
        if elsewhere:
            return elsewhere
        return f"see `sootdem params` for the keys of [{tname}]"

    def coerce(self, p: Param, value: Any) -> Any:
        unit = f" ({p.unit})" if p.unit else ""
        if p.type == "real":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(f"expected a real number{unit}, got {value!r}", p.table, p.name)
            value = float(value)
            if not math.isfinite(value):
                raise self.error(f"must be a finite number, got {value}", p.table, p.name)
        elif p.type == "int":
            if isinstance(value, float):
                raise self.error(f"expected an integer, got the real number {value!r}", p.table, p.name,
                                 "write it without a decimal point or exponent")
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.error(f"expected an integer, got {value!r}", p.table, p.name)
        elif p.type == "bool":
            if not isinstance(value, bool):
                raise self.error(f"expected true or false, got {value!r}", p.table, p.name)
        elif p.type in ("str", "path"):
            if not isinstance(value, str):
                what = "a file path" if p.type == "path" else "a string"
                raise self.error(f"expected {what} in quotes, got {value!r}", p.table, p.name)
            if p.type == "path" and not value:
                raise self.error("empty path", p.table, p.name)
        elif p.type == "list":
            if not isinstance(value, list):
                raise self.error(f"expected a list, got {value!r}", p.table, p.name)
        if p.range is not None and not p.range.contains(value):
            raise self.error(f"{value!r}{unit} is out of range: must be {p.range.text()}", p.table, p.name)
        if p.choices is not None and value not in p.choices:
            close = _closest(value, p.choices)
            options = " | ".join(p.choices)
            raise self.error(f"'{value}' is not one of {options}", p.table, p.name,
                             f"did you mean '{close}'?" if close else None)
        return value

    # defaults
    def fill(self, mode: str, variant: str | None, tables: dict[str, dict[str, Any]]) -> None:
        # Only settings tables are created when absent; an effect table exists only if the deck has it.
        for tname, table in TABLES.items():
            if tname not in tables and mode in table.required_in and not table.effect:
                tables[tname] = {}
        static = _static_mode(mode, tables)
        missing_dt = None
        for tname, values in tables.items():
            for p in TABLES[tname].params.values():
                if p.name in values:
                    continue
                if p.required:
                    if static and p.key in _STEPPING_KEYS:
                        continue  # no time steps: nothing to size
                    if p.key == "run.dt":
                        missing_dt = p  # its fix needs the springs, which the other tables fill in
                        continue
                    raise self.error(f"missing required key `{p.name}`" +
                                     (f" (mode {mode} needs [{tname}])" if mode in TABLES[tname].required_in
                                      else ""), tname, p.name, self._required_fix(p, variant))
                if p.default is not None:
                    values[p.name] = p.default
                    self.origins[(tname, p.name)] = (DEFAULT, None)
        # The [model] switches, and the neck energy convention, follow model.physics unless given.
        for name in schema.MODEL_SWITCHES:
            self.derive(tables, "model", name, schema.model_behaviour(tables, name))
        if "neck" in tables:
            self.derive(tables, "neck", "energy_convention", energy_convention(tables))
        if missing_dt is not None:
            raise self.error("missing required key `dt`", "run", "dt", _dt_fix(tables))

    @staticmethod
    def _required_fix(p: Param, variant: str | None) -> str:
        if p.key == "run.t_tot" and variant and variant.startswith("gui_"):
            return "GUI decks have no total time: pass --set run.t_tot=<seconds>"
        if p.key == "run.t_tot":
            return "add t_tot = <simulated seconds> to [run], e.g. t_tot = 5e-9 (1e5 steps of 5e-14 s)"
        example = {"real": "1.0", "int": "1", "str": '"..."', "path": '"file"', "bool": "true"}.get(p.type, "...")
        unit = f" ({p.unit})" if p.unit else ""
        return f"add {p.name} = {example}{unit} to [{p.table}]"

    def derive(self, tables, table: str, key: str, value: Any) -> None:
        """Fill a default that depends on other values, marked as a default."""
        if key not in tables[table]:
            tables[table][key] = value
            self.origins[(table, key)] = (DEFAULT, None)

    def given(self, table: str, key: str) -> bool:
        return self.origins.get((table, key), (DEFAULT,))[0] != DEFAULT

    # relations between keys
    def cross_check(self, mode: str, variant: str | None, tables: dict[str, dict[str, Any]]) -> None:
        run, material = tables["run"], tables["material"]
        r_part = material["r_part"]
        if "dt" not in run or "t_tot" not in run:  # a mode without time steps (neck, tunable generate)
            self.check_scene_tables(tables, r_part)
            return
        from sootdem_cli.deck.derived import step_count

        n_steps = step_count(run["t_tot"], run["dt"])
        if n_steps < 1:
            raise self.error(f"t_tot = {run['t_tot']:g} s is shorter than dt = {run['dt']:g} s", "run", "t_tot")
        if "dump_period" in run:
            if self.given("run", "n_dumps"):
                raise self.error("run.n_dumps and run.dump_period are mutually exclusive", "run", "dump_period",
                                 "keep one of them")
            period = run.pop("dump_period")
            run["n_dumps"] = max(1, n_steps // period)
            self.origins[("run", "n_dumps")] = self.origins.get(("run", "dump_period"), (DEFAULT, None))
            if n_steps % period:
                self.warnings.append(f"run.dump_period = {period} does not divide the {n_steps} steps: "
                                     f"{run['n_dumps']} dumps, every {n_steps // run['n_dumps']} steps")
        if run["n_dumps"] > n_steps:
            raise self.error(f"n_dumps = {run['n_dumps']} exceeds the {n_steps} steps of the run", "run",
                             "n_dumps", f"use at most {n_steps} dumps or a longer t_tot")
        self.derive(tables, "run", "skin", 0.2 * r_part)
        if run.get("soft_interval", 1) > 1 and run.get("dashpot", "lagged") == "predicted":
            # The predicted end-of-step velocity takes the coming soft impulse from the soft forces of the last
            # impulse step (loop.kick_drift): good enough for the ledger, not validated for dashpot forces.
            raise self.error("run.dashpot = \"predicted\" cannot be combined with run.soft_interval > 1: across a "
                             "soft impulse the predicted velocity uses the soft forces of the previous impulse, "
                             "which is not validated for dashpot forces", "run", "soft_interval",
                             'set run.dashpot = "lagged" (the reference\'s dashpots) or run.soft_interval = 1')
        if "r_verlet" in run and run["r_verlet"] <= 2 * r_part:
            self.warnings.append(f"run.r_verlet = {run['r_verlet']:g} m is not above 2 r_part = {2 * r_part:g} m:"
                                 " touching primaries are never neighbours")

        self.check_scene_tables(tables, r_part)

    def check_scene_tables(self, tables: dict[str, dict[str, Any]], r_part: float) -> None:
        run = tables["run"]
        if "aggregate" in tables:
            self.check_aggregate(tables["aggregate"])
        if "neck" in tables:
            self.check_neck(tables["neck"])
        if "vdw" in tables and "r_verlet" in run:
            self.derive(tables, "vdw", "cutoff", run["r_verlet"])
        if "coating" in tables:
            self.check_coating(tables["coating"], tables)
        if "generate" in tables:
            gen = tables["generate"]
            if gen["method"] == "dem":
                if "box_size" not in gen:
                    raise self.error("missing `box_size`: method 'dem' needs the side of the box", "generate",
                                     "box_size", "add box_size = 3e-7 (m) to [generate]")
                if gen["box_size"] <= 2 * r_part:
                    raise self.error(f"box_size = {gen['box_size']:g} m does not hold one primary of radius "
                                     f"{r_part:g} m", "generate", "box_size")
        if "deform" in tables:
            dfm = tables["deform"]
            has_i, has_j = "applied_particle_i" in dfm, "applied_particle_j" in dfm
            if has_i != has_j:
                missing = "applied_particle_j" if has_i else "applied_particle_i"
                raise self.error("give both pulled primaries or neither", "deform", missing,
                                 "add it, or remove the other to pull the two farthest apart")
            if has_i and dfm["applied_particle_i"] == dfm["applied_particle_j"]:
                raise self.error("the two pulled primaries must differ", "deform", "applied_particle_j")
        if "restructure" in tables:
            from sootdem_cli.deck.derived import default_coordination_gap

            self.derive(tables, "restructure", "coordination_gap", default_coordination_gap(r_part))

    def check_aggregate(self, agg: dict[str, Any]) -> None:
        if "type" not in agg:
            suffix = Path(agg["path"]).suffix.lower()
            if suffix not in _SUFFIX_TYPES:
                raise self.error(f"cannot tell the format of '{Path(agg['path']).name}' from its suffix",
                                 "aggregate", "type", "set aggregate.type = vtk | mackowski | table | h5 | flage")
            self.derive({"aggregate": agg}, "aggregate", "type", _SUFFIX_TYPES[suffix])
        self.derive({"aggregate": agg}, "aggregate", "units", _UNIT_OF_TYPE[agg["type"]])
        self.check_file("aggregate", "path", agg["path"])

    def check_file(self, table: str, key: str, value: str) -> None:
        if not self.check_files:
            return
        if not os.path.exists(value):
            raise self.error(f"file not found: {value}", table, key, _missing_file_fix(value))
        if os.path.isdir(value):
            raise self.error(f"is a folder, not a file: {value}", table, key)

    def check_neck(self, neck: dict[str, Any]) -> None:
        has_path = "necks_path" in neck
        if "frac_necks" in neck and has_path:
            raise self.error("neck.frac_necks and neck.necks_path are mutually exclusive", "neck", "frac_necks",
                             "keep the random fraction or the neck file, not both")
        if "break_n_necks" in neck and not has_path:
            raise self.error("break_n_necks can only be used together with necks_path", "neck", "break_n_necks",
                             "add neck.necks_path or use neck.frac_necks")
        needs = {"radius": ("mean_neck_radius", "std_neck_radius", "neck_strength_constant"),
                 "energy": ("e_mean", "e_stdev")}
        mode = neck["strengths"]
        for option, keys in needs.items():
            if mode == option:
                for key in keys:
                    if key not in neck:
                        raise self.error(f"strengths = '{option}' needs `{key}`", "neck", key,
                                         f"add {key} to [neck] (with {', '.join(keys)})")
            else:
                for key in keys:
                    if key in neck:
                        raise self.error(f"`{key}` is only used with strengths = '{option}' "
                                         f"(strengths is '{mode}')", "neck", key,
                                         f"set neck.strengths = \"{option}\" or remove {key}")
        # strengths = "file" without necks_path reads the strengths the aggregate file carries (a state written
        # by `sootdem neck`); whether it has them is known only once it is read (modes/common.py says so).
        if has_path:
            self.check_file("neck", "necks_path", neck["necks_path"])

    def check_coating(self, coat: dict[str, Any], tables: dict[str, dict[str, Any]]) -> None:
        wet = coat["wet_substrate"] and "substrate" in tables
        model = coat["model"]
        if model == "pair" or wet:
            why = "the pair model" if model == "pair" else "a wet substrate"
            for key in ("f_coat_max", "f_coat_cutoff"):
                if key not in coat:
                    raise self.error(f"missing `{key}`: {why} needs it", "coating", key,
                                     f"add {key} to [coating]")
        if model in ("sphere", "hemisphere") and "drag_coefficient" not in coat:
            raise self.error(f"missing `drag_coefficient`: the {model} model needs it", "coating",
                             "drag_coefficient", "add drag_coefficient (kg/s) to [coating]")
        if "f_coat_cutoff" in coat:
            self.derive(tables, "coating", "f_coat_drop_rate", 10.0 / coat["f_coat_cutoff"])

    def usage_warnings(self, mode: str, tables: dict[str, dict[str, Any]]) -> None:
        for tname in tables:
            table = TABLES[tname]
            if table.used_in(mode):
                continue
            if table.mode_table:
                self.warnings.append(f"[{tname}] holds settings of mode {table.modes[0]} and is ignored by "
                                     f"mode {mode}")
            elif table.effect:
                self.warnings.append(f"[{tname}] is not part of mode {mode} in the reference; its effect is "
                                     "switched on because the table is present")
