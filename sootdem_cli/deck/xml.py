"""The published SOOT-DEM XML decks (`<simulation type>`, `<let id type>`, `<include>`) -> raw deck tables.

The output is the same nested dict that a TOML deck parses into (``{"mode": ..., "variant": ..., "run":
{...}, ...}``), so that ``load.py`` validates both the same way. The reader follows the reference loader
(lets before includes, paths relative to the declaring file, one definition per id and type) but gives a
clean DeckError where the reference crashes (empty values, garbage numbers, include cycles).
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.parsers import expat

from sootdem_cli.deck import schema
from sootdem_cli.engine import params as p
from sootdem_cli.engine.effects.neck import BOND_NAMES
from sootdem_cli.errors import DeckError

# XML let types -> the schema type a value of that XML type satisfies.
_LET_TYPES = {"real": "real", "integer": "int", "string": "str", "path": "path"}


def _build_id_map() -> dict[str, tuple[str, str]]:
    ids: dict[str, tuple[str, str]] = {}
    for name in ("dt", "t_tot", "n_dumps", "dump_period", "rng_seed", "r_verlet", "neighbor_update_period"):
        ids[name] = ("run", name)
    for name in ("rho", "r_part"):
        ids[name] = ("material", name)
    ids["aggregate_path"] = ("aggregate", "path")
    ids["aggregate_type"] = ("aggregate", "type")
    for name in p.FRICTION_KEYS:
        ids[name] = ("contact", name)
        ids[f"{name}_substrate"] = ("substrate", name)
        ids[f"{name}_tip"] = ("tip", name)
    for wall in ("substrate", "tip"):
        ids[f"A_{wall}"] = (wall, "A")
        ids[f"h0_{wall}"] = (wall, "h0")
    ids["substrate_size"] = ("substrate", "size")
    for name in ("v_afm", "t_reversal", "omega_trans", "n_force_pts"):
        ids[name] = ("tip", name)
    for name in (*BOND_NAMES, "d_crit", "frac_necks", "necks_path", "break_n_necks",
                 "mean_neck_radius", "std_neck_radius", "neck_strength_constant", "e_mean", "e_stdev",
                 "psi_n", "psi_t", "psi_r", "psi_o"):
        ids[name] = ("neck", name)
    ids["A"] = ("vdw", "A")
    ids["h0"] = ("vdw", "h0")
    for name in ("f_coat_max", "f_coat_cutoff", "f_coat_drop_rate", "drag_coefficient"):
        ids[name] = ("coating", name)
    for name in ("vz0", "rot_x", "rot_y", "rot_z"):
        ids[name] = ("deposit", name)
    for name in ("n_part", "box_size", "v0_part"):
        ids[name] = ("generate", name)
    for name in ("applied_force_magnitude", "applied_particle_i", "applied_particle_j"):
        ids[name] = ("deform", name)
    return ids


# Flat reference id -> (table, key). Ids with mode-dependent or special handling are listed separately.
XML_IDS: dict[str, tuple[str, str]] = _build_id_map()
SPECIAL_IDS = ("n_overlap_iter", "e_crit", "filling_angle")

_BREAKING_VARIANTS = ("restructuring_breaking_necks", "restructuring_breaking_necks_sphere_force",
                      "anchored_restructuring_breaking_necks_sphere_force",
                      "restructuring_breaking_necks_fa_force")
_SPHERE_VARIANTS = ("restructuring_breaking_necks_sphere_force",
                    "anchored_restructuring_breaking_necks_sphere_force")


@dataclass
class _Node:
    tag: str
    attrs: dict[str, str]
    line: int
    text: list[str] = field(default_factory=list)
    children: list["_Node"] = field(default_factory=list)


@dataclass
class Let:
    id: str
    type: str          # the XML type: real | integer | string | path
    value: Any
    file: str
    line: int


@dataclass
class XmlDeck:
    """What an XML deck says, mapped onto sootdem's tables."""

    raw: dict[str, Any]
    origins: dict[tuple[str, str], tuple[str, int | None]]   # (table, key) -> (file, line)
    notes: list[str]
    sim_type: str
    files: list[str]


def _parse(path: Path) -> _Node:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DeckError(f"unable to read the file ({exc.strerror or exc})", file=path) from None
    parser = expat.ParserCreate()
    stack: list[_Node] = []
    found: list[_Node] = []

    def start(tag, attrs):
        node = _Node(tag, dict(attrs), parser.CurrentLineNumber)
        if stack:
            stack[-1].children.append(node)
        else:
            found.append(node)
        stack.append(node)

    def end(_tag):
        stack.pop()

    def chars(text):
        if stack:
            stack[-1].text.append(text)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.CharacterDataHandler = chars
    try:
        parser.Parse(data, True)
    except expat.ExpatError as exc:
        raise DeckError(f"malformed XML: {expat.ErrorString(exc.code)}", file=path, line=exc.lineno,
                        fix="check the tags around that line") from None
    if not found:
        raise DeckError("the file has no root element", file=path)
    return found[0]


def _let_value(node: _Node, path: Path) -> Let:
    let_id = node.attrs.get("id")
    if not let_id:
        raise DeckError("every `let` element must have an `id` attribute", file=path, line=node.line)
    let_type = node.attrs.get("type")
    if not let_type:
        raise DeckError(f"`let` `{let_id}` has no `type` attribute", file=path, line=node.line,
                        fix="add type=\"real\", \"integer\", \"string\" or \"path\"")
    if let_type not in _LET_TYPES:
        raise DeckError(f"unrecognized parameter type `{let_type}` of `{let_id}`", file=path, line=node.line,
                        fix="use real, integer, string or path")
    text = "".join(node.text).strip()
    if not text:
        raise DeckError(f"{let_type} parameter `{let_id}` has no value", file=path, line=node.line)
    value: Any
    if let_type == "real":
        try:
            value = float(text)
        except ValueError:
            raise DeckError(f"`{let_id}` = '{text}' is not a real number", file=path, line=node.line) from None
    elif let_type == "integer":
        try:
            value = int(text)
        except ValueError:
            raise DeckError(f"`{let_id}` = '{text}' is not an integer", file=path, line=node.line,
                            fix="the reference silently truncates such values; write a whole number") from None
    elif let_type == "path":
        # os.path.join keeps an absolute value as is, like std::filesystem's operator/.
        value = os.path.abspath(os.path.join(path.parent, text))
    else:
        value = text
    return Let(let_id, let_type, value, str(path), node.line)


def _collect(path: Path, root_tag: str, chain: list[Path], lets: list[Let], files: list[str]) -> _Node:
    node = _parse(path)
    files.append(str(path))
    if node.tag != root_tag:
        what = "parameter file" if root_tag == "simulation" else "include file"
        raise DeckError(f"the root element of the {what} must be `{root_tag}`, not `{node.tag}`",
                        file=path, line=node.line)
    # The reference reads every let of an element before any of its includes, wherever they stand.
    for child in node.children:
        if child.tag == "let":
            lets.append(_let_value(child, path))
    for child in node.children:
        if child.tag != "include":
            continue
        text = "".join(child.text).strip()
        if not text:
            raise DeckError("empty `include` element", file=path, line=child.line)
        target = Path(os.path.abspath(os.path.join(path.parent, text)))
        if target in chain:
            cycle = " -> ".join(p.name for p in [*chain, target])
            raise DeckError(f"include cycle: {cycle}", file=path, line=child.line,
                            fix="remove one of the includes")
        if not target.is_file():
            raise DeckError(f"unable to read the included file {text}", file=path, line=child.line)
        _collect(target, "include_file", [*chain, target], lets, files)
    return node


def _suggest_id(name: str) -> str | None:
    known = [*XML_IDS, *SPECIAL_IDS]
    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    return close[0] if close else None


def _pick(decls: list[Let], gui: bool, notes: list[str]) -> Let:
    """One declaration per id: the reference keeps one map per type, the GUI one map for all."""
    first = decls[0]
    seen: dict[str, Let] = {}
    for decl in decls:
        earlier = decls[0] if gui and decl is not first else seen.get(decl.type)
        if earlier is not None:
            raise DeckError(f"multiple definition of {decl.type} parameter `{decl.id}` "
                            f"(first at {earlier.file}:{earlier.line})", file=decl.file, line=decl.line,
                            fix="keep one definition: XML decks have no override mechanism")
        seen[decl.type] = decl
    if len(decls) == 1:
        return first
    # A driver reads an id with one type and ignores the others, so keep the one the schema expects.
    target = XML_IDS.get(first.id)
    want = schema.param(*target).type if target else None
    chosen = next((d for d in decls if _LET_TYPES[d.type] == want), first)
    ignored = ", ".join(d.type for d in decls if d is not chosen)
    notes.append(f"`{first.id}` is declared as {chosen.type} and {ignored}; the {chosen.type} value is used")
    return chosen


def read_xml(path: str | os.PathLike) -> XmlDeck:
    """Read an XML deck (CLI or GUI) and map it onto sootdem's tables; raises DeckError."""
    path = Path(os.path.abspath(path))
    lets: list[Let] = []
    files: list[str] = []
    root = _collect(path, "simulation", [path], lets, files)
    sim_type = root.attrs.get("type")
    if not sim_type:
        raise DeckError("the `simulation` element must have a `type` attribute", file=path, line=root.line,
                        fix="e.g. <simulation type=\"restructuring\">")
    resolved = schema.canonical_mode(sim_type)
    if resolved is None:
        known = [*schema.MODE_ALIASES, *schema.MODES]
        close = difflib.get_close_matches(sim_type, known, n=1)
        raise DeckError(f"unknown simulation type `{sim_type}`", file=path, line=root.line, key="mode",
                        fix=f"did you mean `{close[0]}`?" if close else "use a soot-dem or GUI type name")
    mode, variant = resolved
    variant = variant or None
    gui = sim_type.startswith("gui_")

    by_id: dict[str, list[Let]] = {}
    for let in lets:
        by_id.setdefault(let.id, []).append(let)
    notes: list[str] = []
    chosen = {let_id: _pick(decls, gui, notes) for let_id, decls in by_id.items()}

    raw: dict[str, Any] = {"mode": mode}
    origins: dict[tuple[str, str], tuple[str, int | None]] = {("", "mode"): (str(path), root.line)}
    if variant:
        raw["variant"] = variant
        origins[("", "variant")] = (str(path), root.line)

    def put(table: str, key: str, value: Any, let: Let | None) -> None:
        raw.setdefault(table, {})[key] = value
        where = (let.file, let.line) if let else (str(path), root.line)
        origins.setdefault((table, ""), where)
        origins[(table, key)] = where

    for let_id, let in chosen.items():
        if let_id == "filling_angle":
            raise DeckError("the filling-angle capillary model (restructuring_breaking_necks_fa_force) is not "
                            "supported by sootdem", file=let.file, line=let.line, key="filling_angle",
                            fix="use coating.model = \"pair\", \"sphere\" or \"hemisphere\"")
        if let_id == "neighbor_update_period":
            # The reference rebuilds its lists every k steps because it has no skin test; sootdem's skin-tested
            # list never misses a pair, so the period would only cost time (restructuring deck: 2.8 against
            # 3.7 M particle-steps/s). A TOML deck that sets run.neighbor_update_period keeps it.
            notes.append(f"neighbor_update_period = {let.value} replaced by the skin-tested neighbour list "
                         f"(exact, and faster); set run.neighbor_update_period = {let.value} to rebuild every "
                         f"{let.value} steps as the reference does")
            continue
        if let_id == "e_crit":
            notes.append("e_crit is read but unused by the reference drivers; dropped")
            continue
        if let_id == "n_overlap_iter":
            if mode == "generate":
                notes.append("n_overlap_iter has no meaning for aggregation; dropped")
                continue
            if not isinstance(let.value, int):
                raise DeckError("`n_overlap_iter` must be an integer", file=let.file, line=let.line)
            put("neck", "remove_gaps", let.value > 0, let)
            if let.value > 0:
                notes.append("n_overlap_iter > 0 mapped to neck.remove_gaps = true (soot-dem since aee536d "
                             "ignores n_overlap_iter; set neck.remove_gaps = false to match it)")
            continue
        target = XML_IDS.get(let_id)
        if target is None:
            close = _suggest_id(let_id)
            raise DeckError(f"unknown parameter `{let_id}`", file=let.file, line=let.line,
                            fix=f"did you mean `{close}`?" if close else "remove it (see `sootdem params`)")
        table, key = target
        if mode == "generate":
            if let_id == "d_crit":
                table = "generate"
                if variant == "gui_aggregation":
                    notes.append("d_crit is required but unused by GUI aggregation; kept as generate.d_crit "
                                 "(the single-cluster gap)")
            elif table == "neck":
                notes.append(f"`{let_id}` dropped: aggregation makes no necks")
                continue
        put(table, key, let.value, let)

    _infer_models(raw, variant, notes, put, path)
    return XmlDeck(raw, origins, notes, sim_type, files)


def _infer_models(raw: dict, variant: str | None, notes: list[str], put, path: Path) -> None:
    """Choices the reference makes by picking a driver, made explicit as deck keys."""
    if "coating" in raw:
        model = "pair"
        if variant in _SPHERE_VARIANTS:
            if "substrate" in raw:
                # Same type string for both executables; only the anchored one reads substrate keys.
                model = "hemisphere"
                if variant != "anchored_restructuring_breaking_necks_sphere_force":
                    raw["variant"] = "anchored_restructuring_breaking_necks_sphere_force"
                    notes.append("substrate keys with type restructuring_breaking_necks_sphere_force: read as "
                                 "the anchored (hemisphere) variant")
            else:
                model = "sphere"
            if "f_coat_max" in raw["coating"] and "substrate" not in raw:
                notes.append("f_coat_max is read but unused by the reference sphere model; kept")
        put("coating", "model", model, None)
    neck = raw.get("neck", {})
    has_ns = any(k in neck for k in ("mean_neck_radius", "std_neck_radius", "neck_strength_constant"))
    if variant in _BREAKING_VARIANTS:
        # These drivers break necks by per-neck strengths and insist on exactly one source of them.
        if has_ns and "necks_path" in neck:
            raise DeckError("both `necks_path` and the neck strength parameters are given, but they are "
                            "mutually exclusive", file=path, key="neck.necks_path",
                            fix="keep necks_path or mean_neck_radius/std_neck_radius/neck_strength_constant")
        if not has_ns and "necks_path" not in neck:
            raise DeckError("either `necks_path` or the neck strength parameters must be given",
                            file=path, key="neck.necks_path",
                            fix="add necks_path, or mean_neck_radius, std_neck_radius and "
                                "neck_strength_constant")
    if any(k in neck for k in ("mean_neck_radius", "std_neck_radius", "neck_strength_constant")):
        put("neck", "strengths", "radius", None)
    elif "e_mean" in neck or "e_stdev" in neck:
        put("neck", "strengths", "energy", None)
    elif "necks_path" in neck and variant in _BREAKING_VARIANTS:
        put("neck", "strengths", "file", None)
    if "neck" in raw:
        # The reference compares k xi^2 (no 1/2) with its thresholds; keep its calibration.
        put("neck", "energy_convention", "reference", None)
