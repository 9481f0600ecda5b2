"""The `sootdem` command line: thin click commands over the deck, mode and analysis layers.

Exit status: 0 success; 2 bad usage or a bad deck (DeckError); 1 a failed run (RunError) or any other
error. Errors print one "error: ..." line to stderr; SOOTDEM_DEBUG=1 adds the traceback.

Each command is one small function decorated with ``@main.command``, ``@handle_errors`` and, where it reads
a deck, ``@set_option``. Heavy imports (numba, h5py) happen inside the commands that need them, so that
``check``, ``convert`` and ``params`` answer at once.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import click

from sootdem_cli import __version__
from sootdem_cli.errors import DeckError
from sootdem_cli.exits import handle_errors, one_line


set_option = click.option(
    "--set", "overrides", multiple=True, metavar="TABLE.KEY=VALUE",
    help="Override a deck value (repeatable); VALUE is read as TOML, else as a string.")

_DECK_ARG = click.argument("deck_path", metavar="DECK", type=click.Path(dir_okay=False, path_type=Path))


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(__version__, "--version", prog_name="sootdem")
def main() -> None:
    """sootdem: discrete element simulation of soot aggregates.

    \b
    Decks are TOML (or the published soot-dem XML decks). Typical use:
      sootdem params restructure          # the keys of a mode, with units
      sootdem check deck.toml             # validate, show derived numbers
      sootdem run deck.toml -o out/run1   # simulate
    """


# --- helpers shared by commands -------------------------------------------------------------------------

def _warn(lines, prefix: str = "warning") -> None:
    for line in lines:
        click.echo(f"{prefix}: {line}", err=True)


def _fmt(value: Any) -> str:
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "inf" if value == math.inf else f"{value:.6g}"
    return str(value)


def _write_text(path: Path, text: str) -> None:
    from sootdem_cli.io.atomic import atomic_write_text
    atomic_write_text(path, text)


def _print_summary(summary: dict, indent: str = "  ") -> None:
    for key, value in summary.items():
        if isinstance(value, dict):
            click.echo(f"{indent}{key}:")
            _print_summary(value, indent + "  ")
        elif isinstance(value, (list, tuple)) and len(value) > 8:
            click.echo(f"{indent}{key}: [{len(value)} values]")
        else:
            click.echo(f"{indent}{key}: {_fmt(value)}")


def format_tables(deck) -> str:
    """The resolved deck by table: value, unit and where it came from."""
    from sootdem_cli.deck.schema import TABLES

    lines = []
    base = deck.path.parent
    for name, table in TABLES.items():
        if not deck.has(name):
            continue
        tag = " (effect on)" if table.effect else ""
        lines.append(f"[{name}]{tag}")
        for key, p in table.params.items():
            if key not in deck.tables[name]:
                continue
            value = deck.tables[name][key]
            source = deck.source(name, key)
            if source not in ("default", "--set", None):
                try:
                    source = os.path.relpath(source, base)
                except ValueError:
                    pass
            lines.append(f"  {key:<24} = {_fmt(value):<14} {p.unit:<7} {source}")
        lines.append("")
    return "\n".join(lines)


def format_effects(deck) -> list[str]:
    """The physical effects of the deck: the effect tables present, and those of the mode left out."""
    from sootdem_cli.deck.schema import EFFECT_TABLES, TABLES

    on = deck.effects
    off = [name for name in EFFECT_TABLES if name not in on and TABLES[name].used_in(deck.mode)]
    lines = ["effects: " + (", ".join(on) if on else "none (the deck has no effect table)")]
    if off:
        lines.append("absent: " + ", ".join(off) + " (no such effect in the scene; add the table to switch "
                     "it on)")
    return lines


# --- commands -------------------------------------------------------------------------------------------

@main.command("run")
@_DECK_ARG
@click.option("-o", "--outdir", type=click.Path(),
              help="Output folder (default: a folder named after the deck, next to it).")
@set_option
@click.option("--quiet", is_flag=True, help="No progress bar and no summary (for batch scripts).")
@click.option("--overwrite", is_flag=True, help="Replace the finished (or resumable) run in OUTDIR; its files "
              "are removed once the new run has passed its checks.")
@handle_errors
def run_cmd(deck_path: Path, outdir: str | None, overrides: tuple[str, ...], quiet: bool, overwrite: bool) -> None:
    """Run the simulation described by DECK.

    The resolved deck (every default filled in) is written to OUTDIR/deck.toml first. A folder that holds
    a finished run is refused unless --overwrite; one run at a time writes to a folder.

    \b
    Example:
      sootdem run restructure.toml -o out/frac08 --set neck.frac_necks=0.8
    """
    from sootdem_cli.deck.load import load_deck

    deck = load_deck(deck_path, overrides)
    if not quiet:
        _warn(deck.warnings, "note")
    if outdir is not None and not outdir.strip():
        raise DeckError("empty folder name", key="--outdir", fix="give the output folder, e.g. -o out/run1")

    from sootdem_cli.modes import run_in_folder

    summary, outdir = run_in_folder(deck, None if outdir is None else Path(outdir), quiet=quiet,
                                    argv=list(sys.argv), overwrite=overwrite)
    if not quiet:
        _print_run_summary(summary, outdir)
    _RUN_FINISHED[0] = True


def _print_run_summary(summary: dict, outdir: Path) -> None:
    """The few lines a user reads after a run; everything else is in OUTDIR/summary.json."""
    click.echo(f"done: mode {summary.get('mode')}, {summary.get('status')}, results in {outdir}")
    if summary.get("steps_done"):
        speed = summary.get("particle_steps_per_s") or 0.0
        click.echo(f"  {summary['n_particles']} primaries, {summary['steps_done']} steps in "
                   f"{summary['wall_time_s']:.2f} s of stepping ({speed / 1e6:.2f} M particle-steps/s, "
                   f"{summary.get('threads')} thread(s))")
        t = summary.get("timings") or {}
        if t:
            click.echo(f"  also: set-up {t.get('setup_s', 0):.2f} s, compile {t.get('compile_s', 0):.2f} s, "
                       f"{t.get('dumps', 0)} dumps {t.get('dumps_s', 0):.2f} s, analysis {t.get('analysis_s', 0):.2f} s")
        click.echo(f"  effects: {', '.join(summary.get('active_effects') or []) or 'none'}")
        err = summary.get("energy_balance_error")
        if err is not None:
            click.echo(f"  energy balance error: {err:.2e} (of the largest energy scale)")
    if summary.get("message"):
        click.echo(f"  {summary['message']}")
    from sootdem_cli.units import format_quantity

    units = summary.get("units") or {}

    def shown(value) -> bool:
        # Scalars and short lists of scalars (a neck's [i, j]); tables and long lists stay in summary.json.
        if isinstance(value, (list, tuple)):
            return len(value) <= 8 and not any(isinstance(v, (dict, list)) for v in value)
        return not isinstance(value, dict)

    results = summary.get("results") or {}
    for key, value in results.items():
        if isinstance(value, dict):
            flat = ", ".join(f"{k} = {format_quantity(v, units.get(f'results.{key}.{k}'))}"
                             for k, v in value.items() if shown(v))
            if flat:
                click.echo(f"  {key}: {flat}")
        elif shown(value):
            click.echo(f"  {key}: {format_quantity(value, units.get(f'results.{key}'))}")


@main.command("check")
@_DECK_ARG
@set_option
@handle_errors
def check_cmd(deck_path: Path, overrides: tuple[str, ...]) -> None:
    """Validate DECK and show its resolved parameters and derived numbers, without running.

    Prints the physical effects switched on (the effect tables present: a table's presence switches its
    effect on, its absence leaves it out), every value with its unit and the file that set it, the
    particle mass, step counts, and the frequencies, critical time steps and damping numbers of the springs
    present, then any time-step warnings.

    \b
    Example:
      sootdem check afm.toml --set run.dt=1e-13
    """
    from sootdem_cli.deck.derived import format_report, mts_warnings, stability_report
    from sootdem_cli.deck.estimate import wall_time_estimate
    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.modes import run_scene
    from sootdem_cli.scene.checks import check_time_step, time_step_limits

    deck = load_deck(deck_path, overrides)
    variant = f" (variant {deck.variant})" if deck.variant else ""
    click.echo(f"deck: {deck.path}")
    click.echo(f"mode: {deck.mode}{variant}")
    if len(deck.files) > 1:
        click.echo("includes: " + ", ".join(deck.files[1:]))
    for line in format_effects(deck):
        click.echo(line)
    click.echo("")
    click.echo(format_tables(deck))
    stepping = deck.get("run", "dt") is not None
    click.echo("derived:")
    warnings = []
    if stepping:
        click.echo(format_report(stability_report(deck)))
        click.echo(f"  {wall_time_estimate(deck)}")
    else:
        click.echo(f"  no time steps: mode {deck.mode} prepares the aggregate without integrating time")
    # The same verdict `sootdem run` gives: the scene it would build, judged by the same function.
    scene = run_scene(deck) if stepping else None
    if scene is not None and scene.n > 0:
        limits = time_step_limits(scene)
        click.echo("")
        click.echo(f"time step on this aggregate ({scene.n} primaries):")
        for line in limits.describe():
            click.echo(f"  {line}")
        warnings = check_time_step(scene, deck.get("run", "dt_check", "warn"),
                                   file=deck.source("run", "dt") or deck.path, limits=limits)
    if stepping and deck.get("run", "dt_check", "warn") != "off":
        warnings += mts_warnings(deck)
    notes = deck.warnings
    if notes or warnings:
        click.echo("")
    for line in notes:
        click.echo(f"note: {line}")
    for line in warnings:
        click.echo(f"warning: {line}")
    if not warnings:
        click.echo("\nok: the deck is valid")


@main.command("convert")
@click.argument("xml_path", metavar="DECK.xml", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", "out", type=click.Path(dir_okay=False, path_type=Path),
              help="TOML file to write (default: DECK.toml next to the XML deck).")
@set_option
@handle_errors
def convert_cmd(xml_path: Path, out: Path | None, overrides: tuple[str, ...]) -> None:
    """Convert a published soot-dem XML deck (and its includes) to one TOML deck.

    Paths in the TOML are relative to the output file. GUI configs have no total time: add it with
    --set run.t_tot=SECONDS.

    \b
    Example:
      sootdem convert restructuring_input.xml -o restructuring.toml
    """
    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.deck.convert import convert

    if xml_path.suffix.lower() != ".xml":
        raise DeckError("convert reads XML decks", file=xml_path, fix="give a .xml file")
    if not xml_path.is_file():
        raise DeckError("deck not found", file=xml_path)
    if out is None:
        out = xml_path.with_suffix(".toml")
    text, notes = convert(xml_path, out, overrides)
    _write_text(out, text)
    click.echo(f"wrote {out}")
    _warn(notes, "note")
    try:
        load_deck(out)
    except DeckError as exc:
        click.echo(f"warning: the converted deck does not validate yet: {one_line(exc)}", err=True)


@main.command("params")
@click.argument("mode", required=False)
@handle_errors
def params_cmd(mode: str | None) -> None:
    """Print the deck parameters (of MODE, or of every mode) as a Markdown table with units and defaults.

    MODE is one of generate, neck, deposit, deform, afm, restructure, or a reference type name.

    \b
    Example:
      sootdem params restructure
    """
    import difflib

    from sootdem_cli.deck.schema import MODE_ALIASES, MODES, canonical_mode, render_markdown

    if mode is not None and canonical_mode(mode) is None:
        close = difflib.get_close_matches(mode, [*MODES, *MODE_ALIASES], n=1)
        raise DeckError(f"unknown mode '{mode}'", key="mode",
                        fix=f"did you mean '{close[0]}'?" if close else "one of " + ", ".join(MODES))
    click.echo(render_markdown(mode))


# ---------------------------------------------------------------------------------------------------------
# More commands are registered below this line (resume, analyze, plot, study, sweep, collect). Keep each
# one a small function: @main.command("name"), then @handle_errors, and @set_option when it reads a deck.
# ---------------------------------------------------------------------------------------------------------


@main.command("resume")
@click.argument("outdir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--quiet", is_flag=True, help="No progress bar and no summary.")
@handle_errors
def resume_cmd(outdir: Path, quiet: bool) -> None:
    """Continue an interrupted run from OUTDIR/checkpoint.h5.

    The continued trajectory is the one an uninterrupted run writes, bit for bit (same threads).

    \b
    Example:
      sootdem resume out/restructure_example
    """
    from sootdem_cli.modes import resume

    summary = resume(outdir, quiet=quiet, argv=list(sys.argv))
    if not quiet:
        _print_run_summary(summary, outdir)
    _RUN_FINISHED[0] = True


@main.command("analyze")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--frame", "frames", type=int, multiple=True, help="Frame index of a trajectory (repeatable; "
              "negative counts from the end). Default: every frame.")
@click.option("--k0", type=float, default=1.3, show_default=True, help="Fractal prefactor for Df.")
@click.option("--gap", type=float, default=None, help="Coordination gap threshold in m (default r/10).")
@click.option("--type", "agg_type", default=None, help="Aggregate file type (default from the suffix).")
@click.option("--r-part", type=float, default=14e-9, show_default=True,
              help="Unit of vtk/mackowski coordinates in m.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON (one object per frame).")
@handle_errors
def analyze_cmd(path: Path, frames, k0, gap, agg_type, r_part, as_json) -> None:
    """Morphology of an aggregate file, a trajectory or a run's output folder.

    Reports N, Rg (centres, and spheres with the 3/5 r^2 term), Df for k0, coordination number with its
    gap, neck count and fraction, 3-D convexity, 2-D convexity of the xy, xz, yz projections, bounding box.
    Each value is printed with its unit (SI; --json gives the same keys in SI). The neck fraction is the
    neck count over the necks the run's deck inserted (before frac_necks or break_n_necks removed any);
    for an aggregate file, over the necks of its first frame.

    \b
    Examples:
      sootdem analyze inputs/data/example_aggregate_150.txt
      sootdem analyze out/restructure_example --frame 0 --frame -1 --json
    """
    import json

    from sootdem_cli.analysis.metrics import analyze_frames
    from sootdem_cli.modes.driver import jsonable

    from sootdem_cli.units import format_value, unit_of

    source = _frame_source(path, agg_type, r_part)
    n_frames = int(source.n_frames)
    wrong = [k for k in frames if not -n_frames <= k < n_frames]
    if wrong:
        raise DeckError(f"frame {wrong[0]} is out of range: {path} has {n_frames} frame(s)", key="--frame",
                        fix=f"give 0 to {n_frames - 1}, or -1 to {-n_frames} counting from the end")
    rows = analyze_frames(source, k0=k0, gap=gap, frames=list(frames) or None)
    if as_json:
        click.echo(json.dumps(jsonable(rows), indent=2))
        return
    for row in rows:
        click.echo(f"frame {row.get('frame')} (t = {format_value(row.get('time'))} s)")
        for key, value in row.items():
            if key not in ("frame", "time"):
                unit = unit_of(key)
                unit = "(dimensionless)" if unit == "" else unit or ""
                click.echo(f"  {key:<20} {format_value(value):<40} {unit}".rstrip())


def _frame_source(path: Path, agg_type, r_part):
    """A frame source (analysis.base) for a trajectory, an output folder or an aggregate file."""
    if path.is_dir():
        path = path / "trajectory.h5"
        if not path.exists():
            raise DeckError("no trajectory.h5 in this folder", file=path.parent)
    if path.suffix in (".h5", ".hdf5"):
        import h5py

        try:
            with h5py.File(path, "r", locking=False) as h5:
                is_traj = "h5md" in h5
        except OSError:
            raise DeckError("is not a readable HDF5 file (truncated, damaged or not HDF5)", file=path,
                            fix="give a trajectory.h5 or state file a sootdem run wrote") from None
        if is_traj:
            from sootdem_cli.io.h5md import TrajectoryReader

            try:
                return TrajectoryReader(path)
            except (OSError, ValueError) as exc:
                raise DeckError(f"is not a readable trajectory ({one_line(exc)})", file=path,
                                fix="give a trajectory.h5 a sootdem run wrote") from None
    from sootdem_cli.analysis.base import ArrayFrames
    from sootdem_cli.io.aggregates import read_aggregate

    agg = read_aggregate(path, type=agg_type, r_part=r_part)
    return ArrayFrames(agg.positions, agg.radii, agg.necks)


@main.command("plot")
@click.argument("outdir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--only", "which", multiple=True, help="Only these plots (energies, morphology, "
              "force_displacement, neck_energies, snapshot_first, snapshot_last).")
@handle_errors
def plot_cmd(outdir: Path, which) -> None:
    """Write PNG plots of a run, or of a sweep's statistics, into OUTDIR/plots.

    A sweep folder (one with sweep.json) gets the figures of its study (the histograms, curves and series
    `sootdem collect` describes); --only applies to single runs.

    \b
    Examples:
      sootdem plot out/restructure_example
      sootdem plot inputs/studies/deform/sweep
    """
    from sootdem_cli.ensemble.sweep import MANIFEST

    if (outdir / MANIFEST).is_file():
        from sootdem_cli.ensemble.collect import collect

        for path in collect(outdir, plots=True).files:
            if path.suffix == ".png":
                click.echo(f"wrote {path}")
        return
    from sootdem_cli.analysis.plots import make_plots

    made = make_plots(outdir, which=list(which) or None)
    if not made:
        raise DeckError("no plot could be made: the folder holds no readable input for the plots asked for "
                        "(see the warnings above)", file=outdir,
                        fix="pass the output folder of a finished run, or choose plots with --only")
    for path in made:
        click.echo(f"wrote {path}")


@main.command("export")
@click.argument("path", type=click.Path(exists=True, path_type=Path))
@click.option("--format", "fmt", type=click.Choice(["gsd"]), default="gsd", show_default=True,
              help="gsd: HOOMD's format, opened by OVITO, VMD, HOOMD and MDAnalysis.")
@click.option("-o", "--output", "out", type=click.Path(dir_okay=False, path_type=Path),
              help="File to write (default: trajectory.gsd beside the trajectory).")
@handle_errors
def export_cmd(path: Path, fmt: str, out: Path | None) -> None:
    """Write a run's trajectory (OUTDIR or its trajectory.h5) in another tool's format, frame by frame.

    The GSD file holds every frame: positions (nm), velocities (nm/ns = m/s), diameters (nm), the necks
    as bonds, the step and the time (s, in log/time); OVITO shows radii and necks as it opens it.

    \b
    Example:
      sootdem export out/restructure_example      # writes out/restructure_example/trajectory.gsd
    """
    from sootdem_cli.io.gsd_export import export_gsd

    trajectory = path / "trajectory.h5" if path.is_dir() else path
    click.echo(f"wrote {export_gsd(trajectory, out)}")


def _register_commands() -> None:
    from sootdem_cli.ensemble.study_command import study_cmd
    from sootdem_cli.ensemble.commands import collect_cmd, sweep_cmd

    main.add_command(study_cmd)
    main.add_command(sweep_cmd)
    main.add_command(collect_cmd)


_register_commands()


# Set by `run` and `resume` once the run's files are all written and closed.
_RUN_FINISHED = [False]


def entry() -> None:
    """The `sootdem` command. After a finished run the process ends without the interpreter's teardown:
    unloading numba, LLVM, scipy and h5py took 0.4-1.1 s of every run (measured on the 2-core VM), and by
    then every file of the run is closed. Any other outcome (an error, another command), and a process under
    a profiler or tracer (cProfile, coverage: they write their results at exit), exits normally."""
    try:
        main()
    except SystemExit as done:
        if not (_RUN_FINISHED[0] and done.code in (None, 0)):
            raise
    if _RUN_FINISHED[0] and sys.getprofile() is None and sys.gettrace() is None:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
