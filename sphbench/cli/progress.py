"""The progress view of a run: the phase, the simulated time, and an estimate of what is left that is
honest about what is known. A fixed-length phase shows a bar and the time left at the current rate; a
relaxation has no known length (its 300 s cap says nothing), so it shows the relaxation measure against
its threshold instead of a bar scaled to the cap."""

from __future__ import annotations

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn


def run_progress(console: Console, disable: bool) -> Progress:
    return Progress(TextColumn("{task.fields[phase]}", style="bold", markup=False), BarColumn(),
                    TextColumn("t = {task.fields[t]:.2f} s", markup=False),
                    TextColumn("{task.fields[detail]}", markup=False), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=console, disable=disable, transient=True)


def describe(p) -> tuple[float | None, float, str]:
    """(total or None for an unknown length, completed, detail) of a runner Progress."""
    detail = ""
    if p.relaxation_threshold is not None:
        rel = "-" if p.relaxation is None else f"{p.relaxation:.3g}"
        detail = f"relaxing: |rel| {rel} (needs < {p.relaxation_threshold:g})"
    if p.n_worlds > 1:
        detail = f"{detail}  worlds done {p.worlds_done}/{p.n_worlds}".strip()
    known = p.relaxation_threshold is None and p.phase_limit > 0
    return (p.phase_limit if known else None), p.phase_time, detail


def update(bar: Progress, task, p) -> None:
    total, completed, detail = describe(p)
    bar.update(task, total=total, completed=completed if total is not None else 0, phase=p.phase, t=p.sim_time,
               detail=detail)
