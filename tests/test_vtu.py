"""VTU frames and .pvd collections."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from sootdem_cli.io.vtu import FrameSeries, read_pvd

N = 6


def _frame(k):
    rng = np.random.default_rng(k)
    x = rng.normal(size=(N, 3)) * 1e-8
    return dict(step=10 * k, time=2.5e-12 * k, positions=x, radius=np.full(N, 14e-9),
                velocity=rng.normal(size=(N, 3)), angular_velocity=rng.normal(size=(N, 3)), ids=np.arange(N) + 100)


def _tip(k):
    pts = np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1], [0, 0, 2]], dtype=float) * 1e-8
    pts[:, 2] -= 1e-9 * k
    return pts, np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3]])


def _pvd(path):
    root = ET.parse(path).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.find("Collection").findall("DataSet")]


def test_frames_and_collection(tmp_path):
    fs = FrameSeries(tmp_path)
    necks = np.array([[0, 1], [1, 2], [2, 5]])
    substrate = (np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * 1e-7,
                 np.array([[0, 1, 2], [0, 2, 3]]))
    for k in range(3):
        fs.write(**_frame(k), point_data={"coordination": np.arange(N) % 3, "neck_count": np.ones(N)},
                 necks=necks[: 3 - k], neck_data={"strength": np.arange(3 - k) * 1.0, "energy_tensile": np.ones(3 - k)},
                 meshes={"substrate": substrate, "tip": _tip(k)})
    entries = _pvd(tmp_path / "frames.pvd")
    assert entries == [(2.5e-12 * k, f"frames/particles_{k:05d}.vtu") for k in range(3)]
    assert read_pvd(tmp_path / "frames.pvd") == entries
    assert _pvd(tmp_path / "tip.pvd") == [(2.5e-12 * k, f"frames/tip_{k:05d}.vtu") for k in range(3)]
    # The substrate does not move: written once, listed at every time.
    assert _pvd(tmp_path / "substrate.pvd") == [(2.5e-12 * k, "frames/substrate_00000.vtu") for k in range(3)]
    assert sorted(p.name for p in (tmp_path / "frames").glob("substrate_*")) == ["substrate_00000.vtu"]

    for k in range(3):
        m = meshio.read(tmp_path / f"frames/particles_{k:05d}.vtu")
        f = _frame(k)
        assert m.points.shape == (N, 3) and np.allclose(m.points, f["positions"])
        assert np.allclose(m.point_data["radius"], 14e-9)
        assert np.allclose(m.point_data["velocity"], f["velocity"])
        assert np.allclose(m.point_data["angular_velocity"], f["angular_velocity"])
        assert m.point_data["id"].tolist() == list(range(100, 100 + N))
        assert "coordination" in m.point_data and "neck_count" in m.point_data
        blocks = {b.type: b.data for b in m.cells}
        assert blocks["vertex"].reshape(-1).tolist() == list(range(N))
        assert blocks["line"].tolist() == necks[: 3 - k].tolist()
        line_block = [b.type for b in m.cells].index("line")
        assert m.cell_data["strength"][line_block].tolist() == list(np.arange(3 - k) * 1.0)
        assert np.isnan(m.cell_data["strength"][1 - line_block]).all()
        assert int(m.field_data["step"][0]) == 10 * k and float(m.field_data["time"][0]) == 2.5e-12 * k
        tip = meshio.read(tmp_path / f"frames/tip_{k:05d}.vtu")
        assert tip.cells[0].type == "triangle" and np.allclose(tip.points, _tip(k)[0])
    assert not list(tmp_path.rglob(".*"))  # no temporary files left


def test_no_necks_frame(tmp_path):
    fs = FrameSeries(tmp_path)
    fs.write(**_frame(0), necks=np.zeros((0, 2), int), neck_data={"strength": np.zeros(0)})
    fs.write(**_frame(1))
    m = meshio.read(tmp_path / "frames/particles_00000.vtu")
    assert [b.type for b in m.cells] == ["vertex"] and np.isnan(m.cell_data["strength"][0]).all()
    m = meshio.read(tmp_path / "frames/particles_00001.vtu")
    assert len(m.points) == N and "radius" in m.point_data


def test_pvd_valid_after_every_frame(tmp_path):
    fs = FrameSeries(tmp_path)
    for k in range(4):
        fs.write(**_frame(k))
        assert len(_pvd(tmp_path / "frames.pvd")) == k + 1
    with pytest.raises(ValueError, match="does not come after"):
        fs.write(**_frame(3))


def test_resume_truncates(tmp_path):
    fs = FrameSeries(tmp_path)
    for k in range(5):
        fs.write(**_frame(k), meshes={"tip": _tip(k)})
    again = FrameSeries(tmp_path, append=True)
    assert again.steps == [0, 10, 20, 30, 40] and again.n_frames == 5
    again.truncate_after(20)
    assert not (tmp_path / "frames/particles_00003.vtu").exists()
    assert not (tmp_path / "frames/tip_00004.vtu").exists()
    assert len(_pvd(tmp_path / "frames.pvd")) == 3 and len(_pvd(tmp_path / "tip.pvd")) == 3
    for k in range(3, 5):
        again.write(**_frame(k), meshes={"tip": _tip(k)})
    assert _pvd(tmp_path / "frames.pvd") == [(2.5e-12 * k, f"frames/particles_{k:05d}.vtu") for k in range(5)]
    assert _pvd(tmp_path / "tip.pvd") == [(2.5e-12 * k, f"frames/tip_{k:05d}.vtu") for k in range(5)]


def test_new_run_clears_old_frames(tmp_path):
    fs = FrameSeries(tmp_path)
    for k in range(3):
        fs.write(**_frame(k), meshes={"tip": _tip(k)})
    (tmp_path / "frames" / "notes.txt").write_text("mine")
    FrameSeries(tmp_path)
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["notes.txt"]
    assert not (tmp_path / "frames.pvd").exists() and not (tmp_path / "tip.pvd").exists()


def test_bad_mesh_name(tmp_path):
    fs = FrameSeries(tmp_path)
    with pytest.raises(ValueError, match="mesh name"):
        fs.write(**_frame(0), meshes={"particles": _tip(0)})
    assert not list((tmp_path / "frames").iterdir())


def test_a_static_mesh_is_written_once_and_survives_resume_and_truncation(tmp_path):
    substrate = (np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0]], float) * 1e-7, np.array([[0, 1, 2]]))
    moved = (substrate[0] + [0.0, 0.0, 1e-9], substrate[1])
    fs = FrameSeries(tmp_path)
    for k in range(4):
        fs.write(**_frame(k), meshes={"substrate": substrate if k < 3 else moved})
    listed = [f for _, f in _pvd(tmp_path / "substrate.pvd")]
    assert listed == ["frames/substrate_00000.vtu"] * 3 + ["frames/substrate_00003.vtu"]
    again = FrameSeries(tmp_path, append=True)
    assert again.steps == [0, 10, 20, 30]
    again.truncate_after(20)
    assert (tmp_path / "frames/substrate_00000.vtu").exists()  # kept frames still list it
    assert not (tmp_path / "frames/substrate_00003.vtu").exists()
    again.truncate_after(10)
    assert [f for _, f in _pvd(tmp_path / "substrate.pvd")] == ["frames/substrate_00000.vtu"] * 2
    for k in range(2, 4):
        again.write(**_frame(k), meshes={"substrate": substrate})
    assert [t for t, _ in _pvd(tmp_path / "substrate.pvd")] == [2.5e-12 * k for k in range(4)]
    for _, f in _pvd(tmp_path / "substrate.pvd"):
        assert np.allclose(meshio.read(tmp_path / f).points, substrate[0])
    again.truncate_after(-1)
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == []


def test_a_frame_written_piece_by_piece_is_the_frame_written_whole(tmp_path, monkeypatch):
    """The writer streams each array's base64 in pieces of _BASE64_PIECE bytes (a multiple of 3, so that the
    pieces' encodings concatenate to the whole's): tiny pieces give the same file, byte for byte, as one
    piece an array, and meshio reads it back."""
    from sootdem_cli.io import vtu

    necks = np.array([[0, 1], [1, 2], [2, 5]])
    files = {}
    for piece in (3 << 20, 3, 12):
        monkeypatch.setattr(vtu, "_BASE64_PIECE", piece)
        fs = FrameSeries(tmp_path / str(piece))
        path = fs.write(**_frame(1), necks=necks, neck_data={"strain_energy": np.array([1e-19, 2e-19, 3e-19])},
                        point_data={"coordination": np.arange(N, dtype=np.float64)}, meshes={"tip": _tip(1)})
        files[piece] = (path.read_bytes(), (tmp_path / str(piece) / "frames" / "tip_00000.vtu").read_bytes())
    assert files[3] == files[3 << 20] and files[12] == files[3 << 20]
    mesh = meshio.read(tmp_path / "3" / "frames" / "particles_00000.vtu")
    assert np.allclose(mesh.points, _frame(1)["positions"])
    assert np.array_equal(mesh.point_data["id"], np.arange(N) + 100)


def test_cells_and_joined_cell_arrays_made_piece_by_piece_are_the_arrays_written_whole(monkeypatch):
    """The primaries' vertex cells, given by their count, and cell arrays joined from parts (_Run: the id -1
    of a neck, the NaN of a neck field on a primary), made a piece at a time, are the bytes of the same cells
    and arrays given whole, across piece boundaries."""
    from sootdem_cli.io import vtu

    rng = np.random.default_rng(2)
    n, k = 1000, 700
    x = rng.normal(size=(n, 3))
    pairs = rng.integers(0, n, size=(k, 2))
    energy = rng.normal(size=k)
    whole = {"id": np.concatenate([np.arange(n), np.full(k, -1)]),
             "strain_energy": np.concatenate([np.full(n, np.nan), energy])}
    joined = {"id": [np.arange(n), vtu._Run(-1, 0, k, np.int64)],
              "strain_energy": [vtu._Run(np.nan, 0, n, np.float64), energy]}
    for piece in (3 << 18, 999, 24):
        monkeypatch.setattr(vtu, "_BASE64_PIECE", piece)
        a = b"".join(vtu.vtu_chunks(x, [(vtu.VERTEX, np.arange(n).reshape(-1, 1)), (vtu.LINE, pairs)],
                                    cell_data=whole))
        b = b"".join(vtu.vtu_chunks(x, [(vtu.VERTEX, n), (vtu.LINE, pairs)], cell_data=joined))
        assert a == b, piece

