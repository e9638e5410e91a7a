"""`sphbench score` and `sphbench ratings`: rating tables and use-case totals."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table

from sphbench.cli.common import _fail, _fmt, app, console, err_console
from sphbench.errors import SphbenchError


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


