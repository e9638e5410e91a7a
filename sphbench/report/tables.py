"""The report's tables: the rating table (best per row marked, rows not run shown as such), each use
case's scores, the comparison with a reference table, each experiment's scalar metrics, run times and
the runs shown."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from sphbench.report.page import Cell, Table, cell, number
from sphbench.report.runs import ReportRun, RunGroup, StoreView
from sphbench.results.ratings import ALL_ROWS, NOT_RUN, MeasuresConfig, RatingsTable
from sphbench.results.score import ScoreResult, _best, compare


def _score_cell(table: RatingsTable, row: str, method: str, value: float, best: bool) -> Cell:
    """A score, or why there is none ("not run", "did not reach: <phase>", "error", "not rated: ...")."""
    if np.isfinite(value):
        return number(value, "{:.2f}", best=best)
    why = table.reason(row, method) or NOT_RUN
    return cell(why, missing=True, bad=why != NOT_RUN and not why.startswith("not rated"))


def rating_table(table: RatingsTable, caption: str = "") -> Table:
    rows = []
    for row in ALL_ROWS:
        values = dict(zip(table.methods, table.row(row), strict=True))
        best = set(_best(values))
        rated = any(np.isfinite(v) for v in values.values())
        rows.append(
            [cell(row, missing=not rated)] + [_score_cell(table, row, m, v, m in best) for m, v in values.items()]
        )
    text = caption or (
        "Scores on the paper's fixed scale: 1 (worst) to 6 (best) for physically reasonable "
        "results, -6 to -1 for unreasonable ones, whatever the number of methods. ★ marks the best "
        "score of each row (ties share it). 'not run': no run of the row's experiments for that "
        "method, never counted as zero; 'did not reach: <phase>': the run stopped at a phase's cap "
        "(incomplete, or its relaxation capped), and is never scored; 'error': the run stopped "
        "before it finished; 'not rated': fewer than two methods to compare."
    )
    return Table(["row", *table.methods], rows, text)


def use_case_table(result: ScoreResult, reference: ScoreResult | None = None) -> Table:
    methods = result.ratings.methods
    rows = []
    for row in result.rows:
        values = dict(zip(methods, result.ratings.row(row), strict=True))
        best = set(result.best_per_row[row])
        rows.append(
            [cell(row), cell(f"{result.weights.weights[row]:.2f}")]
            + [_score_cell(result.ratings, row, m, values[m], m in best) for m in methods]
        )
    winners = set(result.winner.split(" = ")) if result.winner else set()
    rows.append(
        [cell("total"), cell("1.00")]
        + [number(result.totals[m], "{:.2f}", missing="missing", best=m in winners) for m in methods]
    )
    if reference is not None:
        ref_total = reference.totals
        ref_winners = set(reference.winner.split(" = ")) if reference.winner else set()
        rows.append(
            [cell(f"total, {reference.ratings.name}"), cell("")]
            + [
                number(
                    ref_total.get(m, float("nan")),
                    "{:.2f}",
                    missing="not rated there",
                    note="its winner" if m in ref_winners else "",
                )
                for m in methods
            ]
        )
    caption = (
        "Weighted sum of the row scores; a total is missing where a weighted row was not run for the "
        "method. ★: best of the row / the winner."
    )
    return Table(["row", "weight", *methods], rows, caption)


def comparison_table(ours: RatingsTable, reference: RatingsTable) -> Table:
    rows = []

    def order(values: dict[str, float]) -> str:
        finite = sorted(((m, v) for m, v in values.items() if math.isfinite(v)), key=lambda t: -t[1])
        return " > ".join(m for m, _ in finite) or "-"

    for c in compare(ours, reference, list(ALL_ROWS)):
        why = {ours.reason(c.row, m) for m in ours.methods} - {"", NOT_RUN}
        if c.missing and why:
            verdict = cell("not compared: no method rated here (" + "; ".join(sorted(why)) + ")", missing=True)
        elif c.missing:
            verdict = cell(NOT_RUN, missing=True)
        elif c.too_few:
            verdict = cell("not compared: fewer than two methods rated", missing=True)
        elif c.agrees:
            verdict = cell("agrees")
        else:
            verdict = cell("differs: " + ", ".join(f"{a}/{b}" for a, b in c.swapped), bad=True)
        rows.append(
            [
                cell(c.row),
                cell(order(c.ours)),
                cell(order(c.reference)),
                cell("-" if c.tau is None else f"{c.tau:.2f}", missing=c.tau is None),
                verdict,
            ]
        )
    common = [m for m in ours.methods if m in reference.methods]
    caption = (
        f"Per row, the methods both tables rate ({', '.join(common) or 'none'}), best first; Kendall's tau "
        "of the two orders; the pairs whose order differs (a tie on one side counts as differing). Both "
        "tables are on the paper's fixed scale (1..6, -6..-1 unreasonable); a row that fewer than two "
        "common methods are rated in is not compared."
    )
    return Table(["row", "ours (best first)", f"{reference.name} (best first)", "tau", "ordering"], rows, caption)


def metric_table(group: RunGroup, table: RatingsTable, measures: MeasuresConfig) -> Table:
    """Every scalar metric of the group's runs; rated measures carry their direction and scores, the
    best-scored value marked."""
    methods = [r.method for r in group.runs]
    by_method = {r.method: r for r in group.runs}
    names: dict[str, tuple[str, str]] = {}
    for run in group.runs:
        ds = run.ds
        for name in run.record.metrics:
            if name not in names and name in ds:
                names[name] = (ds[name].attrs.get("units", ""), ds[name].attrs.get("long_name", ""))
    rated = {
        m: spec.direction for spec in measures.measure if spec.experiment == group.experiment for m in spec.metrics
    }
    prefix = f"{group.key}."
    rows = []
    for name, (units, long_name) in names.items():
        scores = table.measure_scores.get(prefix + name, {})
        best = set(_best({m: float(v) for m, v in scores.items()})) if scores else set()
        cells: list[Cell] = [
            cell(name, note=long_name),
            cell(units if units != "1" else ""),
            cell({"min": "lower", "max": "higher", "zero": "nearer 0"}.get(rated.get(name, ""), "")),
        ]
        for m in methods:
            run = by_method[m]
            value = run.record.metrics.get(name)
            note = f"score {scores[m]:.2f}" if m in scores else ""
            if not run.record.rated and name in rated:
                note = f"not rated: {run.record.not_rated_reason}"
            cells.append(
                number(
                    value if value is not None else float("nan"),
                    "{:.4g}",
                    missing="-",
                    best=m in best,
                    note=note,
                    bad=run.status == "unstable" or not run.record.rated,
                )
            )
        rows.append(cells)
    caption = (
        "Scalar metrics of each run. 'better': the direction of a rated measure (sphbench's measures.toml); "
        "its scores under the values, ★ the best-scored. Unrated metrics are shown for reference; a run "
        "that did not reach a phase (or ended in an error) is shown but never scored."
    )
    return Table(["metric", "units", "better", *methods], rows, caption)


def paper_metric_table(group: RunGroup, paper: dict[str, dict[str, dict[str, float]]]) -> Table | None:
    """The group's measured metrics beside the paper's, method by method, with the ratio measured / paper;
    None where the paper has no values for this experiment (and variant)."""
    published = paper.get(group.key)
    if not published:
        return None
    by_method = {r.method: r for r in group.runs}
    methods = [m for m in by_method if any(m in vals for vals in published.values())]
    if not methods:
        return None
    rows = []
    for name, vals in published.items():
        cells: list[Cell] = [cell(name)]
        for m in methods:
            ours = by_method[m].record.metrics.get(name)
            theirs = vals.get(m)
            if theirs is None:
                cells.append(cell("-", missing=True))
            elif ours is None or not math.isfinite(ours):
                cells.append(
                    cell(f"- / {theirs:.3g}", missing=True, note=by_method[m].record.not_rated_reason or "not measured")
                )
            else:
                ratio = f"x{ours / theirs:.3g}" if theirs != 0 else "paper 0"
                cells.append(cell(f"{ours:.3g} / {theirs:.3g}", note=ratio, bad=not by_method[m].record.rated))
        rows.append(cells)
    caption = (
        "This run store's value / the paper's (Akhunov et al. 2023, Tables 1-7), per method, and the ratio "
        "measured / paper under it. The paper's runs are its own (openMaelstrom on a GPU, its own "
        "resolution choices): a ratio says how far apart the two are, not which is right."
    )
    return Table(["metric", *methods], rows, caption)


def _phases(run: ReportRun) -> str:
    try:
        phases = json.loads(run.ds.attrs.get("phases", "[]"))
    except ValueError:
        return ""
    parts = []
    for p in phases:
        if "relaxation_time" in p:
            note = " capped" if p.get("capped") else " reused" if p.get("reused") else ""
            parts.append(f"{p.get('name', '')} {float(p['relaxation_time']):.3g} s{note}")
        elif "duration" in p:
            parts.append(f"{p.get('name', '')} {float(p['duration']):.3g} s")
    return ", ".join(parts)


def run_time_table(view: StoreView) -> Table:
    rows = []
    for run in view.runs:
        a = run.ds.attrs

        def value(key: str, fmt: str, a=a) -> Cell:
            return number(float(a.get(key, float("nan"))), fmt, missing="-")

        rows.append(
            [
                cell(f"{run.record.experiment} {run.record.variant}".strip()),
                cell(run.method),
                cell(run.status, bad=run.status not in ("ok",)),
                cell(str(a.get("device_name", "?"))),
                cell(f"{int(a.get('steps', 0))}"),
                value("simulated_time_s", "{:.3g}"),
                value("wall_time_s", "{:.3g}"),
                value("steps_per_second", "{:.0f}"),
                cell(_phases(run)),
                cell(run.hash12),
            ]
        )
    caption = (
        "Wall time of the simulation (without compiling and the scene build, which prepare_time_s in the "
        "run file holds), steps per second, and each phase's simulated length (relaxation: when the "
        "criterion held; 'capped': it hit its cap; 'reused': a stored relaxed state was used)."
    )
    return Table(
        [
            "experiment",
            "method",
            "status",
            "device",
            "steps",
            "simulated [s]",
            "wall [s]",
            "steps/s",
            "phases",
            "run config",
        ],
        rows,
        caption,
    )


def runs_table(view: StoreView) -> Table:
    rows = []
    for group in view.groups:
        for run in group.runs:
            rows.append(
                [
                    cell(group.key),
                    cell(run.method),
                    cell(run.record.setup),
                    cell(run.record.config_hash[:12]),
                    cell(run.digest[:12]),
                    cell(_relative(run.path, view.root)),
                    cell(run.record.created),
                ]
            )
    caption = (
        "Setup hash: the config apart from the method (what ratings compare within); run config hash: the "
        "run file's name; content: the file's SHA-256 (what the cached figures are keyed by)."
    )
    return Table(["experiment", "method", "setup", "run config", "content", "file", "created"], rows, caption)


def _relative(path: Path, root: Path) -> str:
    try:
        return str(Path(path).relative_to(root))
    except ValueError:
        return str(path)
