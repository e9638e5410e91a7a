"""How a protocol becomes steps: the device tables of its phases (:func:`step_plan`), the scene it starts
from, the most steps it may take and the length of the next chunk (the steps until the host must act)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sphbench.config import RunConfig
from sphbench.protocol import Protocol
from sphbench.scene import Scene, jittered

if TYPE_CHECKING:
    from sphbench.run.resolve import ResolvedRun


def step_plan(protocol: Protocol, physics, dt: float, relaxation_max: float):
    """Device tables of a protocol: probes, per-phase end conditions and accelerations, averaged fields."""
    from sphbench.core.phases import END_DURATION, END_HOST, END_TRIGGER, OPS
    from sphbench.core.simulation import ProbeSpec, StepPlan
    from sphbench.protocol import CORE_PROBES

    probes = [ProbeSpec(p.name, p.quantity, p.reduction, p.units, p.long_name, p.group) for p in protocol.probes]
    names = [p[0] for p in CORE_PROBES] + [p.name for p in probes]
    n = len(protocol.phases)
    accel = np.zeros((n + 1, 3))
    gravity = np.tile(np.asarray(physics.gravity, dtype=np.float64), (n + 1, 1))
    plan = StepPlan(
        probes=probes,
        end_kind=[],
        duration=[],
        cap=[],
        trigger_probe=[],
        trigger_op=[],
        trigger_value=[],
        mean_fields=tuple(sorted({f.name for f in protocol.frame_fields if f.mode == "mean"})),
        remove_escaped=protocol.escape == "remove",
        spill_container=protocol.escape_container,
    )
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


def initial_scene(exp, run: ResolvedRun) -> Scene:
    """The experiment's scene, with its fluid jittered where the experiment's config asks for it."""
    scene = exp.build_scene(run.config.physics, run.config.variant)
    jitter = jitter_of(exp)
    if jitter is not None and jitter[0] > 0:
        scene = jittered(scene, jitter[0] * run.config.physics.fluid_spacing, jitter[1])
    return scene


def jitter_of(exp) -> tuple[float, int] | None:
    """(jitter as a fraction of the fluid spacing, seed) of an experiment with jittered starts, else None."""
    from sphbench.api import JitteredConfig

    cfg = getattr(exp, "config", None)
    return (float(cfg.jitter), int(cfg.jitter_seed)) if isinstance(cfg, JitteredConfig) else None


def global_cap(protocol: Protocol, cfg: RunConfig, dt: float) -> int:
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


def plan_chunk(
    step: int,
    protocol: Protocol,
    state,
    live: list[int],
    snap_steps: int,
    check_steps: int,
    cap: int,
    max_steps: int,
    dt: float,
    relax_max: float,
) -> int:
    """Steps until the next thing the host must do: a frame, a relaxation check, the end of a phase whose
    length the host knows, the log's capacity or the protocol's end."""
    limit = min(cap, max_steps - step, snap_steps - step % snap_steps)
    phase, start = state.phase, state.phase_start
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
