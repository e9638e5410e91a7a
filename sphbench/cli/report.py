"""`sphbench report`: a results page (HTML and Markdown with PNG figures) from a run store."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from sphbench.cli.common import EXIT_INTERNAL, _fail, _registry, _warn, command, console
from sphbench.cli.scoring import MATCH_HELP, SELECT_HELP, _selection


@command()
def report(
    runs: Path = typer.Option(Path("runs"), "--runs", help="the run store to report on"),
    out: Path = typer.Option(Path("reports"), "--out", help="folder that holds the reports"),
    name: str = typer.Option(
        None, "--name", help="the report's folder under --out (default: the run store's folder name)"
    ),
    select: list[str] = typer.Option([], "--select", help=SELECT_HELP),
    match: Path = typer.Option(None, "--config", help=MATCH_HELP),
    measures: Path = typer.Option(None, "--measures", help="measure-to-row mapping (default: the shipped one)"),
    weights: list[str] = typer.Option(
        [],
        "--weights",
        help="an extra use case (a TOML file or shipped name; repeatable); the shipped use cases are always shown",
    ),
    compare_with: str = typer.Option(
        None, "--compare", help="'reference' (the paper's Table 8) or a ratings file to compare the ratings with"
    ),
    force: bool = typer.Option(False, "--force", help="redraw every figure, even those whose runs did not change"),
    dpi: int = typer.Option(110, "--dpi", min=50, max=600, help="resolution of the PNG figures"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress and no summary line (errors still print)"),
    as_json: bool = typer.Option(False, "--json", help="one JSON document on stdout instead of the summary line"),
) -> None:
    """Write <out>/<name>/index.html and index.md: the rating table, use-case scores, the comparison with
    published ratings (--compare), each experiment's figures with every method side by side, run times,
    and stability and time-vs-error results where they exist. Uses the same run selection as
    `sphbench score`. Figures whose runs did not change are reused (manifest.json); the report deletes and
    overwrites only files its manifest proves it wrote. Exit code 2: bad input, nothing written; 4: a figure
    could not be drawn (the rest was written, an earlier copy of that figure kept). With --json: one
    document {"folder", "html", "markdown", "figures", "drawn", "reused", "removed", "runs", "seconds",
    "warnings", "failed"} on stdout (also when a figure failed, with exit code 4)."""
    from sphbench.report.build import ReportOptions, build_report

    selection = _selection(select, match)
    shown = " ".join([*(f"--select {p}" for p in select), *([f"--config {match}"] if match else [])])
    options = ReportOptions(
        runs=runs,
        out=out,
        name=name,
        selection=selection,
        selection_text=shown,
        measures=measures,
        weights=list(weights),
        compare=compare_with,
        force=force,
        dpi=dpi,
        registered=list(_registry().entries("experiments")),
    )
    view = Console(stderr=True, markup=False, emoji=False)
    with Progress(
        TextColumn("report", style="bold"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f}"),
        TextColumn("{task.description}", markup=False),
        TimeElapsedColumn(),
        console=view,
        disable=quiet or as_json or not sys.stderr.isatty(),
        transient=True,
    ) as bar:
        task = bar.add_task("reading the run store", total=None)

        def on_figure(k: int, total: int, title: str) -> None:
            bar.update(task, completed=k, total=total, description=title)

        result = build_report(options, on_figure=on_figure)
    for warning in result.warnings:
        _warn(warning)
    if as_json:
        print(
            json.dumps(
                {
                    "folder": str(result.folder),
                    "html": str(result.html),
                    "markdown": str(result.markdown),
                    "figures": result.figures,
                    "drawn": result.drawn,
                    "reused": result.reused,
                    "removed": result.removed,
                    "runs": result.runs,
                    "seconds": round(result.seconds, 3),
                    "warnings": list(result.warnings),
                    "failed": list(result.failed),
                },
                indent=2,
            )
        )
    elif not quiet:
        console.print(
            f"wrote {result.html} and {result.markdown.name}: {result.figures} figures ({result.drawn} "
            f"drawn, {result.reused} unchanged{f', {result.removed} removed' if result.removed else ''}) "
            f"from {result.runs} runs in {result.seconds:.1f} s",
            soft_wrap=True,
        )
    if result.failed:
        # the page and every other figure were written; the command still fails, so a script notices
        _fail(
            f"{len(result.failed)} figure(s) could not be drawn: {'; '.join(result.failed)}; an earlier copy, "
            "where one existed, was kept",
            EXIT_INTERNAL,
        )
