"""Run files: one NetCDF file per run, named by experiment, method and config hash.

A run is written as it goes to ``<name>.nc.partial`` (marked ``status = "partial"``, see
sphbench.run.recorder) and renamed to ``<name>.nc`` only when it is complete, so an interrupted run leaves
either nothing or a file marked partial, never one that looks complete; a rerun continues from it where
its checkpoint allows (sphbench.run.resume), else replaces it. (Files of
earlier sphbench versions marked a partial file ``"incomplete"``, which now means a finished run whose protocol
did not happen, see sphbench.run.session; :func:`is_partial` knows both by the file name.) A stored
run is reused only if its config hash, schema version, sphbench version and Warp version all match
(asv-style result identity); anything else is stale and recomputed.

Before a run starts, it is claimed with an exclusive lock file ``<name>.nc.lock`` (created atomically,
holding host, process id and time), so that two sweeps writing into one store never compute the same
run twice or write the same file at once; a lock whose process has died on this host is taken over.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from sphbench.errors import RunFileError

SCHEMA_VERSION = 2
#: status of a run file still being written, or left by an interrupted run (``<name>.nc.partial``)
PARTIAL_STATUS = "partial"
#: attribute marking metric variables
METRIC_ROLE = "metric"


def run_path(out_dir: Path, experiment: str, variant: str, solver: str, boundary: str, config_hash: str) -> Path:
    exp = f"{experiment}-{variant}" if variant else experiment
    return Path(out_dir) / exp / f"{solver}-{boundary}-{config_hash[:12]}.nc"


def write_run(ds: xr.Dataset, path: Path) -> None:
    """Write ``ds`` to ``path`` atomically, compressing the large arrays."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    encoding = {
        name: {"zlib": True, "complevel": 4}
        for name, var in ds.variables.items()
        if var.size > 1024 and var.dtype.kind in "fiu"
    }
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".nc.tmp", dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


#: attributes every run file has (what ``show``, ``summarize`` and the ratings read)
REQUIRED_ATTRS = ("experiment", "variant", "solver", "boundary", "status", "config", "config_hash", "versions")
#: attributes holding JSON text
JSON_ATTRS = ("config", "versions", "phases", "solver_iterations", "scene_info", "citations")


def read_run(path: Path) -> xr.Dataset:
    """Open a run file fully into memory; raises RunFileError with the reason if it cannot be read."""
    with open_run(path) as ds:
        try:
            return ds.load()
        except Exception as exc:  # a good header over damaged data: as unreadable as a bad header
            raise RunFileError(f"cannot read run file {path}: {type(exc).__name__}: {exc}") from None


def open_run(path: Path) -> xr.Dataset:
    """Open a run file lazily (variables are read when used; close it, or use it as a context manager):
    for what needs attributes and a few variables of a file whose step log and frames may be hundreds of
    MB. Raises RunFileError with the reason if it is not a run file this sphbench can read."""
    path = Path(path)
    if path.is_dir():
        found = sorted(p.relative_to(path) for p in path.rglob("*.nc")
                       if not any(part.startswith("_") for part in p.relative_to(path).parts[:-1]))[:3]
        hint = f"; run files in it: {', '.join(map(str, found))}" if found else "; it holds no run file (.nc)"
        raise RunFileError(f"{path} is a folder, not a run file{hint}")
    if not path.is_file():
        raise RunFileError(f"run file {path} does not exist")
    try:
        ds = xr.open_dataset(path, engine="netcdf4")
    except Exception as exc:
        raise RunFileError(f"cannot read run file {path}: {type(exc).__name__}: {exc}") from None
    try:
        check_run_schema(ds, path)
    except BaseException:
        ds.close()
        raise
    return ds


def check_run_schema(ds: xr.Dataset, path: Path) -> None:
    """A run file of the schema this sphbench writes: known schema version, required attributes, JSON
    attributes that parse. Anything else is a RunFileError that says what the file is instead."""
    a = ds.attrs
    if a.get("sphbench_kind") == "ratings":
        raise RunFileError(f"{path} is an sphbench ratings table (written by 'sphbench ratings'), not a run file")
    if a.get("sphbench_kind") == "stress":
        raise RunFileError(f"{path} is an sphbench stress map (written by 'sphbench stress'), not a run file; its "
                           "variable run_file names the run file of each point")
    if "schema_version" not in a:
        raise RunFileError(f"{path} is not an sphbench run file (no schema_version attribute)")
    try:
        version = int(a["schema_version"])
    except (TypeError, ValueError):
        version = None
    if version != SCHEMA_VERSION:
        shown = repr(a["schema_version"]) if isinstance(a["schema_version"], str) else str(a["schema_version"])
        raise RunFileError(f"{path} has run-file schema version {shown}; this sphbench reads "
                           f"version {SCHEMA_VERSION} (rerun the experiment, or use the sphbench that wrote it)")
    missing = [k for k in REQUIRED_ATTRS if k not in a]
    if missing:
        raise RunFileError(f"{path} is not a complete sphbench run file: attribute(s) {', '.join(missing)} missing")
    for key in JSON_ATTRS:
        if key in a:
            try:
                json.loads(a[key])
            except (TypeError, ValueError):
                raise RunFileError(f"{path}: attribute {key!r} is not valid JSON; the file is damaged") from None


def stored_run(path: Path, config_hash: str, versions: dict[str, str]) -> xr.Dataset | None:
    """The run file at ``path``, read in full, if it holds a complete run with this config hash and these
    versions (reading it all is what shows that its data are intact); None otherwise."""
    if not Path(path).is_file():
        return None
    try:
        ds = read_run(path)
    except RunFileError:
        return None
    attrs = ds.attrs
    if int(attrs.get("schema_version", -1)) != SCHEMA_VERSION or attrs.get("config_hash") != config_hash:
        return None
    if is_partial(attrs, path):
        return None
    if json.loads(attrs.get("versions", "{}")) != versions:
        return None
    return ds


def is_partial(attrs: dict[str, Any], path: Path | None = None) -> bool:
    """Whether a run file is a half-written one: marked ``partial``, or named ``*.nc.partial`` (which also
    covers the partial files of older versions, marked ``incomplete``)."""
    return attrs.get("status") == PARTIAL_STATUS or (path is not None and str(path).endswith(".partial"))


def is_up_to_date(path: Path, config_hash: str, versions: dict[str, str]) -> bool:
    """True if ``path`` holds a complete run with this config hash and these versions."""
    return stored_run(path, config_hash, versions) is not None


def lock_path(path: Path) -> Path:
    return Path(str(path) + ".lock")


def claim_run(path: Path) -> Path | None:
    """Claim the run file ``path`` for this process: the lock file's path, or None if a live process
    (on this host) holds it. A lock of a process that no longer exists is taken over."""
    import socket

    lock = lock_path(path)
    lock.parent.mkdir(parents=True, exist_ok=True)
    me = {"host": socket.gethostname(), "pid": os.getpid(), "time": time.time()}
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                other = json.loads(lock.read_text() or "{}")
            except (OSError, ValueError):
                other = {}
            if other.get("host") == me["host"] and not _alive(int(other.get("pid", -1))):
                lock.unlink(missing_ok=True)  # stale: its process is gone
                continue
            if other.get("host") == me["host"] and int(other.get("pid", -1)) == me["pid"]:
                return lock
            return None
        with os.fdopen(fd, "w") as f:
            json.dump(me, f)
        return lock
    return None


def lock_holder(path: Path) -> dict[str, Any] | None:
    """Who holds the run file ``path``: the lock's content (host, pid, time) while it is held by a live
    process, or by a process on another host (whose life cannot be checked from here); None if the run
    is not claimed or its lock is stale (its process on this host is gone)."""
    import socket

    lock = lock_path(path)
    try:
        other = json.loads(lock.read_text() or "{}")
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        other = {}  # being written right now, or damaged: treat as held
    if other.get("host") == socket.gethostname() and not _alive(int(other.get("pid", -1))):
        return None
    return other


def clear_stale_lock(path: Path) -> None:
    """Remove the lock of the run file ``path`` if its process on this host is gone: a worker killed
    after publishing its file but before releasing its claim leaves one behind, and a later sweep that
    reuses the finished file must not leave it lying in the store."""
    lock = lock_path(path)
    if lock.exists() and lock_holder(path) is None:
        lock.unlink(missing_ok=True)


def release_run(lock: Path) -> None:
    Path(lock).unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def metric_names(ds: xr.Dataset) -> list[str]:
    return [str(n) for n, v in ds.data_vars.items() if v.attrs.get("role") == METRIC_ROLE]  # netCDF names: str


def scalar_metrics(ds: xr.Dataset) -> dict[str, tuple[float, str, str]]:
    """name -> (value, units, long_name) for the scalar metrics of a run."""
    out = {}
    for name in metric_names(ds):
        var = ds[name]
        if var.ndim == 0:
            out[name] = (float(var.values), var.attrs.get("units", ""), var.attrs.get("long_name", ""))
    return out


def metric(value: Any, units: str, long_name: str, dims: tuple[str, ...] = (), coords=None) -> xr.DataArray:
    """A metric variable with the attributes every run-file variable carries."""
    return xr.DataArray(np.asarray(value), dims=dims, coords=coords,
                        attrs={"units": units, "long_name": long_name, "role": METRIC_ROLE})
