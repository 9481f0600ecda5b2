"""`sootdem convert`: a published XML deck (with --set overrides) as a TOML deck, paths relative to the
new file, and a comment saying which physics it gets. Above both readers: it reads with deck/xml.py and
applies the overrides as deck/load.py does."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from sootdem_cli import __version__
from sootdem_cli.deck import schema
from sootdem_cli.deck.load import apply_overrides
from sootdem_cli.deck.xml import read_xml


def _relative_paths(raw: dict, base: Path) -> dict:
    out: dict[str, Any] = {}
    for key, value in raw.items():
        if not isinstance(value, dict):
            out[key] = value
            continue
        table = {}
        for name, item in value.items():
            p = schema.TABLES.get(key)
            if p is not None and name in p.params and p.params[name].type == "path" and isinstance(item, str):
                try:
                    item = Path(os.path.relpath(item, base)).as_posix()
                except ValueError:
                    pass  # another drive on Windows: keep it absolute
            table[name] = item
        out[key] = table
    return out


def _ordered(raw: dict) -> dict:
    """Top-level keys first, then tables and keys in schema order, so converted decks read alike."""
    out: dict[str, Any] = {k: raw[k] for k in ("mode", "variant") if k in raw}
    for name, table in schema.TABLES.items():
        if name in raw:
            values = raw[name]
            out[name] = {k: values[k] for k in table.params if k in values}
            out[name].update({k: v for k, v in values.items() if k not in out[name]})
    out.update({k: v for k, v in raw.items() if k not in out})
    return out


def convert(path: str | os.PathLike, out: str | os.PathLike | None = None,
            overrides=()) -> tuple[str, list[str]]:
    """TOML text of an XML deck and the conversion notes. Paths become relative to `out` (or the deck)."""
    import tomli_w

    path = Path(os.path.abspath(path))
    deck = read_xml(path)
    raw = deck.raw
    apply_overrides(raw, deck.origins, overrides)
    base = Path(os.path.abspath(out)).parent if out is not None else path.parent
    body = tomli_w.dumps(_ordered(_relative_paths(raw, base)))
    head = [f"# Converted by sootdem {__version__} from {path.name} (simulation type \"{deck.sim_type}\").",
            "# Paths are relative to this file."]
    head += [f"# note: {n}" for n in deck.notes]
    head += physics_comment(raw)
    return "\n".join(head) + "\n\n" + body, deck.notes


def physics_comment(raw: dict) -> list[str]:
    """Comment lines saying which physics a converted deck gets, and how to ask for the published one."""
    model = raw.get("model") or {}
    chosen = {name: schema.model_behaviour(raw, name) for name in schema.MODEL_SWITCHES}
    published = [name for name, value in chosen.items() if value == "reference"]
    lines = ["#"]
    if len(published) == len(chosen):
        lines.append('# Physics: the published code\'s behaviour (model.physics = "reference"): every difference of '
                     "docs/differences.md is switched back.")
    else:
        lines += ["# Physics: sootdem's corrected model, which differs from the published C++ code where that code "
                  "has defects",
                  "# (docs/differences.md): the torsion spring stays torsion, friction never pushes, one van der "
                  "Waals force",
                  "# per body instead of per facet, exact closest points on facets, springs advanced before "
                  "their force, a start",
                  "# that advances no spring, necks that act at any distance, rolling torque arm r'."]
        if published:
            lines.append("# Published behaviour asked for: " + ", ".join(f"model.{n}" for n in published) + ".")
        lines += ["# To get the published code's behaviour (to compare with its runs or the papers' numbers), add",
                  "#   [model]",
                  '#   physics = "reference"',
                  '# or one switch, e.g. torsion = "reference" (`sootdem params` lists them), or run with',
                  "#   --set model.physics=reference"]
    if "neck" in raw and model.get("physics") != "reference":
        lines.append('# neck.energy_convention = "reference" keeps the published k xi^2 breaking thresholds '
                     "(without the 1/2).")
    return lines


def convert_xml(path: str | os.PathLike, out: str | os.PathLike | None = None, overrides=()) -> str:
    """TOML text (tomli-w) of an XML deck, paths relative to the output location `out` when possible."""
    return convert(path, out, overrides)[0]
