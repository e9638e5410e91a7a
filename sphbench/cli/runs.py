"""`sphbench run` and `sphbench show`: one run and a stored run file."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from sphbench.cli.common import (
    EXIT_UNSTABLE,
    _print_summary,
    _raw_config,
    _registry,
    _warn,
    command,
    console,
    err_console,
)
from sphbench.cli.progress import PlainLines, line, run_progress, update


@command()
def run(
    solver: str = typer.Option(None, "--solver", help="pressure solver, e.g. dfsph"),
    boundary: str = typer.Option(None, "--boundary", help="boundary method, e.g. pm"),
    exp: str = typer.Option(None, "--exp", help="experiment id, e.g. no_motion_bulk"),
    variant: str = typer.Option(None, "--variant", help="experiment variant, e.g. ring1"),
    device: str = typer.Option(None, "--device", help="auto (default: first CUDA device, else cpu), cpu, cuda:N"),
    out: Path = typer.Option(Path("runs"), "--out", help="run store directory"),
    config: Path = typer.Option(
        None,
        "--config",
        help="TOML run config, or a shipped one by name (e.g. no_motion_bulk; see sphbench list); flags override it",
    ),
    sets: list[str] = typer.Option([], "--set", help="override one parameter: section.key=value (repeatable)"),
    redo: bool = typer.Option(False, "--redo", help="recompute even if an identical run is stored"),
    as_json: bool = typer.Option(False, "--json", help="print a machine-readable summary on stdout"),
    quiet: bool = typer.Option(
        False,
        "--quiet",
        help="no progress view and no summary table (warnings, errors "
        "and an unstable run's reason still go to stderr; --json still prints)",
    ),
) -> None:
    """Run one experiment with one solver and one boundary method and store the run file.

    Exit code 0: the run is ok; 3: it was unstable (recorded as such); 2: bad input, nothing written."""
    from sphbench.run.resolve import resolve
    from sphbench.run.session import execute

    raw = _raw_config(config, solver, boundary, exp, variant, device, sets)
    resolved = resolve(raw, _registry(), out)
    for warning in resolved.warnings:
        _warn(warning)
    # no progress view where nobody watches it: with --quiet or --json, or when stderr is not a terminal
    no_view = quiet or as_json or not sys.stderr.isatty()
    # off a terminal (and not --quiet): a plain line every 30 s instead, so that a log shows the run is alive
    plain = PlainLines(not quiet and not sys.stderr.isatty())
    cfg = resolved.config
    label = f"run {cfg.experiment} {cfg.variant} {cfg.solver}+{cfg.boundary}".replace("  ", " ")
    new_phase = [False]
    view = Console(stderr=True, markup=False, emoji=False)
    with run_progress(view, disable=no_view) as bar:
        task = bar.add_task("run", total=None, phase="prepare", t=0.0, detail="compiling kernels")

        def on_progress(p) -> None:
            update(bar, task, p)
            if plain.due(force=new_phase[0]):
                plain.emit(line(label, p))
            new_phase[0] = False

        def on_phase(name, t) -> None:
            bar.update(task, completed=0, phase=name, t=t)
            new_phase[0] = True

        def on_note(text: str) -> None:
            # starting over loses work: said even with --quiet; a resume is said where progress is shown
            if not quiet or text.startswith("starting over"):
                bar.console.print(f"note: {text}", soft_wrap=True, highlight=False)

        result = execute(resolved, redo=redo, on_progress=on_progress, on_phase=on_phase, on_note=on_note)
    if as_json:
        summary = dict(result.summary, path=str(result.path), skipped=result.skipped)
        print(json.dumps(summary, indent=2, default=float))
    elif not quiet:
        _print_summary(result.summary, result.path, result.skipped)
    if quiet and result.status in ("incomplete", "capped"):
        # a result, not a failure (exit 0), but not one to read as ok: say so where --quiet still prints
        reason = result.summary.get("unreached_reason") or "see the run file"
        err_console.print(f"{result.status}: {reason} (recorded in {result.path})", soft_wrap=True)
    if result.status == "unstable":
        if quiet:
            reason = result.summary.get("unstable_reason") or "see the run file"
            err_console.print(f"unstable: {reason} (recorded in {result.path})", soft_wrap=True)
        raise typer.Exit(code=EXIT_UNSTABLE)


@command()
def show(
    run_file: Path = typer.Argument(..., help="a run file (.nc)"),
    as_json: bool = typer.Option(False, "--json", help="machine-readable output"),
) -> None:
    """Print a stored run's metadata and metrics."""
    from sphbench.run.result import summarize
    from sphbench.store import PARTIAL_STATUS, is_partial, read_run

    ds = read_run(run_file)
    summary = summarize(ds)
    if is_partial(ds.attrs, run_file):  # also a .partial file of an earlier version, marked "incomplete"
        summary["status"] = PARTIAL_STATUS
        summary["resumable_from_step"] = _checkpoint_step(run_file)
    if as_json:
        metadata = {k: ds.attrs[k] for k in ("config_hash", "versions", "device_name", "schema_version")}
        print(json.dumps(dict(summary, metadata=metadata), indent=2, default=str))
        return
    meta = Table(title="run", show_header=False)
    for key in (
        "experiment",
        "variant",
        "solver",
        "boundary",
        "status",
        "unstable_reason",
        "device_name",
        "steps",
        "simulated_time_s",
        "wall_time_s",
        "steps_per_second",
        "graph",
        "n_fluid",
        "n_boundary",
        "config_hash",
        "versions",
        "solver_iterations",
        "phases",
        "scene_info",
        "created",
    ):
        if key in ds.attrs and ds.attrs[key] not in ("",):
            meta.add_row(key, str(ds.attrs[key]))
    console.print(meta)
    _print_summary(summary, run_file, skipped=True)
    if "resumable_from_step" in summary:
        step = summary["resumable_from_step"]
        dt = float(ds.attrs.get("time_step", 0.0))
        console.print(
            f"partial: the next run of this config resumes from its checkpoint at t = {step * dt:.4g} s (step {step})"
            if step is not None
            else "partial: no checkpoint next to it; the next run of this config starts over",
            soft_wrap=True,
        )


def _checkpoint_step(partial: Path) -> int | None:
    """The step of the checkpoint next to a partial file (sphbench.run.resume), None if there is none readable."""
    from sphbench.run import resume

    name = str(partial)
    run_path = Path(name[: -len(".partial")] if name.endswith(".partial") else name)
    try:
        return resume.load_checkpoint(resume.checkpoint_path(run_path)).step
    except resume.ResumeError:
        return None


@command()
def metrics(
    run_files: list[Path] = typer.Argument(..., help="run files (.nc) whose metrics to recompute"),
    check: bool = typer.Option(False, "--check", help="only report stale metrics; rewrite nothing"),
    as_json: bool = typer.Option(False, "--json", help="machine-readable output"),
) -> None:
    """Recompute the metrics of stored runs from their recorded data (no simulation) and rewrite the files;
    says which stored values were stale. Every file is read and recomputed before any is rewritten, so a
    bad one among several (exit code 2) leaves all of them as they were. Exit code 1 with --check if any
    were stale."""
    from sphbench.results.recompute import recompute

    reg = _registry()
    results = [recompute(p, reg, write=False) for p in run_files]  # every file checked before any is rewritten
    if not check:
        results = [recompute(r.path, reg, write=True) if r.stale else r for r in results]
    if as_json:
        print(
            json.dumps(
                [
                    {
                        "path": str(r.path),
                        "stale": r.stale,
                        "changed": r.changed,
                        "added": r.added,
                        "removed": r.removed,
                        "skipped": r.skipped or None,
                    }
                    for r in results
                ],
                indent=2,
                default=float,
            )
        )
    else:
        table = Table(title="metrics", header_style="bold")
        for col in ("run file", "state", "what"):
            table.add_column(col)
        for r in results:
            if r.skipped:
                table.add_row(str(r.path), "skipped", r.skipped)
            elif not r.stale:
                table.add_row(str(r.path), "up to date", "")
            else:
                what = [f"{k}: {a:.6g} -> {b:.6g}" for k, (a, b) in r.changed.items()]
                what += [f"new {k}" for k in r.added] + [f"dropped {k}" for k in r.removed]
                table.add_row(str(r.path), "stale" if check else "rewritten", "; ".join(what[:8]))
        console.print(table)
    if check and any(r.stale for r in results):
        raise typer.Exit(code=1)
