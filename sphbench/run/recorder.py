"""Run files written as the run goes: the per-step log, frames, frame statistics and snapshots are
appended to a NetCDF file chunk by chunk, so host memory stays bounded by one chunk and an interrupted
run keeps what it had recorded, in a file marked partial.

The file is written as ``<name>.nc.partial`` with ``status = "partial"``; only a finished run gets its
metrics, its final status and the name ``<name>.nc`` (an atomic rename). Layout (CF conventions where
they apply): ``time`` (per step, the coordinate of every logged quantity, so ``ds.e_kin.plot()`` plots
against simulated time), ``frame_time`` (per frame), ``snapshot`` (whole fields at chosen times),
``world`` and ``particle`` (with ``particle_world``); frame statistics are ``<stat>_frame_quantile``,
``<stat>_frame_mean``, ``_frame_std``, ``_frame_min``, ``_frame_max`` and ``_frame_histogram``.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np

from sphbench.protocol import FrameField, FrameStat
from sphbench.store import PARTIAL_STATUS

#: per-particle fields a frame can hold: name -> (units, long name, components, standard_name)
FRAME_FIELDS: dict[str, tuple[str, str, int, str]] = {
    "position": ("m", "particle position", 3, ""),
    "velocity": ("m/s", "particle velocity", 3, ""),
    "speed": ("m/s", "particle speed", 1, ""),
    "pressure": ("Pa", "pressure the step applied", 1, ""),
    "density": ("kg/m^3", "density at the start of the step", 1, ""),
    "boundary_distance": ("m", "distance to the nearest active boundary sample", 1, ""),
}
#: netCDF4 filter options per ``recording.compression``: zstd compresses a 961-world step log as well as zlib
#: at about the speed of writing it raw (zlib level 4 took 2.6 s of a 3.5 s run's host time on the CPU)
COMPRESSION: dict[str, dict[str, Any]] = {
    "zstd": {"compression": "zstd", "complevel": 1},
    "zlib": {"zlib": True, "complevel": 4},
    "none": {},
}


@functools.cache
def zstd_works() -> bool:
    """Whether this process can write (and so read) zstd-compressed variables: netCDF4 built with zstd
    finds the filter plugin only through HDF5_PLUGIN_PATH, which a user's environment may point
    elsewhere. Tried once on an in-memory file."""
    if not getattr(netCDF4, "__has_zstandard_support__", 0):
        return False
    try:
        with netCDF4.Dataset("zstd-probe.nc", "w", diskless=True, persist=False) as ds:
            ds.createDimension("n", 4)
            v = ds.createVariable("v", "f8", ("n",), compression="zstd", complevel=1)
            v[:] = np.arange(4.0)
            return bool(np.all(v[:] == np.arange(4.0)))
    except Exception:  # no plugin: "NetCDF: Filter error: undefined filter encountered"
        return False


def resolve_compression(choice: str) -> str:
    """``auto`` -> zstd where this process can write it (netCDF4's wheels can), else zlib. An explicit
    ``zstd`` that cannot be written is an error before the run starts (:mod:`sphbench.run.preflight`)."""
    if choice != "auto":
        return choice
    return "zstd" if zstd_works() else "zlib"


def partial_path(path: Path) -> Path:
    return Path(str(path) + ".partial")


class RunWriter:
    """One run file being written.

    Args:
        path: the final path (``.nc``); the file is written at ``<path>.partial`` until :meth:`finish`.
        worlds: global indices of the worlds this file holds (contiguous).
        particles: (start, end) global indices of their fluid particles.
        particle_world: world (0-based within this file) of each of those particles.
        log_names, log_units, log_long_names: the per-step columns.
        frame_fields, frame_stats: what frames hold.
        attrs: global attributes (strings and numbers; dicts and lists are stored as JSON text).
    """

    def __init__(
        self,
        path: Path,
        worlds: range,
        particles: tuple[int, int],
        particle_world: np.ndarray,
        log_names: list[str],
        log_units: list[str],
        log_long_names: list[str],
        frame_fields: tuple[FrameField, ...],
        frame_stats: tuple[FrameStat, ...],
        attrs: dict[str, Any],
        compression: str = "auto",
    ) -> None:
        self.path = Path(path)
        self.compression = resolve_compression(compression)
        compress = COMPRESSION[self.compression]
        self.partial = partial_path(self.path)
        self.partial.parent.mkdir(parents=True, exist_ok=True)
        self.worlds = worlds
        self.particles = particles
        self.log_names = log_names
        self.n_steps = 0
        self._written_steps = 0
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self.n_frames = 0
        self._written_frames = 0
        self.last_frame_time = float("nan")
        self._pending_frames: list[tuple[float, np.ndarray, dict[str, np.ndarray], dict[str, np.ndarray]]] = []
        self.n_snapshots = 0
        ds = netCDF4.Dataset(self.partial, "w", format="NETCDF4")
        self.ds = ds
        n_p = particles[1] - particles[0]
        ds.createDimension("time", None)
        ds.createDimension("world", len(worlds))
        ds.createDimension("frame_time", None)
        ds.createDimension("snapshot", None)
        ds.createDimension("particle", n_p)
        ds.createDimension("component", 3)
        t = ds.createVariable("time", "f8", ("time",))
        t.setncatts(
            {"units": "s", "long_name": "simulated time at the end of the step", "standard_name": "time", "axis": "T"}
        )
        s = ds.createVariable("step", "i4", ("time",))
        s.setncatts({"units": "1", "long_name": "step number"})
        w = ds.createVariable("world", "i4", ("world",))
        w.setncatts({"units": "1", "long_name": "world index"})
        w[:] = np.arange(len(worlds), dtype=np.int32)
        comp = ds.createVariable("component", str, ("component",))
        comp[:] = np.array(["x", "y", "z"], dtype=object)
        comp.setncatts({"long_name": "vector component"})
        pw = ds.createVariable("particle_world", "i4", ("particle",))
        pw.setncatts({"units": "1", "long_name": "world of the particle"})
        pw[:] = particle_world.astype(np.int32)
        for name, units, long_name in zip(log_names, log_units, log_long_names, strict=True):
            integer = name == "phase" or name.endswith("_iterations") or name.startswith("n_")
            v = ds.createVariable(
                name, "i4" if integer else "f8", ("time", "world"), chunksizes=(1024, len(worlds)), **compress
            )
            v.setncatts({"units": units, "long_name": long_name})
        ft = ds.createVariable("frame_time", "f8", ("frame_time",))
        ft.setncatts({"units": "s", "long_name": "simulated time of the frame", "standard_name": "time", "axis": "T"})
        fp = ds.createVariable("frame_phase", "i4", ("frame_time", "world"))
        fp.setncatts({"units": "1", "long_name": "protocol phase of the world at the frame"})
        st = ds.createVariable("snapshot_time", "f8", ("snapshot",))
        st.setncatts({"units": "s", "long_name": "simulated time of the snapshot", "standard_name": "time"})
        self.frame_fields = [f for f in frame_fields if not f.at]
        self.snapshot_fields = [f for f in frame_fields if f.at]
        for f, dim in [(f, "frame_time") for f in self.frame_fields] + [(f, "snapshot") for f in self.snapshot_fields]:
            units, long_name, comps, _ = FRAME_FIELDS[f.name]
            dims = (dim, "particle", "component") if comps == 3 else (dim, "particle")
            dtype = "f8" if f.name == "position" else "f4"  # float64 keeps slow drift (1e-9 m/step) visible
            chunks = (1, n_p, 3) if comps == 3 else (1, n_p)
            v = ds.createVariable(f.name, dtype, dims, chunksizes=chunks, **compress)
            note = " (mean over the steps since the previous frame)" if f.mode == "mean" else ""
            v.setncatts({"units": units, "long_name": long_name + note, "frame_mode": f.mode})
        self.frame_stats = list(frame_stats)
        for spec in self.frame_stats:
            q = f"{spec.name}_quantile_level"
            ds.createDimension(q, len(spec.quantiles))
            qv = ds.createVariable(q, "f8", (q,))
            qv[:] = np.asarray(spec.quantiles)
            qv.setncatts({"units": "1", "long_name": f"quantile levels of {spec.name}"})
            b = f"{spec.name}_bin"
            lo, hi, nb = float(spec.bins[0]), float(spec.bins[1]), int(spec.bins[2])
            ds.createDimension(b, nb)
            bv = ds.createVariable(b, "f8", (b,))
            edges = np.linspace(lo, hi, nb + 1)
            bv[:] = 0.5 * (edges[1:] + edges[:-1])
            bv.setncatts({"long_name": f"bin centres of {spec.name}", "bin_low": lo, "bin_high": hi})
            what = f"{'|' if spec.absolute else ''}{spec.quantity}{'|' if spec.absolute else ''}"
            for suffix, dims, long_name in (
                ("quantile", ("frame_time", "world", q), f"per-frame quantiles of {what}"),
                ("mean", ("frame_time", "world"), f"per-frame mean of {what}"),
                ("std", ("frame_time", "world"), f"per-frame standard deviation of {what}"),
                ("min", ("frame_time", "world"), f"per-frame minimum of {what}"),
                ("max", ("frame_time", "world"), f"per-frame maximum of {what}"),
                ("histogram", ("frame_time", "world", b), f"per-frame fraction of particles per bin of {what}"),
            ):
                v = ds.createVariable(f"{spec.name}_frame_{suffix}", "f8", dims, **compress)
                v.setncatts({"long_name": long_name, "quantity": spec.quantity, "absolute": int(spec.absolute)})
        self.set_attrs(dict(attrs, status=PARTIAL_STATUS, Conventions="CF-1.10", compression=self.compression))
        ds.sync()

    def set_attrs(self, attrs: dict[str, Any]) -> None:
        for k, v in attrs.items():
            if isinstance(v, dict | list | tuple):
                v = json.dumps(v, sort_keys=True)
            elif isinstance(v, bool):
                v = int(v)
            elif v is None:
                v = ""
            self.ds.setncattr(k, v)

    def append_steps(self, rows: np.ndarray, first_step: int, dt: float) -> None:
        """Rows of the log, shape (steps, worlds of this file, columns); ``first_step`` 1-based. Rows are
        held in memory and written in one block per variable at the next :meth:`flush` (or
        :meth:`close`): one write per variable and 10-step chunk took twice as long as the steps of a
        small scene."""
        n = rows.shape[0]
        if n == 0:
            return
        self._pending.append(
            (
                np.array(rows, copy=True),
                np.arange(first_step, first_step + n) * dt,
                np.arange(first_step, first_step + n, dtype=np.int32),
            )
        )
        self.n_steps += n

    def _write_steps(self) -> None:
        if not self._pending:
            return
        rows = np.concatenate([r for r, _, _ in self._pending])
        a, b = self._written_steps, self._written_steps + rows.shape[0]
        self.ds["time"][a:b] = np.concatenate([t for _, t, _ in self._pending])
        self.ds["step"][a:b] = np.concatenate([k for _, _, k in self._pending])
        for k, name in enumerate(self.log_names):
            col = rows[:, :, k]
            var = self.ds[name]
            var[a:b, :] = np.round(col).astype(np.int32) if var.dtype == np.int32 else col
        self._written_steps = b
        self._pending.clear()

    def log_column(self, name: str) -> np.ndarray:
        """A step-log column as written so far, pending rows included."""
        self._write_steps()
        return self.ds[name][:]

    def append_frame(
        self, time: float, phase: np.ndarray, fields: dict[str, np.ndarray], stats: dict[str, np.ndarray]
    ) -> None:
        """One frame: whole fields for this file's particles and per-world statistics (world, layout).
        Held in memory until the next :meth:`flush` or :meth:`close`, like the step rows."""
        self._pending_frames.append(
            (
                float(time),
                np.array(phase, dtype=np.int32),
                {f.name: np.array(fields[f.name], copy=True) for f in self.frame_fields},
                {k: np.array(v, copy=True) for k, v in stats.items()},
            )
        )
        self.n_frames += 1
        self.last_frame_time = float(time)

    def _write_frames(self) -> None:
        if not self._pending_frames:
            return
        frames = self._pending_frames
        a, b = self._written_frames, self._written_frames + len(frames)
        self.ds["frame_time"][a:b] = np.array([t for t, _, _, _ in frames])
        self.ds["frame_phase"][a:b, :] = np.stack([ph for _, ph, _, _ in frames])
        for f in self.frame_fields:
            self.ds[f.name][a:b] = np.stack([fl[f.name] for _, _, fl, _ in frames])
        for spec in self.frame_stats:
            block = np.stack([st[spec.name] for _, _, _, st in frames])  # (frames, worlds, layout)
            nq = len(spec.quantiles)
            self.ds[f"{spec.name}_frame_quantile"][a:b, :, :] = block[:, :, :nq]
            for j, suffix in enumerate(("mean", "std", "min", "max")):
                self.ds[f"{spec.name}_frame_{suffix}"][a:b, :] = block[:, :, nq + j]
            self.ds[f"{spec.name}_frame_histogram"][a:b, :, :] = block[:, :, nq + 4 :]
        self._written_frames = b
        self._pending_frames.clear()

    def append_snapshot(self, time: float, fields: dict[str, np.ndarray]) -> None:
        k = self.n_snapshots
        self.ds["snapshot_time"][k] = time
        for f in self.snapshot_fields:
            if f.name in fields:
                self.ds[f.name][k] = fields[f.name]
        self.n_snapshots = k + 1

    def counts(self) -> dict[str, int]:
        """Records written to the file along each record dimension (after :meth:`flush`: all of them)."""
        return {"time": self._written_steps, "frame_time": self._written_frames, "snapshot": self.n_snapshots}

    def adopt(self, src: Path, counts: dict[str, int], last_frame_time: float) -> None:
        """Continue an interrupted run: take the records of its partial file ``src`` up to ``counts`` (what
        its checkpoint saw synced) and the attributes it added on the way (sphbench.run.resume)."""
        copy_records(src, self.ds, counts, keep={"status", "pid", "host", "created"})
        self.n_steps = self._written_steps = int(counts["time"])
        self.n_frames = self._written_frames = int(counts["frame_time"])
        self.n_snapshots = int(counts["snapshot"])
        self.last_frame_time = float(last_frame_time)
        self.ds.sync()

    def flush(self) -> None:
        self._write_steps()
        self._write_frames()
        self.ds.sync()

    def close(self) -> None:
        if self.ds.isopen():
            self._write_steps()
            self._write_frames()
            self.ds.close()

    def publish(self) -> Path:
        """After the metrics were added: the file takes its final name (atomic), group-readable."""
        self.close()
        os.chmod(self.partial, 0o644)
        os.replace(self.partial, self.path)
        return self.path


def copy_records(src: Path, dst: netCDF4.Dataset, counts: dict[str, int], keep: set[str]) -> None:
    """Copy into the new partial file ``dst`` the old one's records up to ``counts`` (per record dimension)
    and its global attributes that ``dst`` does not set itself (what the run added on the way: the relaxed
    state it reused, say), except those named in ``keep`` (set by the new run)."""
    with netCDF4.Dataset(src, "r") as old:
        old.set_auto_mask(False)  # the values as stored, fill values included
        for name, var in old.variables.items():
            if name not in dst.variables or not var.dimensions or var.dimensions[0] not in counts:
                continue
            n = counts[var.dimensions[0]]
            if n:
                dst.variables[name][:n] = var[:n]
        for k in old.ncattrs():
            if k not in keep and k not in dst.ncattrs():
                dst.setncattr(k, old.getncattr(k))
