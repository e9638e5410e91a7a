"""The host's state of a running batch: per world (status, relaxation monitor, capped triggers) and per run
file (its worlds and particles, its writer, how far it got). Saved in checkpoints (sphbench.run.resume)."""

from __future__ import annotations

from dataclasses import dataclass, field

from sphbench.protocol import RelaxationMonitor
from sphbench.run.recorder import RunWriter
from sphbench.run.resolve import ResolvedRun


@dataclass
class WorldState:
    status: str = "ok"
    #: why the world blew up, as a failure code (sphbench.run.stability.FAILURE_CODES; "" while it runs)
    code: str = ""
    reason: str = ""
    unstable_step: int = -1
    monitor: RelaxationMonitor | None = None
    relax_phase: int = -1
    #: trigger phase -> its probe's value on the step at which the phase ended at its cap
    capped_probe: dict[int, float] = field(default_factory=dict)


@dataclass
class RunFile:
    run: ResolvedRun
    worlds: range
    particles: tuple[int, int]
    writer: RunWriter
    done_step: int | None = None
    last_logged: int = 0
    snapshots_taken: set = field(default_factory=set)
