"""Relaxed states shared between experiments that start from the same relaxed scene (no_motion_sheet and
tangential_sheet, say): the state after the relaxation phase is stored once, keyed by everything that
determines it, and a later run with the same key starts from it instead of relaxing again.

The key hashes the experiment's scene key (what defines the scene and its relaxation), the physics,
the relaxation criterion, the numerics, the solver and boundary method with their parameters, the device
kind, the versions of sphbench, Warp and the plugins involved and the digests of their source code
(sphbench.run.identity): a state is never reused across a change of any of them. Files live in
``<run store>/_states/<key>.nc`` and are written atomically.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from sphbench.atomic import atomic_path
from sphbench.protocol import Protocol, RelaxationMonitor
from sphbench.run.plan import jitter_of
from sphbench.run.state import RunFile, WorldState

STATE_SCHEMA = 1


def state_key(scene_key: dict[str, Any], config, device_kind: str, versions: dict[str, str]) -> str:
    """Hash of what a relaxed state depends on (``config`` a RunConfig)."""
    numerics = config.numerics.model_dump(mode="json", exclude={"log_interval"})
    ident = {
        "scene": scene_key,
        "physics": config.physics.model_dump(mode="json"),
        "relaxation": config.relaxation.model_dump(mode="json"),
        "numerics": numerics,
        "solver": [config.solver, config.solver_params],
        "boundary": [config.boundary, config.boundary_params],
        "device": device_kind,
        "versions": {
            k: versions.get(k)
            for k in (
                "sphbench",
                "warp",
                "solver",
                "boundary",
                "experiment",
                "sphbench_source",
                "solver_source",
                "boundary_source",
                "experiment_source",
            )
        },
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
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="netcdf4")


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
    arrays = {str(name).replace("__", "."): var.values for name, var in ds.data_vars.items()}
    attrs = {}
    for k, v in ds.attrs.items():
        try:
            attrs[k] = json.loads(v) if isinstance(v, str) and v[:1] in "[{" else v
        except ValueError:
            attrs[k] = v
    return arrays, attrs


def relaxation_ends(
    protocol: Protocol,
    state,
    rows: np.ndarray,
    live: list[int],
    worlds: list[WorldState],
    step: int,
    check_steps: int,
    max_time: float,
    dt: float,
) -> list[int]:
    """Feed the relaxation monitors; return the worlds whose relaxation phase ends now (criterion met, at a
    check step of the phase, or cap reached)."""
    out = []
    phase, start = state.phase, state.phase_start
    for w in live:
        p = int(phase[w])
        if p >= len(protocol.phases) or not protocol.phases[p].until_relaxed or worlds[w].status != "ok":
            continue
        info = worlds[w]
        assert info.monitor is not None  # every world gets one when the run starts (resume.begin)
        if info.relax_phase != p:
            info.relax_phase = p
            info.monitor = RelaxationMonitor(info.monitor.cfg, dt)
        info.monitor.update(rows[:, w, 0])
        elapsed = step - int(start[w])
        if elapsed % check_steps == 0 and info.monitor.relaxed_step is not None:
            out.append(w)
        elif elapsed >= int(round(max_time / dt)):
            out.append(w)
    return out


def state_keys(runs, experiments, protocol: Protocol):
    if not protocol.phases[0].until_relaxed:
        return None
    keys = []
    for run, exp in zip(runs, experiments, strict=True):
        sk = exp.scene_key(run.config.physics, run.config.variant)
        if sk is None:
            return None
        jitter = jitter_of(exp)
        if jitter is not None and jitter[0] > 0:  # a jittered start relaxes to a state of its own
            sk = dict(sk, jitter=jitter[0], jitter_seed=jitter[1])
        keys.append(state_key(sk, run.config, run.device.split(":")[0], run.versions))
    return keys


def reuse_relaxed_state(runs, experiments, files: list[RunFile], sim, protocol: Protocol, worlds) -> int:
    """If every run of the batch has a stored relaxed state, load them and start after the relaxation;
    returns the step to continue from (0 if nothing was reused)."""
    keys = state_keys(runs, experiments, protocol)
    if keys is None or protocol.phases[0].record:  # a recorded relaxation is itself the measurement
        return 0
    found = [load_state(state_path(r.path.parent.parent, k)) for r, k in zip(runs, keys, strict=True)]
    loaded = [s for s in found if s is not None]
    if len(loaded) != len(found) or len({int(s[1]["step"]) for s in loaded}) != 1:
        return 0
    step = int(loaded[0][1]["step"])
    arrays = sim.persistent_arrays()
    host = {name: arr.numpy() for name, (_, arr) in arrays.items()}
    branges = sim.model.boundary_ranges
    for f, (data, attrs) in zip(files, loaded, strict=True):
        a, b = f.particles
        c, d = int(branges[f.worlds.start, 0]), int(branges[f.worlds.stop - 1, 1])
        for name, (index, _) in arrays.items():
            if name not in data:
                return 0
            if index == "fluid":
                host[name][a:b] = data[name]
            elif d > c:
                host[name][c:d] = data[name]
        f.writer.set_attrs({"relaxed_state": attrs.get("key", ""), "relaxed_state_from": attrs.get("source", "")})
    for name, (_, arr) in arrays.items():
        arr.assign(host[name])
    sim.restore_positions()
    sim.phases.step.assign(np.array([step], dtype=np.int32))
    sim.phases.end_phase(list(range(sim.n_worlds)))
    for f, (_, attrs) in zip(files, loaded, strict=True):
        f.writer.set_attrs({"reused_relaxation": attrs.get("relaxation", {})})
        f.last_logged = step
    return step


def save_relaxed_states(
    runs, experiments, files: list[RunFile], sim, protocol: Protocol, relaxed: list[int], state
) -> None:
    keys = state_keys(runs, experiments, protocol)
    if keys is None:
        return
    arrays = sim.persistent_arrays()
    host = None
    branges = sim.model.boundary_ranges
    for f, key in zip(files, keys, strict=True):
        if not any(w in relaxed for w in f.worlds) or int(state.phase[f.worlds.start]) != 1:
            continue
        if any(int(state.phase[w]) < 1 for w in f.worlds):
            continue
        host = host or {name: arr.numpy() for name, (_, arr) in arrays.items()}
        a, b = f.particles
        c, d = int(branges[f.worlds.start, 0]), int(branges[f.worlds.stop - 1, 1])
        data = {name: (host[name][a:b] if index == "fluid" else host[name][c:d]) for name, (index, _) in arrays.items()}
        w = f.worlds.start
        ended = int(state.ended_at[w, 0])
        attrs = {
            "step": ended,
            "key": key,
            "source": str(f.run.path),
            "relaxation": {
                "relaxation_time": ended * sim.physics.time_step,
                "capped": bool(ended >= int(round(f.run.config.relaxation.max_time / sim.physics.time_step))),
            },
        }
        save_state(state_path(f.run.path.parent.parent, key), data, attrs)
