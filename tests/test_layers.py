"""The package's import graph, read from the sources (ast; nothing is imported): no cycles, no upward imports,
no private names across rooms.

Every import counts, at module level or inside a function: a lazy import still ties the two modules together.
A room is a folder of the package (deck, scene, engine with its kernels, ...) or one of its top-level modules.
Layers, lowest first; a module may import its own room and any lower layer, never a higher one or another
room of its own layer (docs/architecture.md draws the same picture):

    0  sootdem_cli (the package: version, numba cache), errors, spec (how a deck parameter is declared)
    1  io (file formats), engine (compiled physics, with engine/effects/: one module per physical effect,
       its table, bits, counters, energies, packing and kernels), exits (errors -> one line and an exit status)
    2  units (SI units of every output; reads the H5MD units table of io)
    3  deck (schema, loading, derived numbers; the effects' tables come from engine/effects/)
    4  scene (deck -> what the engine integrates)
    5  analysis (morphology, metrics, force-curve features, plots)
    6  modes (run a deck: scene -> engine -> writers and analysis)
    7  ensemble (sweeps, collections, accuracy studies: many runs of modes)
    8  api, cli (what users call)
    9  __main__
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "sootdem_cli"
LAYERS = [
    ("", "errors", "spec"),
    ("io", "engine", "exits"),
    ("units",),
    ("deck",),
    ("scene",),
    ("analysis",),
    ("modes",),
    ("ensemble",),
    ("api", "cli"),
    ("__main__",),
]
RANK = {room: rank for rank, rooms in enumerate(LAYERS) for room in rooms}


def modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ["sootdem_cli", *path.relative_to(PACKAGE).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def imports(module: str, path: Path, known) -> list[tuple[str, str | None, int]]:
    """(imported module, imported name or None, line) of every sootdem_cli import in ``path``."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(a.name, None, node.lineno) for a in node.names if a.name.split(".")[0] == "sootdem_cli"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "sootdem_cli":
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.append((sub, None, node.lineno) if sub in known else (target, alias.name, node.lineno))
    return found


def graph():
    known = modules()
    return known, {m: imports(m, p, known) for m, p in known.items()}


def test_every_room_has_a_layer():
    known, _ = graph()
    assert {room(m) for m in known} <= set(RANK), {room(m) for m in known} - set(RANK)


def test_no_upward_imports():
    _, edges = graph()
    upward = []
    for module, found in edges.items():
        for target, _, line in found:
            a, b = room(module), room(target)
            if a != b and RANK[b] >= RANK[a]:
                upward.append(f"{module}:{line} imports {target} (layer {RANK[a]} {a or 'sootdem_cli'} -> "
                              f"{RANK[b]} {b or 'sootdem_cli'})")
    assert not upward, "\n".join(upward)


def test_no_private_names_across_rooms():
    _, edges = graph()
    private = [f"{module}:{line} imports {target}.{name}" for module, found in edges.items()
               for target, name, line in found
               if name and name.startswith("_") and not name.startswith("__") and room(module) != room(target)]
    assert not private, "\n".join(private)


def test_no_import_cycles():
    known, edges = graph()
    targets = {m: sorted({t for t, _, _ in found if t in known and t != m}) for m, found in edges.items()}
    # Tarjan's strongly connected components: a component of more than one module is a cycle.
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in targets[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(targets):
        if v not in index:
            visit(v)
    assert not cycles, "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


def test_the_checker_sees_a_cycle_and_an_upward_import(tmp_path, monkeypatch):
    """The rules above bite: a made-up package with deck importing modes, and a cycle, fails them."""
    pkg = tmp_path / "sootdem_cli"
    (pkg / "deck").mkdir(parents=True)
    (pkg / "modes").mkdir()
    for f in ("__init__.py", "deck/__init__.py", "modes/__init__.py"):
        (pkg / f).write_text("")
    (pkg / "deck" / "a.py").write_text("from sootdem_cli.modes.b import run\nfrom sootdem_cli.modes.b import _x\n")
    (pkg / "modes" / "b.py").write_text("def f():\n    from sootdem_cli.deck import a\n")
    monkeypatch.setattr(__import__(__name__), "PACKAGE", pkg)
    import pytest

    for check in (test_no_upward_imports, test_no_private_names_across_rooms, test_no_import_cycles):
        with pytest.raises(AssertionError):
            check()


def test_modes_use_the_simulation_through_its_methods():
    """The modes read the simulation through its methods and leave the packed parameters to the scene:
    no `.state` (the engine's arrays), no `TS_*` tip-state slot, no `.P` / `.IP` parameter vector anywhere
    in modes/ (docs/architecture.md, "How a mode talks to the engine")."""
    found = []
    for path in sorted((PACKAGE / "modes").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and node.attr in ("state", "P", "IP"):
                found.append(f"{path.name}:{node.lineno} .{node.attr}")
            elif isinstance(node, ast.Attribute) and node.attr.startswith("TS_"):
                found.append(f"{path.name}:{node.lineno} {node.attr}")
    assert not found, "\n".join(found)
