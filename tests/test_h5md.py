"""H5MD 1.1 trajectory writer and reader."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from sootdem_cli.io.h5md import TrajectoryReader, TrajectoryWriter, default_author, observable_unit

N = 5
DECK = 'mode = "deform"\n[run]\ndt = 1e-14\n'
REPO = Path(__file__).resolve().parents[1]


def _frame(k, n=N):
    rng = np.random.default_rng(k)
    necks = np.array([[0, 1], [1, 2], [2, 3], [3, 4]])[: max(1, 4 - k)] if k < 6 else np.zeros((0, 2), int)
    return dict(
        step=100 * k, time=1e-12 * k, positions=rng.normal(size=(n, 3)) * 1e-8,
        velocities=rng.normal(size=(n, 3)), angular_velocities=rng.normal(size=(n, 3)) * 1e8,
        radius=np.full(n, 14e-9), ids=np.arange(n), necks=necks,
        neck_data={"strength": np.arange(len(necks)) * 1e-19, "energy_tensile": np.ones(len(necks)) * 1e-21},
        observables={"kinetic_energy": 1e-20 * k, "radius_of_gyration": 5e-8, "neck_count": float(len(necks)),
                     "center_of_mass": [0.0, 1e-9 * k, 0.0]},
    )


def _writer(path, **kw):
    return TrajectoryWriter(path, N, parameters_toml=DECK, version="0.1.0", seed=42,
                            command_line="sootdem run deck.toml", **kw)


def _write(path, frames, **kw):
    with _writer(path, **kw) as w:
        for k in frames:
            w.append_frame(**_frame(k))


def test_layout(tmp_path):
    p = tmp_path / "traj.h5"
    _write(p, range(3))
    with h5py.File(p, "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert f["h5md/author"].attrs["name"] == default_author() != ""
        units = f["h5md/modules/units"]
        assert list(units.attrs["version"]) == [1, 0] and units.attrs["system"] == "SI"
        assert f["particles/trajectory"] == f["particles/primaries"]  # one group, two names
        assert f["h5md/creator"].attrs["name"] == "sootdem" and f["h5md/creator"].attrs["version"] == "0.1.0"
        box = f["particles/primaries/box"]
        assert box.attrs["dimension"] == 3 and [b.decode() for b in box.attrs["boundary"]] == ["none"] * 3
        units = {"position": "nm", "velocity": "m s-1", "angular_velocity": "rad s-1", "radius": "m"}
        for name, unit in units.items():
            g = f[f"particles/primaries/{name}"]
            assert g["value"].attrs["unit"] == unit
            assert g["step"].dtype == np.int64 and g["time"].dtype == np.float64
            assert list(g["step"][()]) == [0, 100, 200]
            assert np.allclose(g["time"][()], [0, 1e-12, 2e-12])
            assert g["value"].maxshape[0] is None and g["value"].chunks is not None
        assert f["particles/primaries/position/value"].shape == (3, N, 3)
        assert f["particles/primaries/radius/value"].shape == (3, N)
        assert f["particles/primaries/id/value"].dtype == np.int64
        assert f["particles/primaries/position/time"].attrs["unit"] == "s"

        necks = f["connectivity/necks"]
        assert necks["value"].shape == (3, 4, 2) and necks["value"].fillvalue == -1
        assert f[necks.attrs["particles_group"]].name == "/particles/primaries"
        v = necks["value"][()]
        assert (v[2, 2:] == -1).all() and v[2, :2].tolist() == [[0, 1], [1, 2]]
        strength = f["connectivity/neck_data/strength"]
        assert strength["value"].shape == (3, 4) and np.isnan(strength["value"].fillvalue)
        assert strength["value"].attrs["unit"] == "J"
        assert np.isnan(strength["value"][2, 2:]).all()

        obs = f["observables"]
        assert obs["kinetic_energy/value"].shape == (3,) and obs["kinetic_energy/value"].attrs["unit"] == "J"
        assert obs["radius_of_gyration/value"].attrs["unit"] == "m"
        assert "unit" not in obs["neck_count/value"].attrs and "unit" not in obs["neck_count"].attrs  # dimensionless
        assert obs["center_of_mass/value"].shape == (3, 3)
        assert list(obs["kinetic_energy/step"][()]) == [0, 100, 200]

        params = f["parameters"]
        assert params["deck"].asstr()[()] == DECK
        assert params.attrs["rng_seed"] == 42 and params.attrs["command_line"] == "sootdem run deck.toml"
        assert params.attrs["sootdem_version"] == "0.1.0"


def test_reader(tmp_path):
    p = tmp_path / "traj.h5"
    _write(p, range(3))
    with TrajectoryReader(p) as r:
        assert r.n_frames == 3 and r.n_particles == N and len(r) == 3
        assert list(r.steps) == [0, 100, 200] and np.allclose(r.times, [0, 1e-12, 2e-12])
        for k in range(3):
            expected = _frame(k)
            got = r.frame(k)
            assert got["step"] == expected["step"]
            for key in ("velocities", "angular_velocities", "radius", "ids", "necks"):
                assert np.array_equal(got[key], expected[key]), key
            # stored in nm, returned in m: equal to the last bit or two
            np.testing.assert_allclose(got["positions"], expected["positions"], rtol=1e-15, atol=0)
            for name, values in expected["neck_data"].items():
                assert np.array_equal(got["neck_data"][name], values)
        assert r.frame(-1)["step"] == 200
        with pytest.raises(IndexError):
            r.frame(3)
        assert r.observable_names() == ["center_of_mass", "kinetic_energy", "neck_count", "radius_of_gyration"]
        step, time, value = r.observable("kinetic_energy")
        assert list(step) == [0, 100, 200] and np.allclose(value, [0, 1e-20, 2e-20])
        with pytest.raises(KeyError):
            r.observable("nope")
        params = r.parameters()
        assert params["deck"] == DECK and params["rng_seed"] == 42 and params["sootdem_version"] == "0.1.0"
        assert r.unit("particles/primaries/velocity") == "m s-1"


def test_observables_own_sampling(tmp_path):
    p = tmp_path / "traj.h5"
    with _writer(p) as w:
        w.append_frame(**_frame(0))
        for s in range(1, 4):
            w.append_observables(s, s * 1e-14, {"tip_force": -1e-9 * s, "tip_z": 1e-7 - 1e-10 * s})
        w.append_observables(np.arange(4, 10), np.arange(4, 10) * 1e-14,
                             {"tip_force": np.arange(4, 10) * -1e-9, "tip_z": np.zeros(6)})
        w.append_observables(10, 1e-13, {"my_thing": 3.0}, unit={"my_thing": "kg"})
        with pytest.raises(ValueError, match="does not come after"):
            w.append_observables(10, 1e-13, {"my_thing": 4.0})
    with TrajectoryReader(p) as r:
        step, time, value = r.observable("tip_force")
        assert list(step) == list(range(1, 10)) and np.allclose(value, -1e-9 * np.arange(1, 10))
        assert r.unit("observables/tip_force") == "N" and r.unit("observables/tip_z") == "m"
        assert r.unit("observables/my_thing") == "kg"
        assert r.n_frames == 1


def test_neck_capacity_grows(tmp_path):
    p = tmp_path / "traj.h5"
    x = np.zeros((N, 3)) + np.arange(N)[:, None]
    with _writer(p, neck_capacity=1) as w:
        w.append_frame(0, 0.0, x, necks=[[0, 1]], neck_data={"strength": [1.0]})
        w.append_frame(1, 1.0, x, necks=[[0, 1], [1, 2], [3, 4]], neck_data={"strength": [1.0, 2.0, 3.0]})
        w.append_frame(2, 2.0, x, necks=np.zeros((0, 2), int), neck_data={"strength": []})
    with h5py.File(p, "r") as f:
        v = f["connectivity/necks/value"]
        assert v.shape == (3, 3, 2)
        assert v[0].tolist() == [[0, 1], [-1, -1], [-1, -1]]
        assert (v[2] == -1).all()
        s = f["connectivity/neck_data/strength/value"]
        assert s.shape == (3, 3) and np.isnan(s[0, 1:]).all()
    with TrajectoryReader(p) as r:
        assert r.frame(1)["necks"].tolist() == [[0, 1], [1, 2], [3, 4]]
        assert r.frame(2)["necks"].shape == (0, 2)
        assert r.frame(0)["neck_data"]["strength"].tolist() == [1.0]
        assert r.frame(0)["velocities"] is None


def test_input_checks(tmp_path):
    with _writer(tmp_path / "t.h5") as w:
        w.append_frame(**_frame(0))
        with pytest.raises(ValueError, match="does not come after"):
            w.append_frame(**_frame(0))
        with pytest.raises(ValueError, match="shape"):
            w.append_frame(5, 0.0, np.zeros((N + 1, 3)))
        with pytest.raises(ValueError, match="neck data"):
            w.append_frame(7, 0.0, np.zeros((N, 3)), necks=[[0, 1]], neck_data={"strength": [1.0, 2.0]})


_CRASH_SCRIPT = textwrap.dedent("""
    import os, sys, time
    sys.path.insert(0, sys.argv[2])
    sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[3])))
    from test_h5md import _frame, _writer
    w = _writer(sys.argv[1])
    w.append_frame(**_frame(0))
    w.append_frame(**_frame(1))
    if sys.argv[4] == "wait":
        print("ready", flush=True)
        sys.stdin.readline()
    os._exit(0)  # a crash: no close, no atexit, no flush beyond what the writer did
""")


def test_flushed_frames_survive_a_crash(tmp_path):
    p = tmp_path / "crash.h5"
    subprocess.run([sys.executable, "-c", _CRASH_SCRIPT, str(p), str(REPO), __file__, "exit"], check=True,
                   timeout=60)
    with TrajectoryReader(p) as r:
        assert r.n_frames == 2
        np.testing.assert_allclose(r.frame(1)["positions"], _frame(1)["positions"], rtol=1e-15, atol=0)
        assert r.observable("kinetic_energy")[0].tolist() == [0, 100]


def test_readable_while_writer_open(tmp_path):
    p = tmp_path / "open.h5"
    proc = subprocess.Popen([sys.executable, "-c", _CRASH_SCRIPT, str(p), str(REPO), __file__, "wait"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        with TrajectoryReader(p) as r:
            assert r.n_frames == 2
            assert np.array_equal(r.frame(1)["necks"], _frame(1)["necks"])
    finally:
        proc.communicate("\n", timeout=60)


def test_resume_equals_uninterrupted(tmp_path):
    full = tmp_path / "full.h5"
    _write(full, range(6))
    resumed = tmp_path / "resumed.h5"
    _write(resumed, range(5))  # the run got to frame 4, but its last checkpoint was at frame 2 (step 200)
    with _writer(resumed, append=True) as w:
        w.truncate_after(200)
        for k in range(3, 6):
            w.append_frame(**_frame(k))

    def contents(path):
        out = {}
        with h5py.File(path, "r") as f:
            def visit(name, obj):
                if isinstance(obj, h5py.Dataset):
                    out[name] = obj[()]
            f.visititems(visit)
        return out

    a, b = contents(full), contents(resumed)
    assert a.keys() == b.keys()
    for name in a:
        if isinstance(a[name], np.ndarray):
            assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f"), name
        else:
            assert a[name] == b[name], name


def test_append_checks(tmp_path):
    with pytest.raises(FileNotFoundError):
        _writer(tmp_path / "missing.h5", append=True)
    p = tmp_path / "t.h5"
    _write(p, range(1))
    with pytest.raises(ValueError, match="particles"):
        TrajectoryWriter(p, N + 1, parameters_toml="", version="0", seed=0, command_line="", append=True)


def test_observable_unit_rules():
    assert observable_unit("kinetic_energy") == "J"
    assert observable_unit("energy_vdw") == "J"
    assert observable_unit("contact_spring_energy") == "J"
    assert observable_unit("substrate_force") == "N"
    assert observable_unit("coordination_number") == ""
    assert observable_unit("mystery") is None


def test_resume_continues_in_the_files_position_unit(tmp_path):
    # A trajectory begun before positions went to nm holds them in m: appending must not mix units.
    p = tmp_path / "old.h5"
    _write(p, range(2))
    with h5py.File(p, "r+") as f:
        pos = f["particles/primaries/position/value"]
        pos[...] = pos[()] * 1e-9
        pos.attrs["unit"] = "m"
    with _writer(p, append=True) as w:
        assert w.position_unit == "m"
        w.append_frame(**_frame(2))
    with h5py.File(p, "r") as f:
        assert f["particles/primaries/position/value"].attrs["unit"] == "m"
        assert np.array_equal(f["particles/primaries/position/value"][2], _frame(2)["positions"])
    with TrajectoryReader(p) as r:
        for k in range(3):
            np.testing.assert_allclose(r.frame(k)["positions"], _frame(k)["positions"], rtol=1e-15, atol=0)
        assert r.necks_inserted is None  # not recorded: analyze falls back on frame 0


def test_necks_inserted_and_reader_in_nm(tmp_path):
    p = tmp_path / "t.h5"
    with _writer(p) as w:
        w.append_frame(**_frame(0))
        w.set_necks_inserted(7)
    with TrajectoryReader(p) as r:
        assert r.necks_inserted == 7 and r.unit("particles/primaries/position") == "nm"
        np.testing.assert_allclose(r.particle_values("position")[0], _frame(0)["positions"], rtol=1e-15)


def test_held_and_at_once_written_frames_are_the_same(tmp_path, monkeypatch):
    """Held frames are copies (the caller may change its arrays after append_frame); a frame written before
    append_frame returns (too large to hold) is written from the caller's arrays: the same file either way."""
    def contents(path):
        with TrajectoryReader(path) as r:
            return [r.frame(k) for k in range(r.n_frames)]

    reference = tmp_path / "reference.h5"
    _write(reference, range(3))
    for label, max_pending in (("held", 64 << 20), ("at_once", 1)):
        monkeypatch.setattr(TrajectoryWriter, "MAX_PENDING_BYTES", max_pending)
        path = tmp_path / f"{label}.h5"
        with _writer(path, flush_every_s=3600.0) as w:
            for k in range(3):
                frame = _frame(k)
                w.append_frame(**frame)
                for name in ("positions", "velocities", "angular_velocities", "radius"):
                    frame[name][...] = np.nan  # the engine steps on with its arrays
                assert (len(w._pending) == 0) == (label == "at_once")
        for a, b in zip(contents(reference), contents(path), strict=True):
            for key in ("positions", "velocities", "angular_velocities", "radius"):
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{label}: {key}")
