"""The modes: each turns a validated deck into a scene, runs it and returns the run's summary.

``run_deck(deck, outdir, quiet=False, argv=None) -> dict`` is the one entry point the CLI and the sweeps
call; ``resume(outdir)`` continues an interrupted run from its checkpoint.
"""

from __future__ import annotations

from pathlib import Path

from sootdem_cli.errors import DeckError


def _registry() -> dict:
    # Imported lazily so that `sootdem --help` and deck checks never pay for compiling the engine.
    from sootdem_cli.modes import afm, deform, deposit, generate, neck, restructure

    return {"generate": generate.run, "neck": neck.run, "deposit": deposit.run, "deform": deform.run,
            "afm": afm.run, "restructure": restructure.run}


MODE_NAMES = ("generate", "neck", "deposit", "deform", "afm", "restructure")


def run_deck(deck, outdir: Path, quiet: bool = False, argv: list[str] | None = None, resume: bool = False) -> dict:
    from sootdem_cli.deck.derived import enforce_dt_check

    enforce_dt_check(deck)  # refuses a dt beyond the stability limit; the CLI prints the milder warnings
    runners = _registry()
    runner = runners.get(deck.mode)
    if runner is None:
        raise DeckError(f"mode '{deck.mode}' is not available in this version of sootdem",
                        file=deck.path, key="mode", fix="use one of: " + ", ".join(MODE_NAMES))
    return runner(deck, Path(outdir), quiet=quiet, argv=argv or [], resume=resume)


def run_in_folder(deck, outdir: Path | None = None, *, quiet: bool = False, argv: list[str] | None = None,
                  warn=None) -> tuple[dict, Path]:
    """What ``sootdem run`` does with a loaded deck, for the CLI and the Python API alike.

    Checks the time step (``warn`` receives the milder warnings as a list of lines), picks the output folder
    (default: a folder named after the deck, next to it), writes the resolved deck to OUTDIR/deck.toml,
    runs, and returns ``(summary, outdir)``.
    """
    from sootdem_cli.deck.derived import enforce_dt_check
    from sootdem_cli.io.atomic import atomic_write_text

    lines = enforce_dt_check(deck)
    if warn is not None and lines:
        warn(lines)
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
