"""A run's trajectory as a GSD file (HOOMD-blue's format), for OVITO, VMD, HOOMD and MDAnalysis users.

GSD is what those tools all open without conversion: OVITO reads the positions, the radii (from
``particles/diameter``), the velocities and the bonds (the necks) of every frame; VMD reads it with its
gsd plugin, MDAnalysis with its GSD reader, HOOMD and freud natively. One frame per trajectory frame:

    configuration/step      the simulation step
    configuration/box       one cube for the whole file, centred on the origin, of edge four times the
                            largest |coordinate| + radius of any frame: GSD has no open boundaries, and a
                            box that holds the aggregate twice over keeps every neck shorter than half the
                            box, so no tool wraps one across it
    particles/position      nm (float32)
    particles/velocity      nm ns-1, which is m s-1
    particles/diameter      nm (2 r)
    particles/types         ["primary"]
    bonds/group, bonds/types  the necks alive in that frame, type "neck"
    log/time                simulated time in s (float64)

GSD itself carries no units: these are the ones docs/outputs.md lists.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sootdem_cli.errors import DeckError
from sootdem_cli.io.atomic import atomic_path

__all__ = ["export_gsd", "GSD_UNITS"]

GSD_UNITS = "position nm; velocity nm ns-1 (= m s-1); diameter nm; time s"
_NM = 1e-9


def _frame(fr: dict, box_edge_nm: float):
    import gsd.hoomd

    frame = gsd.hoomd.Frame()
    frame.configuration.step = int(fr["step"])
    frame.configuration.box = [box_edge_nm, box_edge_nm, box_edge_nm, 0.0, 0.0, 0.0]
    x = np.asarray(fr["positions"], dtype=np.float64)
    n = x.shape[0]
    frame.particles.N = n
    frame.particles.types = ["primary"]
    frame.particles.typeid = np.zeros(n, dtype=np.uint32)
    frame.particles.position = (x / _NM).astype(np.float32)
    if fr.get("velocities") is not None:
        frame.particles.velocity = np.asarray(fr["velocities"], dtype=np.float32)
    radius = fr.get("radius")
    if radius is not None:
        frame.particles.diameter = (2.0 * np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,)) / _NM
                                    ).astype(np.float32)
    necks = fr.get("necks")
    pairs = np.zeros((0, 2), dtype=np.uint32) if necks is None else np.asarray(necks).reshape(-1, 2).astype(np.uint32)
    frame.bonds.N = pairs.shape[0]
    frame.bonds.types = ["neck"]
    frame.bonds.typeid = np.zeros(pairs.shape[0], dtype=np.uint32)
    frame.bonds.group = pairs
    frame.log["time"] = np.array([float(fr["time"])], dtype=np.float64)
    return frame


def export_gsd(trajectory: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write every frame of an H5MD ``trajectory`` (a run's trajectory.h5) to a GSD file; returns its path.

    ``out`` defaults to ``trajectory.gsd`` beside the trajectory. The file is written frame by frame into
    a temporary file and renamed when complete, so a reader never sees half of it.
    """
    import gsd.hoomd

    from sootdem_cli.io.h5md import TrajectoryReader, to_si

    trajectory = Path(trajectory)
    if not trajectory.is_file():
        raise DeckError("no trajectory to export", file=trajectory,
                        fix="give a run's output folder or its trajectory.h5 (runs with output.h5 = false "
                            "write none)")
    out = trajectory.with_suffix(".gsd") if out is None else Path(out)
    with TrajectoryReader(trajectory) as reader:
        if reader.n_frames == 0:
            raise DeckError("the trajectory holds no frame", file=trajectory)
        # One box for the whole file (the largest extent of any frame) keeps the view steady in OVITO.
        positions = reader.file["particles/primaries/position/value"]
        unit = reader.unit("particles/primaries/position")
        extent = max(float(np.max(np.abs(to_si(positions[k], unit)), initial=0.0)) for k in range(reader.n_frames))
        radius = reader.file.get("particles/primaries/radius/value")
        if radius is not None and radius.shape[0]:
            extent += float(np.max(radius[()], initial=0.0))
        edge_nm = max(4.0 * extent / _NM, 1.0)
        with atomic_path(out) as tmp:
            with gsd.hoomd.open(str(tmp), mode="w") as handle:
                for k in range(reader.n_frames):
                    handle.append(_frame(reader.frame(k), edge_nm))
    return out
