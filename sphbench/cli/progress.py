"""The progress view of a run: the phase, the simulated time, and an estimate of what is left that is
honest about what is known. A fixed-length phase shows a bar and the time left at the current rate; a
relaxation has no known length (its 300 s cap says nothing), so it shows the relaxation measure against
its threshold, how long the criterion has held of the time it must hold, the least time left (the window
and lag not yet seen, then the hold still missing) and the cap, instead of a bar scaled to the cap.

Estimates come from measured rates: the run's steps per wall-clock second over the last minute times the
simulated time left (sphbench.run.progress.Progress); a sweep's from the wall time of the runs it computed.
Where nobody watches a terminal (stderr is a pipe, a file, a CI log) and --quiet is not given, the same
information goes to stderr as one plain line every 30 s (``SPHBENCH_PROGRESS_INTERVAL`` seconds, if set)
and at every new phase: :class:`PlainLines`."""

from __future__ import annotations

import math
import os
import sys
import time

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Column


def _text(template: str, max_width: int, style: str = "") -> TextColumn:
    """A text column that gives way to the bar on a narrow terminal: cut with an ellipsis at ``max_width``
    characters instead of squeezing the bar out of the line."""
    return TextColumn(
        template, style=style, markup=False, table_column=Column(no_wrap=True, overflow="ellipsis", max_width=max_width)
    )


def run_progress(console: Console, disable: bool) -> Progress:
    return Progress(
        _text("{task.fields[phase]}", 16, "bold"),
        BarColumn(bar_width=20),
        TextColumn("t = {task.fields[t]:.2f} s", markup=False, table_column=Column(no_wrap=True, min_width=12)),
        _text("{task.fields[detail]}", 110),
        TimeElapsedColumn(),
        console=console,
        disable=disable,
        transient=True,
    )


def duration(seconds: float) -> str:
    """A wall-clock duration for people: under 1 s, 45 s, 3 min 20 s, 2 h 05 min."""
    if not math.isfinite(seconds):
        return "?"
    if 0 < seconds < 0.5:
        return "under 1 s"
    s = int(round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {(s % 3600) // 60:02d} min"


def relaxation_text(p) -> str:
    """The relaxation measure against its threshold, the hold so far of the hold needed, the cap."""
    form = "rel" if getattr(p, "relaxation_signed", False) else "|rel|"
    rel = "-" if p.relaxation is None else f"{p.relaxation:.3g}"
    text = f"relaxing: {form} {rel} (needs < {p.relaxation_threshold:g})"
    if getattr(p, "hold_needed", None) is not None:
        text += f", held {p.hold or 0.0:.2f} of {p.hold_needed:g} s"
    if getattr(p, "relaxation_cap", None) is not None:
        text += f", cap {p.relaxation_cap:g} s"
    return text


def estimate(p) -> str:
    """The time left, honest about what is known: the simulated time left over the measured rate; where a
    relaxation or a trigger makes the length unknown, the least time left and the most (their caps)."""
    lo, hi = getattr(p, "remaining_min", None), getattr(p, "remaining_max", None)
    sps, dt = getattr(p, "steps_per_second", None), getattr(p, "dt", 0.0)
    if lo is None:
        return ""
    if not sps or not dt:
        return (
            f"{lo:.3g} s simulated left at least (measuring the rate)"
            if lo < (hi or 0.0)
            else f"{lo:.3g} s simulated left (measuring the rate)"
        )
    rate = sps * dt  # simulated seconds per wall-clock second
    at = f"at {sps:.3g} steps/s"
    if hi is not None and hi <= lo + 1e-9:
        return f"{duration(lo / rate)} left ({lo:.3g} s simulated {at})"
    most = f", at most {duration(hi / rate)} ({hi:.3g} s, the caps)" if hi is not None else ""
    return f"at least {duration(lo / rate)} left ({lo:.3g} s simulated {at}){most}"


def describe(p) -> tuple[float | None, float, str]:
    """(total or None for an unknown length, completed, detail) of a run Progress."""
    detail = ""
    if p.relaxation_threshold is not None:
        detail = relaxation_text(p)
    if p.n_worlds > 1:
        detail = f"{detail}  worlds done {p.worlds_done}/{p.n_worlds}".strip()
    known = p.relaxation_threshold is None and p.phase_limit > 0
    return (p.phase_limit if known else None), p.phase_time, detail


def line(label: str, p) -> str:
    """One plain progress line of a run."""
    _, _, detail = describe(p)
    parts = [f"{p.phase} t = {p.sim_time:.2f} s", detail, estimate(p)]
    return f"{label}: " + "; ".join(x for x in parts if x)


def progress_interval() -> float:
    """Seconds between plain progress lines (30, or SPHBENCH_PROGRESS_INTERVAL)."""
    try:
        return max(0.0, float(os.environ.get("SPHBENCH_PROGRESS_INTERVAL", "30")))
    except ValueError:
        return 30.0


class PlainLines:
    """Plain progress lines on stderr where no terminal shows a live view: one at the first report, then
    one every :func:`progress_interval` seconds, and one when a run enters a new phase. Disabled, it
    prints nothing."""

    def __init__(self, enabled: bool, interval: float | None = None, clock=time.monotonic) -> None:
        self.enabled = enabled
        self.interval = progress_interval() if interval is None else interval
        self.clock = clock
        self.t0 = clock()
        self.last: float | None = None

    def due(self, force: bool = False) -> bool:
        if not self.enabled:
            return False
        now = self.clock()
        if force or self.last is None or now - self.last >= self.interval:
            self.last = now
            return True
        return False

    def emit(self, text: str) -> None:
        print(f"{text} [{duration(self.clock() - self.t0)} elapsed]", file=sys.stderr, flush=True)


def update(bar: Progress, task, p) -> None:
    total, completed, detail = describe(p)
    bar.update(
        task,
        total=total,
        completed=completed if total is not None else 0,
        phase=p.phase,
        t=p.sim_time,
        detail="; ".join(x for x in (detail, estimate(p)) if x),
    )


class SweepView:
    """The progress view of a sweep on a terminal: one bar for the sweep (runs answered of all planned)
    and one line per run in progress (its worker, phase and simulated time). Disabled, it prints nothing."""

    def __init__(
        self, console: Console, title: str, total: int, disable: bool, plain: bool = False, clock=time.monotonic
    ) -> None:
        self.bar = Progress(
            _text("{task.description}", 36),
            BarColumn(bar_width=20),
            TextColumn("{task.fields[count]}", markup=False),
            _text("{task.fields[detail]}", 50),
            TimeElapsedColumn(),
            console=console,
            disable=disable,
        )
        self.title = title
        self.total = total
        self.answered = 0
        self.overall = self.bar.add_task(title, total=max(total, 1), count=f"0/{total}", detail="")
        self.rows: dict = {}
        self.clock = clock
        self.lines = PlainLines(plain, clock=clock)
        self.started: dict = {}  # key -> (label, wall-clock start)
        self.latest: dict = {}  # key -> the run's latest Progress
        self.durations: list[float] = []  # wall time of each computed run [s]
        self.parallel = 1  # most runs seen running at once

    def estimate(self) -> str:
        """The sweep's time left from measured run times: the runs not started at the mean wall time of the
        runs computed so far (reused files, answered in under a second, left out), as many at a time as ran
        at once, after the running runs' own least time left. Runs differ in length: a rough figure."""
        running = len(self.started)
        waiting = max(0, self.total - self.answered - running)
        if not self.durations:
            return f"{waiting} to start, {running} running (no run finished yet to time)"
        mean = sum(self.durations) / len(self.durations)
        now_left = max(
            [
                p.remaining_min / (p.steps_per_second * p.dt)
                for p in self.latest.values()
                if getattr(p, "remaining_min", None) is not None
                and getattr(p, "steps_per_second", None)
                and getattr(p, "dt", 0.0)
            ]
            or [0.0]
        )
        left = now_left + math.ceil(waiting / max(1, self.parallel)) * mean
        return (
            f"about {duration(left)} left ({waiting} to start at {duration(mean)} per run, "
            f"{max(1, self.parallel)} at a time, {running} running)"
        )

    def _plain(self, force: bool = False) -> None:
        if not self.lines.due(force):
            return
        self.lines.emit(f"{self.title}: {self.answered}/{self.total} answered; {self.estimate()}")
        for key, (label, _) in list(self.started.items())[:8]:
            p = self.latest.get(key)
            if p is not None:
                print(f"  {line(label, p)}", file=sys.stderr, flush=True)

    def __enter__(self) -> SweepView:
        self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)

    def grow(self, n: int) -> None:
        """More runs planned (bisection points)."""
        self.total += n
        self.bar.update(self.overall, total=max(self.total, 1), count=f"{self.answered}/{self.total}")

    def start(self, key, label: str, worker: str) -> None:
        if key in self.rows:
            return
        self.started[key] = (label, self.clock())
        self.parallel = max(self.parallel, len(self.started))
        self.rows[key] = self.bar.add_task(f"  {label}", total=None, count="", detail=f"on {worker}")

    def update(self, key, p) -> None:
        if key not in self.rows:
            return
        self.latest[key] = p
        total, completed, detail = describe(p)
        self.bar.update(
            self.rows[key],
            total=total,
            completed=completed if total is not None else 0,
            detail=f"{p.phase} t = {p.sim_time:.2f} s {detail} {estimate(p)}".strip(),
        )
        self._plain()

    def done(self, key, label: str, status: str) -> None:
        row = self.rows.pop(key, None)
        if row is not None:
            self.bar.remove_task(row)
        begun = self.started.pop(key, None)
        self.latest.pop(key, None)
        if begun is not None and self.clock() - begun[1] >= 1.0:  # computed, not a reused file
            self.durations.append(self.clock() - begun[1])
        self.answered += 1
        self.bar.update(
            self.overall,
            completed=self.answered,
            count=f"{self.answered}/{self.total}",
            detail=f"last: {label} {status}; {self.estimate()}",
        )
        self._plain()
