"""The `sootdem study` click command (registered on the main group by cli.py)."""

from __future__ import annotations

from pathlib import Path

import click

from sootdem_cli.exits import handle_errors

__all__ = ["study_cmd"]


@click.command("study")
@click.argument("deck_path", metavar="DECK", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--outdir", type=click.Path(file_okay=False, path_type=Path),
              help="Study folder (default: study_<deck name> next to the deck).")
@click.option("--t-tot", "t_tot", type=click.FloatRange(min=0.0, min_open=True), metavar="SECONDS",
              help="Shorten the scene to this simulated time (the study runs it some 60 times).")
@click.option("--tol", type=click.FloatRange(min=0.0, min_open=True), default=0.05, show_default=True,
              help="Largest relative error of every observable (and |energy balance error|) accepted for "
                   "the suggested setting.")
@click.option("--noise", "n_noise", type=click.IntRange(min=2), default=3, show_default=True,
              help="Perturbed starts per setting (the noise floor is their spread at the reference).")
@click.option("--set", "overrides", multiple=True, metavar="TABLE.KEY=VALUE",
              help="Override a deck value before the study (repeatable); VALUE is read as TOML.")
@click.option("--quiet", is_flag=True, help="No progress lines; the table is still printed.")
@handle_errors
def study_cmd(deck_path: Path, outdir: Path | None, t_tot: float | None, tol: float, n_noise: int,
              overrides: tuple[str, ...], quiet: bool) -> None:
    """Measure what each accuracy/cost setting of DECK buys, and suggest the cheapest one within --tol.

    \b
    The deck's scene runs at a tight reference setting (1/4 of the deck's dt, or of the safe
    dt if smaller; predicted dashpots where stable; pair cutoff >= 8 r_part; skin-tested
    neighbour list) and at a ladder of cheaper ones:
      dt        0.05 ... 0.7 of the critical step of the stiffest spring, both dashpots
                (beyond the stability limit a setting is refused, not run)
      skin      0.05 ... 1 r_part (skin-tested list: costs time, never accuracy)
      period    fixed neighbour-list rebuild every 1 ... 500 steps (can miss pairs)
      cutoff    3 ... 7 r_part for the van der Waals and coating pair forces
      soft      van der Waals and coating forces every 2 ... 20 steps (multiple time stepping)
      split     with each soft interval, the surface gap (0, 0.25 r_part) below which the soft
                forces act at every step instead (run.soft_split; the soft ladder: its default)
      combined  the cheapest accurate dt, neighbour list, cutoff and soft interval together
    The scenes are chaotic, so each setting runs from --noise starts displaced by 1e-15 m
    (generate: different rng seeds) and mean observables are compared; a setting is
    "accurate" when every error is within 2x the spread of the reference runs.

    \b
    Observables: restructure Rg, coordination, 3-D and 2-D convexity; afm peak count, F_max,
    dF_final, dx_initial, E_total; deposit and deform the final state and neck energies;
    generate Rg and cluster count; every run its energy-ledger balance.

    \b
    Writes OUTDIR/study.csv, study.json, study.txt (the table), study.png (error against
    wall time, Pareto front marked) and runs/ (each run's summary).

    \b
    Example:
      sootdem study inputs/restructure_example.toml --t-tot 5e-9 --tol 0.01 -o study_restructure
    """
    from sootdem_cli.ensemble.study import run_study

    if outdir is None:
        outdir = deck_path.parent / f"study_{deck_path.stem}"
    result = run_study(deck_path, outdir, t_tot=t_tot, tol=tol, n_noise=n_noise, quiet=quiet,
                       overrides=overrides)
    click.echo(result["table"])
    click.echo(f"\nwrote {outdir}/study.csv, study.json, study.txt, study.png")
