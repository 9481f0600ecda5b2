"""A run owns its folder: one writer at a time, no mixed folders, and a full disk is a clean stop."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import textwrap

import h5py
import pytest
from click.testing import CliRunner

from sootdem_cli.cli import main
from sootdem_cli.errors import DeckError
from sootdem_cli.io.run_folder import LOCK_NAME, RunFolder, folder_state, run_files_consistent

NECK_DECK = """\
mode = "neck"
[aggregate]
path = "{agg}"
[neck]
"""

RESTRUCTURE_DECK = """\
mode = "restructure"
[run]
dt = 5e-14
t_tot = 2e-11
n_dumps = 4
[aggregate]
path = "{agg}"
[contact]
[neck]
"""

AFM_LIKE_FILES = ("force_displacement.csv", "neck_energies.csv")


def invoke(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    return result.exit_code, result.stderr, result.stdout


@pytest.fixture
def decks(tmp_path, aggregates):
    agg = aggregates.write("chain", aggregates.chain(4))
    neck = tmp_path / "neck.toml"
    neck.write_text(NECK_DECK.format(agg=agg))
    restructure = tmp_path / "restructure.toml"
    restructure.write_text(RESTRUCTURE_DECK.format(agg=agg))
    return neck, restructure


def files(folder):
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())


def snapshot(folder):
    return {name: (folder / name).read_bytes() for name in files(folder)}


def test_second_run_on_a_busy_folder_exits_2_naming_the_holder(tmp_path, decks):
    neck, _ = decks
    out = tmp_path / "busy"
    holder = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(f"""
            import sys, time
            from sootdem_cli.io.run_folder import RunFolder
            folder = RunFolder({str(out)!r}).acquire()
            print("locked", flush=True)
            sys.stdin.readline()
            folder.release()
        """)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        code, err, _ = invoke("run", neck, "-o", out)
        assert code == 2, err
        assert err.count("\n") == 1 and f"process {holder.pid}" in err and str(out) in err
        assert "Traceback" not in err and "bug" not in err
        assert files(out) == [LOCK_NAME]  # the second run wrote nothing
        # resume is refused the same way
        code, err, _ = invoke("resume", out)
        assert code == 2
    finally:
        holder.communicate("\n", timeout=30)
    # Once the holder is gone the folder is free again.
    code, err, _ = invoke("run", neck, "-o", out)
    assert code == 0, err


def test_lock_is_exclusive_between_processes_and_reentrant_within_one(tmp_path):
    out = tmp_path / "f"
    first = RunFolder(out).acquire()
    again = RunFolder(out).acquire()  # a sweep worker holds it, then run_deck takes it again
    assert again is first
    again.release()
    probe = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        from sootdem_cli.io.run_folder import RunFolder
        from sootdem_cli.errors import DeckError
        try:
            RunFolder({str(out)!r}).acquire()
        except DeckError as exc:
            print(exc)
    """)], capture_output=True, text=True, timeout=60)
    assert f"process {os.getpid()}" in probe.stdout
    first.release()
    probe = subprocess.run([sys.executable, "-c", f"from sootdem_cli.io.run_folder import RunFolder; "
                            f"RunFolder({str(out)!r}).acquire()"], capture_output=True, text=True, timeout=60)
    assert probe.returncode == 0, probe.stderr


def test_rerun_into_a_finished_folder_needs_overwrite_and_then_holds_only_the_new_run(tmp_path, decks):
    neck, restructure = decks
    out = tmp_path / "run"
    assert invoke("run", neck, "-o", out, "--quiet")[0] == 0
    before = snapshot(out)
    code, err, _ = invoke("run", restructure, "-o", out, "--quiet")
    assert code == 2 and "finished run" in err and "--overwrite" in err and err.count("\n") == 1
    assert snapshot(out) == before  # refused: untouched
    # Stale files of an older, different run (an afm's force curve) must not survive or be listed.
    (out / "force_displacement.csv").write_text("z,f\n")
    (out / "plots").mkdir()
    (out / "plots" / "force_displacement.png").write_bytes(b"png")
    code, err, _ = invoke("run", restructure, "-o", out, "--quiet", "--overwrite")
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "restructure" and summary["status"] == "completed"
    assert not (out / "force_displacement.csv").exists() and not (out / "plots").exists()
    top = sorted(p.name for p in out.iterdir() if p.is_file() and not p.name.startswith("."))
    assert sorted(summary["outputs"]) == sorted(set(top) - {"summary.json"})
    assert run_files_consistent(out)


def test_refused_before_the_first_step_writes_nothing(tmp_path, decks):
    neck, _ = decks
    # A scene that cannot be built (the aggregate file vanished after the deck was checked) refuses the run.
    broken = tmp_path / "broken.toml"
    shutil.copy(tmp_path / "chain.h5", tmp_path / "gone.h5")
    broken.write_text(NECK_DECK.format(agg=tmp_path / "gone.h5"))
    from sootdem_cli.deck.load import load_deck
    from sootdem_cli.modes import run_deck

    deck = load_deck(broken)
    (tmp_path / "gone.h5").write_bytes(b"garbage")
    fresh = tmp_path / "fresh" / "deep"
    with pytest.raises(DeckError):
        run_deck(deck, fresh, quiet=True)
    assert not (tmp_path / "fresh").exists()
    # ... and into a folder holding an earlier, unfinished (failed) run: the old files stay as they were.
    old = tmp_path / "old"
    assert invoke("run", neck, "-o", old, "--quiet")[0] == 0
    summary = json.loads((old / "summary.json").read_text())
    summary["status"] = "failed"
    (old / "summary.json").write_text(json.dumps(summary))
    before = snapshot(old)
    with pytest.raises(DeckError):
        run_deck(deck, old, quiet=True)
    assert snapshot(old) == before


def test_unfinished_run_is_replaced_and_resumable_one_is_protected(tmp_path, decks):
    neck, _ = decks
    out = tmp_path / "run"
    assert invoke("run", neck, "-o", out, "--quiet")[0] == 0
    summary = json.loads((out / "summary.json").read_text())
    summary["status"] = "failed"
    (out / "summary.json").write_text(json.dumps(summary))
    (out / "stale.csv").write_text("old\n")
    assert folder_state(out) == "unfinished"
    assert invoke("run", neck, "-o", out, "--quiet")[0] == 0  # no --overwrite needed
    assert not (out / "stale.csv").exists()
    # An interrupted run with a checkpoint is a result worth keeping: refused with the resume command.
    summary = json.loads((out / "summary.json").read_text())
    summary["status"] = "interrupted"
    (out / "summary.json").write_text(json.dumps(summary))
    (out / "checkpoint.h5").write_bytes(b"x")
    code, err, _ = invoke("run", neck, "-o", out, "--quiet")
    assert code == 2 and "sootdem resume" in err and (out / "checkpoint.h5").exists()


def test_a_folder_of_other_files_is_never_written(tmp_path, decks):
    neck, _ = decks
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code, err, _ = invoke("run", neck, "-o", mine)
    assert code == 2 and "not a sootdem run" in err and files(mine) == ["notes.txt"]
    code, err, _ = invoke("run", neck, "-o", "")
    assert code == 2 and "--outdir" in err and "empty" in err


@pytest.mark.parametrize("case", ["under_a_file", "is_a_file", "read_only"])
def test_unwritable_output_paths_exit_2(tmp_path, decks, case):
    neck, _ = decks
    if case == "under_a_file":
        (tmp_path / "plain").write_text("")
        out = tmp_path / "plain" / "run"
    elif case == "is_a_file":
        out = tmp_path / "plain"
        out.write_text("")
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        out = ro / "run"
        if subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode != 0:
            pytest.skip("needs a mount namespace for a read-only bind mount")
        script = (f"mount --bind {ro} {ro} && mount -o remount,bind,ro {ro} && "
                  f"{sys.executable} -m sootdem_cli run {neck} -o {out}")
        proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        assert "read-only file system" in proc.stderr and proc.stderr.count("\n") == 1
        return
    code, err, _ = invoke("run", neck, "-o", out)
    assert code == 2 and err.count("\n") == 1 and "file" in err and "--outdir" in err


def test_sweep_reruns_a_folder_whose_files_are_mixed(tmp_path, decks):
    neck, _ = decks
    out = tmp_path / "run"
    assert invoke("run", neck, "-o", out, "--quiet")[0] == 0
    assert run_files_consistent(out)
    (out / "force_displacement.csv").write_text("z,f\n")  # a file no run of this deck wrote
    assert not run_files_consistent(out)
    (out / "force_displacement.csv").unlink()
    deck = (out / "deck.toml").read_text()
    (out / "deck.toml").write_text(deck.replace('mode = "neck"', 'mode = "restructure"'))
    assert not run_files_consistent(out)  # the deck beside the summary is not the one that ran
    from sootdem_cli.ensemble.executors import execute_run

    (out / "deck.toml").write_text(deck)
    (out / "force_displacement.csv").write_text("z,f\n")
    result = execute_run(out / "deck.toml", out)
    assert result["status"] == "ok", result
    assert not (out / "force_displacement.csv").exists() and run_files_consistent(out)


# --- a full disk --------------------------------------------------------------------------------------------

def test_full_disk_is_a_clean_stop(tmp_path, decks, monkeypatch):
    """Simulated ENOSPC at the third frame: exit 1, one line with folder and free space, earlier frames intact."""
    _, restructure = decks
    from sootdem_cli.io import h5md

    original = h5md.TrajectoryWriter.append_frame
    calls = []

    def append_frame(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(h5md.TrajectoryWriter, "append_frame", append_frame)
    out = tmp_path / "full"
    code, err, _ = invoke("run", restructure, "-o", out, "--quiet", "--set", "output.checkpoint_every=5e-12")
    assert code == 1, err
    first = err.splitlines()[0]
    assert first.startswith("error: the disk is full: ") and str(out) in first and " free" in first
    assert "Traceback" not in err and "bug" not in err
    with h5py.File(out / "trajectory.h5", "r") as h5:
        assert h5["particles/primaries/position/value"].shape[0] == 2
    with h5py.File(out / "checkpoint.h5", "r") as h5:
        assert h5.attrs["format"] == "sootdem-checkpoint"
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"


def _can_mount_tmpfs() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                           capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not _can_mount_tmpfs(), reason="needs unshare and a private tmpfs mount")
def test_full_disk_on_a_small_tmpfs(tmp_path, decks):
    """A real full disk: a tmpfs too small for the trajectory. No segfault, no HDF5 error cascade."""
    _, restructure = decks
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    probe = tmp_path / "probe.py"
    # After the run, inside the namespace (the tmpfs goes with it), check what a scientist would open.
    probe.write_text(textwrap.dedent(f"""
        from sootdem_cli.io.h5md import TrajectoryReader
        with TrajectoryReader({str(mnt / 'out' / 'trajectory.h5')!r}) as traj:
            print("frames", traj.n_frames, traj.frame(-1)["positions"].shape)
    """))
    # 10 MiB hold about 30 frames above the 8 MiB the guard keeps free; the run asks for 401.
    script = (f"mount -t tmpfs -o size=10m tmpfs {mnt} && "
              f"{sys.executable} -m sootdem_cli run {restructure} -o {mnt / 'out'} --quiet "
              f"--set run.n_dumps=400 --set run.t_tot=2e-10; echo rc=$?; {sys.executable} {probe}")
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True, timeout=300)
    assert "rc=1" in proc.stdout, (proc.stdout, proc.stderr)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "the disk is full" in errors[0] and str(mnt / "out") in errors[0]
    assert "HDF5" not in proc.stderr and "Traceback" not in proc.stderr
    frames = [line for line in proc.stdout.splitlines() if line.startswith("frames")]
    # Where it stops depends on the frame size (nm positions since issue 17: all 401 frames fit, the final
    # files did not); what matters is the clean stop with every written frame readable.
    assert frames and 1 <= int(frames[0].split()[1]) <= 401, proc.stdout
