"""Synthetic run files: xarray datasets shaped like the ones sphbench/run/recorder.py writes (dimensions time,
world, frame_time, particle, component; the attributes the experiments' metrics read), so that a metric
can be fed motion whose right answer is known without simulating anything."""

from __future__ import annotations

import json

import numpy as np
import xarray as xr


def phase_records(*phases: tuple[str, float, float]) -> list[dict]:
    """Phase records (name, start and end time [s]) as the run file's ``phases`` attribute holds them."""
    return [{"name": name, "start_time": float(t0), "end_time": float(t1)} for name, t0, t1 in phases]


def phase_index(t: np.ndarray, phases: list[dict], step: bool) -> np.ndarray:
    """The phase each time belongs to: a step at time t (its end) is in the phase whose window (start, end]
    holds it; a frame in the one whose [start, end] holds it (the earlier phase at a shared bound)."""
    out = np.full(t.size, len(phases) - 1)
    for k in reversed(range(len(phases))):
        ph = phases[k]
        inside = (t > ph["start_time"] + 1e-12) if step else (t >= ph["start_time"] - 1e-12)
        out[inside & (t <= ph["end_time"] + 1e-9)] = k
    return out


def make_run(
    phases: list[dict],
    *,
    step_time: np.ndarray | None = None,
    steps: dict | None = None,
    frame_time: np.ndarray | None = None,
    frames: dict | None = None,
    n_particles: int | None = None,
    extra: dict | None = None,
    **attrs,
) -> xr.Dataset:
    """A run dataset of one world.

    steps: name -> (time,) array (the per-step log; ``phase`` is derived from ``phases``);
    frames: name -> (frame_time, particle) or (frame_time, particle, 3) array (``frame_phase`` derived);
    extra: name -> (dims, values) for anything else (frame statistics, ...); attrs: run attributes, dicts
    and lists stored as JSON as the recorder does."""
    data: dict = {}
    coords: dict = {}
    if step_time is not None:
        coords["time"] = ("time", np.asarray(step_time, dtype=np.float64))
        data["phase"] = (("time", "world"), phase_index(np.asarray(step_time), phases, step=True)[:, None])
        for name, values in (steps or {}).items():
            data[name] = (("time", "world"), np.asarray(values, dtype=np.float64)[:, None])
    if frame_time is not None:
        coords["frame_time"] = ("frame_time", np.asarray(frame_time, dtype=np.float64))
        data["frame_phase"] = (
            ("frame_time", "world"),
            phase_index(np.asarray(frame_time), phases, step=False)[:, None],
        )
        for name, values in (frames or {}).items():
            values = np.asarray(values, dtype=np.float64)
            dims = ("frame_time", "particle", "component")[: values.ndim]
            data[name] = (dims, values)
    if n_particles is not None:
        coords["particle"] = ("particle", np.arange(n_particles))
    for name, (dims, values) in (extra or {}).items():
        data[name] = (dims, np.asarray(values))
    stored = {k: json.dumps(v) if isinstance(v, (dict, list)) else v for k, v in attrs.items()}
    stored["phases"] = json.dumps(phases)
    return xr.Dataset(data, coords=coords, attrs=stored)
