"""Units on every printed and summarised number, and no Python reprs in what a user reads."""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from sootdem_cli.cli import _print_run_summary, main
from sootdem_cli.modes.driver import with_units
from sootdem_cli.units import format_quantity, format_value, summary_units, unit_of

REPO = Path(__file__).resolve().parents[1]


def test_unit_table():
    assert unit_of("rg_centres") == "m" and unit_of("time") == "s" and unit_of("neck_fraction") == ""
    assert unit_of("kinetic", "energies") == "J" and unit_of("energy_balance_error", "energies") == ""
    assert unit_of("applied_force", "counters") == ""  # kernel evaluations, not a force
    assert unit_of("lowest_gap_m") == "m" and unit_of("cantilever_work_J") == "J"
    assert unit_of("time_to_90pct_compaction_s") == "s" and unit_of("mean", "strength_J") == "J"
    assert unit_of("no_such_thing") is None


def test_summary_units_cover_nested_results():
    summary = with_units({"dt": 5e-14, "energies": {"kinetic": 1.0, "energy_balance_error": 0.0},
                          "results": {"necks": {"necks_initial": 5, "max_overlap": 0.0, "first_break_s": None},
                                      "largest_tensile": {"neck": [3, 4], "energy_J": 1e-19},
                                      "afm": {"F_max": 1e-9, "dx": [1e-9, 2e-9]},
                                      "peaks": [{"force": 1e-9, "z": 1e-8}]}})
    units = summary["units"]
    assert units["dt"] == "s" and units["energies.kinetic"] == "J" and units["energies.energy_balance_error"] == ""
    assert units["results.necks.max_overlap"] == "m" and units["results.necks.first_break_s"] == "s"
    assert units["results.largest_tensile.energy_J"] == "J" and units["results.afm.dx"] == "m"
    assert units["results.afm.F_max"] == "N" and units["results.peaks[].force"] == "N"
    assert summary_units({"units": {"x": "m"}}) == {}


def test_no_python_reprs():
    assert format_value(None) == "n/a" and format_value(float("nan")) == "n/a" and format_value(True) == "yes"
    assert format_value([3, 4]) == "[3, 4]" and format_quantity(2.5e-9, "m") == "2.5e-09 m"
    assert format_quantity(None, "s") == "n/a"


def test_printed_summary_has_units_and_neck_indices(capsys):
    summary = with_units({"mode": "deform", "status": "completed", "steps_done": 10, "n_particles": 6,
                          "wall_time_s": 1.0, "particle_steps_per_s": 60.0, "threads": 1,
                          "active_effects": ["neck"], "energy_balance_error": 1e-6,
                          "results": {"largest_tensile": {"neck": [3, 4], "energy_J": 1e-19},
                                      "largest_shear": None, "shear_top2_share": None,
                                      "load_tensile_total_J": 2e-19,
                                      "necks": {"necks_initial": 5, "final": 4, "neck_fraction": 0.8,
                                                "max_neck_gap": 1e-10, "first_break_s": None}}})
    _print_run_summary(summary, Path("out"))
    text = capsys.readouterr().out
    assert "None" not in text and "nan" not in text
    assert "largest_tensile: neck = [3, 4], energy_J = 1e-19 J" in text
    assert "largest_shear: n/a" in text and "load_tensile_total_J: 2e-19 J" in text
    assert "neck_fraction = 0.8" in text and "max_neck_gap = 1e-10 m" in text and "first_break_s = n/a" in text


def test_analyze_prints_units():
    res = CliRunner().invoke(main, ["analyze", str(REPO / "inputs/data/example_aggregate_150.txt"),
                                    "--type", "mackowski"])
    assert res.exit_code == 0, res.output
    lines = {line.split()[0]: line for line in res.output.splitlines()[1:]}
    assert lines["rg_centres"].endswith(" m") and lines["coordination_gap"].endswith(" m")
    assert lines["bbox_extent"].endswith(" m") and lines["neck_fraction"].endswith("(dimensionless)")
    assert lines["neck_fraction"].split()[1] == "0"  # an aggregate file without necks: 0, not NaN
    assert "None" not in res.output and "nan" not in res.output
    assert res.output.startswith("frame 0 (t = 0 s)")
