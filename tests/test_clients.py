"""Real clients open what a run writes: ParaView (pvpython) reads the frames, h5py the H5MD trajectory."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest

from sootdem_cli.deck.load import load_deck
from sootdem_cli.io.aggregates import Aggregate, write_aggregate
from sootdem_cli.modes import run_deck

R = 14e-9
HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("clients")
    x = np.array([[2 * R * i, 0.0, 0.0] for i in range(5)] + [[4 * R, 2 * R, 0.0]])
    write_aggregate(tmp / "agg.h5", Aggregate(positions=x, radii=np.full(len(x), R)), type="h5")
    (tmp / "deck.toml").write_text(f"""
mode = "restructure"
[run]
dt = 5e-14
t_tot = 1e-11
n_dumps = 4
r_verlet = 70e-9
[aggregate]
path = "{tmp / 'agg.h5'}"
[contact]
[neck]
[vdw]
[coating]
f_coat_max = 1e-10
f_coat_cutoff = 56e-9
""")
    out = tmp / "out"
    run_deck(load_deck(tmp / "deck.toml"), out, quiet=True)
    return out


def test_h5md_layout_and_units(run_dir):
    with h5py.File(run_dir / "trajectory.h5", "r") as h5:
        assert list(h5["h5md"].attrs["version"]) == [1, 1]
        assert h5["h5md/creator"].attrs["name"] == "sootdem"
        pos = h5["particles/primaries/position"]
        assert pos["value"].shape == (5, 6, 3)  # frame 0 + 4 dumps, 6 primaries
        assert pos["value"].attrs["unit"] == "m"
        assert list(pos["step"][()]) == [0, 50, 100, 150, 200]
        assert pos["time"][()] == pytest.approx([0, 2.5e-12, 5e-12, 7.5e-12, 1e-11])
        assert h5["particles/primaries/velocity/value"].attrs["unit"] == "m s-1"
        assert h5["particles/primaries/radius/value"][0] == pytest.approx([R] * 6)
        necks = h5["connectivity/necks/value"][0]
        assert (necks[necks[:, 0] >= 0]).shape == (5, 2)
        obs = h5["observables"]
        for name in ("kinetic", "energy_total", "energy_balance_error", "radius_of_gyration",
                     "coordination_number", "neck_count", "convexity_3d"):
            assert obs[name]["value"].shape == (5,), name
        assert obs["kinetic"]["value"].attrs["unit"] == "J"
        assert "mode = \"restructure\"" in h5["parameters/deck"][()].decode()


@pytest.mark.skipif(shutil.which("pvpython") is None, reason="ParaView (pvpython) is not installed; .ci/run "
                    "installs Debian's paraview package")
def test_paraview_opens_the_frames(run_dir, tmp_path):
    png = tmp_path / "view.png"
    cmd = ["pvpython", str(HERE / "clients" / "paraview_check.py"), str(run_dir / "frames.pvd"), str(png)]
    if shutil.which("xvfb-run"):
        # A 24-bit screen: ParaView's GLX window needs a true-colour visual (xvfb-run's default is 8 bit).
        cmd = ["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", *cmd]
    for _attempt in range(2):  # a virtual X server that fails to come up is retried once
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if res.returncode == 0:
            break
    assert res.returncode == 0, res.stderr[-2000:]
    info = json.loads(res.stdout.strip().splitlines()[-1])
    assert info["n_times"] == 5
    assert info["times"] == pytest.approx([0, 2.5e-12, 5e-12, 7.5e-12, 1e-11])
    assert info["n_points"] == 6
    assert info["has_radius"] and info["radius_range"] == pytest.approx([R, R])
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[0] == 240 and img.shape[1] == 320
    assert np.ptp(img[..., :3]) > 0.1  # something was drawn
