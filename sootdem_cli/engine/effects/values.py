"""What several effects share: a deck value or its table's default, and the frictional spring-dashpot block
(14 constants, engine/params.FRICTION_KEYS) of contacts, substrate and tip."""

from __future__ import annotations

from sootdem_cli.engine import params as p
from sootdem_cli.spec import GE0, UNIT_INTERVAL, Param, Table, real_key

MOTION = {"n": "normal", "t": "tangential (sliding)", "r": "rolling", "o": "torsional"}
_FRICTION_DEFAULTS = dict(zip(p.FRICTION_KEYS, (1e4, 5e-9, 1e4, 1e-9, 1.0, 1.0, 1e4, 2.5e-10, 0.1, 1.0,
                                                1e4, 2.5e-10, 0.1, 1.0)))


def value(tables: dict, schema: Table, key: str):
    """The deck's value of ``schema``'s table, or its default: decks arrive complete, tests and benchmarks
    need not."""
    found = (tables.get(schema.name) or {}).get(key)
    return schema.params[key].default if found is None else found


def friction_params(table: str, what: str) -> list[Param]:
    """The deck keys of a frictional contact, named as the reference's C group (``k_n`` ... ``phi_o``)."""
    out = []
    for name in p.FRICTION_KEYS:
        kind, mode = name.split("_")
        motion = MOTION[mode]
        default = _FRICTION_DEFAULTS[name]
        if kind == "k":
            out.append(real_key(table, name, "N/m", default, f"{what} {motion} stiffness", GE0))
        elif kind == "gamma":
            out.append(real_key(table, name, "kg/s", default, f"{what} {motion} damping coefficient", GE0))
        elif kind == "mu":
            out.append(real_key(table, name, "", default, f"{what} {motion} static friction coefficient", GE0))
        else:
            out.append(real_key(table, name, "", default,
                                f"{what} {motion} dynamic-to-static friction ratio", UNIT_INTERVAL))
    return out


def fill_friction(P, base: int, tables: dict, schema: Table) -> None:
    """The 14 spring, dashpot and Coulomb constants of a frictional contact into P[base:base + 14]."""
    for k, key in enumerate(p.FRICTION_KEYS):
        P[base + k] = float(value(tables, schema, key))
