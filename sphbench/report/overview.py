"""Figures across experiments: the rating table as a heat map (beside the reference when compared), the
use cases' totals, and the speed of every run."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from sphbench.report.cache import digest_text
from sphbench.report.makers import FigureSpec
from sphbench.report.runs import StoreView
from sphbench.report.style import method_color
from sphbench.results.ratings import ALL_ROWS, SCALE, RatingsTable
from sphbench.results.score import ScoreResult, _best

RATINGS = "overview.ratings/2"
USE_CASES = "overview.use_cases/1"
SPEED = "overview.speed/1"


def _table_payload(t: RatingsTable) -> list:
    return [t.methods, [[None if not np.isfinite(v) else round(float(v), 6) for v in row] for row in t.values]]


def _short(reason: str) -> str:
    """A cell's reason, short enough for a heat-map cell."""
    if reason.startswith("did not reach: "):
        return "not reached:\n" + reason[len("did not reach: ") :]
    return "not rated" if reason.startswith("not rated") else reason


def ratings_figure(ours: RatingsTable, reference: RatingsTable | None) -> FigureSpec:
    tables = [ours] + ([reference] if reference is not None else [])

    def draw() -> Figure:
        width = sum(1.6 + 0.9 * len(t.methods) for t in tables) + 1.2
        fig = Figure(figsize=(width, 5.2), layout="constrained")
        axes = fig.subplots(1, len(tables), squeeze=False, width_ratios=[len(t.methods) + 1 for t in tables])[0]
        image = None
        for ax, t in zip(axes, tables, strict=True):
            values = np.ma.masked_invalid(t.values)
            image = ax.imshow(values, cmap="RdYlGn", vmin=-SCALE, vmax=SCALE, aspect="auto")
            ax.set_facecolor("0.9")
            ax.set_xticks(range(len(t.methods)), t.methods, rotation=40, ha="right", fontsize=8)
            ax.set_yticks(range(len(ALL_ROWS)), ALL_ROWS, fontsize=8)
            for i, row in enumerate(ALL_ROWS):
                scores = dict(zip(t.methods, t.row(row), strict=True))
                best = set(_best(scores))
                for j, m in enumerate(t.methods):
                    v = t.values[i, j]
                    text = _short(t.reason(row, m)) if not np.isfinite(v) else f"{v:.2f}" + (" *" if m in best else "")
                    ax.text(
                        j,
                        i,
                        text,
                        ha="center",
                        va="center",
                        fontsize=7,
                        color="0.45" if not np.isfinite(v) else "black",
                        fontweight="bold" if m in best else "normal",
                    )
            ax.set_title("from the runs shown" if t is ours else t.name, fontsize=9)
        if image is not None:
            fig.colorbar(
                image, ax=axes, label="score (the paper's fixed scale: -6 worst unreasonable ... 6 best)", shrink=0.8
            )
        return fig

    cap = (
        "Rating-table scores per row and method on the paper's fixed scale (1..6, -6..-1 unreasonable; green: "
        "better); * marks the best of each row; grey cells have no score: not run, not reached (a phase hit its "
        "cap), error, or not rated (fewer than two methods). Ideal: a method that is best in the rows a use "
        "case weights."
    )
    if reference is not None:
        cap += f" Right: {reference.name}; same colour scale."
    key = digest_text(
        RATINGS,
        *[_table_payload(t) for t in tables],
        *[t.reasons for t in tables],
        reference.name if reference else None,
    )
    return FigureSpec("overview/ratings", "rating table", cap, draw, [key], [t.name for t in tables], RATINGS)


def use_case_figure(results: list[tuple[ScoreResult, ScoreResult | None]]) -> FigureSpec | None:
    """One panel per use case: each method's total (solid) beside the reference's (hatched); None if no
    total exists at all."""
    if not any(
        np.isfinite(v) for r, ref in results for v in [*r.totals.values(), *(ref.totals.values() if ref else [])]
    ):
        return None
    methods = list(
        dict.fromkeys(m for r, ref in results for m in [*r.ratings.methods, *(ref.ratings.methods if ref else [])])
    )

    def draw() -> Figure:
        fig = Figure(figsize=(0.6 + len(results) * (1.0 + 0.55 * len(methods)), 3.8), layout="constrained")
        axes = fig.subplots(1, len(results), squeeze=False, sharey=True)[0]
        x = np.arange(len(methods))
        for ax, (res, ref) in zip(axes, results, strict=True):
            ours = np.array([res.totals.get(m, np.nan) for m in methods])
            colors = [method_color(m) for m in methods]
            ax.bar(x - 0.2, np.nan_to_num(ours), 0.4, color=colors, label="from the runs shown")
            for xi, v in zip(x, ours, strict=True):
                if not np.isfinite(v):
                    ax.text(xi - 0.2, 0, "not run", rotation=90, ha="center", va="bottom", fontsize=6.5, color="0.4")
            if ref is not None:
                theirs = np.array([ref.totals.get(m, np.nan) for m in methods])
                ax.bar(
                    x + 0.2,
                    np.nan_to_num(theirs),
                    0.4,
                    color=colors,
                    alpha=0.45,
                    hatch="//",
                    edgecolor="0.3",
                    lw=0.3,
                    label=ref.ratings.name,
                )
            ax.set_xticks(x, methods, rotation=40, ha="right", fontsize=7)
            ax.axhline(0, color="0.3", lw=0.8)
            ax.set_title(res.weights.name, fontsize=9)
            ax.grid(True, axis="y", alpha=0.3)
        axes[0].set_ylabel("weighted total")
        axes[0].legend(fontsize=7, loc="upper left")
        return fig

    payload = [[r.weights.name, r.totals, ref.totals if ref else None] for r, ref in results]
    cap = (
        "Each use case's weighted total per method: solid from the runs shown, hatched from the reference "
        "table where compared; 'not run': a weighted row has no run for the method, so there is no total. "
        "Ideal: one method clearly above the others."
    )
    return FigureSpec(
        "overview/use_cases",
        "use-case totals",
        cap,
        draw,
        [digest_text(USE_CASES, payload)],
        [r.weights.name for r, _ in results],
        USE_CASES,
    )


def speed_figure(view: StoreView) -> FigureSpec:
    runs = view.runs

    def draw() -> Figure:
        labels = [f"{r.record.experiment} {r.record.variant} {r.method}".replace("  ", " ") for r in runs]
        fig = Figure(figsize=(7.5, 0.8 + 0.22 * len(runs)), layout="constrained")
        ax = fig.subplots()
        sps = [float(r.ds.attrs.get("steps_per_second", float("nan"))) for r in runs]
        y = np.arange(len(runs))[::-1]
        ax.barh(y, sps, color=[method_color(r.method) for r in runs])
        for yi, r, v in zip(y, runs, sps, strict=True):
            ax.text(v, yi, f" {v:.0f} on {r.ds.attrs.get('device_name', '?')}", va="center", fontsize=6.5)
        ax.set_yticks(y, labels, fontsize=7)
        if any(np.isfinite(v) and v > 0 for v in sps):
            ax.set_xscale("log")
        ax.set_xlabel("steps per second (log)")
        ax.grid(True, axis="x", alpha=0.3)
        return fig

    cap = (
        "Simulation speed of every run shown, with the device it ran on (runs on different devices are not "
        "comparable). Ideal: fast; speed is reported, never rated."
    )
    return FigureSpec(
        "overview/speed",
        "steps per second",
        cap,
        draw,
        [digest_text(SPEED, [r.digest for r in runs])],
        [f"{r.method} {r.hash12}" for r in runs],
        SPEED,
    )
