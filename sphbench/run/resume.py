"""Resuming an interrupted run from what it left on disk.

While a run is computed, the run session syncs its ``<name>.nc.partial`` file every few seconds
(sphbench.run.session.FLUSH_INTERVAL_S) and, right after such a sync, writes a *checkpoint* next to it,
``<name>.nc.partial.resume``: the whole simulation state at that step (every device array a step reads
that is not static, :meth:`sphbench.core.simulation.Simulation.checkpoint_arrays`), the protocol's state
(per-world phase, phase start, the steps phases ended at, caps, failures), the host's state (each world's
relaxation monitor, status and capped-trigger values, host actions done, frames and snapshots taken,
wall time so far) and the recorder's position (steps, frames and snapshots written). The checkpoint is
written to a temporary file and renamed over the old one, so a kill (SIGKILL too) leaves either the
previous checkpoint or the new one, never half of one; the counters it holds never exceed what the
partial file had synced before it was written.

The next run of the same config (same config hash, same versions of sphbench, Warp and the plugins,
same batch of runs, same checkpoint schema) continues from the checkpoint: its new partial file gets the
old one's data up to the checkpoint's counters (what came after them is dropped and recomputed), the
device arrays get their saved values, and the chunk loop goes on from the saved step. Each step then
does what the uninterrupted run's step did: on the CPU the result is bit-identical (tests/test_resume.py).
Anything else (no checkpoint, another config or version, a damaged or unreadable checkpoint or partial
file, ``--redo``) starts over at t = 0, and says why in one line.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import netCDF4
import numpy as np

from sphbench.atomic import atomic_path
from sphbench.config import RunConfig
from sphbench.protocol import Protocol, RelaxationMonitor
from sphbench.run.recorder import partial_path
from sphbench.run.relaxed import reuse_relaxed_state
from sphbench.run.state import RunFile, WorldState

#: changes whenever what a checkpoint holds changes: an older checkpoint is not resumed
RESUME_SCHEMA = 1


class ResumeError(Exception):
    """Why a checkpoint cannot be resumed (the run starts over)."""


def checkpoint_path(run_path: Path) -> Path:
    """The checkpoint of the batch whose first run file is ``run_path`` (``<name>.nc.partial.resume``)."""
    return Path(str(run_path) + ".partial.resume")


def source_path(run_path: Path) -> Path:
    """Where a resumed run keeps the old partial file while it copies it (``<name>.nc.partial.old``)."""
    return Path(str(run_path) + ".partial.old")


@dataclass
class Checkpoint:
    """A loaded checkpoint: ``meta`` (JSON: identity, host state, recorder counters), ``arrays`` (device
    arrays by name, host copies)."""

    path: Path
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray]

    @property
    def step(self) -> int:
        return int(self.meta["step"])


def identity(runs) -> dict[str, Any]:
    """What a checkpoint must match to be resumed: the schema and the batch (each run's file, config hash
    and versions)."""
    return {
        "schema": RESUME_SCHEMA,
        "runs": [{"path": _name(r.path), "config_hash": r.config_hash, "versions": r.versions} for r in runs],
    }


def _name(path: Path) -> str:
    """A run file's name within its store (``<experiment>/<file>``): a store moved elsewhere still resumes."""
    return "/".join(Path(path).parts[-2:])


def save_checkpoint(path: Path, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    """Write a checkpoint atomically (sphbench.atomic: a kill leaves the previous checkpoint or this one)."""
    # one mapping of every entry (in the same order): unpacking only the arrays beside ``__meta__`` made
    # numpy's stubs take a key for savez's ``allow_pickle`` flag
    entries: dict[str, Any] = {"__meta__": np.array(json.dumps(meta)), **{f"a:{k}": v for k, v in arrays.items()}}
    with atomic_path(Path(path)) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **entries)


def load_checkpoint(path: Path) -> Checkpoint:
    """Read a checkpoint; ResumeError if it is not readable."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["__meta__"]))
            arrays = {k[2:]: z[k] for k in z.files if k.startswith("a:")}
    except Exception as exc:  # a damaged file: any reader error
        raise ResumeError(f"its checkpoint {path.name} is unreadable ({type(exc).__name__}: {exc})") from None
    return Checkpoint(Path(path), meta, arrays)


def find(runs, out_arrays: dict[str, Any]) -> tuple[Checkpoint | None, str]:
    """The checkpoint the batch ``runs`` can resume from, or (None, why not): why is "" when there is
    nothing to resume (no partial file, no checkpoint), else one line saying why the run starts over.
    ``out_arrays``: the new simulation's checkpoint arrays (name -> warp array), whose shapes and types the
    checkpoint's must match."""
    path = checkpoint_path(runs[0].path)
    partials = [p for r in runs for p in (Path(str(r.path) + ".partial"), source_path(r.path)) if p.exists()]
    if not path.exists():
        if partials:
            return None, (
                f"starting over: {partials[0].name} has no resume checkpoint (written by an sphbench "
                "without resumption, or killed before its first sync)"
            )
        return None, ""
    try:
        ck = load_checkpoint(path)
        _check(ck, runs, out_arrays)
    except ResumeError as exc:
        return None, f"starting over: cannot resume {runs[0].path.name}: {exc}"
    return ck, ""


def _check(ck: Checkpoint, runs, out_arrays: dict[str, Any]) -> None:
    want = identity(runs)
    got = {k: ck.meta.get(k) for k in want}
    if got["schema"] != want["schema"]:
        raise ResumeError(f"checkpoint schema {got['schema']} (this sphbench writes {RESUME_SCHEMA})")
    got_runs = got["runs"] or []
    if [r["path"] for r in got_runs] != [r["path"] for r in want["runs"]]:
        raise ResumeError("it was computed in another batch of runs")
    for g, w in zip(got_runs, want["runs"], strict=True):
        if g["config_hash"] != w["config_hash"]:
            raise ResumeError("its config hash differs (another config)")
        if g["versions"] != w["versions"]:
            raise ResumeError(f"it was written by other versions ({g['versions']}, now {w['versions']})")
    for name, arr in out_arrays.items():
        saved = ck.arrays.get(name)
        now = arr.numpy()  # at resume time only: the simplest exact shape and element type
        if saved is None:
            raise ResumeError(f"device array {name} missing from the checkpoint")
        if saved.shape != now.shape or saved.dtype != now.dtype:
            raise ResumeError(
                f"device array {name} has shape {saved.shape} {saved.dtype}, the simulation {now.shape} {now.dtype}"
            )
    for r, f in zip(runs, ck.meta["files"], strict=True):
        src = source_path(r.path) if source_path(r.path).exists() else Path(str(r.path) + ".partial")
        check_partial(src, r.config_hash, f["counts"])


def check_partial(path: Path, config_hash: str, counts: dict[str, int]) -> None:
    """The partial file a checkpoint refers to: readable, of this config, holding at least the records the
    checkpoint counts (every variable along each record dimension, read in full: a damaged chunk fails)."""
    if not path.exists():
        raise ResumeError(f"its partial file {path.name} is gone")
    try:
        with netCDF4.Dataset(path, "r") as ds:
            if ds.getncattr("config_hash") != config_hash:
                raise ResumeError(f"{path.name} holds another config (hash {ds.getncattr('config_hash')[:12]})")
            for dim, n in counts.items():
                if len(ds.dimensions[dim]) < n:
                    raise ResumeError(
                        f"{path.name} holds {len(ds.dimensions[dim])} records along {dim}, the checkpoint counts {n}"
                    )
            for var in ds.variables.values():
                if var.dimensions and var.dimensions[0] in counts and counts[var.dimensions[0]]:
                    var[: counts[var.dimensions[0]]]
    except ResumeError:
        raise
    except Exception as exc:  # HDF5 / netCDF errors of a file cut short by a kill
        raise ResumeError(f"its partial file {path.name} is damaged ({type(exc).__name__}: {exc})") from None


def remove(runs) -> None:
    """Remove a batch's checkpoint and the old partial files a resume copied from."""
    checkpoint_path(runs[0].path).unlink(missing_ok=True)
    for r in runs:
        source_path(r.path).unlink(missing_ok=True)


@dataclass
class Start:
    """Where a simulation starts: fresh (step 0, or after a reused relaxed state) or from a checkpoint."""

    files: list[RunFile]
    step: int
    actions_done: set[tuple[int, int]] = field(default_factory=set)
    wall: float = 0.0
    phase_wall: dict[str, float] = field(default_factory=dict)
    phase_steps: dict[str, int] = field(default_factory=dict)
    resumed_at: list[int] = field(default_factory=list)
    resumed: bool = False


def begin(
    runs,
    experiments,
    sim,
    protocol: Protocol,
    worlds: list[WorldState],
    ck_arrays: dict,
    open_files,
    redo: bool,
    on_note: Callable[[str], None],
) -> Start:
    """Open the run files and put the simulation where it starts: at the checkpoint an interrupted run of
    this batch left (sphbench.run.resume), else at step 0 or after a stored relaxed state. Where a partial file
    cannot be resumed, one note says why and the run starts over."""
    cfg, dt = runs[0].config, runs[0].config.physics.time_step
    checkpoint, why = (None, "") if redo else find(runs, ck_arrays)
    if why:
        on_note(why)
    if checkpoint is None:
        remove(runs)
    else:
        for run in runs:  # keep the old partial files as the sources of the copy (a killed copy keeps them)
            if not source_path(run.path).exists():
                os.replace(partial_path(run.path), source_path(run.path))
    files = open_files()
    if checkpoint is not None:
        try:
            adopt_checkpoint(checkpoint, files, runs)
        except ResumeError as exc:
            on_note(f"starting over: cannot resume {runs[0].path.name}: {exc}")
            for f in files:
                f.writer.close()
            remove(runs)
            files, checkpoint = open_files(), None
    if checkpoint is None:
        step = reuse_relaxed_state(runs, experiments, files, sim, protocol, worlds)
        for w in worlds:
            w.monitor = RelaxationMonitor(cfg.relaxation, dt)
        return Start(files, step)
    meta, step = checkpoint.meta, checkpoint.step
    restore_simulation(sim, protocol, checkpoint, ck_arrays, meta)
    restore_host(meta, worlds, files, cfg, dt)
    resumed_at = [int(s) for s in meta.get("resumed_at", [])] + [step]
    for f in files:
        f.writer.set_attrs({"resumed_at_steps": resumed_at})
    more = f" (and {len(runs) - 1} more)" if len(runs) > 1 else ""
    on_note(
        f"resuming {runs[0].path.name}{more} from its checkpoint at t = {step * dt:.4g} s (step {step}): "
        f"{phase_names(protocol, meta)}"
    )
    return Start(
        files,
        step,
        {(int(w), int(p)) for w, p in meta["actions_done"]},
        float(meta["wall"]),
        dict(meta["phase_wall"]),
        dict(meta["phase_steps"]),
        resumed_at,
        resumed=True,
    )


def phase_names(protocol: Protocol, meta: dict[str, Any]) -> str:
    """Which phase(s) the worlds of a checkpoint are in, for the resume note."""
    names = sorted(
        {protocol.phases[p].name if p < len(protocol.phases) else "done" for p in meta.get("world_phase", [])}
    )
    return "phase " + ", ".join(names) if names else "phase ?"


def host_meta(
    runs,
    step: int,
    phase: np.ndarray,
    mean_steps: int,
    worlds: list[WorldState],
    files: list[RunFile],
    actions_done,
    wall: float,
    phase_wall: dict[str, float],
    phase_steps: dict[str, int],
    resumed_at: list[int],
) -> dict[str, Any]:
    """The host's part of a checkpoint (sphbench.run.resume): JSON-friendly, floats exact."""
    return dict(
        identity(runs),
        step=step,
        wall=wall,
        phase_wall=phase_wall,
        phase_steps=phase_steps,
        resumed_at=resumed_at,
        actions_done=sorted([int(w), int(p)] for w, p in actions_done),
        world_phase=[int(p) for p in phase],
        mean_steps=int(mean_steps),
        worlds=[
            {
                "status": w.status,
                "code": w.code,
                "reason": w.reason,
                "unstable_step": w.unstable_step,
                "relax_phase": w.relax_phase,
                "capped_probe": [[int(p), float(v)] for p, v in w.capped_probe.items()],
                "monitor": w.monitor.state() if w.monitor is not None else None,
            }
            for w in worlds
        ],
        files=[
            {
                "done_step": f.done_step,
                "last_logged": f.last_logged,
                "snapshots_taken": sorted([ph, float(t)] for ph, t in f.snapshots_taken),
                "counts": f.writer.counts(),
                "last_frame_time": f.writer.last_frame_time,
            }
            for f in files
        ],
    )


def adopt_checkpoint(ck, files: list[RunFile], runs) -> bool:
    """Copy the old partial files' records (up to the checkpoint's counters) into the new ones."""
    for f, run, info in zip(files, runs, ck.meta["files"], strict=True):
        try:
            f.writer.adopt(source_path(run.path), info["counts"], info["last_frame_time"])
        except Exception as exc:  # a partial file that reads but does not copy: damaged
            raise ResumeError(f"copying {source_path(run.path).name} failed ({type(exc).__name__}: {exc})") from None
    return True


def restore_simulation(sim, protocol: Protocol, ck, arrays: dict, meta: dict[str, Any]) -> None:
    """Device state as the checkpoint saw it: the host actions done are applied again first (a removed wall:
    boundary volumes and what the boundary method derives from them), then every checkpoint array."""
    for w, p in sorted((int(w), int(p)) for w, p in meta["actions_done"]):
        for act in protocol.phases[p].actions if p < len(protocol.phases) else ():
            if act.kind == "remove_boundary":
                sim.remove_boundary_group(act.group, [w])
    for name, arr in arrays.items():
        arr.assign(ck.arrays[name])
    sim._mean_steps = int(meta.get("mean_steps", 0))


def restore_host(
    meta: dict[str, Any], worlds: list[WorldState], files: list[RunFile], cfg: RunConfig, dt: float
) -> None:
    for w, info in zip(worlds, meta["worlds"], strict=True):
        w.status, w.reason, w.unstable_step = info["status"], info["reason"], int(info["unstable_step"])
        w.code = str(info.get("code", ""))
        w.relax_phase = int(info["relax_phase"])
        w.capped_probe = {int(p): float(v) for p, v in info["capped_probe"]}
        w.monitor = (
            RelaxationMonitor.restore(cfg.relaxation, dt, info["monitor"])
            if info["monitor"] is not None
            else RelaxationMonitor(cfg.relaxation, dt)
        )
    for f, info in zip(files, meta["files"], strict=True):
        f.done_step = None if info["done_step"] is None else int(info["done_step"])
        f.last_logged = int(info["last_logged"])
        f.snapshots_taken = {(ph, float(t)) for ph, t in info["snapshots_taken"]}
