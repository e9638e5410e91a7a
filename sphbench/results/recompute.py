"""Metrics recomputed from a stored run, without simulating: a run file's metrics are pure functions of
its recorded data, so an edited metric definition (or a new one) can be applied to old runs. The file is
rewritten atomically with the new metric variables; the old ones are compared first, so that the caller
can say which stored values were stale."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from sphbench.atomic import atomic_path
from sphbench.errors import RunFileError
from sphbench.registry import Registry
from sphbench.store import is_partial, metric_names, read_run


@dataclass
class Recomputed:
    path: Path
    changed: dict[str, tuple[float, float]] = field(default_factory=dict)  # scalar: (stored, new)
    added: list[str] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    skipped: str = ""

    @property
    def stale(self) -> bool:
        return bool(self.changed or self.added or self.removed)


def recompute(path: Path, registry: Registry, write: bool = True, rtol: float = 1e-9) -> Recomputed:
    """Recompute the metrics of one run file; rewrite it if ``write`` and anything differs."""
    ds = read_run(path)
    out = Recomputed(Path(path))
    if is_partial(ds.attrs, path):  # half written: its metrics are computed when the run is complete
        out.skipped = f"status {ds.attrs.get('status')}: a partial run file (interrupted or still running), no metrics"
        return out
    if ds.attrs.get("status") == "unstable":
        out.skipped = "status unstable: no metrics"
        return out
    exp_name = ds.attrs["experiment"]
    exp_cls = registry.load("experiments", exp_name)
    from sphbench.config import PhysicsConfig, stored_table

    config = json.loads(ds.attrs["config"])
    physics = stored_table(PhysicsConfig, config.get("physics", {}), path, "physics")  # what the metrics read
    experiment = exp_cls(
        stored_table(
            exp_cls.Config,
            config.get(exp_name, {}),
            path,
            exp_name,
            {"physics": physics, "variant": ds.attrs.get("variant", "")},
        )
    )
    old_names = metric_names(ds)
    data = ds.drop_vars(old_names)
    new = experiment.metrics(data)
    for var_name in new.data_vars:
        name = str(var_name)  # netCDF variable names are strings
        if name not in ds:
            out.added.append(name)
            continue
        a, b = np.asarray(ds[name].values), np.asarray(new[name].values)
        same = a.shape == b.shape and np.allclose(a, b, rtol=rtol, atol=0.0, equal_nan=True)
        if not same:
            out.changed[name] = (float(a) if a.ndim == 0 else float("nan"), float(b) if b.ndim == 0 else float("nan"))
    out.removed = [n for n in old_names if n not in new.data_vars]
    if write and out.stale:
        merged = xr.merge(
            [data.drop_vars([c for c in new.coords if c in data.coords], errors="ignore"), new],
            combine_attrs="override",
        )
        merged.attrs = dict(ds.attrs)
        _replace(merged, Path(path))
    return out


def _replace(ds: xr.Dataset, path: Path) -> None:
    encoding = {
        n: {"zlib": True, "complevel": 4} for n, v in ds.data_vars.items() if v.size > 1024 and v.dtype.kind in "fiu"
    }
    with atomic_path(path, suffix=".nc.tmp") as tmp:
        ds.to_netcdf(tmp, engine="netcdf4", encoding=encoding)


__all__ = ["Recomputed", "RunFileError", "recompute"]
