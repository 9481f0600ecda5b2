"""How a deck parameter is declared: its table, name, type, SI unit, default, range and one-line doc.

The deck's schema (deck/schema.py) and every effect's own table (engine/effects/) are written with these
builders, so that the loader, `sootdem params` and docs/parameters.md read one kind of declaration.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

TYPES = ("real", "int", "str", "bool", "path", "list")


class _Required:
    """Sentinel default of a key the user must give whenever its table is in use."""

    _instance = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __repr__(self) -> str:
        return "REQUIRED"

    def __reduce__(self):
        return (_Required, ())


REQUIRED: Any = _Required()


@dataclass(frozen=True)
class Range:
    """Closed or open bounds; None means unbounded on that side."""

    min: float | None = None
    max: float | None = None
    min_inclusive: bool = True
    max_inclusive: bool = True

    def contains(self, value: float) -> bool:
        if self.min is not None:
            if value < self.min or (value == self.min and not self.min_inclusive):
                return False
        if self.max is not None:
            if value > self.max or (value == self.max and not self.max_inclusive):
                return False
        return True

    def text(self) -> str:
        lo = "" if self.min is None else f"{'>=' if self.min_inclusive else '>'} {_num(self.min)}"
        hi = "" if self.max is None else f"{'<=' if self.max_inclusive else '<'} {_num(self.max)}"
        if lo and hi:
            left = "[" if self.min_inclusive else "("
            right = "]" if self.max_inclusive else ")"
            return f"{left}{_num(self.min)}, {_num(self.max)}{right}"
        return lo or hi


def _num(x: float) -> str:
    return f"{x:g}"


GE0 = Range(0.0)
GT0 = Range(0.0, None, False)
# Seeds are stored as HDF5 int64 attributes.
SEED = Range(0, 2 ** 63 - 1)
UNIT_INTERVAL = Range(0.0, 1.0)


@dataclass(frozen=True)
class Param:
    table: str
    name: str
    type: str
    unit: str = ""
    default: Any = None
    range: Range | None = None
    choices: tuple[str, ...] | None = None
    doc: str = ""
    modes: tuple[str, ...] = ("*",)

    @property
    def key(self) -> str:
        return f"{self.table}.{self.name}"

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def used_in(self, mode: str) -> bool:
        return "*" in self.modes or mode in self.modes

    def default_text(self) -> str:
        if self.default is REQUIRED:
            return "required"
        if self.default is None:
            return "optional"
        return format_value(self.default)

    def constraint_text(self) -> str:
        if self.choices:
            return ", ".join(self.choices)
        return self.range.text() if self.range else ""


@dataclass(frozen=True)
class Table:
    name: str
    doc: str
    params: dict[str, Param]
    effect: bool = False            # presence switches a physical effect on; absence means no such effect
    required_in: tuple[str, ...] = ()   # modes that create it (with its defaults) when absent; never an
                                        # effect table, whose absence must keep its effect out of the scene
    modes: tuple[str, ...] = ("*",)     # modes that use it; elsewhere it only draws a warning
    mode_table: bool = False        # the settings table of one mode

    def used_in(self, mode: str) -> bool:
        return "*" in self.modes or mode in self.modes


def format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, str):
        return f'"{value}"'
    return str(value)


# --- builders -------------------------------------------------------------------------------------------

def real_key(table, name, unit, default, doc, rng=None, modes=("*",)):
    return Param(table, name, "real", unit, default, rng, None, doc, modes)


def int_key(table, name, default, doc, rng=None, unit="", modes=("*",)):
    return Param(table, name, "int", unit, default, rng, None, doc, modes)


def str_key(table, name, default, doc, choices=None, modes=("*",)):
    return Param(table, name, "str", "", default, None, tuple(choices) if choices else None, doc, modes)


def bool_key(table, name, default, doc, modes=("*",)):
    return Param(table, name, "bool", "", default, None, None, doc, modes)


def path_key(table, name, default, doc, modes=("*",)):
    return Param(table, name, "path", "", default, None, None, doc, modes)


def make_table(name, doc, params, **kw) -> Table:
    return Table(name, doc, {p.name: p for p in params}, **kw)
