"""What a progress view is told after every chunk (:class:`Progress`): the phase, the relaxation measure, the
measured step rate and the simulated time left, at least and at most."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from sphbench.config import RunConfig
from sphbench.protocol import Protocol, RelaxationMonitor
from sphbench.run.state import WorldState

if TYPE_CHECKING:
    pass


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


class Rate:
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


def remaining(
    protocol: Protocol, p: int, elapsed: float, cfg: RunConfig, monitor: RelaxationMonitor | None, dt: float
) -> tuple[float, float]:
    """(at least, at most) simulated seconds left of a world's protocol, in phase ``p``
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


def progress(
    protocol: Protocol,
    state,
    worlds: list[WorldState],
    step: int,
    dt: float,
    cfg: RunConfig,
    steps_per_second: float | None = None,
) -> Progress:
    n = len(protocol.phases)
    phase, start = state.phase, state.phase_start
    live = [w for w in range(len(worlds)) if phase[w] < n and worlds[w].status == "ok"]
    done = len(worlds) - len(live)
    if not live:
        return Progress(
            "done",
            step * dt,
            0.0,
            0.0,
            step,
            worlds_done=done,
            n_worlds=len(worlds),
            steps_per_second=steps_per_second,
            dt=dt,
            remaining_min=0.0,
            remaining_max=0.0,
        )
    w = min(live, key=lambda k: phase[k])
    ph = protocol.phases[int(phase[w])]
    limit = ph.duration or (cfg.relaxation.max_time if ph.until_relaxed else (ph.max_duration or 0.0))
    mon_w = worlds[w].monitor
    rel = mon_w.last_rel if ph.until_relaxed and mon_w else None
    # the estimate follows the world with the most left (at least), which the run waits for
    spans = [remaining(protocol, int(phase[k]), (step - int(start[k])) * dt, cfg, worlds[k].monitor, dt) for k in live]
    lo = max(s[0] for s in spans)
    hi = max(s[1] for s in spans)
    mon = worlds[w].monitor if ph.until_relaxed else None
    return Progress(
        ph.name,
        step * dt,
        (step - int(start[w])) * dt,
        limit,
        step,
        relaxation=None if rel is None or not np.isfinite(rel) else rel,
        relaxation_threshold=cfg.relaxation.delta if ph.until_relaxed else None,
        worlds_done=done,
        n_worlds=len(worlds),
        steps_per_second=steps_per_second,
        dt=dt,
        remaining_min=lo,
        remaining_max=hi,
        hold=mon.held * dt if mon is not None else None,
        hold_needed=cfg.relaxation.hold if ph.until_relaxed else None,
        relaxation_cap=cfg.relaxation.max_time if ph.until_relaxed else None,
        relaxation_signed=cfg.relaxation.sign == "signed",
    )
