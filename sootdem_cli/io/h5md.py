"""H5MD 1.1 trajectory files (https://www.nongnu.org/h5md/h5md.html), written and read with h5py.

Layout::

    /h5md                          attrs version=[1, 1]; author (name), creator (name="sootdem", version)
    /h5md/modules/units            attrs version=[1, 0], system="SI" (the H5MD units module)
    /particles/primaries/box       attrs dimension=3, boundary=["none", "none", "none"]
    /particles/primaries/<element> position (nm), velocity, angular_velocity, force, radius, id:
                                   groups with step [frame], time [frame] and value [frame][N](3)
    /particles/trajectory          a second name (HDF5 hard link) of /particles/primaries
    /connectivity/necks            step, time, value [frame][capacity][2] int64, -1 in unused rows;
                                   attr particles_group (object reference to /particles/primaries)
    /connectivity/neck_data/<name> step, time, value [frame][capacity], NaN in unused rows
    /observables/<name>            step, time, value [frame] or [frame][D]; each observable has its own
                                   sampling (the AFM force curve is sampled far more often than frames)
    /parameters                    dataset deck (resolved deck TOML), attrs sootdem_version, rng_seed,
                                   command_line

Units: every dimensional ``value`` and ``time`` dataset carries a ``unit`` attribute (H5MD units module);
dimensionless data carries none. Everything is SI except the positions, which are in nm: MDAnalysis's
H5MD reader knows no length unit "m" (it reads Angstrom, nm, pm, fm), and with nm it loads the file as
written. :class:`TrajectoryReader` returns SI whatever the file holds, and a resumed run appends in the
unit the file already uses, so a trajectory begun before positions went to nm stays in m. The second name
``/particles/trajectory`` is where MDAnalysis looks when it builds a Universe without a topology.

Every element has its own step/time datasets (H5MD allows them to be shared by hard links; separate ones
keep truncation on resume a per-element operation). By default the file is flushed after every append;
with ``flush_every_s`` > 0 frames are held in memory and written together (one resize and one write per
dataset for all of them) when the oldest is that old, on :meth:`flush` and on close. The file on disk is then
never touched between flushes, so a run that dies leaves it as of its last flush, every frame up to it
readable: the run driver flushes before it reports progress and before a checkpoint.
"""

from __future__ import annotations

import os
from pathlib import Path
from time import monotonic
from typing import Any, Mapping

import numpy as np

__all__ = ["TrajectoryWriter", "TrajectoryReader", "OBSERVABLE_UNITS", "NECK_DATA_UNITS", "observable_unit",
           "POSITION_UNIT", "default_author", "to_si", "link_h5md_name"]

H5MD_VERSION = (1, 1)
UNITS_MODULE_VERSION = (1, 0)
PARTICLES = "particles/primaries"
# MDAnalysis builds its minimal topology from this fixed group name; it is a hard link to PARTICLES.
PARTICLES_ALIAS = "particles/trajectory"
# The unit positions are written in (see the module docstring for why not m).
POSITION_UNIT = "nm"
# Length units a trajectory may hold, in m: ours (m before, nm now) and the ones MDAnalysis writes.
_LENGTH_IN_M = {"m": 1.0, "nm": 1e-9, "pm": 1e-12, "fm": 1e-15, "Angstrom": 1e-10, "angstrom": 1e-10, "A": 1e-10}
NECKS = "connectivity/necks"
NECK_DATA = "connectivity/neck_data"
OBSERVABLES = "observables"

# Units of the observables the modes write; names not listed fall back on observable_unit's suffix rules.
OBSERVABLE_UNITS: dict[str, str] = {
    "kinetic_energy": "J",
    "kinetic_energy_translational": "J",
    "kinetic_energy_rotational": "J",
    "potential_energy": "J",
    "total_energy": "J",
    "dissipated_energy": "J",
    "external_work": "J",
    "radius_of_gyration": "m",
    "center_of_mass": "m",
    "bounding_box": "m",
    "momentum": "kg m s-1",
    "angular_momentum": "kg m2 s-1",
    "coordination_number": "",
    "neck_count": "",
    "broken_neck_count": "",
    "cluster_count": "",
    "fractal_dimension": "",
    "fractal_prefactor": "",
    "convexity": "",
    "tip_force": "N",
    "tip_z": "m",
    "tip_velocity": "m s-1",
    "substrate_force": "N",
    "applied_force": "N",
    "max_overlap": "m",
    # the energy ledger and the morphology the run driver records at every dump (docs/outputs.md)
    # (each effect's stored energy is named *_elastic or *_potential: the suffix rules give it J)
    **{name: "J" for name in (
        "kinetic", "kinetic_translational", "kinetic_rotational", "potential", "dissipated", "dissipated_damping",
        "dissipated_friction", "dissipated_fracture", "work", "work_external", "work_tip", "energy_total")},
    "energy_balance_error": "",
    **{f"convexity_{kind}": "" for kind in ("3d", "2d_xy", "2d_xz", "2d_yz", "2d_mean")},
    "n_clusters": "",
    "tip_force_raw": "N",
    "tip_z_curve": "m",
    "tip_force_curve": "N",
    "tip_force_raw_curve": "N",
}
NECK_DATA_UNITS: dict[str, str] = {
    "strength": "J",
    "strain_energy": "J",
    "energy": "J",
    "energy_tensile": "J",
    "energy_normal": "J",
    "energy_shear": "J",
    "energy_tangential": "J",
    "energy_rolling": "J",
    "energy_torsional": "J",
    "psi_n": "J",
    "psi_t": "J",
    "psi_r": "J",
    "psi_o": "J",
    "length": "m",
    "gap": "m",
}

_SUFFIX_UNITS = (("energy", "J"), ("_elastic", "J"), ("_potential", "J"), ("_work", "J"), ("_force", "N"), ("_torque", "N m"), ("_z", "m"),
                 ("_position", "m"), ("_velocity", "m s-1"), ("_count", ""))


def observable_unit(name: str, table: Mapping[str, str] = OBSERVABLE_UNITS) -> str | None:
    """The SI unit of a named quantity, or None when sootdem does not know it."""
    if name in table:
        return table[name]
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix) or name.startswith(suffix.strip("_") + "_"):
            return unit
    return None


def to_si(values, unit: str | None):
    """``values`` in SI given the unit attribute they were read with (lengths in nm, A, ... become m)."""
    factor = _LENGTH_IN_M.get(unit or "", 1.0)
    return values if factor == 1.0 else np.asarray(values) * factor


def default_author() -> str:
    """Who ran it, for /h5md/author: $SOOTDEM_AUTHOR, else the account's full name, else its login name."""
    name = os.environ.get("SOOTDEM_AUTHOR", "").strip()
    if name:
        return name
    try:
        import pwd

        entry = pwd.getpwuid(os.getuid())
        full = entry.pw_gecos.split(",")[0].strip()
        return full or entry.pw_name
    except (ImportError, KeyError, OSError):
        import getpass

        try:
            return getpass.getuser()
        except Exception:  # no login name in this environment at all
            return "unknown"


def link_h5md_name(path: str | os.PathLike) -> Path | None:
    """A relative symlink ``<stem>.h5md`` beside ``<stem>.h5``.

    MDAnalysis picks its reader by file extension and knows H5MD only as ``.h5md``: with the link,
    ``MDAnalysis.Universe("OUTDIR/trajectory.h5md")`` loads the trajectory without a topology. Returns the
    link, or None where the file system has no symlinks.
    """
    path = Path(path)
    link = path.with_suffix(".h5md")
    if link == path:
        return None
    try:
        if link.is_symlink() or link.exists():
            if link.is_symlink() and os.readlink(link) == path.name:
                return link
            link.unlink()
        link.symlink_to(path.name)
    except OSError:
        return None
    return link


def _unit_attr(dset) -> str | None:
    unit = dset.attrs.get("unit")
    return unit.decode() if isinstance(unit, bytes) else unit


def _check_name(name: str) -> str:
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"invalid element name {name!r}")
    return name


def _rows_chunk(rows: int, row_bytes: int) -> int:
    # Chunks of about 1 MiB: large enough for fast sequential reads, small enough that reading one frame
    # of a big aggregate does not pull in much more than that frame.
    return int(max(1, min(rows, (1 << 20) // max(row_bytes, 1))))


def _append_rows(ds, count: int, rows: np.ndarray) -> None:
    """Grow ``ds`` along axis 0 from ``count`` rows and write ``rows`` there, through h5py's low-level calls:
    resizing and writing by slice took 275 us per element and flush, this 89 us (measured on the project's
    2-core machine), and a flush appends to some 40 elements of three datasets each."""
    import h5py

    rows = np.ascontiguousarray(rows, dtype=ds.dtype)
    tail = ds.shape[1:]
    ds.id.set_extent((count + rows.shape[0], *tail))
    space = ds.id.get_space()
    space.select_hyperslab((count,) + (0,) * len(tail), rows.shape)
    ds.id.write(h5py.h5s.create_simple(rows.shape), space, rows)


class TrajectoryWriter:
    """Append frames and observables to an H5MD 1.1 file.

    ``append=True`` reopens an existing trajectory for a resumed run; call :meth:`truncate_after` with the
    checkpoint's step so that frames written after the checkpoint (and lost from the state) go away, and the
    resumed file equals an uninterrupted one.
    """

    PARTICLE_UNITS = {"position": POSITION_UNIT, "velocity": "m s-1", "angular_velocity": "rad s-1", "force": "N",
                      "radius": "m", "id": None}
    OBSERVABLE_UNITS = OBSERVABLE_UNITS
    NECK_DATA_UNITS = NECK_DATA_UNITS

    def __init__(self, path: str | os.PathLike, n_particles: int, *, parameters_toml: str, version: str,
                 seed: int, command_line: str, author: str | None = None, neck_capacity: int | None = None,
                 append: bool = False, flush_every_s: float = 0.0):
        import h5py

        self.path = Path(path)
        self.n = int(n_particles)
        self._units: dict[str, str] = {}
        self.flush_every_s = float(flush_every_s)
        self._pending: list[dict] = []
        # Observables held like the frames: name -> [(steps, times, values, unit)], in arrival order.
        self._pending_obs: dict[str, list[tuple]] = {}
        self._pending_bytes = 0
        self._pending_since = 0.0
        self._last_step = None
        self._handles: dict[str, list] = {}
        # Element groups by path: looking a group up by name in the file cost more than appending to it.
        self._groups: dict = {}
        self.position_unit = POSITION_UNIT
        if append:
            if not self.path.exists():
                raise FileNotFoundError(f"cannot resume: trajectory {self.path} does not exist")
            self.file = h5py.File(self.path, "r+")
            if "h5md" not in self.file or PARTICLES not in self.file:
                self.file.close()
                raise ValueError(f"{self.path} is not a sootdem H5MD trajectory")
            pos = self.file.get(PARTICLES + "/position/value")
            if pos is not None and pos.shape[1] != self.n:
                held = pos.shape[1]
                self.file.close()
                raise ValueError(f"{self.path} holds {held} particles, the run has {self.n}")
            if pos is not None:
                # Continue in the file's own unit: a trajectory begun in m must not go on in nm.
                unit = _unit_attr(pos)
                if unit not in _LENGTH_IN_M:
                    self.file.close()
                    raise ValueError(f"{self.path}: unknown position unit {unit!r}")
                self.position_unit = unit
            necks = self.file.get(NECKS + "/value")
            self.neck_capacity = None if necks is None else int(necks.shape[1])
            if self.neck_capacity is None and neck_capacity is not None:
                self.neck_capacity = int(neck_capacity)
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.file = h5py.File(self.path, "w")
        self.neck_capacity = None if neck_capacity is None else int(neck_capacity)
        f = self.file
        h5md = f.create_group("h5md")
        h5md.attrs["version"] = np.array(H5MD_VERSION, dtype=np.int32)
        h5md.create_group("author").attrs["name"] = author or default_author()
        creator = h5md.create_group("creator")
        creator.attrs["name"] = "sootdem"
        creator.attrs["version"] = version
        units = h5md.create_group("modules/units")
        units.attrs["version"] = np.array(UNITS_MODULE_VERSION, dtype=np.int32)
        # Variable-length strings, as MDAnalysis writes and reads them (it looks units up as str).
        units.attrs["system"] = "SI"
        particles = f.create_group(PARTICLES)
        f[PARTICLES_ALIAS] = particles
        box = particles.create_group("box")
        box.attrs["dimension"] = np.int32(3)
        # The aggregate lives in open space: no box edges, and H5MD says so with "none" on every axis.
        box.attrs["boundary"] = np.array([b"none"] * 3, dtype="S4")
        f.create_group("connectivity")
        f.create_group(OBSERVABLES)
        params = f.create_group("parameters")
        params.create_dataset("deck", data=parameters_toml, dtype=h5py.string_dtype("utf-8"))
        params.attrs["sootdem_version"] = version
        params.attrs["rng_seed"] = np.int64(seed)
        params.attrs["command_line"] = command_line
        if self.neck_capacity is not None:
            self._neck_group(self.neck_capacity)
        f.flush()

    # ---------------------------------------------------------------------------------------------------
    # element helpers

    def _element(self, path: str, tail: tuple[int, ...], dtype, unit: str | None, fill=None,
                 growable_axis1: bool = False, scalar_chunk: int = 1):
        """Get or create a time-dependent element (group with step, time, value)."""
        existing = self._groups.get(path)
        if existing is None:
            existing = self._groups[path] = self.file.get(path)
        if existing is not None:
            return existing
        group = self._groups[path] = self.file.require_group(path)
        group.create_dataset("step", shape=(0,), maxshape=(None,), dtype=np.int64, chunks=(1024,))
        time = group.create_dataset("time", shape=(0,), maxshape=(None,), dtype=np.float64, chunks=(1024,))
        time.attrs["unit"] = "s"
        maxshape = (None,) + tuple(None if (growable_axis1 and k == 0) else t for k, t in enumerate(tail))
        item = np.dtype(dtype).itemsize
        if tail:
            rows = tail[0]
            row_bytes = item * int(np.prod(tail[1:], dtype=np.int64)) if len(tail) > 1 else item
            chunk_rows = _rows_chunk(max(rows, 64 if growable_axis1 else 1), row_bytes)
            chunks = (1, chunk_rows) + tuple(tail[1:])
        else:
            chunks = (scalar_chunk,)
        value = group.create_dataset("value", shape=(0,) + tuple(tail), maxshape=maxshape, dtype=dtype,
                                     chunks=chunks, fillvalue=fill)
        if unit:  # dimensionless data carries no unit attribute (H5MD units module)
            value.attrs["unit"] = unit
            # H5MD puts the unit on the value dataset; the copy on the group serves tools that look there.
            group.attrs["unit"] = unit
        return group

    def _values(self, path: str):
        """The value dataset of the element at ``path`` (its held handle once it has been appended to)."""
        held = self._handles.get(path)
        return held[2] if held is not None else (self._groups.get(path) or self.file[path])["value"]

    def _append_many(self, path: str, steps_new: np.ndarray, times_new: np.ndarray, values: np.ndarray) -> None:
        m = steps_new.shape[0]
        if m == 0:
            return
        # Dataset handles and the last written step, kept per element: h5py's name lookups cost more than the
        # writes for the small datasets of a frame (observables).
        held = self._handles.get(path)
        if held is None:
            group = self._groups.get(path) or self.file[path]
            steps_ds, times_ds, values_ds = group["step"], group["time"], group["value"]
            count = steps_ds.shape[0]
            held = [steps_ds, times_ds, values_ds, count, int(steps_ds[count - 1]) if count else None]
            self._handles[path] = held
        steps_ds, times_ds, values_ds, count, last = held
        if np.any(np.diff(steps_new) <= 0) or (last is not None and last >= int(steps_new[0])):
            raise ValueError(f"/{path}: step {int(steps_new[0])} does not come after the last written step "
                             f"{last if last is not None else '-'} (resuming? call truncate_after first)")
        for ds, new in ((steps_ds, steps_new), (times_ds, times_new), (values_ds, values)):
            _append_rows(ds, count, new)
        held[3] = count + m
        held[4] = int(steps_new[-1])

    def _neck_group(self, capacity: int):
        created = NECKS not in self.file
        group = self._element(NECKS, (capacity, 2), np.int64, None, fill=np.int64(-1), growable_axis1=True)
        if created:
            # H5MD asks for an object reference; the path copy is for readers that cannot follow one.
            group.attrs["particles_group"] = self.file[PARTICLES].ref
            group.attrs["particles_group_path"] = "/" + PARTICLES
        return group

    def _grow_necks(self, needed: int) -> None:
        """Resize axis 1 of the neck element and of every neck-data element to at least ``needed`` rows."""
        capacity = self.neck_capacity or 0
        if needed <= capacity and NECKS in self.file:
            return
        new_capacity = max(needed, capacity)
        if NECKS not in self.file:
            self._neck_group(new_capacity)
        else:
            self.file[NECKS + "/value"].resize(new_capacity, axis=1)
            if NECK_DATA in self.file:
                for name in self.file[NECK_DATA]:
                    self.file[f"{NECK_DATA}/{name}/value"].resize(new_capacity, axis=1)
        self.neck_capacity = new_capacity

    # ---------------------------------------------------------------------------------------------------
    # public API

    # Frames held at most this many bytes before they are written, whatever flush_every_s says.
    MAX_PENDING_BYTES = 64 << 20

    def append_frame(self, step: int, time: float, positions, velocities=None, angular_velocities=None,
                     radius=None, ids=None, necks=None, neck_data: Mapping[str, Any] | None = None,
                     observables: Mapping[str, Any] | None = None, *, forces=None,
                     unit: Mapping[str, str] | None = None) -> None:
        """Append one frame. Arrays are SI (m, m s-1, rad s-1, N; positions are stored in
        :attr:`position_unit`); ``necks`` (K,2) with ``neck_data`` rows
        aligned to them; ``observables`` are scalars or small 1-D arrays sampled at this frame."""
        n = self.n
        per_particle = (("position", positions, (n, 3), np.float64),
                        ("velocity", velocities, (n, 3), np.float64),
                        ("angular_velocity", angular_velocities, (n, 3), np.float64),
                        ("force", forces, (n, 3), np.float64),
                        ("radius", radius, (n,), np.float64),
                        ("id", ids, (n,), np.int64))
        last = self._pending[-1]["step"] if self._pending else self._last_step
        if last is not None and int(step) <= last:
            raise ValueError(f"step {int(step)} does not come after the last appended step {last} "
                             f"(resuming? call truncate_after first)")
        frame: dict[str, Any] = {"step": int(step), "time": float(time), "particles": {}, "necks": None,
                                 "neck_data": {}, "unit": unit}
        # A frame that is written before this call returns (no holding, or too large to hold: 10^6 primaries)
        # is written from the caller's arrays; a held one from copies, which the caller may not change.
        frame_bytes = sum(int(np.prod(shape)) * np.dtype(dtype).itemsize
                          for _, data, shape, dtype in per_particle if data is not None)
        written_now = self.flush_every_s <= 0.0 or self._pending_bytes + frame_bytes > self.MAX_PENDING_BYTES
        take = np.asarray if written_now else np.array
        for name, data, shape, dtype in per_particle:
            if data is None:
                continue
            arr = take(data, dtype=dtype)
            if arr.shape != shape:
                raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
            if name == "position":
                arr = arr / _LENGTH_IN_M[self.position_unit]
            frame["particles"][name] = arr
        if necks is not None:
            pairs = np.array(necks, dtype=np.int64).reshape(-1, 2)
            frame["necks"] = pairs
            for name, values in (neck_data or {}).items():
                vals = np.array(values, dtype=np.float64).reshape(-1)
                if vals.size != pairs.shape[0]:
                    raise ValueError(f"neck data '{name}' has {vals.size} values for {pairs.shape[0]} necks")
                frame["neck_data"][_check_name(name)] = vals
        elif neck_data:
            raise ValueError("neck_data given without necks")
        self._hold_observables(np.array([frame["step"]]), np.array([frame["time"]]),
                               {name: np.asarray(v, np.float64)[None] for name, v in (observables or {}).items()},
                               unit)
        self._pending.append(frame)
        self._last_step = frame["step"]
        self._pending_bytes += sum(a.nbytes for a in frame["particles"].values())
        self._flush_if_due()

    def _flush_if_due(self) -> None:
        if (self.flush_every_s <= 0.0 or self._pending_bytes > self.MAX_PENDING_BYTES
                or monotonic() - self._pending_since >= self.flush_every_s):
            self.flush()

    def _hold_observables(self, steps: np.ndarray, times: np.ndarray, values: Mapping[str, np.ndarray],
                          unit: Mapping[str, str] | None) -> None:
        """Keep M samples of each observable (``values``: name -> (M,) or (M, D) float arrays) until the next
        flush; every name is checked before any is kept."""
        for name, arr in values.items():
            if arr.ndim > 2:
                raise ValueError(f"observable '{name}' must be a scalar or a 1-D array per sample")
            held = self._pending_obs.get(_check_name(name))
            if held and int(held[-1][0][-1]) >= int(steps[0]):
                raise ValueError(f"observable '{name}': step {int(steps[0])} does not come after the last "
                                 f"appended step {int(held[-1][0][-1])} (resuming? call truncate_after first)")
        if not self._pending and not self._pending_obs:
            self._pending_since = monotonic()
        for name, arr in values.items():
            self._pending_obs.setdefault(name, []).append((steps, times, arr, unit))
            self._pending_bytes += arr.nbytes

    def _write_pending(self) -> None:
        """Write the held frames: per dataset one resize and one write for all of them."""
        frames, self._pending, self._pending_bytes = self._pending, [], 0
        if not frames and not self._pending_obs:
            return
        steps = np.array([f["step"] for f in frames], dtype=np.int64)
        times = np.array([f["time"] for f in frames], dtype=np.float64)
        for name in (frames[0]["particles"] if frames else ()):
            have = [k for k, f in enumerate(frames) if name in f["particles"]]
            arrays = [frames[k]["particles"][name] for k in have]
            # One frame (a large scene fills MAX_PENDING_BYTES with each) is written from itself, not a copy.
            values = arrays[0][None] if len(arrays) == 1 else np.stack(arrays)
            unit = self.position_unit if name == "position" else self.PARTICLE_UNITS[name]
            self._element(f"{PARTICLES}/{name}", values.shape[1:], values.dtype, unit)
            self._append_many(f"{PARTICLES}/{name}", steps[have], times[have], values)
        necked = [k for k, f in enumerate(frames) if f["necks"] is not None]
        if necked:
            self._grow_necks(max(max(frames[k]["necks"].shape[0] for k in necked), self.neck_capacity or 0))
            cap = self.neck_capacity
            rows = np.full((len(necked), cap, 2), -1, dtype=np.int64)
            for r, k in enumerate(necked):
                rows[r, :frames[k]["necks"].shape[0]] = frames[k]["necks"]
            self._append_many(NECKS, steps[necked], times[necked], rows)
            names = dict.fromkeys(name for k in necked for name in frames[k]["neck_data"])
            for name in names:
                have = [k for k in necked if name in frames[k]["neck_data"]]
                unit = frames[have[0]]["unit"] or {}
                uname = unit.get(name, observable_unit(name, self.NECK_DATA_UNITS))
                path = f"{NECK_DATA}/{name}"
                self._element(path, (cap,), np.float64, uname, fill=np.nan, growable_axis1=True)
                value = self._values(path)
                if value.shape[1] < cap:
                    value.resize(cap, axis=1)
                data = np.full((len(have), value.shape[1]), np.nan)
                for r, k in enumerate(have):
                    vals = frames[k]["neck_data"][name]
                    data[r, :vals.size] = vals
                self._append_many(path, steps[have], times[have], data)
        held, self._pending_obs = self._pending_obs, {}
        for name, parts in held.items():
            self._write_observable(name, np.concatenate([p[0] for p in parts]),
                                   np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts]),
                                   parts[0][3])

    def append_observables(self, step, time, values: Mapping[str, Any],
                           unit: Mapping[str, str] | None = None) -> None:
        """Append observables sampled on their own schedule.

        ``step`` and ``time`` are scalars (one sample) or 1-D arrays of M samples, in which case every value is
        an (M,) or (M, D) array; batching keeps a force curve of 10^4 points from costing 10^4 flushes. Held
        with the frames and written with them (``flush``).
        """
        steps = np.asarray(step, np.int64)
        batch = steps.ndim == 1
        arrays = {name: np.asarray(v, np.float64) if batch else np.asarray(v, np.float64)[None]
                  for name, v in values.items()}
        if not len(steps.reshape(-1)):
            return
        self._hold_observables(steps.reshape(-1), np.asarray(time, np.float64).reshape(-1), arrays, unit)
        self._flush_if_due()

    def _write_observable(self, name: str, steps: np.ndarray, times: np.ndarray, values: np.ndarray,
                          unit: Mapping[str, str] | None) -> None:
        """Append M held samples of one observable: ``values`` is (M,) or (M, D), checked on the way in."""
        tail = values.shape[1:]
        uname = (unit or {}).get(name, observable_unit(name, self.OBSERVABLE_UNITS))
        path = f"{OBSERVABLES}/{name}"
        self._element(path, tuple(tail), np.float64, uname, scalar_chunk=4096)
        held = self._values(path).shape[1:]
        if held != tuple(tail):
            raise ValueError(f"observable '{name}' changed shape from {held} to {tail}")
        self._append_many(path, steps.astype(np.int64), times, values)

    def set_necks_inserted(self, count: int) -> None:
        """Record how many necks the deck inserted (before ``frac_necks`` / ``break_n_necks``): the
        denominator of the neck fraction ``sootdem analyze`` reports (attribute ``necks_inserted`` of
        /connectivity/necks)."""
        group = self._neck_group(self.neck_capacity or 1) if NECKS not in self.file else self.file[NECKS]
        if self.neck_capacity is None:
            self.neck_capacity = int(group["value"].shape[1])
        group.attrs["necks_inserted"] = np.int64(count)
        self.file.flush()

    def truncate_after(self, step: int) -> None:
        """Drop every sample with a step greater than ``step`` from every element."""
        self.flush()
        self._last_step = None
        self._handles.clear()
        self._groups.clear()
        groups = []

        def visit(name, obj):
            import h5py

            if isinstance(obj, h5py.Group) and "step" in obj and "value" in obj and "time" in obj:
                groups.append(obj)

        self.file.visititems(visit)
        for group in groups:
            keep = int(np.searchsorted(group["step"][()], step, side="right"))
            for name in ("step", "time", "value"):
                if group[name].shape[0] > keep:
                    group[name].resize(keep, axis=0)
        self.file.flush()

    def flush(self) -> None:
        """Write the held frames and flush the file: everything appended so far is then readable."""
        self._write_pending()
        self.file.flush()

    def close(self) -> None:
        if getattr(self, "file", None) is not None and self.file.id.valid:
            self.flush()
            self.file.close()

    def __enter__(self) -> "TrajectoryWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class TrajectoryReader:
    """Read an H5MD trajectory written by :class:`TrajectoryWriter` (frames are indexed by position samples).

    The file is opened without HDF5 file locking so that a trajectory can be inspected while a run is still
    appending to it; what the writer has flushed is consistent.
    """

    def __init__(self, path: str | os.PathLike):
        import h5py

        self.path = Path(path)
        try:
            self.file = h5py.File(self.path, "r", locking=False)
        except (TypeError, ValueError):  # pragma: no cover - HDF5 builds without the locking switch
            self.file = h5py.File(self.path, "r")
        except OSError as exc:
            # This process already holds the file open with locking (an MDAnalysis Universe in the same
            # notebook, say): HDF5 then refuses other locking flags, so take the ones it has.
            if "locking" not in str(exc):
                raise
            self.file = h5py.File(self.path, "r")
        if "h5md" not in self.file or PARTICLES + "/position" not in self.file:
            self.file.close()
            raise ValueError(f"{self.path} is not an H5MD trajectory with /{PARTICLES}/position")
        self._pos = self.file[PARTICLES + "/position"]

    @property
    def n_particles(self) -> int:
        return int(self._pos["value"].shape[1])

    @property
    def n_frames(self) -> int:
        return int(self._pos["step"].shape[0])

    @property
    def steps(self) -> np.ndarray:
        return self._pos["step"][()]

    @property
    def times(self) -> np.ndarray:
        return self._pos["time"][()]

    def __len__(self) -> int:
        return self.n_frames

    @staticmethod
    def _index(group, step: int) -> int | None:
        steps = group["step"][()]
        k = int(np.searchsorted(steps, step))
        return k if k < steps.shape[0] and int(steps[k]) == step else None

    def frame(self, k: int) -> dict:
        """Frame ``k`` (negative counts from the end): arrays in SI (positions in m whatever unit the file
        stores them in), ``None`` where not written."""
        n = self.n_frames
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError(f"frame {k} out of range ({n} frames)")
        step = int(self._pos["step"][k])
        out: dict[str, Any] = {"step": step, "time": float(self._pos["time"][k])}
        names = {"positions": "position", "velocities": "velocity", "angular_velocities": "angular_velocity",
                 "forces": "force", "radius": "radius", "ids": "id"}
        for key, name in names.items():
            group = self.file.get(f"{PARTICLES}/{name}")
            idx = None if group is None else (k if name == "position" else self._index(group, step))
            out[key] = None if idx is None else to_si(group["value"][idx], _unit_attr(group["value"]))
        out["necks"] = None
        out["neck_data"] = {}
        necks = self.file.get(NECKS)
        if necks is not None:
            idx = self._index(necks, step)
            if idx is not None:
                rows = necks["value"][idx]
                valid = (rows >= 0).all(axis=1)
                out["necks"] = rows[valid]
                data = self.file.get(NECK_DATA)
                for name in (data or {}):
                    group = data[name]
                    j = self._index(group, step)
                    if j is not None:
                        values = group["value"][j]
                        if values.shape[0] < valid.size:
                            values = np.concatenate([values, np.full(valid.size - values.shape[0], np.nan)])
                        out["neck_data"][name] = values[valid]
        return out

    def frames(self):
        for k in range(self.n_frames):
            yield self.frame(k)

    @property
    def necks_inserted(self) -> int | None:
        """How many necks the run's deck inserted, or None when the file does not say (older files)."""
        necks = self.file.get(NECKS)
        value = None if necks is None else necks.attrs.get("necks_inserted")
        return None if value is None else int(value)

    def observable_names(self) -> list[str]:
        group = self.file.get(OBSERVABLES)
        return sorted(group) if group is not None else []

    def observable(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        group = self.file.get(f"{OBSERVABLES}/{name}")
        if group is None:
            raise KeyError(f"no observable '{name}' in {self.path} (have: {', '.join(self.observable_names())})")
        return group["step"][()], group["time"][()], group["value"][()]

    def unit(self, element: str) -> str | None:
        """The unit attribute of an element path such as ``particles/primaries/position`` or ``observables/x``."""
        dset = self.file.get(element.strip("/") + "/value")
        if dset is None:
            return None
        return _unit_attr(dset)

    def particle_values(self, name: str) -> np.ndarray:
        """Every frame of a per-particle element (``position``, ``velocity``, ...) at once, in SI."""
        dset = self.file[f"{PARTICLES}/{name}/value"]
        return to_si(dset[()], _unit_attr(dset))

    def parameters(self) -> dict:
        params = self.file.get("parameters")
        if params is None:
            return {}
        out: dict[str, Any] = {}
        if "deck" in params:
            out["deck"] = params["deck"].asstr()[()]
        for key, value in params.attrs.items():
            if isinstance(value, bytes):
                value = value.decode()
            elif isinstance(value, np.generic):
                value = value.item()
            out[key] = value
        return out

    def close(self) -> None:
        if self.file.id.valid:
            self.file.close()

    def __enter__(self) -> "TrajectoryReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
