"""Relaxed states shared between experiments that start from the same relaxed scene (no_motion_sheet and
tangential_sheet, say): the state after the relaxation phase is stored once, keyed by everything that
determines it, and a later run with the same key starts from it instead of relaxing again.

The key hashes the experiment's scene key (what defines the scene and its relaxation), the physics,
the relaxation criterion, the numerics, the solver and boundary method with their parameters, the device
kind and the versions of sphbench, Warp and the plugins involved: a state is never reused across a
change of any of them. Files live in ``<run store>/_states/<key>.nc`` and are written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from sphbench.config import without_later_defaults

STATE_SCHEMA = 1


def state_key(scene_key: dict[str, Any], config, device_kind: str, versions: dict[str, str]) -> str:
    """Hash of what a relaxed state depends on (``config`` a RunConfig)."""
    numerics = config.numerics.model_dump(mode="json", exclude={"log_interval"})
    ident = {
        "scene": scene_key,
        "physics": config.physics.model_dump(mode="json"),
        "relaxation": config.relaxation.model_dump(mode="json"),
        "numerics": without_later_defaults({"numerics": numerics})["numerics"],
        "solver": [config.solver, config.solver_params],
        "boundary": [config.boundary, config.boundary_params],
        "device": device_kind,
        "versions": {k: versions.get(k) for k in ("sphbench", "warp", "solver", "boundary", "experiment")},
        "schema": STATE_SCHEMA,
    }
    blob = json.dumps(ident, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def state_path(store: Path, key: str) -> Path:
    return Path(store) / "_states" / f"{key[:24]}.nc"


def save_state(path: Path, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> None:
    """Write a relaxed state (arrays of one run's particles and samples) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {}
    for name, arr in arrays.items():
        arr = np.asarray(arr)
        dims = tuple(f"{name}_dim{k}" for k in range(arr.ndim))
        data[name.replace(".", "__")] = xr.DataArray(arr, dims=dims)
    attrs = dict(attrs, schema=STATE_SCHEMA)
    ds = xr.Dataset(data, attrs={k: json.dumps(v) if isinstance(v, dict | list) else v for k, v in attrs.items()})
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine="netcdf4")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_state(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]] | None:
    """The stored arrays and attributes, or None if there is no readable state."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
    except Exception:
        return None
    if int(ds.attrs.get("schema", -1)) != STATE_SCHEMA:
        return None
    arrays = {name.replace("__", "."): var.values for name, var in ds.data_vars.items()}
    attrs = {}
    for k, v in ds.attrs.items():
        try:
            attrs[k] = json.loads(v) if isinstance(v, str) and v[:1] in "[{" else v
        except ValueError:
            attrs[k] = v
    return arrays, attrs
