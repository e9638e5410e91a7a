"""One run, end to end: config -> plugins -> scene -> simulation -> protocol phases -> run file.

The recorder reads the device log every ``numerics.log_interval`` steps (or every snapshot interval
in recording phases) and takes snapshot frames of only the fields the experiment declares. A run
that blows up (non-finite values, density error past a bound, a particle leaving the domain, too
fast a particle, a neighbour list overflow) is stopped and stored as unstable with the reason and
the step; the caller goes on.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

import sphbench
from sphbench.config import RunConfig
from sphbench.protocol import Phase, RelaxationMonitor
from sphbench.registry import Registry
from sphbench.store import SCHEMA_VERSION, is_up_to_date, read_run, run_path, write_run

#: per-particle fields an experiment can ask to record: name -> (units, long name, components)
SNAPSHOT_FIELDS = {
    "position": ("m", "particle position", 3),
    "velocity": ("m/s", "particle velocity", 3),
    "pressure": ("Pa", "pressure of the pressure solve", 1),
    "speed": ("m/s", "particle speed |v|", 1),
    "boundary_distance": ("m", "distance to the nearest active boundary sample", 1),
}


@dataclass
class Progress:
    """What a progress view is told after every chunk."""

    phase: str
    sim_time: float
    phase_time: float
    phase_limit: float
    steps: int


@dataclass
class RunResult:
    path: Path
    dataset: xr.Dataset
    skipped: bool
    status: str
    summary: dict[str, Any] = field(default_factory=dict)


@dataclass
class ResolvedRun:
    """A validated config with its plugin classes, device and identity."""

    config: RunConfig
    solver_cls: type
    boundary_cls: type
    experiment_cls: type
    device: str
    config_hash: str
    versions: dict[str, str]
    path: Path
    warnings: list[str] = field(default_factory=list)


def plugin_versions(registry: Registry, cfg: RunConfig) -> dict[str, str]:
    import warp as wp

    return {
        "sphbench": sphbench.__version__,
        "warp": wp.config.version,
        "solver": registry.version_of("solvers", cfg.solver),
        "boundary": registry.version_of("boundaries", cfg.boundary),
        "experiment": registry.version_of("experiments", cfg.experiment),
    }


def resolve(raw: dict[str, Any], registry: Registry, out_dir: Path) -> ResolvedRun:
    """Validate a raw (TOML-layout) config and find its run file path. Imports only the selected plugins."""
    from sphbench.config import build_run_config, check_top_level_keys
    from sphbench.errors import ConfigError
    from sphbench.validate import preflight

    check_top_level_keys(raw, registry.all_names())
    for key in ("solver", "boundary", "experiment"):
        if not raw.get(key):
            raise ConfigError(f"no {key} given: set --{'exp' if key == 'experiment' else key} or '{key}' "
                              "in the config file")
    solver_cls = registry.load("solvers", raw["solver"])
    boundary_cls = registry.load("boundaries", raw["boundary"])
    exp_cls = registry.load("experiments", raw["experiment"])
    raw = dict(raw)
    if not raw.get("variant"):
        raw["variant"] = exp_cls().default_variant()
    if exp_cls.variants and raw["variant"] not in exp_cls.variants:
        allowed = ", ".join(exp_cls.variants)
        raise ConfigError(f"unknown variant {raw['variant']!r} of {exp_cls.name}; allowed: {allowed}")
    if not exp_cls.variants and raw["variant"]:
        raise ConfigError(f"experiment {exp_cls.name} has no variants (got {raw['variant']!r})")
    cfg = build_run_config(raw, solver_cls, boundary_cls, exp_cls, registry.all_names())
    from sphbench.core.simulation import resolve_device

    try:
        device = resolve_device(cfg.device)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    h = cfg.config_hash(device)
    versions = plugin_versions(registry, cfg)
    path = run_path(out_dir, cfg.experiment, cfg.variant, cfg.solver, cfg.boundary, h)
    warnings = preflight(raw, cfg, registry, solver_cls, boundary_cls, exp_cls, device, path)
    return ResolvedRun(cfg, solver_cls, boundary_cls, exp_cls, device, h, versions, path, warnings)


class _Recorder:
    """Collects the per-step log and the snapshot frames on the host."""

    def __init__(self, sim, fields: tuple[str, ...], boundary_x: np.ndarray) -> None:
        self.sim = sim
        self.fields = fields
        self.rows: list[np.ndarray] = []
        self.step_phase: list[np.ndarray] = []
        self.frames: dict[str, list[np.ndarray]] = {f: [] for f in fields}
        self.frame_time: list[float] = []
        self.frame_phase: list[int] = []
        self._tree = None
        if "boundary_distance" in fields and boundary_x.size:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(boundary_x)

    def refresh_boundary(self, boundary_x: np.ndarray) -> None:
        if self._tree is not None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(boundary_x)

    def log(self, rows: np.ndarray, phase: int) -> None:
        self.rows.append(rows)
        self.step_phase.append(np.full(rows.shape[0], phase, dtype=np.int32))

    def snapshot(self, t: float, phase: int) -> None:
        st = self.sim.state
        x = st.x64.numpy()
        v = st.v.numpy()
        for f in self.fields:
            if f == "position":
                val = x
            elif f == "velocity":
                val = v
            elif f == "pressure":
                val = st.pressure.numpy()
            elif f == "speed":
                val = np.linalg.norm(v, axis=1)
            elif f == "boundary_distance":
                val = self._tree.query(x)[0] if self._tree is not None else np.full(x.shape[0], np.inf)
            else:
                raise ValueError(f"unknown snapshot field {f!r}; allowed: {sorted(SNAPSHOT_FIELDS)}")
            self.frames[f].append(np.asarray(val, dtype=np.float32).copy())
        self.frame_time.append(t)
        self.frame_phase.append(phase)


def _instability(sim, rows: np.ndarray, names: list[str], cfg: RunConfig) -> str | None:
    col = {n: i for i, n in enumerate(names)}
    if not np.all(np.isfinite(rows)):
        return "non-finite values (NaN or inf) in particle data"
    if sim.neighbor_overflow() > 0:
        return f"neighbour list overflow ({sim.neighbor_overflow()} neighbours; extreme compression)"
    if rows[:, col["n_outside"]].max() > 0:
        return f"{int(rows[:, col['n_outside']].max())} particle(s) left the domain"
    if rows[:, col["v_max"]].max() > cfg.numerics.max_speed:
        return f"particle speed {rows[:, col['v_max']].max():.3g} m/s exceeds numerics.max_speed"
    if rows[:, col["density_error_mean"]].max() > cfg.numerics.unstable_density_error:
        return f"mean density error {rows[:, col['density_error_mean']].max():.3g} exceeds the bound"
    return None


def execute(run: ResolvedRun, redo: bool = False, on_progress: Callable[[Progress], None] | None = None,
            on_phase: Callable[[Phase, float], None] | None = None) -> RunResult:
    """Run (or reuse) one resolved run and write its file."""
    if not redo and is_up_to_date(run.path, run.config_hash, run.versions):
        ds = read_run(run.path)
        return RunResult(run.path, ds, skipped=True, status=ds.attrs.get("status", "ok"), summary=summarize(ds))

    from sphbench.core.simulation import Simulation

    cfg = run.config
    dt = cfg.physics.time_step
    experiment = run.experiment_cls(run.experiment_cls.Config(**cfg.experiment_params))
    solver = run.solver_cls(run.solver_cls.Config(**cfg.solver_params))
    boundary = run.boundary_cls(run.boundary_cls.Config(**cfg.boundary_params))
    scene = experiment.build_scene(cfg.physics, cfg.variant)
    phases = experiment.phases(cfg.physics, cfg.variant)
    interval = cfg.recording.snapshot_interval or experiment.default_snapshot_interval
    snap_steps = max(1, int(round(interval / dt)))
    numerics = cfg.numerics.model_copy(update={"log_interval": max(cfg.numerics.log_interval, snap_steps)})
    sim = Simulation(scene, cfg.physics, numerics, solver, boundary, device=run.device)
    t_prepare = time.perf_counter()
    sim.prepare()
    prepare_s = time.perf_counter() - t_prepare
    rec = _Recorder(sim, experiment.snapshot_fields, scene.boundary_x)
    names = sim.log_names
    phase_info: list[dict[str, Any]] = []
    status, reason, unstable_step = "ok", "", -1
    step = 0
    wall = 0.0
    for pi, phase in enumerate(phases):
        if phase.on_enter is not None:
            phase.on_enter(sim)
            active = sim.model.b_active.numpy().astype(bool)
            rec.refresh_boundary(scene.boundary_x[active])
        sim.set_external_acceleration(phase.external_acceleration)
        if on_phase:
            on_phase(phase, step * dt)
        limit = phase.duration if phase.duration is not None else cfg.relaxation.max_time
        total_steps = int(round(limit / dt))
        monitor = RelaxationMonitor(cfg.relaxation, dt) if phase.until_relaxed else None
        info: dict[str, Any] = {"name": phase.name, "start_time": step * dt, "start_step": step}
        if phase.record:
            rec.snapshot(step * dt, pi)
        done = 0
        relaxed_at = None
        while done < total_steps:
            chunk = min(snap_steps if phase.record else numerics.log_interval, total_steps - done)
            sim.reset_log()
            t0 = time.perf_counter()
            sim.step(chunk)
            rows = sim.read_log(chunk)  # synchronises
            wall += time.perf_counter() - t0
            rec.log(rows, pi)
            step += chunk
            done += chunk
            bad = _instability(sim, rows, names, cfg)
            if bad:
                status, reason, unstable_step = "unstable", bad, step
                break
            if phase.record:
                rec.snapshot(step * dt, pi)
            if monitor is not None:
                k = monitor.update(rows[:, names.index("v_avg")])
                if k is not None:
                    relaxed_at = k
                    break
            if on_progress:
                on_progress(Progress(phase.name, step * dt, done * dt, limit, step))
        info["end_time"] = step * dt
        info["end_step"] = step
        if phase.until_relaxed:
            info["relaxed"] = relaxed_at is not None
            info["capped"] = relaxed_at is None and status == "ok"
            info["relaxation_time"] = (relaxed_at + 1) * dt if relaxed_at is not None else done * dt
        phase_info.append(info)
        if status != "ok":
            break
    ds = _dataset(run, sim, rec, phase_info, scene)
    ds.attrs.update({
        "status": status,
        "unstable_reason": reason,
        "unstable_step": unstable_step,
        "wall_time_s": wall,
        "prepare_time_s": prepare_s,
        "steps": step,
        "simulated_time_s": step * dt,
        "steps_per_second": step / wall if wall > 0 else 0.0,
        "graph": "captured" if sim.graph is not None else f"eager ({sim.graph_error or 'graph off'})",
    })
    if status == "ok":
        metrics = experiment.metrics(ds)
        ds = ds.merge(metrics)
    write_run(ds, run.path)
    return RunResult(run.path, ds, skipped=False, status=status, summary=summarize(ds))


def _dataset(run: ResolvedRun, sim, rec: _Recorder, phase_info, scene) -> xr.Dataset:
    cfg = run.config
    dt = cfg.physics.time_step
    rows = np.concatenate(rec.rows) if rec.rows else np.zeros((0, len(sim.log_names)))
    n_steps = rows.shape[0]
    data: dict[str, xr.DataArray] = {}
    data["step_time"] = xr.DataArray((np.arange(n_steps) + 1) * dt, dims=("step",),
                                     attrs={"units": "s", "long_name": "simulated time at the end of the step"})
    data["step_phase"] = xr.DataArray(np.concatenate(rec.step_phase) if rec.step_phase else np.zeros(0, np.int32),
                                      dims=("step",), attrs={"units": "1", "long_name": "protocol phase index"})
    for i, name in enumerate(sim.log_names):
        data[name] = xr.DataArray(rows[:, i].astype(np.float32 if name not in ("v_avg",) else np.float64),
                                  dims=("step",),
                                  attrs={"units": sim.log_units[i], "long_name": name.replace("_", " ")})
    data["cfl"] = xr.DataArray((rows[:, sim.log_names.index("v_max")] * dt / cfg.physics.fluid_spacing
                                ).astype(np.float32), dims=("step",),
                               attrs={"units": "1", "long_name": "CFL number v_max dt / (2 r) (diagnostic)"})
    data["frame_time"] = xr.DataArray(np.asarray(rec.frame_time), dims=("frame",),
                                      attrs={"units": "s", "long_name": "simulated time of the snapshot frame"})
    data["frame_phase"] = xr.DataArray(np.asarray(rec.frame_phase, dtype=np.int32), dims=("frame",),
                                       attrs={"units": "1", "long_name": "protocol phase index"})
    for f in rec.fields:
        units, long_name, comps = SNAPSHOT_FIELDS[f]
        empty = np.zeros((0, scene.n_fluid) + ((3,) if comps == 3 else ()))
        stack = np.stack(rec.frames[f]) if rec.frames[f] else empty
        dims = ("frame", "particle", "component") if comps == 3 else ("frame", "particle")
        data[f] = xr.DataArray(stack, dims=dims, attrs={"units": units, "long_name": long_name})
    ds = xr.Dataset(data, coords={"component": ["x", "y", "z"]} if any(
        SNAPSHOT_FIELDS[f][2] == 3 for f in rec.fields) else None)
    iters = {}
    for name in sim.solver.stats_names:
        if name.endswith("_iterations") and n_steps:
            col = rows[:, sim.log_names.index(name)]
            iters[name] = {"mean": float(col.mean()), "max": int(col.max())}
    ds.attrs.update({
        "schema_version": SCHEMA_VERSION,
        "title": f"sphbench run: {cfg.experiment} {cfg.variant} with {cfg.solver}+{cfg.boundary}".replace("  ", " "),
        "solver": cfg.solver,
        "boundary": cfg.boundary,
        "experiment": cfg.experiment,
        "variant": cfg.variant,
        "method": f"{cfg.boundary.upper()}+{cfg.solver.upper()}",
        "config": json.dumps(cfg.normalized(), sort_keys=True),
        "config_hash": run.config_hash,
        "versions": json.dumps(run.versions, sort_keys=True),
        "citations": json.dumps({"solver": run.solver_cls.citation, "boundary": run.boundary_cls.citation,
                                 "experiment": run.experiment_cls.citation}),
        "device": run.device,
        "device_name": sim.device_name(),
        "n_fluid": scene.n_fluid,
        "n_boundary": scene.n_boundary,
        "phases": json.dumps(phase_info),
        "solver_iterations": json.dumps(iters),
        "scene_info": json.dumps(scene.info),
        "particle_mass": cfg.physics.fluid_mass,
        "support_radius": cfg.physics.support_radius,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    })
    return ds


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
        "config_hash": a.get("config_hash"),
        "device": a.get("device_name"),
        "steps": int(a.get("steps", 0)),
        "simulated_time_s": float(a.get("simulated_time_s", 0.0)),
        "wall_time_s": float(a.get("wall_time_s", 0.0)),
        "steps_per_second": float(a.get("steps_per_second", 0.0)),
        "solver_iterations": json.loads(a.get("solver_iterations", "{}")),
        "phases": json.loads(a.get("phases", "[]")),
        "metrics": {k: {"value": v[0], "units": v[1]} for k, v in scalar_metrics(ds).items()},
    }
