"""The resolved deck: mode, variant and every table with its defaults filled in, as a dict or TOML text.

It is what a run writes next to its results (OUTDIR/deck.toml) and into the H5MD /parameters group, so that
the run can be repeated from it alone: it has no includes, its paths are absolute, and loading it again gives
the same deck.
"""

from __future__ import annotations

from typing import Any

import tomli_w

from sootdem_cli.deck.schema import TABLES


def resolved_dict(deck) -> dict[str, Any]:
    out: dict[str, Any] = {"mode": deck.mode}
    if deck.variant:
        out["variant"] = deck.variant
    for name, table in TABLES.items():
        if deck.has(name):
            values = deck.tables[name]
            out[name] = {k: values[k] for k in table.params if k in values}
    return out


def resolved_toml(deck) -> str:
    from sootdem_cli import __version__

    head = (f"# Resolved by sootdem {__version__} from {deck.path}: every default filled in, "
            "includes and overrides applied.\n\n")
    return head + tomli_w.dumps(resolved_dict(deck))
