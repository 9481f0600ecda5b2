"""The modes: each turns a validated deck into a scene, runs it and returns the run's summary.

``run_deck(deck, outdir, quiet=False, argv=None) -> dict`` is the one entry point the CLI and the sweeps
call; ``resume(outdir)`` continues an interrupted run from its checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from sootdem_cli.errors import DeckError


def _mode_module(mode: str):
    # Imported lazily, one mode only, so that `sootdem --help` and deck checks never pay for compiling the
    # engine and a run pays only for its own mode's imports.
    import importlib

    return importlib.import_module(f"sootdem_cli.modes.{mode}") if mode in MODE_NAMES else None


MODE_NAMES = ("generate", "neck", "deposit", "deform", "afm", "restructure")


def run_scene(deck):
    """The scene `sootdem run` builds from this deck (nothing run, nothing written), or None for the modes
    that step no dynamics (neck, tunable generation): `sootdem check` judges the time step on it."""
    if deck.mode == "generate" and deck.get("generate", "method", "dem") == "tunable":
        return None
    classes = {"generate": "GenerateRun", "deposit": "DepositRun", "deform": "DeformRun", "afm": "AfmRun",
               "restructure": "RestructureRun"}
    if deck.mode not in classes:
        return None
    run = getattr(_mode_module(deck.mode), classes[deck.mode])
    return run(deck, Path(deck.path).parent, quiet=True).build_scene()


def run_deck(deck, outdir: Path, quiet: bool = False, argv: list[str] | None = None, resume: bool = False) -> dict:
    # The time step is judged once, by the driver, on the scene it builds (scene/checks.py).
    module = _mode_module(deck.mode)
    runner = getattr(module, "run", None)
    if runner is None:
        raise DeckError(f"mode '{deck.mode}' is not available in this version of sootdem",
                        file=deck.path, key="mode", fix="use one of: " + ", ".join(MODE_NAMES))
    return runner(deck, Path(outdir), quiet=quiet, argv=argv or [], resume=resume)


def run_in_folder(deck, outdir: Path | None = None, *, quiet: bool = False,
                  argv: list[str] | None = None) -> tuple[dict, Path]:
    """What ``sootdem run`` does with a loaded deck, for the CLI and the Python API alike.

    Picks the output folder (default: a folder named after the deck, next to it), writes the resolved deck
    to OUTDIR/deck.toml, runs (the driver judges the time step on the scene it builds), and returns
    ``(summary, outdir)``.
    """
    from sootdem_cli.io.atomic import atomic_write_text

    outdir = Path(outdir) if outdir is not None else deck.path.parent / deck.path.stem
    outdir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(outdir / "deck.toml", deck.to_toml())
    return run_deck(deck, outdir, quiet=quiet, argv=argv), outdir


def resume(outdir: Path, quiet: bool = False, argv: list[str] | None = None) -> dict:
    """Continue the interrupted run in ``outdir`` from its checkpoint, with its resolved deck."""
    from sootdem_cli.deck.load import load_deck

    outdir = Path(outdir)
    deck_path = outdir / "deck.toml"
    if not deck_path.exists():
        raise DeckError("not a sootdem output folder (no deck.toml)", file=outdir,
                        fix="give the folder a run wrote with `sootdem run DECK -o OUTDIR`")
    deck = load_deck(deck_path)
    return run_deck(deck, outdir, quiet=quiet, argv=argv, resume=True)
