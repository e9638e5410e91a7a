"""`sphbench score` and `sphbench ratings`: rating tables and use-case totals."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.table import Table
from rich.text import Text

from sphbench.cli.common import _fmt, _registry, _warn, command, console
from sphbench.errors import SphbenchError

SELECT_HELP = (
    "rate only runs whose setup or run config hash starts so (repeatable; the hashes are listed when "
    "a store holds several configs)"
)
MATCH_HELP = "rate only runs whose config agrees with every value this run config sets (a file or a shipped name)"


def _selection(select: list[str], match: Path | None):
    from sphbench.config import check_top_level_keys, read_toml
    from sphbench.results.selection import Selection
    from sphbench.shipped import find_config

    wanted = None
    if match is not None:
        wanted = read_toml(find_config(match))
        reg = _registry()
        check_top_level_keys(wanted, reg.all_names())
        for key, value in wanted.items():
            if key in ("physics", "relaxation", "recording", "numerics") and not isinstance(value, dict):
                raise SphbenchError(f"--config {match}: [{key}] must be a table")
    return Selection(prefixes=[p.strip().lower() for p in select], config=wanted)


def _ratings_source(
    runs: Path,
    ratings_file: Path | None,
    measures: Path | None,
    select: list[str] | None = None,
    match: Path | None = None,
):
    from sphbench.results.ratings import MEASURES_FILE, collect_runs, load_measures, load_ratings, ratings_from_runs
    from sphbench.results.selection import select_runs
    from sphbench.shipped import find_ratings

    if ratings_file is not None:
        if select or match is not None:
            raise SphbenchError("--select and --config choose stored runs; they cannot be used with --ratings FILE")
        return load_ratings(find_ratings(ratings_file))
    selection = _selection(select or [], match)
    measures_cfg = load_measures(measures or MEASURES_FILE)
    skipped: list[str] = []
    records = collect_runs(runs, skipped)
    for note in skipped:
        _warn(f"left out: {note}")
    if not records:
        raise SphbenchError(f"no run files in {runs}; run experiments first (sphbench matrix) or pass --ratings FILE")
    from sphbench.results.selection import DefaultSetups

    notes: list[str] = []
    chosen = select_runs(records, selection, DefaultSetups(_registry()), notes)
    for note in notes:
        _warn(note)
    return ratings_from_runs(chosen, measures_cfg, name=f"runs in {runs}")


def nothing_to_score(weights, table, runs: Path | None) -> None:
    """Stop with exit code 2 where none of the use case's weighted rows was run for any method: every total
    would be 'missing' and there would be no winner (a row that was run but not rated, such as one of a
    single method, still counts as there and is scored with a warning)."""
    from sphbench.results.ratings import NOT_RUN

    rows = [r for r, v in weights.weights.items() if v > 0]
    if any(table.reason(row, m) != NOT_RUN for row in rows for m in table.methods):
        return
    named = ", ".join(rows)
    if runs is None:
        raise SphbenchError(
            f"nothing to score: the ratings {table.name or 'file'} have no score in any of use case "
            f"{weights.name!r}'s rows ({named})"
        )
    experiments = ",".join(r.replace(".", "_") for r in rows)
    held = sorted({row for row in _rows_with_runs(table)})
    raise SphbenchError(
        f"nothing to score: none of use case {weights.name!r}'s rows ({named}) has a run in {runs}"
        f" (the store has runs for {', '.join(held) if held else 'no rated row'}); run their "
        f"experiments first, e.g. sphbench matrix --exp {experiments}, or pass --ratings FILE"
    )


def _rows_with_runs(table) -> list[str]:
    from sphbench.results.ratings import ALL_ROWS, NOT_RUN

    return [row for row in ALL_ROWS if any(table.reason(row, m) != NOT_RUN for m in table.methods)]


def _reference(compare_with: str):
    from sphbench.results.ratings import load_ratings
    from sphbench.shipped import find_ratings

    return load_ratings(find_ratings(compare_with))


@command()
def score(
    weights: str = typer.Option(
        ..., "--weights", help="use-case weights: a shipped name (shallow, pouring; see sphbench list) or a TOML file"
    ),
    runs: Path = typer.Option(Path("runs"), "--runs", help="rate the runs stored here (default)"),
    ratings_file: Path = typer.Option(
        None, "--ratings", help="use a ratings file instead, or 'reference' (the paper's Table 8)"
    ),
    measures: Path = typer.Option(None, "--measures", help="measure-to-row mapping (default: the shipped one)"),
    select: list[str] = typer.Option([], "--select", help=SELECT_HELP),
    match: Path = typer.Option(None, "--config", help=MATCH_HELP),
    compare_with: str = typer.Option(None, "--compare", help="'reference' or a ratings file to put beside"),
    as_json: bool = typer.Option(False, "--json", help="one JSON document on stdout"),
) -> None:
    """Weighted rating table for a use case: rows, scores per method, totals and the winner."""
    from sphbench.results.score import compare, load_weights
    from sphbench.results.score import score as compute
    from sphbench.shipped import find_weights

    w = load_weights(find_weights(weights))
    table = _ratings_source(runs, ratings_file, measures, select, match)
    nothing_to_score(w, table, runs if ratings_file is None else None)
    result = compute(w, table)
    comparison = reference_result = None
    if compare_with:
        ref = _reference(compare_with)
        comparison = compare(table, ref, result.rows)
        reference_result = compute(w, ref)
    if as_json:
        doc = result.to_json()
        if table.runs:
            doc["runs"] = table.runs
        if comparison is not None and reference_result is not None:  # both set by --compare
            doc["compare"] = {
                "reference": reference_result.ratings.name,
                "reference_totals": reference_result.to_json()["totals"],
                "reference_winner": reference_result.winner,
                "rows": [
                    {
                        "row": c.row,
                        "agrees": c.agrees,
                        "missing": c.missing,
                        "too_few": c.too_few,
                        "kendall_tau": c.tau,
                        "swapped_pairs": [list(p) for p in c.swapped],
                    }
                    for c in comparison
                ],
            }
        print(json.dumps(doc, indent=2))
        return
    for warning in result.warnings:
        _warn(warning)
    table_view = Table(
        title=f"{w.name}: {w.description}" if w.description else w.name,
        header_style="bold",
        caption=f"ratings: {table.name}",
    )
    table_view.add_column("row")
    table_view.add_column("weight", justify="right")
    for m in table.methods:
        table_view.add_column(m, justify="right")
    for row in result.rows:
        cells = []
        for m, v in zip(table.methods, table.row(row), strict=True):
            text = table.reason(row, m) or _fmt(v)
            cells.append(Text(text, style="bold green" if m in result.best_per_row[row] else ""))
        table_view.add_row(row, f"{w.weights[row]:.2f}", *cells)
    best_total = set(result.winner.split(" = ")) if result.winner else set()
    table_view.add_row(
        Text("total", style="bold"),
        "1.00",
        *[Text(_fmt(result.totals[m]), style="bold reverse green" if m in best_total else "") for m in table.methods],
    )
    console.print(table_view)
    console.print(
        Text.assemble(
            "winner: ",
            (result.winner or "none (totals missing)", "bold green"),
            f" with {_fmt(result.totals[result.winner])}" if result.winner in result.totals else "",
        )
    )
    if comparison is not None and reference_result is not None:
        cmp = Table(title=f"compared with {reference_result.ratings.name}", header_style="bold")
        for col in ("row", "ours (best first)", "reference (best first)", "tau", "ordering"):
            cmp.add_column(col)
        for c in comparison:

            def order(vals):
                return " > ".join(m for m, v in sorted(vals.items(), key=lambda t: -t[1] if t[1] == t[1] else 1e9))

            pairs = ", ".join(f"{a}/{b}" for a, b in c.swapped)
            verdict = (
                Text("not run", style="yellow")
                if c.missing
                else Text("not compared: fewer than two methods rated", style="yellow")
                if c.too_few
                else Text("agrees", style="green")
                if c.agrees
                else Text.assemble(("differs", "red"), f": {pairs}")
            )
            cmp.add_row(c.row, order(c.ours), order(c.reference), "-" if c.tau is None else f"{c.tau:.2f}", verdict)
        console.print(cmp)
        console.print(f"reference winner: {reference_result.winner}")


@command()
def ratings(
    runs: Path = typer.Option(Path("runs"), "--runs", help="run store to rate"),
    measures: Path = typer.Option(None, "--measures", help="measure-to-row mapping (default: the shipped one)"),
    select: list[str] = typer.Option([], "--select", help=SELECT_HELP),
    match: Path = typer.Option(None, "--config", help=MATCH_HELP),
    out: Path = typer.Option(Path("reports"), "--out", help="directory for ratings.nc and ratings.toml"),
    as_json: bool = typer.Option(False, "--json", help="one JSON document on stdout instead of the table"),
) -> None:
    """Compute the rating table from stored runs; write it as NetCDF and TOML (usable with --ratings). The
    TOML file records the setup and run config hashes of the rated runs. With --json: one document
    {"ratings_toml", "ratings_nc", "methods", "rows": {row: {method: score or null}}, "not_rated": {row:
    {method: why}}, "runs"}; warnings go to stderr."""

    from sphbench.run.preflight import check_output_dir, check_output_file

    check_output_dir(out, "output folder")
    for name in ("ratings.nc", "ratings.toml"):
        check_output_file(out / name, "ratings file")
    table = _ratings_source(runs, None, measures, select, match)
    out.mkdir(parents=True, exist_ok=True)
    from sphbench.store import write_run

    write_run(table.to_dataset().assign_attrs(schema_version=1), out / "ratings.nc")
    from sphbench.atomic import write_text

    write_text(out / "ratings.toml", table.to_toml())
    if as_json:
        print(json.dumps(ratings_json(table, out), indent=2))
        return
    view = Table(title=f"ratings from {runs}", header_style="bold", caption=table.description)
    view.add_column("row")
    for m in table.methods:
        view.add_column(m, justify="right")
    from sphbench.results.ratings import ALL_ROWS

    for row in ALL_ROWS:
        view.add_row(
            row, *[table.reason(row, m) or _fmt(v) for m, v in zip(table.methods, table.row(row), strict=True)]
        )
    console.print(view)
    console.print(f"wrote {out / 'ratings.nc'} and {out / 'ratings.toml'}")


def ratings_json(table, out: Path) -> dict:
    """`sphbench ratings --json`: the written files and the table (null where a cell has no score, with the
    reason under not_rated)."""
    import math

    from sphbench.results.ratings import ALL_ROWS

    def clean(v: float) -> float | None:
        return round(float(v), 6) if math.isfinite(v) else None

    rows = {row: {m: clean(v) for m, v in zip(table.methods, table.row(row), strict=True)} for row in ALL_ROWS}
    why = {row: {m: table.reason(row, m) for m in table.methods if table.reason(row, m)} for row in ALL_ROWS}
    return {
        "ratings_toml": str(out / "ratings.toml"),
        "ratings_nc": str(out / "ratings.nc"),
        "name": table.name,
        "methods": list(table.methods),
        "rows": rows,
        "not_rated": {r: w for r, w in why.items() if w},
        "runs": table.runs,
    }
