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


def run_deck(deck, outdir: Path, quiet: bool = False, argv: list[str] | None = None, resume: bool = False,
             overwrite: bool = False) -> dict:
    """Run ``deck`` into ``outdir`` under the folder's lock (io.run_folder: a finished run there is refused
    unless ``overwrite``; a run refused before its first write leaves the folder as it was)."""
    from sootdem_cli.deck.derived import enforce_dt_check
    from sootdem_cli.io.run_folder import RunFolder

    enforce_dt_check(deck)  # refuses a dt beyond the stability limit; the CLI prints the milder warnings
    runners = _registry()
    runner = runners.get(deck.mode)
    if runner is None:
        raise DeckError(f"mode '{deck.mode}' is not available in this version of sootdem",
                        file=deck.path, key="mode", fix="use one of: " + ", ".join(MODE_NAMES))
    folder = RunFolder(outdir, overwrite=overwrite, resume=resume,
                       deck_text=None if resume else deck.to_toml()).acquire()
    try:
        summary = runner(deck, Path(outdir), quiet=quiet, argv=argv or [], resume=resume)
    except BaseException:
        folder.release(discard=True)
        raise
    folder.release()
    return summary


def resume(outdir: Path, quiet: bool = False, argv: list[str] | None = None) -> dict:
    """Continue the interrupted run in ``outdir`` from its checkpoint, with its resolved deck."""
    from sootdem_cli.deck.load import load_deck

    outdir = Path(outdir)
    deck_path = outdir / "deck.toml"
    if outdir.exists() and not outdir.is_dir():
        raise DeckError("is a file, not a run's output folder", file=outdir,
                        fix="give the folder a run wrote with `sootdem run DECK -o OUTDIR`")
    if not deck_path.exists():
        raise DeckError("not a sootdem output folder (no deck.toml)", file=outdir,
                        fix="give the folder a run wrote with `sootdem run DECK -o OUTDIR`")
    deck = load_deck(deck_path)
    return run_deck(deck, outdir, quiet=quiet, argv=argv, resume=True)
