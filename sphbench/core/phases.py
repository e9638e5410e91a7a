"""The protocol's phases on the device, per world: which phase each world is in, when it started, and the
end conditions that the device evaluates inside the captured step.

A phase ends (per world) by one of:
- ``host``: the host decides (the relaxation criterion, evaluated on the step log between chunks);
- ``duration``: a number of steps since the phase started;
- ``trigger``: a probe of this step compared with a threshold (e.g. mean x velocity >= 0.99 m/s), with an
  optional cap in steps. The comparison runs after the step's integration, so the next phase starts with
  the next step: "accelerate until 1 +- 0.01 m/s" stops on the exact step, with no host sync.
The step at which each world left each phase is latched on the device. A world that has left its last
phase, or failed, is frozen: its particles stop moving and solves leave it out.

Per-phase actions that the device can apply are tables indexed by the phase: the external acceleration and
gravity every fluid particle of the world feels. Actions that need the host (removing a wall) are applied
between chunks, at host-ended phase boundaries only (checked when the protocol is built).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

END_HOST, END_DURATION, END_TRIGGER = 0, 1, 2
OPS = {">=": 0, "<=": 1, ">": 2, "<": 3}


@dataclass(frozen=True)
class PhaseSnapshot:
    """Host copies of the per-world protocol state at one step (arrays indexed [world] or [world, phase]).

    Attributes:
        step: the global step count; phase: each world's phase (== number of phases when done);
        phase_start: the step its phase began; ended_at: the step each phase ended (-1: not yet);
        capped: 1 where a trigger phase ended at its cap; failed: the step a world failed (0: it did not).
    """

    step: int
    phase: np.ndarray
    phase_start: np.ndarray
    ended_at: np.ndarray
    capped: np.ndarray
    failed: np.ndarray


@wp.struct
class WorldPhases:
    """What kernels read of the protocol: each world's phase and the per-phase accelerations."""

    phase: wp.array(dtype=wp.int32)  # current phase of each world (n_phases once finished)
    accel: wp.array(dtype=wp.vec3)  # external acceleration of each phase, n_phases + 1 rows [m/s^2]
    gravity: wp.array(dtype=wp.vec3)  # gravity of each phase, n_phases + 1 rows [m/s^2]


@wp.struct
class PhaseTable:
    end_kind: wp.array(dtype=wp.int32)
    duration: wp.array(dtype=wp.int32)  # steps (END_DURATION)
    cap: wp.array(dtype=wp.int32)  # steps; 0: no cap (END_TRIGGER)
    probe: wp.array(dtype=wp.int32)  # probe column (END_TRIGGER)
    op: wp.array(dtype=wp.int32)
    value: wp.array(dtype=wp.float64)
    n: int


@wp.func
def compare(op: int, a: wp.float64, b: wp.float64) -> bool:
    out = a >= b
    if op == 1:
        out = a <= b
    elif op == 2:
        out = a > b
    elif op == 3:
        out = a < b
    return out


@wp.kernel
def advance_kernel(
    table: PhaseTable,
    probes: wp.array2d(dtype=wp.float64),
    step: wp.array(dtype=wp.int32),
    failed: wp.array(dtype=wp.int32),
    phase: wp.array(dtype=wp.int32),
    phase_start: wp.array(dtype=wp.int32),
    ended_at: wp.array2d(dtype=wp.int32),
    capped: wp.array2d(dtype=wp.int32),
    frozen: wp.array(dtype=wp.int32),
):
    """After step ``step[0]`` (steps completed): end the current phase of each world where its condition
    holds (latching the step), and freeze finished or failed worlds."""
    w = wp.tid()
    s = step[0]
    p = phase[w]
    if p < table.n and failed[w] == 0:
        kind = table.end_kind[p]
        elapsed = s - phase_start[w]
        done = False
        if kind == END_DURATION:
            done = elapsed >= table.duration[p]
        elif kind == END_TRIGGER:
            done = compare(table.op[p], probes[w, table.probe[p]], table.value[p])
            if not done and table.cap[p] > 0 and elapsed >= table.cap[p]:
                done = True
                capped[w, p] = 1
        if done:
            ended_at[w, p] = s
            phase[w] = p + 1
            phase_start[w] = s
            p = p + 1
    f = int(0)
    if p >= table.n or failed[w] != 0:
        f = 1
    frozen[w] = f


@wp.kernel
def count_step_kernel(step: wp.array(dtype=wp.int32)):
    step[0] = step[0] + 1


@wp.kernel
def host_end_kernel(
    worlds: wp.array(dtype=wp.int32),
    n_phases: int,
    step: wp.array(dtype=wp.int32),
    phase: wp.array(dtype=wp.int32),
    phase_start: wp.array(dtype=wp.int32),
    ended_at: wp.array2d(dtype=wp.int32),
    frozen: wp.array(dtype=wp.int32),
):
    """The host ends the current phase of the listed worlds (after the steps completed so far)."""
    k = wp.tid()
    w = worlds[k]
    p = phase[w]
    if p < n_phases:
        s = step[0]
        ended_at[w, p] = s
        phase[w] = p + 1
        phase_start[w] = s
        if p + 1 >= n_phases:
            frozen[w] = 1


class PhaseEngine:
    """Device state of the protocol for all worlds, and the kernels that advance it."""

    def __init__(
        self,
        n_worlds: int,
        end_kind: list[int],
        duration: list[int],
        cap: list[int],
        probe: list[int],
        op: list[int],
        value: list[float],
        accel: np.ndarray,
        gravity: np.ndarray,
        device,
    ) -> None:
        self.n_worlds = n_worlds
        self.n_phases = len(end_kind)
        self.device = device

        def arr(values, dtype):
            return wp.array(np.asarray(values), dtype=dtype, device=device)

        t = PhaseTable()
        t.end_kind = arr(end_kind or [0], wp.int32)
        t.duration = arr(duration or [0], wp.int32)
        t.cap = arr(cap or [0], wp.int32)
        t.probe = arr(probe or [0], wp.int32)
        t.op = arr(op or [0], wp.int32)
        t.value = arr(value or [0.0], wp.float64)
        t.n = self.n_phases
        self.table = t
        self.step = wp.zeros(1, dtype=wp.int32, device=device)
        self.phase = wp.zeros(n_worlds, dtype=wp.int32, device=device)
        self.phase_start = wp.zeros(n_worlds, dtype=wp.int32, device=device)
        self.ended_at = wp.full((n_worlds, max(1, self.n_phases)), -1, dtype=wp.int32, device=device)
        self.capped = wp.zeros((n_worlds, max(1, self.n_phases)), dtype=wp.int32, device=device)
        self.failed = wp.zeros(n_worlds, dtype=wp.int32, device=device)
        self.frozen = wp.zeros(n_worlds, dtype=wp.int32, device=device)
        wph = WorldPhases()
        wph.phase = self.phase
        wph.accel = wp.array(np.asarray(accel, dtype=np.float32), dtype=wp.vec3, device=device)
        wph.gravity = wp.array(np.asarray(gravity, dtype=np.float32), dtype=wp.vec3, device=device)
        self.world_phases = wph

    def launch_advance(self, probes: wp.array, counted: bool = False) -> None:
        """The phase changes after a step; ``counted``: the step counter was advanced already (by the probe
        kernel that precedes this, sphbench.core.probes.finalize_kernel)."""
        if not counted:
            wp.launch(count_step_kernel, 1, inputs=[self.step], device=self.device)
        wp.launch(
            advance_kernel,
            self.n_worlds,
            inputs=[self.table, probes, self.step, self.failed],
            outputs=[self.phase, self.phase_start, self.ended_at, self.capped, self.frozen],
            device=self.device,
        )

    def end_phase(self, worlds: list[int]) -> None:
        """End the current (host-ended) phase of ``worlds`` now (between chunks)."""
        if worlds:
            idx = wp.array(np.asarray(worlds, dtype=np.int32), dtype=wp.int32, device=self.device)
            wp.launch(
                host_end_kernel,
                len(worlds),
                inputs=[idx, self.n_phases, self.step],
                outputs=[self.phase, self.phase_start, self.ended_at, self.frozen],
                device=self.device,
            )

    def mark_failed(self, worlds: list[int]) -> None:
        if worlds:
            failed = self.failed.numpy()
            frozen = self.frozen.numpy()
            failed[worlds] = 1
            frozen[worlds] = 1
            self.failed.assign(failed)
            self.frozen.assign(frozen)

    def snapshot(self) -> PhaseSnapshot:
        """Host copies of the per-world protocol state (one synchronisation)."""
        return PhaseSnapshot(
            int(self.step.numpy()[0]),
            self.phase.numpy(),
            self.phase_start.numpy(),
            self.ended_at.numpy(),
            self.capped.numpy(),
            self.failed.numpy(),
        )
