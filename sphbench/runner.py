"""One run (or a batch of runs that share a solver, boundary method and protocol), end to end:
config -> plugins -> scene(s) -> simulation -> protocol -> run file(s) -> metrics.

The runner only wires things: the protocol (sphbench.protocol) says what the phases, probes and frames
are, the simulation advances them on the device (sphbench.core.simulation), and the recorder
(sphbench.recorder) appends to the run files chunk by chunk. Between chunks the host does what only it
can: the relaxation criterion, actions that need it (removing a wall), instability checks per world,
frames. A world that blows up (non-finite values, density error or speed past a bound, a particle
leaving its domain, a neighbour-list overflow) is frozen and recorded as unstable; the others go on.

A run's status (attribute ``status``): ``unstable`` when every world blew up; ``incomplete`` when a phase
that the experiment declares ``must_trigger`` ended at its cap (or not at all) in a world that did not
blow up (the push never reached its speed, the particle never reached the wall: the protocol did not
happen, whatever its metrics say); ``capped`` when a relaxation hit relaxation.max_time; else ``ok``.
``incomplete`` and ``capped`` name the phase and the reason in ``unreached_phase`` and
``unreached_reason`` (both "" otherwise). A file still being written (or left by an interrupted run) is
``<name>.nc.partial`` with status ``partial`` (sphbench.store). After each sync of it the runner writes a
checkpoint next to it, from which the next run of the same config continues after a kill (sphbench.resume).

A batch puts the worlds of several runs into one simulation (independent worlds, one launch for all);
each run still gets its own file, and the result is the same as running them one by one, to float
tolerance (neighbour order in sums may differ).
"""

from __future__ import annotations

import functools
import json
import os
import socket
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

import sphbench
from sphbench.config import RunConfig
from sphbench.errors import RunClaimedError, SphbenchError
from sphbench.protocol import Protocol, RelaxationMonitor
from sphbench.recorder import FRAME_FIELDS, RunWriter, partial_path
from sphbench.registry import Registry
from sphbench.scene import Scene, jittered
from sphbench.store import (
    PARTIAL_STATUS,
    SCHEMA_VERSION,
    claim_run,
    clear_stale_lock,
    lock_holder,
    open_run,
    read_run,
    release_run,
    run_path,
    stored_run,
)


@dataclass
class Progress:
    """What a progress view is told after every chunk.

    Attributes:
        phase: name of the phase the first unfinished world is in.
        sim_time: simulated time [s]; phase_time: time in that phase [s]; phase_limit: its length or cap [s].
        relaxation: the current relaxation measure |rel| (or rel) and its threshold, while relaxing.
        worlds_done, n_worlds: how many worlds have finished their protocol.
        steps_per_second, remaining_min, remaining_max, hold, hold_needed, relaxation_cap: what a time
        estimate needs (sphbench.cli.progress.estimate): the measured rate and the simulated time left.
    """

    phase: str
    sim_time: float
    phase_time: float
    phase_limit: float
    steps: int
    relaxation: float | None = None
    relaxation_threshold: float | None = None
    worlds_done: int = 0
    n_worlds: int = 1
    #: measured steps per wall-clock second (recent), None before two chunks; dt: the time step [s]
    steps_per_second: float | None = None
    dt: float = 0.0
    #: simulated time left of the protocol [s]: at least, and at most (None: no bound known)
    remaining_min: float | None = None
    remaining_max: float | None = None
    #: while relaxing: time the criterion has held so far and must hold [s], the relaxation's cap [s]
    hold: float | None = None
    hold_needed: float | None = None
    relaxation_cap: float | None = None
    relaxation_signed: bool = False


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


def _reused(path: Path, ds: xr.Dataset) -> RunResult:
    """The result of an up-to-date run file from the dataset its up-to-date check read (stored_run)."""
    return RunResult(path, skipped=True, status=ds.attrs.get("status", "ok"), summary=summarize(ds))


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
    #: the preset whose overrides made this config ("" if none applies; sphbench.presets): recorded in the
    #: run file, not part of its identity (the overrides are)
    preset: str = ""

    def experiment(self):
        return self.experiment_cls(self.experiment_cls.Config(**self.config.experiment_params))

    def protocol(self) -> Protocol:
        return self.experiment().protocol(self.config.physics, self.config.variant)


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
    """Validate a raw (TOML-layout) config and find its run file path. Imports only the selected plugins.
    The experiment's own physics (e.g. no gravity) applies on top of the defaults and under the user's
    settings, before the hash is taken."""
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
    overrides = exp_cls().physics_overrides(raw["variant"])
    if overrides:
        user = raw.get("physics", {})
        if not isinstance(user, dict):
            raise ConfigError(f"[physics] must be a table, got {user!r}")
        raw["physics"] = {**overrides, **user}
    cfg = build_run_config(raw, solver_cls, boundary_cls, exp_cls, registry.all_names())
    from sphbench.core.simulation import resolve_device

    try:
        device = resolve_device(cfg.device)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    protocol = exp_cls(exp_cls.Config(**cfg.experiment_params)).protocol(cfg.physics, cfg.variant)
    h = cfg.config_hash(device, extra={"protocol": protocol.identity()})
    versions = plugin_versions(registry, cfg)
    path = run_path(out_dir, cfg.experiment, cfg.variant, cfg.solver, cfg.boundary, h)
    warnings = preflight(raw, cfg, registry, solver_cls, boundary_cls, exp_cls, device, path)
    return ResolvedRun(cfg, solver_cls, boundary_cls, exp_cls, device, h, versions, path, warnings)


# -- the step plan of a protocol ---------------------------------------------------------------------
def step_plan(protocol: Protocol, physics, dt: float, relaxation_max: float):
    """Device tables of a protocol: probes, per-phase end conditions and accelerations, averaged fields."""
    from sphbench.core.phases import END_DURATION, END_HOST, END_TRIGGER, OPS
    from sphbench.core.simulation import CORE_PROBES, ProbeSpec, StepPlan

    probes = [ProbeSpec(p.name, p.quantity, p.reduction, p.units, p.long_name, p.group) for p in protocol.probes]
    names = [p[0] for p in CORE_PROBES] + [p.name for p in probes]
    n = len(protocol.phases)
    accel = np.zeros((n + 1, 3))
    gravity = np.tile(np.asarray(physics.gravity, dtype=np.float64), (n + 1, 1))
    plan = StepPlan(probes=probes, end_kind=[], duration=[], cap=[], trigger_probe=[], trigger_op=[],
                    trigger_value=[], mean_fields=tuple(sorted({f.name for f in protocol.frame_fields
                                                                if f.mode == "mean"})),
                    remove_escaped=protocol.escape == "remove",
                    spill_container=protocol.escape_container)
    a = np.zeros(3)
    g = np.asarray(physics.gravity, dtype=np.float64)
    for k, ph in enumerate(protocol.phases):
        for act in ph.actions:
            if act.kind == "set_acceleration":
                a = np.asarray(act.vector, dtype=np.float64)
            elif act.kind == "set_gravity":
                g = np.asarray(act.vector, dtype=np.float64)
        accel[k], gravity[k] = a, g
        steps = lambda seconds: max(1, int(round(seconds / dt)))  # noqa: E731
        if ph.duration is not None:
            plan.end_kind.append(END_DURATION)
            plan.duration.append(steps(ph.duration))
        elif ph.until is not None:
            plan.end_kind.append(END_TRIGGER)
            plan.duration.append(0)
        else:
            plan.end_kind.append(END_HOST)
            plan.duration.append(0)
        plan.cap.append(steps(ph.max_duration) if ph.until is not None and ph.max_duration else 0)
        plan.trigger_probe.append(names.index(ph.until.probe) if ph.until is not None else 0)
        plan.trigger_op.append(OPS[ph.until.op] if ph.until is not None else 0)
        plan.trigger_value.append(ph.until.value if ph.until is not None else 0.0)
    accel[n], gravity[n] = a, g
    plan.accel, plan.gravity = accel, gravity
    return plan


# -- execution -----------------------------------------------------------------------------------------
def execute(run: ResolvedRun, redo: bool = False, on_progress: Callable[[Progress], None] | None = None,
            on_phase: Callable[[str, float], None] | None = None,
            on_note: Callable[[str], None] | None = None) -> RunResult:
    """Run (or reuse) one resolved run and write its file."""
    return execute_batch([run], redo=redo, on_progress=on_progress, on_phase=on_phase, on_note=on_note)[0]


def _print_note(text: str) -> None:
    print(f"sphbench: {text}", file=sys.stderr, flush=True)


def execute_batch(runs: list[ResolvedRun], redo: bool = False, on_progress: Callable[[Progress], None] | None = None,
                  on_phase: Callable[[str, float], None] | None = None,
                  on_note: Callable[[str], None] | None = None) -> list[RunResult]:
    """Run (or reuse) several runs that can share one simulation: same experiment, solver, boundary method
    and parameters except the variant (see :func:`batch_key`). Up-to-date runs are reused; the others are
    claimed (so that a second sweep into the same store does not run them too) and simulated together,
    continuing from the checkpoint an interrupted run of the same batch left (sphbench.resume; not with
    ``redo``). ``on_note``: one-line notes (resumed, or why a partial file was not resumed); default stderr."""
    results: dict[int, RunResult] = {}
    todo: list[int] = []
    for k, run in enumerate(runs):
        stored = None if redo else stored_run(run.path, run.config_hash, run.versions)
        if stored is not None:
            clear_stale_lock(run.path)
            if lock_holder(run.path) is None:  # a run killed after publishing its file left its checkpoint
                from sphbench import resume

                resume.remove([run])
            results[k] = _reused(run.path, stored)  # one read of the file, not two
        else:
            todo.append(k)
    keys = {batch_key(runs[k]) for k in todo}
    if len(keys) > 1:
        raise SphbenchError("runs of one batch must share experiment, solver, boundary method and parameters")
    claimed = []
    try:
        for k in todo:
            claim = claim_run(runs[k].path)
            if claim is None:
                raise RunClaimedError(f"{runs[k].path} is being computed by another sphbench process "
                                      f"(lock {runs[k].path}.lock); wait for it or remove a stale lock", runs[k].path)
            claimed.append(claim)
        # another process may have finished a run between the check above and its claim: reuse that file
        for k in list(todo):
            stored = None if redo else stored_run(runs[k].path, runs[k].config_hash, runs[k].versions)
            if stored is not None:
                results[k] = _reused(runs[k].path, stored)
                todo.remove(k)
        if todo:
            batch = [runs[k] for k in todo]
            for k, res in zip(todo, _simulate(batch, on_progress, on_phase, redo, on_note or _print_note),
                              strict=True):
                results[k] = res
    finally:
        for c in claimed:
            release_run(c)
    return [results[k] for k in range(len(runs))]


def batch_key(run: ResolvedRun) -> str:
    """Runs with equal keys can be worlds of one simulation (their configs differ in the variant only)."""
    d = run.config.identity(run.device)
    d.pop("variant", None)
    d.pop("recording", None)
    return json.dumps(d, sort_keys=True)


@dataclass
class _World:
    status: str = "ok"
    reason: str = ""
    unstable_step: int = -1
    monitor: RelaxationMonitor | None = None
    relax_phase: int = -1
    #: trigger phase -> its probe's value on the step at which the phase ended at its cap
    capped_probe: dict[int, float] = field(default_factory=dict)


@dataclass
class _File:
    run: ResolvedRun
    worlds: range
    particles: tuple[int, int]
    writer: RunWriter
    done_step: int | None = None
    last_logged: int = 0
    snapshots_taken: set = field(default_factory=set)


def _simulate(runs: list[ResolvedRun], on_progress, on_phase, redo: bool = False,
              on_note: Callable[[str], None] = _print_note) -> list[RunResult]:
    from sphbench import resume
    from sphbench.core.simulation import Simulation

    cfg = runs[0].config
    physics, numerics = cfg.physics, cfg.numerics
    dt = physics.time_step
    experiments = [r.experiment() for r in runs]
    protocol = runs[0].protocol()
    scenes = [_initial_scene(e, r) for e, r in zip(experiments, runs, strict=True)]
    scene = scenes[0] if len(scenes) == 1 else Scene.concat(scenes, gap=3.0 * physics.support_radius)
    world_offsets = np.cumsum([0] + [s.n_worlds for s in scenes])
    plan = step_plan(protocol, physics, dt, cfg.relaxation.max_time)
    snap_steps = max(1, int(round((cfg.recording.snapshot_interval or protocol.snapshot_interval) / dt)))
    check_steps = max(1, int(round(cfg.relaxation.check_interval / dt)))
    chunk_cap = max(numerics.log_interval, 1)
    numerics = numerics.model_copy(update={"log_interval": chunk_cap})
    solver = runs[0].solver_cls(runs[0].solver_cls.Config(**cfg.solver_params))
    boundary = runs[0].boundary_cls(runs[0].boundary_cls.Config(**cfg.boundary_params))
    sim = Simulation(scene, physics, numerics, solver, boundary, device=runs[0].device, plan=plan)
    t_prepare = time.perf_counter()
    sim.prepare()
    prepare_s = time.perf_counter() - t_prepare
    stats = None
    if protocol.frame_stats:
        from sphbench.core.framestats import FrameStats

        stats = FrameStats(protocol.frame_stats, sim._probe_inputs, sim.model.fluid_ranges, sim.device)
    n_phases = len(protocol.phases)
    worlds = [_World() for _ in range(sim.n_worlds)]
    ranges = sim.model.fluid_ranges

    def open_files() -> list[_File]:
        out = []
        for k, run in enumerate(runs):
            w0, w1 = int(world_offsets[k]), int(world_offsets[k + 1])
            p0, p1 = int(ranges[w0, 0]), int(ranges[w1 - 1, 1])
            pw = scene.fluid_worlds()[p0:p1] - w0
            attrs = _static_attrs(run, scene, scenes[k], sim, protocol)
            writer = RunWriter(run.path, range(w0, w1), (p0, p1), pw, sim.log_names, sim.log_units,
                               sim.log_long_names, protocol.frame_fields, protocol.frame_stats, attrs,
                               cfg.recording.compression)
            out.append(_File(run, range(w0, w1), (p0, p1), writer))
        return out

    ck_arrays = sim.checkpoint_arrays()
    start = _begin(runs, experiments, sim, protocol, worlds, ck_arrays, open_files, redo, on_note)
    files, step, actions_done = start.files, start.step, start.actions_done
    wall, phase_wall, phase_steps, resumed_at = start.wall, start.phase_wall, start.phase_steps, start.resumed_at
    restored = start.resumed
    state = sim.phases.snapshot()
    _host_actions(sim, protocol, state, actions_done)
    max_steps = _global_cap(protocol, cfg, dt)
    announced: set[int] = set()
    rate = _Rate()
    last_flush = last_checkpoint = time.perf_counter()
    checkpoint_cost = 0.0
    sync_every = sync_interval()

    def write_checkpoint() -> float:
        t = time.perf_counter()
        meta = _host_meta(runs, step, state["phase"], sim._mean_steps, worlds, files, actions_done, wall,
                          phase_wall, phase_steps, resumed_at)
        resume.save_checkpoint(resume.checkpoint_path(runs[0].path), meta,
                               {name: arr.numpy() for name, arr in ck_arrays.items()})
        return time.perf_counter() - t

    if restored:
        for f in files:
            f.writer.flush()
        write_checkpoint()  # the new partial files hold the old records now: the old ones can go
        for run in runs:
            resume.source_path(run.path).unlink(missing_ok=True)
    try:
        if step == 0 and _recording(protocol, state["phase"], range(sim.n_worlds)):
            _take_frame(sim, protocol, files, stats, state, step, dt)
        while True:
            phase = state["phase"]
            live = [w for w in range(sim.n_worlds) if phase[w] < n_phases and worlds[w].status == "ok"]
            if not live or step >= max_steps:
                break
            first = min(live, key=lambda w: phase[w])
            if on_phase and int(phase[first]) not in announced:
                announced.add(int(phase[first]))
                on_phase(protocol.phases[int(phase[first])].name, step * dt)
            chunk = _plan_chunk(step, protocol, state, live, snap_steps, check_steps, chunk_cap, max_steps, dt,
                                cfg.relaxation.max_time)
            t_chunk = time.perf_counter()
            chunk_phase = protocol.phases[int(phase[first])].name
            sim.reset_log()
            t0 = time.perf_counter()
            sim.step(chunk)
            rows = sim.read_log(chunk)  # synchronises
            wall += time.perf_counter() - t0
            first_step = step + 1
            step += chunk
            state = sim.phases.snapshot()
            _check_worlds(sim, rows, first_step, state, worlds, cfg, protocol)
            _note_capped(protocol, state, rows, first_step, worlds, sim.log_names)
            for f in files:
                _append_rows(f, rows, first_step, state, dt, n_phases)
            # the frame comes before a relaxation ends here, so that the relaxed state is the last frame of it
            if step % snap_steps == 0 and _recording(protocol, state["phase"], range(sim.n_worlds), worlds):
                _take_frame(sim, protocol, files, stats, state, step, dt)
            relaxed = _relaxation(protocol, state, rows, live, worlds, step, check_steps, cfg.relaxation.max_time, dt)
            if relaxed:
                sim.phases.end_phase(relaxed)
                state = sim.phases.snapshot()
                _save_relaxed_states(runs, experiments, files, sim, protocol, relaxed, state)
            _host_actions(sim, protocol, state, actions_done)
            # wall time per phase, recording and host work included (what a phase costs end to end)
            phase_wall[chunk_phase] = phase_wall.get(chunk_phase, 0.0) + time.perf_counter() - t_chunk
            phase_steps[chunk_phase] = phase_steps.get(chunk_phase, 0) + chunk
            now = time.perf_counter()
            if now - last_flush >= sync_every or relaxed:
                for f in files:  # how far it got, for `sphbench show` of a partial file
                    f.writer.set_attrs({"steps": step, "simulated_time_s": step * dt})
                    f.writer.flush()
                last_flush = now
                # a checkpoint after the sync (never counting more than is on disk), at most about 5 % of the
                # wall time, and always when a relaxation ended (the relaxed state is the costly part)
                since = now - last_checkpoint
                if since >= 20.0 * checkpoint_cost and (relaxed or since >= sync_every):
                    checkpoint_cost = write_checkpoint()
                    last_checkpoint = time.perf_counter()
            rate.add(now, step)
            if on_progress:
                on_progress(_progress(protocol, state, worlds, step, dt, cfg, rate.steps_per_second()))
        state = sim.phases.snapshot()
        # the final state, always, where the protocol records frames: also when no frame was due yet (961
        # impacts that all bounce off before the first 0.1 s frame), whose metrics read the last frame
        if _records_frames(protocol) and any(_needs_final_frame(f, step, dt) for f in files):
            _take_frame(sim, protocol, files, stats, state, step, dt, final=True)
    except BaseException:
        for f in files:
            f.writer.set_attrs({"status": PARTIAL_STATUS, "steps": step, "simulated_time_s": step * dt})
            f.writer.close()
        raise
    timing = {name: {"wall_s": phase_wall[name], "steps": phase_steps[name],
                     "steps_per_second": phase_steps[name] / phase_wall[name] if phase_wall[name] > 0 else 0.0}
              for name in phase_wall}
    results = [_finish(f, sim, protocol, worlds, state, step, dt, wall, prepare_s, runs, timing) for f in files]
    resume.remove(runs)  # published: nothing left to resume
    return results


@dataclass
class _Start:
    """Where a simulation starts: fresh (step 0, or after a reused relaxed state) or from a checkpoint."""

    files: list[_File]
    step: int
    actions_done: set[tuple[int, int]] = field(default_factory=set)
    wall: float = 0.0
    phase_wall: dict[str, float] = field(default_factory=dict)
    phase_steps: dict[str, int] = field(default_factory=dict)
    resumed_at: list[int] = field(default_factory=list)
    resumed: bool = False


def _begin(runs, experiments, sim, protocol: Protocol, worlds: list[_World], ck_arrays: dict, open_files,
           redo: bool, on_note: Callable[[str], None]) -> _Start:
    """Open the run files and put the simulation where it starts: at the checkpoint an interrupted run of
    this batch left (sphbench.resume), else at step 0 or after a stored relaxed state. Where a partial file
    cannot be resumed, one note says why and the run starts over."""
    from sphbench import resume

    cfg, dt = runs[0].config, runs[0].config.physics.time_step
    checkpoint, why = (None, "") if redo else resume.find(runs, ck_arrays)
    if why:
        on_note(why)
    if checkpoint is None:
        resume.remove(runs)
    else:
        for run in runs:  # keep the old partial files as the sources of the copy (a killed copy keeps them)
            if not resume.source_path(run.path).exists():
                os.replace(partial_path(run.path), resume.source_path(run.path))
    files = open_files()
    if checkpoint is not None:
        try:
            _adopt_checkpoint(checkpoint, files, runs)
        except resume.ResumeError as exc:
            on_note(f"starting over: cannot resume {runs[0].path.name}: {exc}")
            for f in files:
                f.writer.close()
            resume.remove(runs)
            files, checkpoint = open_files(), None
    if checkpoint is None:
        step = _reuse_relaxed_state(runs, experiments, files, sim, protocol, worlds)
        for w in worlds:
            w.monitor = RelaxationMonitor(cfg.relaxation, dt)
        return _Start(files, step)
    meta, step = checkpoint.meta, checkpoint.step
    _restore_simulation(sim, protocol, checkpoint, ck_arrays, meta)
    _restore_host(meta, worlds, files, cfg, dt)
    resumed_at = [int(s) for s in meta.get("resumed_at", [])] + [step]
    for f in files:
        f.writer.set_attrs({"resumed_at_steps": resumed_at})
    more = f" (and {len(runs) - 1} more)" if len(runs) > 1 else ""
    on_note(f"resuming {runs[0].path.name}{more} from its checkpoint at t = {step * dt:.4g} s (step {step}): "
            f"{_phase_names(protocol, meta)}")
    return _Start(files, step, {(int(w), int(p)) for w, p in meta["actions_done"]}, float(meta["wall"]),
                  dict(meta["phase_wall"]), dict(meta["phase_steps"]), resumed_at, resumed=True)


def _phase_names(protocol: Protocol, meta: dict[str, Any]) -> str:
    """Which phase(s) the worlds of a checkpoint are in, for the resume note."""
    names = sorted({protocol.phases[p].name if p < len(protocol.phases) else "done"
                    for p in meta.get("world_phase", [])})
    return "phase " + ", ".join(names) if names else "phase ?"


def _host_meta(runs, step: int, phase: np.ndarray, mean_steps: int, worlds: list[_World], files: list[_File],
               actions_done, wall: float, phase_wall: dict[str, float], phase_steps: dict[str, int],
               resumed_at: list[int]) -> dict[str, Any]:
    """The host's part of a checkpoint (sphbench.resume): JSON-friendly, floats exact."""
    from sphbench import resume

    return dict(resume.identity(runs), step=step, wall=wall, phase_wall=phase_wall, phase_steps=phase_steps,
                resumed_at=resumed_at, actions_done=sorted([int(w), int(p)] for w, p in actions_done),
                world_phase=[int(p) for p in phase], mean_steps=int(mean_steps),
                worlds=[{"status": w.status, "reason": w.reason, "unstable_step": w.unstable_step,
                         "relax_phase": w.relax_phase,
                         "capped_probe": [[int(p), float(v)] for p, v in w.capped_probe.items()],
                         "monitor": w.monitor.state() if w.monitor is not None else None} for w in worlds],
                files=[{"done_step": f.done_step, "last_logged": f.last_logged,
                        "snapshots_taken": sorted([ph, float(t)] for ph, t in f.snapshots_taken),
                        "counts": f.writer.counts(), "last_frame_time": f.writer.last_frame_time} for f in files])


def _adopt_checkpoint(ck, files: list[_File], runs) -> bool:
    """Copy the old partial files' records (up to the checkpoint's counters) into the new ones."""
    from sphbench import resume

    for f, run, info in zip(files, runs, ck.meta["files"], strict=True):
        try:
            f.writer.adopt(resume.source_path(run.path), info["counts"], info["last_frame_time"])
        except Exception as exc:  # a partial file that reads but does not copy: damaged
            raise resume.ResumeError(f"copying {resume.source_path(run.path).name} failed "
                                     f"({type(exc).__name__}: {exc})") from None
    return True


def _restore_simulation(sim, protocol: Protocol, ck, arrays: dict, meta: dict[str, Any]) -> None:
    """Device state as the checkpoint saw it: the host actions done are applied again first (a removed wall:
    boundary volumes and what the boundary method derives from them), then every checkpoint array."""
    for w, p in sorted((int(w), int(p)) for w, p in meta["actions_done"]):
        for act in protocol.phases[p].actions if p < len(protocol.phases) else ():
            if act.kind == "remove_boundary":
                sim.remove_boundary_group(act.group, [w])
    for name, arr in arrays.items():
        arr.assign(ck.arrays[name])
    sim._mean_steps = int(meta.get("mean_steps", 0))


def _restore_host(meta: dict[str, Any], worlds: list[_World], files: list[_File], cfg: RunConfig, dt: float) -> None:
    for w, info in zip(worlds, meta["worlds"], strict=True):
        w.status, w.reason, w.unstable_step = info["status"], info["reason"], int(info["unstable_step"])
        w.relax_phase = int(info["relax_phase"])
        w.capped_probe = {int(p): float(v) for p, v in info["capped_probe"]}
        w.monitor = (RelaxationMonitor.restore(cfg.relaxation, dt, info["monitor"]) if info["monitor"] is not None
                     else RelaxationMonitor(cfg.relaxation, dt))
    for f, info in zip(files, meta["files"], strict=True):
        f.done_step = None if info["done_step"] is None else int(info["done_step"])
        f.last_logged = int(info["last_logged"])
        f.snapshots_taken = {(ph, float(t)) for ph, t in info["snapshots_taken"]}


#: wall-clock seconds between syncs of the incomplete run file to disk: an interrupted run keeps its
#: frames up to the last sync; syncing after every 10-step chunk cost more than the steps of small scenes
FLUSH_INTERVAL_S = 2.0


def sync_interval() -> float:
    """Seconds between syncs (and checkpoints): FLUSH_INTERVAL_S, or SPHBENCH_SYNC_INTERVAL where set (a
    machine that is often killed may want them closer; tests do)."""
    try:
        return max(0.0, float(os.environ.get("SPHBENCH_SYNC_INTERVAL", FLUSH_INTERVAL_S)))
    except ValueError:
        return FLUSH_INTERVAL_S


def _initial_scene(exp, run: ResolvedRun) -> Scene:
    """The experiment's scene, with its fluid jittered where the experiment's config asks for it."""
    scene = exp.build_scene(run.config.physics, run.config.variant)
    jitter = _jitter_of(exp)
    if jitter is not None and jitter[0] > 0:
        scene = jittered(scene, jitter[0] * run.config.physics.fluid_spacing, jitter[1])
    return scene


def _jitter_of(exp) -> tuple[float, int] | None:
    """(jitter as a fraction of the fluid spacing, seed) of an experiment with jittered starts, else None."""
    from sphbench.api import JitteredConfig

    cfg = getattr(exp, "config", None)
    return (float(cfg.jitter), int(cfg.jitter_seed)) if isinstance(cfg, JitteredConfig) else None


def _global_cap(protocol: Protocol, cfg: RunConfig, dt: float) -> int:
    """No protocol runs longer than the sum of its phases' lengths or caps (relaxation: max_time)."""
    total = 0.0
    for ph in protocol.phases:
        if ph.duration is not None:
            total += ph.duration
        elif ph.until_relaxed:
            total += cfg.relaxation.max_time
        else:
            total += ph.max_duration if ph.max_duration else cfg.relaxation.max_time
    return int(round(total / dt)) + 1


def _needs_final_frame(f: _File, step: int, dt: float) -> bool:
    """Whether a file's last frame is older than its end (the step its last world finished, or now)."""
    end = (f.done_step if f.done_step is not None else step) * dt
    return not f.writer.n_frames or f.writer.last_frame_time < end - 0.5 * dt


def _records_frames(protocol: Protocol) -> bool:
    """Whether the protocol takes frames at all (a recorded phase, and fields or statistics to record)."""
    return any(ph.record for ph in protocol.phases) and bool(protocol.frame_fields or protocol.frame_stats)


def _note_capped(protocol: Protocol, state, rows: np.ndarray, first_step: int, worlds: list[_World],
                 names: list[str]) -> None:
    """Keep, per world, the trigger probe's value on the step at which a trigger phase ended at its cap
    in this chunk (row k of ``rows`` is step first_step + k): what an incomplete run's reason reports."""
    last = first_step + rows.shape[0] - 1
    for p, ph in enumerate(protocol.phases):
        if ph.until is None:
            continue
        col = names.index(ph.until.probe)
        for w in np.nonzero(state["capped"][:, p] > 0)[0]:
            ended = int(state["ended_at"][w, p])
            if p not in worlds[w].capped_probe and first_step <= ended <= last:
                worlds[w].capped_probe[p] = float(rows[ended - first_step, w, col])


def _recording(protocol: Protocol, phase: np.ndarray, worlds, status: list[_World] | None = None) -> bool:
    n = len(protocol.phases)
    return any(phase[w] < n and protocol.phases[int(phase[w])].record and (status is None or status[w].status == "ok")
               for w in worlds)


def _plan_chunk(step: int, protocol: Protocol, state, live: list[int], snap_steps: int, check_steps: int,
                cap: int, max_steps: int, dt: float, relax_max: float) -> int:
    """Steps until the next thing the host must do: a frame, a relaxation check, the end of a phase whose
    length the host knows, the log's capacity or the protocol's end."""
    limit = min(cap, max_steps - step, snap_steps - step % snap_steps)
    phase, start = state["phase"], state["phase_start"]
    for w in live:
        ph = protocol.phases[int(phase[w])]
        elapsed = step - int(start[w])
        if ph.until_relaxed:
            limit = min(limit, check_steps - elapsed % check_steps)
        elif ph.duration is not None:
            remaining = max(1, int(round(ph.duration / dt))) - elapsed
            if remaining > 0:
                limit = min(limit, remaining)
    return max(1, limit)


def _check_worlds(sim, rows: np.ndarray, first_step: int, state, worlds: list[_World], cfg: RunConfig,
                  protocol: Protocol) -> None:
    """Mark worlds that blew up in this chunk: frozen, recorded as unstable with the reason and the step. Where
    the protocol takes escaped particles out, a world fails only when more than ``escape_limit`` of its
    particles have left."""
    names = sim.log_names
    col = {n: i for i, n in enumerate(names)}
    sizes = np.diff(sim.model.fluid_ranges, axis=1)[:, 0]
    overflow = sim.neighbor_overflow()
    failed = state["failed"]
    num = cfg.numerics
    removed_bounds = (protocol.escape_limit * sizes.astype(float) if protocol.escape == "remove"
                      else np.full(sizes.shape, np.inf))
    # the bounds on step-log columns, once: (column, bound per world, reason with {v} and {w})
    limits = (
        ("n_outside", np.full(sizes.shape, 0.5), "{v:.0f} particle(s) left the domain"),
        ("n_removed", removed_bounds, "{v:.0f} particle(s) left the domain, more than escape_limit = "
                                      f"{protocol.escape_limit:g} of the world's {{n}}"),
        ("v_max", np.full(sizes.shape, num.max_speed),
         f"particle speed {{v:.3g}} m/s exceeds numerics.max_speed = {num.max_speed:g} m/s"),
        ("density_error_mean", np.full(sizes.shape, num.unstable_density_error),
         f"mean density error {{v:.3g}} exceeds numerics.unstable_density_error = {num.unstable_density_error:g}"),
    )
    # one pass over all worlds picks the suspects; the reason is then worked out world by world (961 worlds
    # examined one at a time cost as much host time as their steps)
    with np.errstate(invalid="ignore"):
        over = {name: rows[:, :, col[name]] > bound for name, bound, _ in limits}  # (steps, worlds)
        suspect = (failed > 0) | (overflow > 0) | ~np.all(np.isfinite(rows), axis=(0, 2))
        for hit in over.values():
            suspect |= hit.any(axis=0)
    bad = []
    for w in np.nonzero(suspect)[0]:
        info = worlds[w]
        if info.status != "ok":
            continue
        r = rows[:, w, :]
        reason, at = "", -1
        if failed[w] > 0:
            reason, at = "non-finite values (NaN or inf) in particle data", int(failed[w])
        elif not np.all(np.isfinite(r)):
            reason, at = "non-finite values (NaN or inf) in the step log", first_step + int(
                np.argmax(~np.all(np.isfinite(r), axis=1)))
        elif overflow[w] > 0:
            reason, at = f"neighbour list overflow ({int(overflow[w])} neighbours; extreme compression)", first_step
        else:
            for name, _, text in limits:
                steps = np.nonzero(over[name][:, w])[0]
                if steps.size:
                    reason = text.format(v=r[steps[0], col[name]], n=int(sizes[w]))
                    at = first_step + int(steps[0])
                    break
        if reason:
            info.status, info.reason, info.unstable_step = "unstable", reason, at
            bad.append(int(w))
    sim.phases.mark_failed(bad)


def _append_rows(f: _File, rows: np.ndarray, first_step: int, state, dt: float, n_phases: int) -> None:
    """Append the chunk's rows up to the step at which the file's last world finished."""
    if f.done_step is not None:
        return
    ended = state["ended_at"][f.worlds.start:f.worlds.stop, n_phases - 1]
    phase = state["phase"][f.worlds.start:f.worlds.stop]
    failed = state["failed"][f.worlds.start:f.worlds.stop]
    upto = rows.shape[0]
    finished = (phase >= n_phases) | (failed > 0)
    if np.all(finished):
        last = max([int(e) for e in ended if e >= 0] + [int(s) for s in failed if s > 0] + [first_step - 1])
        upto = max(0, min(upto, last - first_step + 1))
        f.done_step = last
    f.writer.append_steps(rows[:upto, f.worlds.start:f.worlds.stop, :], first_step, dt)


def _relaxation(protocol: Protocol, state, rows: np.ndarray, live: list[int], worlds: list[_World], step: int,
                check_steps: int, max_time: float, dt: float) -> list[int]:
    """Feed the relaxation monitors; return the worlds whose relaxation phase ends now (criterion met, at a
    check step of the phase, or cap reached)."""
    out = []
    phase, start = state["phase"], state["phase_start"]
    for w in live:
        p = int(phase[w])
        if p >= len(protocol.phases) or not protocol.phases[p].until_relaxed or worlds[w].status != "ok":
            continue
        info = worlds[w]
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


def _host_actions(sim, protocol: Protocol, state, done: set[tuple[int, int]]) -> None:
    """Apply each world's host actions (removing boundary groups) once, when it enters the phase."""
    phase = state["phase"]
    for w in range(sim.n_worlds):
        p = int(phase[w])
        if p >= len(protocol.phases) or (w, p) in done:
            continue
        done.add((w, p))
        for act in protocol.phases[p].actions:
            if act.kind == "remove_boundary":
                sim.remove_boundary_group(act.group, [w])


def _take_frame(sim, protocol: Protocol, files: list[_File], stats, state, step: int, dt: float,
                final: bool = False) -> None:
    """A frame for every file whose worlds are still running (``final``: for every file whose last frame is
    older than its end, at its end: its worlds are frozen since, so the frame shows the state they ended in)."""
    every = {x.name for x in protocol.frame_fields if not x.at}
    due = {x.name for f in files for x in protocol.frame_fields
           if x.at and _due_snapshots(f, protocol, x, state, step, dt)}
    fields = _frame_arrays(sim, protocol, every | due)
    phase = state["phase"]
    for f in files:
        if not final and f.done_step is not None and f.done_step < step:
            continue
        if final and not _needs_final_frame(f, step, dt):
            continue
        at = f.done_step if final and f.done_step is not None else step
        a, b = f.particles
        per = {k: v[a:b] for k, v in fields.items()}
        st = {}
        if stats is not None:
            blocks = [stats.compute(w) for w in f.worlds]
            st = {s.name: np.stack([blk[s.name] for blk in blocks]) for s in protocol.frame_stats}
        f.writer.append_frame(at * dt, phase[f.worlds.start:f.worlds.stop], per, st)
        _take_snapshots(f, protocol, fields, state, step, dt)


def _due_snapshots(f: _File, protocol: Protocol, fld, state, step: int, dt: float) -> list[tuple[str, float]]:
    """The snapshots of the field ``fld`` (one with ``at`` times) due for file ``f`` at ``step``: the listed
    times after its phase's start that have passed and were not taken yet (none before the phase starts)."""
    p = protocol.phase_index(fld.phase)
    started = 0 if p == 0 else int(state["ended_at"][f.worlds.start, p - 1])
    if p > 0 and started < 0:
        return []
    return [(fld.phase, t) for t in fld.at
            if (fld.phase, t) not in f.snapshots_taken and step >= started + int(round(t / dt))]


def _take_snapshots(f: _File, protocol: Protocol, fields, state, step: int, dt: float) -> None:
    """Whole fields recorded once per listed time after a phase's start (first frame at or after it)."""
    for fld in [x for x in protocol.frame_fields if x.at]:
        for key in _due_snapshots(f, protocol, fld, state, step, dt):
            f.snapshots_taken.add(key)
            a, b = f.particles
            f.writer.append_snapshot(step * dt, {k: v[a:b] for k, v in fields.items()})


def _frame_arrays(sim, protocol: Protocol, names: set[str]) -> dict[str, np.ndarray]:
    """Host copies of the frame fields in ``names`` (one synchronisation). Fields kept only for a
    snapshot are copied only when one is due: copying a whole dam break's positions and velocities at
    every frame cost as much as the steps between frames."""
    means = sim.take_means() if any(f.mode == "mean" for f in protocol.frame_fields) else {}
    st = sim.state
    out: dict[str, np.ndarray] = {}
    v = st.v.numpy() if names & {"velocity", "speed"} else None
    for f in protocol.frame_fields:
        if f.name in out or f.name not in names:
            continue
        if f.name == "position":
            out[f.name] = st.x64.numpy()
        elif f.name == "velocity":
            out[f.name] = v
        elif f.name == "speed":
            out[f.name] = np.linalg.norm(v, axis=1)
        elif f.name in ("pressure", "density"):
            out[f.name] = means[f.name] if f.mode == "mean" else (st.pressure if f.name == "pressure"
                                                                   else st.rho).numpy()
        elif f.name == "boundary_distance":
            out[f.name] = _boundary_distance(sim, protocol.boundary_distance_range * sim.physics.support_radius)
        else:
            raise ValueError(f"unknown frame field {f.name!r}; allowed: {sorted(FRAME_FIELDS)}")
    removed = sim.removed_mask() if out else None  # no copy off the device for a frame without fields
    if removed is not None and removed.any():  # taken out of the simulation: parked, not part of the fluid
        out = {k: np.where(removed.reshape((-1,) + (1,) * (v.ndim - 1)), np.nan, v) for k, v in out.items()}
    return out


def _boundary_distance(sim, limit: float) -> np.ndarray:
    """Distance of every fluid particle to the nearest active boundary sample of its world, capped at
    ``limit`` [m] (positions placed at the world origins, which keep worlds farther apart than that)."""
    from scipy.spatial import cKDTree

    m = sim.model
    x = sim.state.x64.numpy() + sim.scene.origins()[sim.scene.fluid_worlds()]
    if m.n_boundary == 0:
        return np.full(x.shape[0], limit)
    active = m.b_active.numpy().astype(bool)
    xb = sim.scene.boundary_x[active] + sim.scene.origins()[m.boundary_world_host[active]]
    if xb.shape[0] == 0:
        return np.full(x.shape[0], limit)
    d, _ = cKDTree(xb).query(x, distance_upper_bound=limit)
    return np.minimum(d, limit)


class _Rate:
    """Steps per wall-clock second over the last ``span`` seconds of stepping (what the estimates use: the
    rate now, not the average since the start, which a slow first chunk or an earlier phase would skew)."""

    def __init__(self, span: float = 60.0) -> None:
        self.span = span
        self.marks: deque[tuple[float, int]] = deque()

    def add(self, t: float, step: int) -> None:
        self.marks.append((t, step))
        while len(self.marks) > 2 and t - self.marks[1][0] >= self.span:
            self.marks.popleft()

    def steps_per_second(self) -> float | None:
        if len(self.marks) < 2:
            return None
        (t0, s0), (t1, s1) = self.marks[0], self.marks[-1]
        return (s1 - s0) / (t1 - t0) if t1 > t0 and s1 > s0 else None


def _remaining(protocol: Protocol, p: int, elapsed: float, cfg: RunConfig, monitor: RelaxationMonitor | None,
               dt: float) -> tuple[float, float | None]:
    """(at least, at most or None for no bound) simulated seconds left of a world's protocol, in phase ``p``
    for ``elapsed`` seconds. A fixed phase counts its length; a relaxation at least what the criterion still
    needs (the window and lag not yet seen, then the hold still missing, rounded up to the check grid) and at
    most its cap; a trigger phase at least nothing and at most its cap."""
    rel = cfg.relaxation
    lo = hi = 0.0
    for k in range(p, len(protocol.phases)):
        ph = protocol.phases[k]
        t = elapsed if k == p else 0.0
        if ph.duration is not None:
            lo += max(0.0, ph.duration - t)
            hi += max(0.0, ph.duration - t)
        elif ph.until_relaxed:
            held = monitor.held * dt if k == p and monitor is not None else 0.0
            need = max(0.0, rel.window + rel.lag - t) + max(0.0, rel.hold - held)
            grid = rel.check_interval
            lo += min(max(0.0, rel.max_time - t), np.ceil((t + need) / grid - 1e-9) * grid - t if need else 0.0)
            hi += max(0.0, rel.max_time - t)
        else:
            hi += max(0.0, (ph.max_duration or rel.max_time) - t)
    return lo, hi


def _progress(protocol: Protocol, state, worlds: list[_World], step: int, dt: float, cfg: RunConfig,
              steps_per_second: float | None = None) -> Progress:
    n = len(protocol.phases)
    phase, start = state["phase"], state["phase_start"]
    live = [w for w in range(len(worlds)) if phase[w] < n and worlds[w].status == "ok"]
    done = len(worlds) - len(live)
    if not live:
        return Progress("done", step * dt, 0.0, 0.0, step, worlds_done=done, n_worlds=len(worlds),
                        steps_per_second=steps_per_second, dt=dt, remaining_min=0.0, remaining_max=0.0)
    w = min(live, key=lambda k: phase[k])
    ph = protocol.phases[int(phase[w])]
    limit = ph.duration or (cfg.relaxation.max_time if ph.until_relaxed else (ph.max_duration or 0.0))
    rel = worlds[w].monitor.last_rel if ph.until_relaxed and worlds[w].monitor else None
    # the estimate follows the world with the most left (at least), which the run waits for
    spans = [_remaining(protocol, int(phase[k]), (step - int(start[k])) * dt, cfg, worlds[k].monitor, dt)
             for k in live]
    lo = max(s[0] for s in spans)
    hi = max(s[1] for s in spans)
    mon = worlds[w].monitor if ph.until_relaxed else None
    return Progress(ph.name, step * dt, (step - int(start[w])) * dt, limit, step,
                    relaxation=None if rel is None or not np.isfinite(rel) else rel,
                    relaxation_threshold=cfg.relaxation.delta if ph.until_relaxed else None,
                    worlds_done=done, n_worlds=len(worlds), steps_per_second=steps_per_second, dt=dt,
                    remaining_min=lo, remaining_max=hi,
                    hold=mon.held * dt if mon is not None else None,
                    hold_needed=cfg.relaxation.hold if ph.until_relaxed else None,
                    relaxation_cap=cfg.relaxation.max_time if ph.until_relaxed else None,
                    relaxation_signed=cfg.relaxation.sign == "signed")


# -- relaxed states --------------------------------------------------------------------------------------
def _state_keys(runs, experiments, protocol: Protocol):
    from sphbench.states import state_key

    if not protocol.phases[0].until_relaxed:
        return None
    keys = []
    for run, exp in zip(runs, experiments, strict=True):
        sk = exp.scene_key(run.config.physics, run.config.variant)
        if sk is None:
            return None
        jitter = _jitter_of(exp)
        if jitter is not None and jitter[0] > 0:  # a jittered start relaxes to a state of its own
            sk = dict(sk, jitter=jitter[0], jitter_seed=jitter[1])
        keys.append(state_key(sk, run.config, run.device.split(":")[0], run.versions))
    return keys


def _reuse_relaxed_state(runs, experiments, files: list[_File], sim, protocol: Protocol, worlds) -> int:
    """If every run of the batch has a stored relaxed state, load them and start after the relaxation;
    returns the step to continue from (0 if nothing was reused)."""
    from sphbench.states import load_state, state_path

    keys = _state_keys(runs, experiments, protocol)
    if keys is None or protocol.phases[0].record:  # a recorded relaxation is itself the measurement
        return 0
    loaded = [load_state(state_path(r.path.parent.parent, k)) for r, k in zip(runs, keys, strict=True)]
    if any(s is None for s in loaded) or len({int(s[1]["step"]) for s in loaded}) != 1:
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


def _save_relaxed_states(runs, experiments, files: list[_File], sim, protocol: Protocol, relaxed: list[int],
                         state) -> None:
    from sphbench.states import save_state, state_path

    keys = _state_keys(runs, experiments, protocol)
    if keys is None:
        return
    arrays = sim.persistent_arrays()
    host = None
    branges = sim.model.boundary_ranges
    for f, key in zip(files, keys, strict=True):
        if not any(w in relaxed for w in f.worlds) or int(state["phase"][f.worlds.start]) != 1:
            continue
        if any(int(state["phase"][w]) < 1 for w in f.worlds):
            continue
        host = host or {name: arr.numpy() for name, (_, arr) in arrays.items()}
        a, b = f.particles
        c, d = int(branges[f.worlds.start, 0]), int(branges[f.worlds.stop - 1, 1])
        data = {name: (host[name][a:b] if index == "fluid" else host[name][c:d])
                for name, (index, _) in arrays.items()}
        w = f.worlds.start
        ended = int(state["ended_at"][w, 0])
        attrs = {"step": ended, "key": key, "source": str(f.run.path),
                 "relaxation": {"relaxation_time": ended * sim.physics.time_step,
                                "capped": bool(ended >= int(round(f.run.config.relaxation.max_time
                                                                  / sim.physics.time_step)))}}
        save_state(state_path(f.run.path.parent.parent, key), data, attrs)


# -- finishing a file ----------------------------------------------------------------------------------
def _static_attrs(run: ResolvedRun, scene: Scene, own: Scene, sim, protocol: Protocol) -> dict[str, Any]:
    cfg = run.config
    return {
        "schema_version": SCHEMA_VERSION,
        "title": f"sphbench run: {cfg.experiment} {cfg.variant} with {cfg.solver}+{cfg.boundary}".replace("  ", " "),
        "source": f"sphbench {sphbench.__version__}",
        "solver": cfg.solver,
        "boundary": cfg.boundary,
        "experiment": cfg.experiment,
        "variant": cfg.variant,
        "method": f"{cfg.boundary.upper()}+{cfg.solver.upper()}",
        "config": json.dumps(cfg.normalized(), sort_keys=True),
        "protocol": json.dumps(protocol.model_dump(mode="json"), sort_keys=True),
        "config_hash": run.config_hash,
        "preset": run.preset,
        "versions": json.dumps(run.versions, sort_keys=True),
        "citations": json.dumps({"solver": run.solver_cls.citation, "boundary": run.boundary_cls.citation,
                                 "experiment": run.experiment_cls.citation}),
        "device": run.device,
        "device_name": sim.device_name(),
        "n_fluid": own.n_fluid,
        "n_boundary": own.n_boundary,
        "n_worlds": own.n_worlds,
        "batched_with": scene.n_worlds - own.n_worlds,
        "scene_info": json.dumps(own.info),
        "particle_mass": cfg.physics.fluid_mass,
        "support_radius": cfg.physics.support_radius,
        "time_step": cfg.physics.time_step,
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _phase_info(protocol: Protocol, state, w: int, dt: float, relax_cap_steps: int,
                reused: bool) -> list[dict[str, Any]]:
    out = []
    start = 0
    for p, ph in enumerate(protocol.phases):
        ended = int(state["ended_at"][w, p])
        info: dict[str, Any] = {"name": ph.name, "start_step": start, "start_time": start * dt}
        if ended >= 0:
            info.update(end_step=ended, end_time=ended * dt, duration=(ended - start) * dt)
        if ph.until_relaxed and ended >= 0:
            info["relaxation_time"] = (ended - start) * dt
            info["capped"] = bool(ended - start >= relax_cap_steps)
            info["reused"] = reused
        if ph.until is not None and ended >= 0:
            info["capped"] = bool(state["capped"][w, p])
        out.append(info)
        if ended < 0:
            break
        start = ended
    return out


def _finish(f: _File, sim, protocol: Protocol, worlds: list[_World], state, step: int, dt: float, wall: float,
            prepare_s: float, runs, timing: dict[str, dict[str, float]]) -> RunResult:
    run = f.run
    cfg = run.config
    relax_cap = int(round(cfg.relaxation.max_time / dt))
    reused = bool(f.last_logged)
    infos = [_phase_info(protocol, state, w, dt, relax_cap, reused) for w in f.worlds]
    statuses = [worlds[w].status for w in f.worlds]
    unstable = [w for w in f.worlds if worlds[w].status != "ok"]
    status = "unstable" if len(unstable) == len(f.worlds) else "ok"
    relax_names = {ph.name for ph in protocol.phases if ph.until_relaxed}
    capped = any(i.get("capped") for info in infos for i in info if i["name"] in relax_names)
    unreached = ("", "", "")
    if status == "ok":
        # a must-trigger phase at its cap makes the run incomplete, a relaxation at its cap capped; a capped
        # trigger phase that the protocol allows (an impact still in contact after its time) changes nothing
        ok = [k for k, w in enumerate(f.worlds) if worlds[w].status == "ok"]
        unreached = _unreached(protocol, [infos[k] for k in ok], [worlds[f.worlds[k]] for k in ok], ok,
                               len(f.worlds), cfg, reused, sim.log_names, sim.log_units, sim.log_long_names)
        status = unreached[0] or status
    steps = f.done_step if f.done_step is not None else step
    first = worlds[unstable[0]] if unstable else None
    iters = {}
    for name in sim.solver.stats_names:
        if name.endswith("_iterations") and f.writer.n_steps:
            col = f.writer.log_column(name)
            iters[name] = {"mean": float(np.mean(col)), "max": int(np.max(col))}
    removed = sim.removed_mask()
    a, b = f.particles
    removed_per_world = (np.bincount(sim.scene.fluid_worlds()[a:b][removed[a:b]] - f.worlds.start,
                                     minlength=len(f.worlds)).tolist() if removed is not None else [0] * len(f.worlds))
    f.writer.set_attrs({
        "status": status,
        "escape": protocol.escape,
        "escape_limit": protocol.escape_limit,
        "removed_particles": removed_per_world,
        "unstable_reason": first.reason if first else "",
        "unstable_step": first.unstable_step if first else -1,
        "unstable_worlds": len(unstable),
        "unreached_phase": unreached[1],
        "unreached_reason": unreached[2],
        "world_status": statuses,
        "phases": infos[0],
        "world_phases": infos if len(infos) > 1 else [],
        "relaxation_capped": int(capped),
        "wall_time_s": wall,
        "prepare_time_s": prepare_s,
        "steps": steps,
        "simulated_time_s": steps * dt,
        "steps_per_second": step / wall if wall > 0 else 0.0,
        "graph": "captured" if sim.graph is not None else f"eager ({sim.graph_error or 'graph off'})",
        "phase_timing": timing,
        "solver_iterations": iters,
        "frames": f.writer.n_frames,
        # kernel launches per step and per sweep, where counted (SPHBENCH_COUNT_LAUNCHES; sphbench bench sets it)
        "launches": sim.launch_summary({k.removesuffix("_iterations"): v["mean"] for k, v in iters.items()}) or "",
    })
    f.writer.close()
    metrics_ok = status != "unstable"
    if metrics_ok:
        # lazily: the metrics read the variables they need, not the whole step log and every frame
        with xr.open_dataset(f.writer.partial, engine="netcdf4") as ds:
            metrics = run.experiment().metrics(ds).load()
        write_metrics(f.writer.partial, metrics)
    _write_stability(f.writer.partial, sim.solver.convergence_limits())
    path = f.writer.publish()
    with open_run(path) as ds:
        return RunResult(path, skipped=False, status=status, summary=summarize(ds))


def _unreached(protocol: Protocol, infos: list[list[dict[str, Any]]], worlds: list[_World], ids: list[int],
               n_worlds: int, cfg: RunConfig, reused: bool, names: list[str], units: list[str],
               long_names: list[str]) -> tuple[str, str, str]:
    """(status, phase, reason) of the worlds that did not blow up (``infos``: their phase records, ``ids``
    their indices in the file): ``incomplete`` with the first must-trigger phase that one of them left at
    its cap or never left; else ``capped`` with a relaxation that hit its cap; else ("", "", ""). The
    reason names every such phase, in order."""
    missed = []  # (phase, index of the first world that missed it, how many did)
    for p, ph in enumerate(protocol.phases):
        if ph.must_trigger or ph.until_relaxed:
            who = [k for k, info in enumerate(infos) if _missed(info, ph.name)]
            if who:
                missed.append((p, who[0], len(who)))
    texts = []
    for p, k, count in missed:
        ph = protocol.phases[p]
        why = (_relax_reason(worlds[k], cfg, reused) if ph.until_relaxed
               else _trigger_reason(ph, _missed_record(infos[k], ph.name), worlds[k].capped_probe.get(p), names,
                                    units, long_names))
        where = f" ({count} of {n_worlds} worlds; shown: world {ids[k]})" if n_worlds > 1 else ""
        texts.append(f"{ph.name}: {why}{where}")
    trig = [p for p, _, _ in missed if protocol.phases[p].must_trigger]
    if trig:
        return "incomplete", protocol.phases[trig[0]].name, "; ".join(texts)
    if missed:
        return "capped", protocol.phases[missed[0][0]].name, "; ".join(texts)
    return "", "", ""


def _missed_record(info: list[dict[str, Any]], name: str) -> dict[str, Any] | None:
    return next((i for i in info if i["name"] == name), None)


def _missed(info: list[dict[str, Any]], name: str) -> bool:
    """Whether a world's phase records show the phase ``name`` capped, not ended, or never begun (an
    earlier phase never ended)."""
    rec = _missed_record(info, name)
    return rec is None or "end_step" not in rec or bool(rec.get("capped"))


def _trigger_reason(ph, rec: dict[str, Any] | None, value: float | None, names: list[str], units: list[str],
                    long_names: list[str]) -> str:
    """Why a trigger phase did not happen (``rec``: its phase record, None if it never began): the probe's
    value when its cap ended it, against what the trigger needs."""
    tr = ph.until
    col = names.index(tr.probe)
    unit = "" if units[col] in ("", "1") else f" {units[col]}"
    needs = f"needs {tr.probe} {tr.op} {tr.value:.4g}{unit} ({long_names[col]})"
    if rec is None:
        return f"never began (an earlier phase did not end), {needs}"
    if "end_step" not in rec:
        return f"did not end by the end of the run, {needs}"
    got = f"{tr.probe} = {value:.3g}{unit} " if value is not None else ""
    return f"{got}after the {ph.max_duration:g} s cap, {needs}"


def _relax_reason(world: _World, cfg: RunConfig, reused: bool) -> str:
    """Why a relaxation hit its cap: the last value of the criterion's measure against what it needs."""
    rel = cfg.relaxation
    form = "rel" if rel.sign == "signed" else "|rel|"
    needs = f"needs {form} < {rel.delta:g} held for {rel.hold:g} s"
    if reused:
        return f"the reused relaxed state hit the {rel.max_time:g} s cap (relaxation.max_time), {needs}"
    last = world.monitor.last_rel if world.monitor is not None else float("nan")
    now = f"{form} = {last:.3g} at the end, " if np.isfinite(last) else ""
    return f"not relaxed within the {rel.max_time:g} s cap (relaxation.max_time), {now}{needs}"


def _write_stability(path: Path, limits: dict[str, tuple[float, int]]) -> None:
    """The run's stability class at the default bounds (sphbench.stability, what ``stress`` computes), as the
    attributes ``stability``, ``stability_detectors`` (comma-separated) and ``stability_reason``: so that
    ``run``, ``matrix`` and ``stress`` tell one story about one file (an ``ok`` run can still be degraded by
    energy growth, penetration, ...)."""
    import netCDF4

    from sphbench.stability import Bounds, classify

    with xr.open_dataset(path, engine="netcdf4") as ds:
        c = classify(ds, Bounds(), limits)
    with netCDF4.Dataset(path, "a") as nc:
        nc.setncatts({"stability": c.state, "stability_detectors": ",".join(c.fired), "stability_reason": c.reason})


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
        "removed_particles": int(sum(_json(a.get("removed_particles", "[]")) or [])),
        "relaxation_capped": bool(a.get("relaxation_capped", 0)),
        "resumed_at_steps": _json(a.get("resumed_at_steps", "[]")) or [],
        "config_hash": a.get("config_hash"),
        "device": a.get("device_name"),
        "steps": int(a.get("steps", 0)),
        "simulated_time_s": float(a.get("simulated_time_s", 0.0)),
        "wall_time_s": float(a.get("wall_time_s", 0.0)),
        "steps_per_second": float(a.get("steps_per_second", 0.0)),
        "solver_iterations": _json(a.get("solver_iterations", "{}")),
        **({"launches": _json(a["launches"])} if a.get("launches") else {}),  # where counted
        "phases": _json(a.get("phases", "[]")),
        "metrics": {k: {"value": v[0], "units": v[1]} for k, v in scalar_metrics(ds).items()},
    }


def _json(value):
    try:
        return json.loads(value) if isinstance(value, str) else value
    except ValueError:
        return value


__all__ = ["Progress", "ResolvedRun", "RunResult", "execute", "execute_batch", "partial_path", "resolve"]
