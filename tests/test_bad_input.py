"""Every kind of bad input exits 2 with one line naming the file, key or argument, what is wrong and the fix;
and the fix texts point at the right thing."""

from __future__ import annotations

import time

import h5py
import pytest
from click.testing import CliRunner

from sootdem_cli.cli import main

DECK = """\
mode = "restructure"
[run]
dt = 5e-14
t_tot = 1e-11
[aggregate]
path = "{agg}"
[contact]
[neck]
"""


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def refused(result, *needles):
    """Exit 2, one 'error: ... (fix: ...)' line on stderr holding every needle, no traceback, no 'bug'."""
    err = result.stderr
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert err.startswith("error: ") and err.count("\n") == 1, err
    assert "Traceback" not in result.output and "bug" not in err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


@pytest.fixture
def agg(aggregates):
    return aggregates.write("chain", aggregates.chain(3))


@pytest.fixture
def deck(tmp_path, agg):
    path = tmp_path / "deck.toml"
    path.write_text(DECK.format(agg=agg))
    return path


# --- decks ------------------------------------------------------------------------------------------------

def test_include_diamond_is_linear_and_deep_chains_are_refused(tmp_path, agg):
    # Each file includes the next twice: 2^20 paths through 21 files, read once each.
    levels = 20
    for k in range(levels):
        (tmp_path / f"inc{k}.toml").write_text(f'include = ["inc{k + 1}.toml", "inc{k + 1}.toml"]\n')
    (tmp_path / f"inc{levels}.toml").write_text("[contact]\nk_n = 2e4\n")
    top = tmp_path / "diamond.toml"
    top.write_text('include = ["inc0.toml"]\n' + DECK.format(agg=agg).replace("[contact]\n", ""))
    from sootdem_cli.deck.load import load_deck

    t0 = time.perf_counter()
    deck = load_deck(top)
    assert time.perf_counter() - t0 < 2 and deck.get("contact", "k_n") == 2e4  # 20 ms measured
    for k in range(60):
        (tmp_path / f"chain{k}.toml").write_text(f'include = ["chain{k + 1}.toml"]\n')
    (tmp_path / "chain60.toml").write_text("")
    top.write_text('include = ["chain0.toml"]\n' + DECK.format(agg=agg))
    refused(invoke("check", top), "include", "deeper than 32", "fix:")


def test_byte_order_mark_is_accepted(tmp_path, agg):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + DECK.format(agg=agg).encode())
    assert invoke("check", path).exit_code == 0


def test_duplicate_key_says_so(tmp_path, agg):
    path = tmp_path / "dup.toml"
    path.write_text(DECK.format(agg=agg).replace("dt = 5e-14\n", "dt = 5e-14\ndt = 1e-14\n"))
    err = refused(invoke("check", path), f"{path}:4", "set twice")
    assert "quotes" not in err


def test_misspelt_key_suggests_the_case_insensitive_match(tmp_path, agg):
    path = tmp_path / "kn.toml"
    path.write_text(DECK.format(agg=agg).replace("[contact]\n", "[contact]\nk_N = 2e4\n"))
    refused(invoke("check", path), "contact.k_N", "did you mean contact.k_n?")


def test_missing_dt_suggests_a_step_of_the_right_size(tmp_path, agg):
    path = tmp_path / "nodt.toml"
    path.write_text(DECK.format(agg=agg).replace("dt = 5e-14\n", ""))
    err = refused(invoke("check", path), "run.dt", "critical step")
    suggested = float(err.split("add dt = ")[1].split()[0])
    assert 1e-15 < suggested < 2e-13  # a tenth of the stiffest spring's 2/omega, not "1.0"


def test_n_dumps_equal_to_the_steps_is_accepted(deck):
    assert invoke("check", deck, "--set", "run.n_dumps=200").exit_code == 0  # 1e-11 / 5e-14 = 200 steps
    refused(invoke("check", deck, "--set", "run.n_dumps=201"), "run.n_dumps", "200 steps")


def test_neck_mode_needs_no_time_step(tmp_path, agg):
    path = tmp_path / "neck.toml"
    path.write_text(f'mode = "neck"\n[aggregate]\npath = "{agg}"\n[neck]\n')
    result = invoke("check", path)
    assert result.exit_code == 0 and "no time steps" in result.stdout, result.output
    result = invoke("run", path, "-o", tmp_path / "out", "--quiet")
    assert result.exit_code == 0, result.output


def test_chained_deck_names_the_deck_to_run_first(tmp_path, agg):
    (tmp_path / "first.toml").write_text(DECK.format(agg=agg))
    second = tmp_path / "second.toml"
    second.write_text(DECK.format(agg="first/state_final.h5"))
    refused(invoke("check", second), "aggregate.path", "first/state_final.h5", f"sootdem run {tmp_path}/first.toml")


def test_seed_beyond_64_bits_is_refused_by_check_and_run(deck, tmp_path):
    refused(invoke("check", deck, "--set", "run.rng_seed=18446744073709551616"), "run.rng_seed", "out of range")
    refused(invoke("run", deck, "-o", tmp_path / "out", "--set", "run.rng_seed=18446744073709551616"),
            "run.rng_seed")
    assert not (tmp_path / "out").exists()


def test_check_prints_the_estimated_wall_time(deck):
    result = invoke("check", deck, "--set", "run.t_tot=1")
    assert result.exit_code == 0
    line = next(x for x in result.stdout.splitlines() if "estimated wall time" in x)
    assert "2e+13 steps x 3 primaries" in line and "M particle-steps/s" in line and "days" in line


# --- output files ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("damage", ["garbage", "truncated", "not_a_checkpoint"])
def test_resume_from_a_damaged_checkpoint_exits_2(tmp_path, deck, damage):
    out = tmp_path / "out"
    assert invoke("run", deck, "-o", out, "--quiet", "--set", "run.t_tot=5e-12").exit_code == 0
    ckpt = out / "checkpoint.h5"
    # Make the finished folder look interrupted, with a checkpoint that cannot be read.
    summary = (out / "summary.json").read_text().replace('"completed"', '"interrupted"')
    (out / "summary.json").write_text(summary)
    if damage == "garbage":
        ckpt.write_bytes(b"\x00garbage" * 100)
    elif damage == "truncated":
        good = (out / "state_final.h5").read_bytes()
        ckpt.write_bytes(good[: len(good) // 2])
    else:
        with h5py.File(ckpt, "w") as h5:
            h5["x"] = [1.0]
    refused(invoke("resume", out), "checkpoint.h5", "checkpoint", "--overwrite")


def test_analyze_and_plot_refuse_what_they_cannot_read(tmp_path, deck):
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x89HDF\r\n" + b"\x00" * 200)
    refused(invoke("analyze", garbage), "garbage.h5", "not a readable HDF5 file")
    out = tmp_path / "out"
    assert invoke("run", deck, "-o", out, "--quiet", "--set", "run.n_dumps=2").exit_code == 0
    refused(invoke("analyze", out, "--frame", "3"), "--frame", "3 frame(s)")
    assert invoke("analyze", out, "--frame", "-3").exit_code == 0
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "trajectory.h5").write_bytes(b"garbage")
    (broken / "summary.json").write_text("{}")
    result = invoke("plot", broken)
    assert result.exit_code == 2 and "error: " in result.stderr and "no plot could be made" in result.stderr


# --- sweeps ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("body, needle", [("n_seeds = 100000000", "100000000 runs"),
                                          ("n_seeds = 1e8", "n_seeds"),
                                          ('mode = "grid"\n[vary]\n"contact.k_n" = { start = 1e3, stop = 1e5, '
                                           'num = 1000 }\n"contact.mu_t" = { start = 0.1, stop = 0.9, num = 1000 }',
                                           "1000000 runs")])
def test_sweep_refuses_absurd_sizes_up_front(tmp_path, deck, body, needle):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'base = "{deck.name}"\n[sweep]\n{body}\n')
    refused(invoke("sweep", sweep, "--dry-run"), needle)
    assert not (tmp_path / "sweep").exists()
