"""Command-line interface (typer + rich). Thin: parses, calls library functions, renders.

Every user error (unknown name, invalid value, unreadable file) ends in a one-paragraph message and
exit code 2, never a traceback, and writes nothing.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from sphbench.errors import SphbenchError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="sphbench: benchmark SPH pressure solvers and boundary handling methods.")
console = Console()
err_console = Console(stderr=True)


def _fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def _registry():
    from sphbench.registry import Registry

    return Registry()


def _raw_config(config: Path | None, solver: str | None, boundary: str | None, exp: str | None,
                variant: str | None, device: str | None, sets: list[str]) -> dict[str, Any]:
    from sphbench.config import apply_override, parse_override, read_toml

    raw: dict[str, Any] = read_toml(config) if config else {}
    for key, value in (("solver", solver), ("boundary", boundary), ("experiment", exp), ("variant", variant),
                       ("device", device)):
        if value is not None:
            raw[key] = value
    for item in sets:
        path, value = parse_override(item)
        apply_override(raw, path, value)
    return raw


@app.command()
def run(
    solver: str = typer.Option(None, "--solver", help="pressure solver, e.g. dfsph"),
    boundary: str = typer.Option(None, "--boundary", help="boundary method, e.g. pm"),
    exp: str = typer.Option(None, "--exp", help="experiment id, e.g. no_motion_bulk"),
    variant: str = typer.Option(None, "--variant", help="experiment variant, e.g. ring1"),
    device: str = typer.Option(None, "--device", help="auto (default: first CUDA device, else cpu), cpu, cuda:N"),
    out: Path = typer.Option(Path("runs"), "--out", help="run store directory"),
    config: Path = typer.Option(None, "--config", help="TOML run config; flags override it"),
    sets: list[str] = typer.Option([], "--set", help="override one parameter: section.key=value (repeatable)"),
    redo: bool = typer.Option(False, "--redo", help="recompute even if an identical run is stored"),
    as_json: bool = typer.Option(False, "--json", help="print a machine-readable summary on stdout"),
) -> None:
    """Run one experiment with one solver and one boundary method and store the run file."""
    from sphbench.runner import execute, resolve

    try:
        raw = _raw_config(config, solver, boundary, exp, variant, device, sets)
        resolved = resolve(raw, _registry(), out)
    except SphbenchError as exc:
        _fail(str(exc))
    quiet = as_json or not sys.stderr.isatty()
    view = Console(stderr=True)
    with Progress(TextColumn("[bold]{task.fields[phase]}"), BarColumn(),
                  TextColumn("t = {task.fields[t]:.2f} s"), TimeElapsedColumn(), console=view,
                  disable=quiet, transient=True) as bar:
        task = bar.add_task("run", total=1.0, phase="prepare", t=0.0)

        def on_progress(p) -> None:
            bar.update(task, completed=p.phase_time, total=p.phase_limit, phase=p.phase, t=p.sim_time)

        def on_phase(phase, t) -> None:
            limit = phase.duration if phase.duration is not None else resolved.config.relaxation.max_time
            bar.update(task, completed=0.0, total=limit, phase=phase.name, t=t)

        try:
            result = execute(resolved, redo=redo, on_progress=on_progress, on_phase=on_phase)
        except SphbenchError as exc:
            _fail(str(exc))
    if as_json:
        summary = dict(result.summary, path=str(result.path), skipped=result.skipped)
        print(json.dumps(summary, indent=2, default=float))
        return
    _print_summary(result.summary, result.path, result.skipped)


def _print_summary(summary: dict[str, Any], path: Path, skipped: bool) -> None:
    title = f"{summary['experiment']} {summary['variant'] or ''} - {summary['boundary']}+{summary['solver']}"
    table = Table(title=title.replace("  ", " "), show_header=True, header_style="bold")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("units")
    for name, m in summary["metrics"].items():
        table.add_row(name, f"{m['value']:.6g}", m["units"])
    console.print(table)
    status = summary["status"]
    colour = "green" if status == "ok" else "red"
    line = (f"[{colour}]{status}[/]{': ' + summary['unstable_reason'] if summary.get('unstable_reason') else ''}  "
            f"{summary['steps']} steps, {summary['simulated_time_s']:.3f} s simulated, "
            f"{summary['steps_per_second']:.0f} steps/s on {summary['device']}")
    console.print(line)
    console.print(f"{'reused' if skipped else 'wrote'} {path}")


def _split(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


@app.command()
def matrix(
    exp: str = typer.Option(None, "--exp", help="comma-separated experiments (default: all registered)"),
    solvers: str = typer.Option(None, "--solvers", help="comma-separated solvers (default: all registered)"),
    boundaries: str = typer.Option(None, "--boundaries", help="comma-separated boundaries (default: all)"),
    variants: str = typer.Option(None, "--variants", help="comma-separated variants (default: all of each)"),
    device: str = typer.Option(None, "--device", help="auto, cpu, cuda:N"),
    out: Path = typer.Option(Path("runs"), "--out", help="run store directory"),
    config: Path = typer.Option(None, "--config", help="TOML with shared parameters ([physics], plugin tables)"),
    sets: list[str] = typer.Option([], "--set", help="override one parameter: section.key=value (repeatable)"),
    redo: bool = typer.Option(False, "--redo", help="recompute runs that are up to date"),
    as_json: bool = typer.Option(False, "--json", help="print the summary as JSON on stdout"),
) -> None:
    """Run experiments x solvers x boundaries; skip up-to-date runs, record unstable ones and go on."""
    from sphbench.matrix import plan, run_matrix

    reg = _registry()
    try:
        base = _raw_config(config, None, None, None, None, device, sets)
        for key in ("solver", "boundary", "experiment", "variant"):
            base.pop(key, None)
        entries = plan(reg, base, _split(exp), _split(solvers), _split(boundaries), _split(variants))
    except SphbenchError as exc:
        _fail(str(exc))
    quiet = as_json or not sys.stderr.isatty()
    view = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed:.0f}/{task.total:.0f}"),
                  TextColumn("{task.fields[detail]}"), TimeElapsedColumn(), console=view, disable=quiet) as bar:
        overall = bar.add_task("matrix", total=len(entries), detail="")
        current = bar.add_task("", total=1.0, detail="")

        def on_start(k, entry) -> None:
            bar.update(current, description=entry.label, completed=0.0, total=1.0, detail="")

        def on_progress(p) -> None:
            bar.update(current, completed=p.phase_time, total=p.phase_limit, detail=f"{p.phase} t = {p.sim_time:.1f} s")

        def on_done(k, entry) -> None:
            bar.update(overall, advance=1, detail=f"last: {entry.label} {entry.status}")

        run_matrix(entries, reg, out, redo=redo, on_start=on_start, on_progress=on_progress, on_done=on_done)
    if as_json:
        rows = [{"experiment": e.experiment, "variant": e.variant, "solver": e.solver, "boundary": e.boundary,
                 "status": e.status, "message": e.message or None, "path": str(e.path) if e.path else None,
                 "steps_per_second": e.summary.get("steps_per_second"),
                 "metrics": e.summary.get("metrics", {})} for e in entries]
        print(json.dumps(rows, indent=2, default=float))
    else:
        _matrix_table(entries)
    failed = sum(e.status == "error" for e in entries)
    if failed:
        err_console.print(f"{failed} of {len(entries)} runs could not be started (see the summary)")
        raise typer.Exit(code=1)


def _matrix_table(entries) -> None:
    table = Table(title="run matrix", header_style="bold")
    for col in ("experiment", "method", "status", "steps/s", "note"):
        table.add_column(col)
    colours = {"ok": "green", "skipped-ok": "green", "unstable": "red", "skipped-unstable": "red", "error": "red"}
    for e in entries:
        sps = e.summary.get("steps_per_second")
        table.add_row(f"{e.experiment} {e.variant}".strip(), f"{e.boundary.upper()}+{e.solver.upper()}",
                      f"[{colours.get(e.status, 'white')}]{e.status}[/]", f"{sps:.0f}" if sps else "-",
                      e.message or (str(e.path) if e.path else ""))
    console.print(table)


def _ratings_source(runs: Path, ratings_file: Path | None, measures: Path | None):
    from sphbench.ratings import MEASURES_FILE, collect_runs, load_measures, load_ratings, ratings_from_runs

    if ratings_file is not None:
        return load_ratings(ratings_file)
    records = collect_runs(runs)
    if not records:
        raise SphbenchError(f"no run files in {runs}; run experiments first (sphbench matrix) or pass --ratings FILE")
    return ratings_from_runs(records, load_measures(measures or MEASURES_FILE), name=f"runs in {runs}")


def _reference(compare_with: str):
    from sphbench.ratings import load_ratings, reference_ratings

    return reference_ratings() if compare_with == "reference" else load_ratings(Path(compare_with))


def _fmt(v: float) -> str:
    import math

    return "missing" if not math.isfinite(v) else f"{v:.2f}"


@app.command()
def score(
    weights: Path = typer.Option(..., "--weights", help="use-case weights (TOML), e.g. configs/weights/shallow.toml"),
    runs: Path = typer.Option(Path("runs"), "--runs", help="rate the runs stored here (default)"),
    ratings_file: Path = typer.Option(None, "--ratings", help="use a ratings file instead, e.g. the reference"),
    measures: Path = typer.Option(None, "--measures", help="measure-to-row mapping (default: the shipped one)"),
    compare_with: str = typer.Option(None, "--compare", help="'reference' or a ratings file to put beside"),
    as_json: bool = typer.Option(False, "--json", help="one JSON document on stdout"),
) -> None:
    """Weighted rating table for a use case: rows, scores per method, totals and the winner."""
    from sphbench.score import compare, load_weights
    from sphbench.score import score as compute

    try:
        w = load_weights(weights)
        table = _ratings_source(runs, ratings_file, measures)
        result = compute(w, table)
        comparison = reference_result = None
        if compare_with:
            ref = _reference(compare_with)
            comparison = compare(table, ref, result.rows)
            reference_result = compute(w, ref)
    except SphbenchError as exc:
        _fail(str(exc))
    if as_json:
        doc = result.to_json()
        if comparison is not None:
            doc["compare"] = {
                "reference": reference_result.ratings.name,
                "reference_totals": reference_result.to_json()["totals"],
                "reference_winner": reference_result.winner,
                "rows": [{"row": c.row, "agrees": c.agrees, "missing": c.missing, "kendall_tau": c.tau,
                          "swapped_pairs": [list(p) for p in c.swapped]} for c in comparison],
            }
        print(json.dumps(doc, indent=2))
        return
    for warning in result.warnings:
        err_console.print(f"[yellow]warning:[/] {warning}")
    table_view = Table(title=f"{w.name}: {w.description}" if w.description else w.name, header_style="bold",
                       caption=f"ratings: {table.name}")
    table_view.add_column("row")
    table_view.add_column("weight", justify="right")
    for m in table.methods:
        table_view.add_column(m, justify="right")
    for row in result.rows:
        cells = []
        for m, v in zip(table.methods, table.row(row), strict=True):
            text = _fmt(v)
            cells.append(f"[bold green]{text}[/]" if m in result.best_per_row[row] else text)
        table_view.add_row(row, f"{w.weights[row]:.2f}", *cells)
    best_total = set(result.winner.split(" = ")) if result.winner else set()
    table_view.add_row("[bold]total[/]", "1.00", *[
        f"[bold reverse green]{_fmt(result.totals[m])}[/]" if m in best_total else _fmt(result.totals[m])
        for m in table.methods])
    console.print(table_view)
    console.print(f"winner: [bold green]{result.winner or 'none (totals missing)'}[/]"
                  + (f" with {_fmt(result.totals[result.winner])}" if result.winner in result.totals else ""))
    if comparison is not None:
        cmp = Table(title=f"compared with {reference_result.ratings.name}", header_style="bold")
        for col in ("row", "ours (best first)", "reference (best first)", "tau", "ordering"):
            cmp.add_column(col)
        for c in comparison:
            def order(vals):
                return " > ".join(m for m, v in sorted(vals.items(), key=lambda t: -t[1] if t[1] == t[1] else 1e9))
            pairs = ", ".join(f"{a}/{b}" for a, b in c.swapped)
            verdict = ("[yellow]not run[/]" if c.missing else
                       "[green]agrees[/]" if c.agrees else f"[red]differs[/]: {pairs}")
            cmp.add_row(c.row, order(c.ours), order(c.reference), "-" if c.tau is None else f"{c.tau:.2f}", verdict)
        console.print(cmp)
        console.print(f"reference winner: {reference_result.winner}")


@app.command()
def ratings(
    runs: Path = typer.Option(Path("runs"), "--runs", help="run store to rate"),
    measures: Path = typer.Option(None, "--measures", help="measure-to-row mapping (default: the shipped one)"),
    out: Path = typer.Option(Path("reports"), "--out", help="directory for ratings.nc and ratings.toml"),
) -> None:
    """Compute the rating table from stored runs; write it as NetCDF and TOML (usable with --ratings)."""
    import os
    import tempfile

    try:
        table = _ratings_source(runs, None, measures)
    except SphbenchError as exc:
        _fail(str(exc))
    out.mkdir(parents=True, exist_ok=True)
    from sphbench.store import write_run

    write_run(table.to_dataset().assign_attrs(schema_version=1), out / "ratings.nc")
    fd, tmp = tempfile.mkstemp(dir=out, suffix=".toml.tmp")
    with os.fdopen(fd, "w") as f:
        f.write(table.to_toml())
    os.replace(tmp, out / "ratings.toml")
    view = Table(title=f"ratings from {runs}", header_style="bold")
    view.add_column("row")
    for m in table.methods:
        view.add_column(m, justify="right")
    from sphbench.ratings import ALL_ROWS

    for row in ALL_ROWS:
        view.add_row(row, *[_fmt(v) for v in table.row(row)])
    console.print(view)
    console.print(f"wrote {out / 'ratings.nc'} and {out / 'ratings.toml'}")


@app.command("list")
def list_plugins() -> None:
    """List the registered solvers, boundary methods and experiments (reads metadata; imports nothing)."""
    from sphbench.registry import GROUPS

    reg = _registry()
    try:
        for group in GROUPS:
            table = Table(title=group, header_style="bold")
            table.add_column("name")
            table.add_column("package")
            table.add_column("version")
            table.add_column("entry point")
            for name, e in reg.entries(group).items():
                table.add_row(name, e.package, e.version, e.target)
            console.print(table)
    except SphbenchError as exc:
        _fail(str(exc))


@app.command()
def show(run_file: Path = typer.Argument(..., help="a run file (.nc)"),
         as_json: bool = typer.Option(False, "--json", help="machine-readable output")) -> None:
    """Print a stored run's metadata and metrics."""
    from sphbench.runner import summarize
    from sphbench.store import read_run

    try:
        ds = read_run(run_file)
    except SphbenchError as exc:
        _fail(str(exc))
    summary = summarize(ds)
    if as_json:
        meta = {k: ds.attrs[k] for k in ("config_hash", "versions", "device_name", "schema_version")}
        print(json.dumps(dict(summary, metadata=meta), indent=2, default=str))
        return
    meta = Table(title="run", show_header=False)
    for key in ("experiment", "variant", "solver", "boundary", "status", "unstable_reason", "device_name",
                "steps", "simulated_time_s", "wall_time_s", "steps_per_second", "graph", "n_fluid", "n_boundary",
                "config_hash", "versions", "solver_iterations", "phases", "scene_info", "created"):
        if key in ds.attrs and ds.attrs[key] not in ("",):
            meta.add_row(key, str(ds.attrs[key]))
    console.print(meta)
    _print_summary(summary, run_file, skipped=True)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
