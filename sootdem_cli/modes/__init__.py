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


def run_scene(deck):
    """The scene `sootdem run` builds from this deck (nothing run, nothing written), or None for the modes
    that step no dynamics (neck, tunable generation): `sootdem check` judges the time step on it."""
    from sootdem_cli.modes import afm, deform, deposit, generate, restructure

    if deck.mode == "generate" and deck.get("generate", "method", "dem") == "tunable":
        return None
    runs = {"generate": generate.GenerateRun, "deposit": deposit.DepositRun, "deform": deform.DeformRun,
            "afm": afm.AfmRun, "restructure": restructure.RestructureRun}
    run = runs.get(deck.mode)
    return run(deck, Path(deck.path).parent, quiet=True).build_scene() if run is not None else None


def run_deck(deck, outdir: Path, quiet: bool = False, argv: list[str] | None = None, resume: bool = False) -> dict:
    # The time step is judged once, by the driver, on the scene it builds (scene/checks.py).
    runners = _registry()
    runner = runners.get(deck.mode)
    if runner is None:
        raise DeckError(f"mode '{deck.mode}' is not available in this version of sootdem",
                        file=deck.path, key="mode", fix="use one of: " + ", ".join(MODE_NAMES))
    return runner(deck, Path(outdir), quiet=quiet, argv=argv or [], resume=resume)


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
