"""`sphbench matrix`: every combination of experiments, solvers and boundaries; without --exp the whole
catalogue (every experiment's rated variants), at the sizes of a preset, placed by --device auto."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from sphbench.cli.common import (
    EXIT_NOT_STARTED,
    EXIT_UNSTABLE,
    _raw_config,
    _registry,
    _split,
    _status_text,
    _warn,
    claim_timeout_option,
    claimed_option,
    command,
    console,
    dask_option,
    err_console,
    executor_options,
    scheduler_option,
    workers_option,
)
from sphbench.cli.progress import SweepView


@command()
def matrix(
    exp: str = typer.Option(None, "--exp", help="comma-separated experiments (default: all registered: the catalogue)"),
    solvers: str = typer.Option(
        None, "--solvers", "--solver", help="comma-separated solvers (default: all registered)"
    ),
    boundaries: str = typer.Option(
        None, "--boundaries", "--boundary", help="comma-separated boundaries (default: all)"
    ),
    variants: str = typer.Option(
        None,
        "--variants",
        "--variant",
        help="comma-separated variants (default: each experiment's rated variants; with --controls all of them)",
    ),
    controls: bool = typer.Option(
        False,
        "--controls",
        help="also the symmetric control variants that feed no rating (no_motion_single cell_centre, on_sample, ...)",
    ),
    preset: str = typer.Option(
        "paper",
        "--preset",
        help="scene sizes: paper (full size) or quick (bulk scenes "
        "shrunk by Froude similarity, the catalogue in about an hour on 2 CPU cores), a "
        "shipped name (see sphbench list) or a preset file; --config and --set override it",
    ),
    dry_run: bool = typer.Option(
        False,
        "--dry-run",
        help="list the plan (each run, where it would run, reused or to compute, the time estimate) and run nothing",
    ),
    device: str = typer.Option(
        None,
        "--device",
        help="auto (default: launch-bound scenes on CPU worker processes, "
        "bulk scenes on the GPUs if there are any, else on the CPU too), cpu, cuda, cuda:N",
    ),
    out: Path = typer.Option(Path("runs"), "--out", help="run store directory"),
    config: Path = typer.Option(None, "--config", help="TOML with shared parameters ([physics], plugin tables)"),
    sets: list[str] = typer.Option([], "--set", help="override one parameter: section.key=value (repeatable)"),
    redo: bool = typer.Option(False, "--redo", help="recompute runs that are up to date"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as JSON on stdout"),
    quiet: bool = typer.Option(
        False,
        "--quiet",
        help="no progress view and no summary table (warnings, errors "
        "and the counts of failed or unstable runs still go to stderr; --json still prints)",
    ),
    workers: int = workers_option(),
    scheduler: str = scheduler_option(),
    dask: bool = dask_option(),
    claimed: str = claimed_option(),
    claim_timeout: float | None = claim_timeout_option(),
    batch: bool = typer.Option(
        False,
        "--batch",
        help="simulate runs that differ only in the variant together, as worlds of one simulation (one launch for all)",
    ),
) -> None:
    """Run experiments x solvers x boundaries; skip up-to-date runs, record unstable ones and go on.

    Runs go to a pool of worker processes (or a Dask cluster); a second matrix into the same store waits
    for the runs the first one is computing and reuses their files. Every entry is validated before the
    first run. Exit code 0: all ran ok; 1: some entries could not start (unknown or broken plugin, an
    error while running, or claimed elsewhere with --claimed skip); 3: none of that, but some run was
    unstable; 2: bad input."""
    from sphbench.presets import load_preset
    from sphbench.sweeps.matrix import cuda_devices, plan, prepare, run_matrix, store_timings

    options = dict(executor_options(workers, scheduler, dask, claimed, claim_timeout), batch=batch)
    reg = _registry()
    chosen = load_preset(preset, reg.all_names())
    base = _raw_config(config, None, None, None, None, device, sets)
    for key in ("solver", "boundary", "experiment", "variant"):
        base.pop(key, None)
    auto = str(base.get("device") or "auto") == "auto"
    entries = plan(
        reg,
        base,
        _split(exp, "--exp"),
        _split(solvers, "--solvers"),
        _split(boundaries, "--boundaries"),
        _split(variants, "--variants"),
        controls=controls,
        preset=chosen,
        devices=cuda_devices() if auto else None,
    )
    for warning in prepare(entries, reg, out):
        _warn(warning)
    if dry_run:
        _dry_run(entries, out, chosen.name, workers, redo, as_json)
        return
    # no progress view where nobody watches it: with --quiet or --json, or when stderr is not a terminal
    no_view = quiet or as_json or not sys.stderr.isatty()
    view = Console(stderr=True, markup=False, emoji=False)
    timings = store_timings(out) if not no_view else None
    plain = not quiet and not as_json and not sys.stderr.isatty()
    with CatalogueView(
        view, f"matrix ({chosen.name})", entries, timings, workers, redo, disable=no_view, plain=plain
    ) as bar:
        run_matrix(
            entries,
            reg,
            out,
            redo=redo,
            executor=options,
            on_start=lambda k, entry, worker: bar.start(k, entry.label, worker),
            on_progress=bar.update,
            on_done=lambda k, entry: bar.done(k, entry.label, entry.status),
        )
    if as_json:
        rows = [
            {
                "experiment": e.experiment,
                "variant": e.variant,
                "solver": e.solver,
                "boundary": e.boundary,
                "status": e.status,
                "message": e.message or None,
                "path": str(e.path) if e.path else None,
                "preset": e.preset,
                "device": e.device_kind,
                "reason": e.summary.get("unstable_reason") or e.summary.get("unreached_reason"),
                "stability": e.summary.get("stability"),
                "stability_reason": e.summary.get("stability_reason"),
                "steps_per_second": e.summary.get("steps_per_second"),
                "metrics": e.summary.get("metrics", {}),
            }
            for e in entries
        ]
        print(json.dumps(rows, indent=2, default=float))
    elif not quiet:
        _matrix_table(entries)
    failed = sum(e.status in ("error", "claimed") for e in entries)
    unstable = sum(e.status.endswith("unstable") for e in entries)
    # results that are not ok, counted on their own: a protocol that did not happen, a fluid that never rested
    for status, what in (
        ("incomplete", "incomplete (a phase the protocol needs ended at its cap)"),
        ("capped", "capped (a relaxation hit relaxation.max_time)"),
    ):
        count = sum(e.status.endswith(status) for e in entries)
        if count:
            err_console.print(f"{count} of {len(entries)} runs were {what}; unreached_reason in their run files")
    degraded = sum(e.summary.get("stability") == "degraded" for e in entries if e.summary)
    if degraded:
        err_console.print(
            f"{degraded} of {len(entries)} runs finished but are degraded (stability_reason in their "
            "run files; the class sphbench stress gives them)"
        )
    if failed:
        err_console.print(f"{failed} of {len(entries)} runs could not be started or failed (see the summary)")
        raise typer.Exit(code=EXIT_NOT_STARTED)
    if unstable:
        err_console.print(f"{unstable} of {len(entries)} runs were unstable (recorded in their run files)")
        raise typer.Exit(code=EXIT_UNSTABLE)


class CatalogueView(SweepView):
    """The sweep view of a matrix, with each device kind's queue (runs waiting, running, done) and the time
    left, estimated from the measured wall times of runs like the ones still to compute (the store's, then
    this matrix's own as they finish; runs like none timed yet are counted, not guessed)."""

    def __init__(
        self, console, title: str, entries, timings, workers: int | None, redo: bool, disable: bool, plain: bool = False
    ) -> None:
        super().__init__(console, title, len(entries), disable, plain=plain)
        self.entries, self.timings, self.disabled = entries, timings, disable
        self.running: dict[int, float] = {}  # entry -> when it started (time.monotonic)
        self.finished: set[int] = set()
        self.refreshed = 0.0
        self.last = ""
        self.todo: list[int] = []
        self.workers: dict[str, int] = {}
        if not disable:
            from sphbench.sweeps.matrix import reuse_state, worker_counts

            self.todo = [k for k, e in enumerate(entries) if reuse_state(e, redo) in ("compute", "claimed")]
            self.workers = worker_counts([entries[k] for k in self.todo], workers)
            self._refresh("")

    def start(self, key, label: str, worker: str) -> None:
        super().start(key, label, worker)
        self.running.setdefault(key, time.monotonic())
        self._refresh("")

    def update(self, key, p) -> None:
        super().update(key, p)
        if time.monotonic() - self.refreshed > 1.0:  # the time left goes down while runs are computed
            self._refresh(None)

    def done(self, key, label: str, status: str) -> None:
        super().done(key, label, status)
        self.running.pop(key, None)
        self.finished.add(key)
        entry = self.entries[key]
        wall = entry.summary.get("wall_time_s") if entry.summary else None
        if self.timings is not None and entry.resolved is not None and not status.startswith("skipped") and wall:
            self.timings.add_run(entry.resolved, status, float(wall))
        self._refresh(f"last: {label} {status}")

    def _refresh(self, last: str | None) -> None:
        """The overall line: per device kind the runs waiting and running, the time left; ``last``: the run
        that finished last (None: keep the one shown)."""
        if self.disabled:
            return
        from sphbench.sweeps.matrix import estimate

        now = self.refreshed = time.monotonic()
        if last is not None:
            self.last = last
        left = [k for k in self.todo if k not in self.finished]
        est = estimate(
            self.entries, left, self.timings, self.workers, elapsed={k: now - t0 for k, t0 in self.running.items()}
        )
        queues = []
        for kind, q in est.queues.items():
            busy = sum(self.entries[k].device_kind == kind for k in self.running)
            queues.append(f"{kind} {q.runs - busy} waiting, {busy} running")
        text = "; ".join(queues) or "all computed"
        eta = est.text().split(" (")[0] if left else ""
        detail = "  ".join(p for p in (text, f"left: {eta}" if eta else "", self.last) if p)
        self.bar.update(self.overall, detail=detail)


def _dry_run(entries, out: Path, preset: str, workers: int | None, redo: bool, as_json: bool) -> None:
    """The plan: per entry where it would run and whether its file is reused; the estimate from the store's
    measured wall times."""
    from sphbench.sweeps.matrix import estimate, format_seconds, reuse_state, store_timings, worker_counts

    states = [reuse_state(e, redo) for e in entries]
    todo = [k for k, s in enumerate(states) if s in ("compute", "claimed")]
    est = estimate(entries, todo, store_timings(out), worker_counts([entries[k] for k in todo], workers))
    if as_json:
        rows = [
            {
                "experiment": e.experiment,
                "variant": e.variant,
                "solver": e.solver,
                "boundary": e.boundary,
                "device": e.device_kind,
                "placed": bool(e.placed),
                "preset": e.preset,
                "plan": s,
                "path": str(e.resolved.path) if e.resolved is not None else None,
                "message": e.message or None,
                "estimate_s": est.per_entry.get(k),
            }
            for k, (e, s) in enumerate(zip(entries, states, strict=True))
        ]
        doc = {
            "preset": preset,
            "runs": rows,
            "to_compute": len(todo),
            "reused": sum(s == "reuse" for s in states),
            "errors": sum(s == "error" for s in states),
            "estimate_s": est.wall_s if est.untimed < len(todo) or not todo else None,
            "untimed": est.untimed,
            "queues": {
                q.device: {"runs": q.runs, "workers": q.workers, "timed": q.timed, "wall_s": q.wall_s}
                for q in est.queues.values()
            },
        }
        print(json.dumps(doc, indent=2))
        return
    table = Table(title=f"matrix plan (preset {preset}; nothing is run)", header_style="bold")
    for col in ("experiment", "method", "device", "plan", "estimate", "note"):
        table.add_column(col, overflow="fold")
    for k, (e, s) in enumerate(zip(entries, states, strict=True)):
        guess = est.per_entry.get(k)
        device = e.device_kind + (" (auto)" if e.placed else "")
        table.add_row(
            f"{e.experiment} {e.variant}".strip(),
            f"{e.boundary.upper()}+{e.solver.upper()}",
            device,
            s,
            format_seconds(guess) if guess is not None else ("-" if s != "compute" else "not timed"),
            e.message or (str(e.resolved.path) if e.resolved is not None else ""),
        )
    console.print(table)
    console.print(
        f"{len(entries)} runs: {sum(s == 'reuse' for s in states)} reused, {len(todo)} to compute, "
        f"{sum(s == 'error' for s in states)} cannot run; estimate: {est.text()}",
        soft_wrap=True,
    )


def _note(e) -> str:
    """An entry's note: its error message, or the reason of a result that is not ok, the stability class
    where it is not stable (what ``stress`` says of the file), and its run file."""
    if e.message:
        return e.message
    parts = [e.summary.get("unstable_reason") or e.summary.get("unreached_reason") or ""]
    if e.summary.get("stability") not in (None, "stable", "unstable"):
        parts.append(f"stability: {e.summary['stability']}: {e.summary.get('stability_reason') or ''}")
    parts.append(str(e.path) if e.path else "")
    return "; ".join(p for p in parts if p)


def _matrix_table(entries) -> None:
    table = Table(title="run matrix", header_style="bold")
    for col in ("experiment", "method", "status", "steps/s", "note"):
        # fold, never cut: piped into a file (80 columns), a run file's path must survive whole
        table.add_column(col, overflow="fold")
    for e in entries:
        sps = e.summary.get("steps_per_second")
        table.add_row(
            f"{e.experiment} {e.variant}".strip(),
            f"{e.boundary.upper()}+{e.solver.upper()}",
            _status_text(e.status),
            f"{sps:.0f}" if sps else "-",
            _note(e),
        )
    console.print(table)
