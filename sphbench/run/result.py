"""What a run hands back: its file, whether it was reused, its status and a JSON-friendly summary of the
file (what ``--json`` prints); metrics added to a run file in place."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import xarray as xr

from sphbench.store import read_run


@dataclass
class RunResult:
    """A run's file, whether it was reused, its status and its summary; ``dataset`` reads the whole file
    on first use (a 961-world run file holds a 29 M-value step log that most callers never look at)."""

    path: Path
    skipped: bool
    status: str
    summary: dict[str, Any] = field(default_factory=dict)

    @functools.cached_property
    def dataset(self) -> xr.Dataset:
        return read_run(self.path)


def reused_result(path: Path, ds: xr.Dataset) -> RunResult:
    """The result of an up-to-date run file from the dataset its up-to-date check read (stored_run)."""
    return RunResult(path, skipped=True, status=ds.attrs.get("status", "ok"), summary=summarize(ds))


def write_metrics(path: Path, metrics: xr.Dataset) -> None:
    """Add metric variables (and their coordinates) to a run file in place."""
    if metrics.data_vars:
        metrics.to_netcdf(path, mode="a", engine="netcdf4")


def summarize(ds: xr.Dataset) -> dict[str, Any]:
    """A JSON-friendly summary of a run file (what ``--json`` prints)."""
    from sphbench.store import scalar_metrics

    a = ds.attrs
    return {
        "experiment": a.get("experiment"),
        "variant": a.get("variant"),
        "solver": a.get("solver"),
        "boundary": a.get("boundary"),
        "status": a.get("status"),
        "unstable_reason": a.get("unstable_reason") or None,
        "unstable_worlds": int(a.get("unstable_worlds", 0)),
        "unreached_phase": a.get("unreached_phase") or None,
        "unreached_reason": a.get("unreached_reason") or None,
        "stability": a.get("stability") or None,
        "stability_reason": a.get("stability_reason") or None,
        "removed_particles": int(sum(json_value(a.get("removed_particles", "[]")) or [])),
        "relaxation_capped": bool(a.get("relaxation_capped", 0)),
        "resumed_at_steps": json_value(a.get("resumed_at_steps", "[]")) or [],
        "config_hash": a.get("config_hash"),
        "device": a.get("device_name"),
        "steps": int(a.get("steps", 0)),
        "simulated_time_s": float(a.get("simulated_time_s", 0.0)),
        "wall_time_s": float(a.get("wall_time_s", 0.0)),
        "steps_per_second": float(a.get("steps_per_second", 0.0)),
        "solver_iterations": json_value(a.get("solver_iterations", "{}")),
        **({"launches": json_value(a["launches"])} if a.get("launches") else {}),  # where counted
        "phases": json_value(a.get("phases", "[]")),
        "metrics": {k: {"value": v[0], "units": v[1]} for k, v in scalar_metrics(ds).items()},
    }


def json_value(value):
    try:
        return json.loads(value) if isinstance(value, str) else value
    except ValueError:
        return value
