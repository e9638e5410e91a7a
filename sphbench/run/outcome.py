"""A finished run file: its static attributes, its phases' records, its status (ok, unstable, incomplete,
capped, with the phase and the reason it did not happen), its metrics and stability class; then published."""

from __future__ import annotations

import json
import os
import socket
import time
from typing import TYPE_CHECKING, Any

import numpy as np

import sphbench
from sphbench.config import RunConfig
from sphbench.protocol import Protocol
from sphbench.run.health import write_stability
from sphbench.run.resolve import ResolvedRun
from sphbench.run.result import RunResult, summarize, write_metrics
from sphbench.run.state import RunFile, WorldState
from sphbench.scene import Scene
from sphbench.store import SCHEMA_VERSION, open_run

if TYPE_CHECKING:
    pass


def static_attrs(run: ResolvedRun, scene: Scene, own: Scene, sim, protocol: Protocol) -> dict[str, Any]:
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
        "citations": json.dumps(
            {
                "solver": run.solver_cls.citation,
                "boundary": run.boundary_cls.citation,
                "experiment": run.experiment_cls.citation,
            }
        ),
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


def phase_info(
    protocol: Protocol, state, w: int, dt: float, relax_cap_steps: int, reused: bool
) -> list[dict[str, Any]]:
    out = []
    start = 0
    for p, ph in enumerate(protocol.phases):
        ended = int(state.ended_at[w, p])
        info: dict[str, Any] = {"name": ph.name, "start_step": start, "start_time": start * dt}
        if ended >= 0:
            info.update(end_step=ended, end_time=ended * dt, duration=(ended - start) * dt)
        if ph.until_relaxed and ended >= 0:
            info["relaxation_time"] = (ended - start) * dt
            info["capped"] = bool(ended - start >= relax_cap_steps)
            info["reused"] = reused
        if ph.until is not None and ended >= 0:
            info["capped"] = bool(state.capped[w, p])
        out.append(info)
        if ended < 0:
            break
        start = ended
    return out


def finish_file(
    f: RunFile,
    sim,
    protocol: Protocol,
    worlds: list[WorldState],
    state,
    step: int,
    dt: float,
    wall: float,
    prepare_s: float,
    runs,
    timing: dict[str, dict[str, float]],
) -> RunResult:
    run = f.run
    cfg = run.config
    relax_cap = int(round(cfg.relaxation.max_time / dt))
    reused = bool(f.last_logged)
    infos = [phase_info(protocol, state, w, dt, relax_cap, reused) for w in f.worlds]
    statuses = [worlds[w].status for w in f.worlds]
    unstable = [w for w in f.worlds if worlds[w].status != "ok"]
    status = "unstable" if len(unstable) == len(f.worlds) else "ok"
    relax_names = {ph.name for ph in protocol.phases if ph.until_relaxed}
    capped = any(i.get("capped") for info in infos for i in info if i["name"] in relax_names)
    not_reached = ("", "", "")
    if status == "ok":
        # a must-trigger phase at its cap makes the run incomplete, a relaxation at its cap capped; a capped
        # trigger phase that the protocol allows (an impact still in contact after its time) changes nothing
        ok = [k for k, w in enumerate(f.worlds) if worlds[w].status == "ok"]
        not_reached = unreached(
            protocol,
            [infos[k] for k in ok],
            [worlds[f.worlds[k]] for k in ok],
            ok,
            len(f.worlds),
            cfg,
            reused,
            sim.log_names,
            sim.log_units,
            sim.log_long_names,
        )
        status = not_reached[0] or status
    steps = f.done_step if f.done_step is not None else step
    first = worlds[unstable[0]] if unstable else None
    iters = {}
    for name in sim.solver.stats_names:
        if name.endswith("_iterations") and f.writer.n_steps:
            col = f.writer.log_column(name)
            iters[name] = {"mean": float(np.mean(col)), "max": int(np.max(col))}
    removed = sim.removed_mask()
    a, b = f.particles
    removed_per_world = (
        np.bincount(sim.scene.fluid_worlds()[a:b][removed[a:b]] - f.worlds.start, minlength=len(f.worlds)).tolist()
        if removed is not None
        else [0] * len(f.worlds)
    )
    f.writer.set_attrs(
        {
            "status": status,
            "escape": protocol.escape,
            "escape_limit": protocol.escape_limit,
            "removed_particles": removed_per_world,
            "unstable_reason": first.reason if first else "",
            "unstable_code": first.code if first else "",
            "unstable_step": first.unstable_step if first else -1,
            "unstable_worlds": len(unstable),
            "unreached_phase": not_reached[1],
            "unreached_reason": not_reached[2],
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
        }
    )
    f.writer.close()
    metrics_ok = status != "unstable"
    if metrics_ok:
        # lazily: the metrics read the variables they need, not the whole step log and every frame
        with open_run(f.writer.partial) as ds:
            metrics = run.experiment().metrics(ds).load()
        write_metrics(f.writer.partial, metrics)
    write_stability(f.writer.partial, sim.solver.convergence_limits())
    path = f.writer.publish()
    with open_run(path) as ds:
        return RunResult(path, skipped=False, status=status, summary=summarize(ds))


def unreached(
    protocol: Protocol,
    infos: list[list[dict[str, Any]]],
    worlds: list[WorldState],
    ids: list[int],
    n_worlds: int,
    cfg: RunConfig,
    reused: bool,
    names: list[str],
    units: list[str],
    long_names: list[str],
) -> tuple[str, str, str]:
    """(status, phase, reason) of the worlds that did not blow up (``infos``: their phase records, ``ids``
    their indices in the file): ``incomplete`` with the first must-trigger phase that one of them left at
    its cap or never left; else ``capped`` with a relaxation that hit its cap; else ("", "", ""). The
    reason names every such phase, in order."""
    misses = []  # (phase, index of the first world that missed it, how many did)
    for p, ph in enumerate(protocol.phases):
        if ph.must_trigger or ph.until_relaxed:
            who = [k for k, info in enumerate(infos) if missed(info, ph.name)]
            if who:
                misses.append((p, who[0], len(who)))
    texts = []
    for p, k, count in misses:
        ph = protocol.phases[p]
        why = (
            relax_reason(worlds[k], cfg, reused)
            if ph.until_relaxed
            else trigger_reason(
                ph, missed_record(infos[k], ph.name), worlds[k].capped_probe.get(p), names, units, long_names
            )
        )
        where = f" ({count} of {n_worlds} worlds; shown: world {ids[k]})" if n_worlds > 1 else ""
        texts.append(f"{ph.name}: {why}{where}")
    trig = [p for p, _, _ in misses if protocol.phases[p].must_trigger]
    if trig:
        return "incomplete", protocol.phases[trig[0]].name, "; ".join(texts)
    if misses:
        return "capped", protocol.phases[misses[0][0]].name, "; ".join(texts)
    return "", "", ""


def missed_record(info: list[dict[str, Any]], name: str) -> dict[str, Any] | None:
    return next((i for i in info if i["name"] == name), None)


def missed(info: list[dict[str, Any]], name: str) -> bool:
    """Whether a world's phase records show the phase ``name`` capped, not ended, or never begun (an
    earlier phase never ended)."""
    rec = missed_record(info, name)
    return rec is None or "end_step" not in rec or bool(rec.get("capped"))


def trigger_reason(
    ph, rec: dict[str, Any] | None, value: float | None, names: list[str], units: list[str], long_names: list[str]
) -> str:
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


def relax_reason(world: WorldState, cfg: RunConfig, reused: bool) -> str:
    """Why a relaxation hit its cap: the last value of the criterion's measure against what it needs."""
    rel = cfg.relaxation
    form = "rel" if rel.sign == "signed" else "|rel|"
    needs = f"needs {form} < {rel.delta:g} held for {rel.hold:g} s"
    if reused:
        return f"the reused relaxed state hit the {rel.max_time:g} s cap (relaxation.max_time), {needs}"
    last = world.monitor.last_rel if world.monitor is not None else float("nan")
    now = f"{form} = {last:.3g} at the end, " if np.isfinite(last) else ""
    return f"not relaxed within the {rel.max_time:g} s cap (relaxation.max_time), {now}{needs}"
