"""Figure makers: a registry keyed by experiment name, and a generic fallback that plots any experiment.

A maker takes the runs of one experiment and variant (:class:`~sphbench.report.runs.RunGroup`) and
returns :class:`FigureSpec` objects: a title, a caption that says what ideal looks like, the inputs
that key the cache and a ``draw`` function that reads the data only when the figure must be drawn.
After the experiment's own makers, the generic fallback adds a figure for every variable they did not
claim:

- the step log's ``v_avg`` and ``density_error_mean`` against simulated time, phase ends marked;
- every 1D metric ending in ``_series``, against its frame-time coordinate (``eval_frame_time``);
- every 2D metric starting with ``hist_`` as a time x value image (value coordinate such as
  ``p_bin_center`` on its second dimension);
- every frame statistic ``<stat>_histogram (frame_time, world, <stat>_bin)`` the same way (mean over
  worlds).

So a new experiment appears in the report without a change here; a specific maker can be added with
``@figure_maker("experiment_name")`` for the paper's layouts.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from matplotlib.colors import LogNorm, Normalize
from matplotlib.figure import Figure

from sphbench.report.ideals import caption, ideal_of
from sphbench.report.runs import ReportRun, RunGroup
from sphbench.report.style import (
    OTHERS_COLOR,
    choose_scale,
    colorbar_axes,
    downsample,
    edges_from_centres,
    first_in_row,
    label_of,
    method_color,
    method_dash,
    no_data,
    panel_figure,
    side_labels,
    status_note,
    time_axis,
    value_axis,
)

#: the step-log quantities every report shows (when the runs logged them)
STEP_LOG = ("v_avg", "density_error_mean")
#: room for the colour bar of the histograms [inches]
COLORBAR_WIDTH = 1.1
SIDE_BY_SIDE = "one panel per method, all on the same axes; in each panel the other methods are drawn in grey"


@dataclass
class FigureSpec:
    slug: str  # the file's path under figures/, without ".png"
    title: str
    caption: str
    draw: Callable[[], Figure]
    inputs: list[str]  # digests of everything it shows (the cache key)
    shows: list[str]  # what it shows, for the manifest (method and run config hash)
    maker: str  # maker name and version (part of the key: a changed maker redraws its figures)
    variables: tuple[str, ...] = field(default=())


Maker = Callable[[RunGroup], list[FigureSpec]]
_MAKERS: dict[str, list[Maker]] = {}


def figure_maker(*experiments: str) -> Callable[[Maker], Maker]:
    """Register a maker for the named experiments (several makers per experiment are allowed)."""

    def register(fn: Maker) -> Maker:
        for name in experiments:
            _MAKERS.setdefault(name, []).append(fn)
        return fn

    return register


def registered_makers(experiment: str) -> list[Maker]:
    """The makers registered so far for ``experiment`` (:mod:`sphbench.report.figures` imports every module
    that registers some before it asks)."""
    return list(_MAKERS.get(experiment, []))


def safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def _inputs(group: RunGroup, *parts: str) -> list[str]:
    return [r.digest for r in group.runs] + list(parts)


def _shows(group: RunGroup) -> list[str]:
    return [f"{r.method} {r.hash12}" for r in group.runs]


def _run_title(run: ReportRun) -> str:
    return run.method + status_note(run.status, run.ds.attrs.get("unstable_reason", ""))


def _values(run: ReportRun, name: str) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(time, values, time label) of a 1D variable of ``run``, or None if the run does not hold it."""
    if name not in run.ds.data_vars or run.ds[name].ndim != 1 or run.ds[name].size == 0:
        return None
    var = run.ds[name]
    t, tlabel = time_axis(run.ds, var)
    return t, np.asarray(var.values, dtype=np.float64), tlabel


def generic_figures(group: RunGroup, claimed: set[str]) -> list[FigureSpec]:
    variables = group.variables
    specs = [step_log_figure(group, name) for name in STEP_LOG if name in variables and name not in claimed]
    for name, var in variables.items():
        if name in claimed:
            continue
        metric = var.attrs.get("role") == "metric"
        if metric and var.ndim == 1 and name.endswith("_series"):
            specs.append(series_figure(group, [(None, name)], f"{name}", label_of(var, name)))
        elif metric and var.ndim == 2 and name.startswith("hist_"):
            specs.append(histogram_figure(group, [(None, name)], name, label_of(var, name)))
        elif not metric and var.ndim == 3 and name.endswith("_histogram") and var.dims[1] == "world":
            specs.append(histogram_figure(group, [(None, name)], name, label_of(var, name)))
    return specs


def series_figure(
    group: RunGroup,
    rows: Sequence[tuple[str | None, str]],
    slug: str,
    title: str,
    scale: str | None = None,
    ideal: str | None = None,
    maker: str = "generic.series/1",
) -> FigureSpec:
    """Time series of one or more 1D variables (one row each), one panel per method, shared axes."""
    variables = group.variables
    names = tuple(n for _, n in rows)
    what = "; ".join(
        f"{label}: {label_of(variables[n], n)}" if label else label_of(variables[n], n)
        for label, n in rows
        if n in variables
    )
    ideal_text = ideal or " / ".join(dict.fromkeys(ideal_of(group.experiment, n, variables.get(n)) for n in names))

    def draw() -> Figure:
        fig, axes = panel_figure(len(group.runs), rows_per_panel=len(rows), title=f"{group.title}: {title}")
        data = {(n, j): _values(run, n) for n in names for j, run in enumerate(group.runs)}
        present = [d for d in data.values() if d is not None]
        chosen = choose_scale([d[1] for d in present], scale)
        if chosen == "log":  # zeros (the first frame of a displacement) have no place on a log axis
            data = {k: None if d is None else (d[0], np.where(d[1] > 0, d[1], np.nan), d[2]) for k, d in data.items()}
        for r, (label, name) in enumerate(rows):
            for j, run in enumerate(group.runs):
                ax = axes[r, j]
                for k in range(len(group.runs)):
                    other = data[(name, k)]
                    if k != j and other is not None:
                        ax.plot(*downsample(other[0], other[1]), color=OTHERS_COLOR, lw=0.8, zorder=1)
                own = data[(name, j)]
                if own is None:
                    no_data(ax, f"no {name}")
                else:
                    ax.plot(
                        *downsample(own[0], own[1]),
                        color=method_color(run.method),
                        ls=method_dash(run.method),
                        lw=1.6,
                        zorder=2,
                    )
                if r == 0:
                    ax.set_title(_run_title(run), fontsize=9)
                if first_in_row(j, len(group.runs)) and label:
                    ax.set_ylabel(label, fontsize=9)
                ax.grid(True, alpha=0.3)
        if chosen == "log":
            axes[0, 0].set_yscale("log")
        ylabel = None
        if names[0] in variables:
            ylabel = (
                label_of(variables[names[0]], names[0])
                if len(rows) == 1
                else f"[{variables[names[0]].attrs.get('units', '')}]"
            )
        side_labels(fig, present[0][2] if present else "time", ylabel)
        return fig

    note = "Logarithmic value axis." if scale == "log" else ""
    return FigureSpec(
        f"{safe(group.key)}/{safe(slug)}",
        title,
        caption(f"{what} over time, {SIDE_BY_SIDE}", ideal_text, note),
        draw,
        _inputs(group, maker, *names),
        _shows(group),
        maker,
        names,
    )


def _histogram(run: ReportRun, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, str, str, int] | None:
    """(time edges, value edges, fractions (time, bin), time label, value label, worlds averaged) of a
    ``hist_*`` metric (time, bin) or a frame statistic histogram (frame_time, world, bin)."""
    if name not in run.ds.data_vars:
        return None
    var = run.ds[name]
    if var.size == 0 or var.ndim not in (2, 3):
        return None
    values = np.asarray(var.values, dtype=np.float64)
    worlds = 1
    if var.ndim == 3:
        worlds = values.shape[1]
        values = np.nanmean(values, axis=1)
    t, tlabel = time_axis(run.ds, var)
    v, vlabel = value_axis(run.ds, var, axis=var.ndim - 1)
    return edges_from_centres(t), edges_from_centres(v), values, tlabel, vlabel, worlds


def histogram_figure(
    group: RunGroup,
    rows: Sequence[tuple[str | None, str]],
    slug: str,
    title: str,
    ideal: str | None = None,
    reference: Callable[[ReportRun], list[tuple[float, str]]] | None = None,
    maker: str = "generic.histogram/1",
    note: str = "",
) -> FigureSpec:
    """2D time x value histograms (one row per variable, one column per method), shared axes and one
    logarithmic colour scale; empty bins are white. ``reference`` gives horizontal lines per run."""
    variables = group.variables
    names = tuple(n for _, n in rows)
    what = "; ".join(
        f"{label}: {label_of(variables[n], n)}" if label else label_of(variables[n], n)
        for label, n in rows
        if n in variables
    )
    ideal_text = ideal or " / ".join(dict.fromkeys(ideal_of(group.experiment, n, variables.get(n)) for n in names))

    def draw() -> Figure:
        n = len(group.runs)
        fig, axes = panel_figure(
            n, rows_per_panel=len(rows), extra_width=COLORBAR_WIDTH, title=f"{group.title}: {title}"
        )
        data = {(name, j): _histogram(run, name) for name in names for j, run in enumerate(group.runs)}
        positive = [d[2][d[2] > 0] for d in data.values() if d is not None]
        positive = [p for p in positive if p.size]
        norm: Normalize
        if positive:
            low, high = min(p.min() for p in positive), max(p.max() for p in positive)
            norm = LogNorm(low / 10 if low == high else low, high)  # one value only: a decade below it
        else:
            norm = Normalize(0.0, 1.0)
        mappable = None
        for r, (label, name) in enumerate(rows):
            for j, run in enumerate(group.runs):
                ax = axes[r, j]
                d = data[(name, j)]
                if d is None:
                    no_data(ax, f"no {name}")
                else:
                    te, ve, h, _, _, _ = d
                    mappable = ax.pcolormesh(
                        te,
                        ve,
                        np.ma.masked_less_equal(h.T, 0.0),
                        norm=norm,
                        cmap="viridis",
                        shading="flat",
                        rasterized=True,
                    )
                    for value, text in reference(run) if reference else []:
                        if np.isfinite(value):
                            ax.axhline(value, color="red", lw=0.9, ls="--")
                            ax.text(te[0], value, f" {text}", color="red", fontsize=7, va="bottom")
                if r == 0:
                    ax.set_title(_run_title(run), fontsize=9)
                if first_in_row(j, n):
                    vlabel = d[4] if d is not None else ""
                    ax.set_ylabel(f"{label}\n{vlabel}" if label else vlabel, fontsize=9)
        if mappable is not None:
            fig.colorbar(mappable, cax=colorbar_axes(fig, COLORBAR_WIDTH), label="fraction of particles per bin")
        tlabels = [d[3] for d in data.values() if d is not None]
        side_labels(fig, tlabels[0] if tlabels else "time")
        return fig

    worlds = any(variables[n].ndim == 3 for n in names if n in variables)
    extra = " (mean over the run's worlds)" if worlds else ""
    text = caption(
        f"{what}{extra}: time x value histograms, {SIDE_BY_SIDE.split(';')[0]}, one colour scale "
        "(logarithmic; empty bins white)",
        ideal_text,
        note,
    )
    return FigureSpec(
        f"{safe(group.key)}/{safe(slug)}", title, text, draw, _inputs(group, maker, *names), _shows(group), maker, names
    )


def _phase_ends(run: ReportRun) -> list[tuple[float, str]]:
    try:
        phases = json.loads(run.ds.attrs.get("phases", "[]"))
    except ValueError:
        return []
    return [(float(p["end_time"]), str(p.get("name", ""))) for p in phases[:-1] if "end_time" in p]


def step_log_figure(group: RunGroup, name: str, maker: str = "generic.steplog/1") -> FigureSpec:
    """A per-step quantity (time, world) over the whole run: world 0, or the mean over worlds."""
    variables = group.variables
    var = variables[name]

    def values(run: ReportRun) -> tuple[np.ndarray, np.ndarray] | None:
        if name not in run.ds.data_vars or run.ds[name].size == 0:
            return None
        v = run.ds[name]
        y = np.asarray(v.values, dtype=np.float64)
        y = y.mean(axis=1) if y.ndim == 2 else y
        t, _ = time_axis(run.ds, v)
        return downsample(t, y)

    def draw() -> Figure:
        fig, axes = panel_figure(len(group.runs), title=f"{group.title}: {label_of(var, name)} per step")
        data = [values(run) for run in group.runs]
        chosen = choose_scale([d[1] for d in data if d is not None])
        if chosen == "log":
            data = [None if d is None else (d[0], np.where(d[1] > 0, d[1], np.nan)) for d in data]
        for j, run in enumerate(group.runs):
            ax = axes[0, j]
            for k, other in enumerate(data):
                if k != j and other is not None:
                    ax.plot(*other, color=OTHERS_COLOR, lw=0.7, zorder=1)
            own = data[j]
            if own is None:
                no_data(ax, f"no {name}")
            else:
                ax.plot(*own, color=method_color(run.method), ls=method_dash(run.method), lw=1.2, zorder=2)
            for t_end, phase in _phase_ends(run):
                ax.axvline(t_end, color="0.3", lw=0.8, ls=":")
                ax.text(
                    t_end,
                    1.0,
                    f" end of {phase}",
                    transform=ax.get_xaxis_transform(),
                    fontsize=7,
                    va="top",
                    color="0.3",
                )
            ax.set_title(_run_title(run), fontsize=9)
            ax.grid(True, alpha=0.3)
        if chosen == "log":
            axes[0, 0].set_yscale("log")
        side_labels(fig, "simulated time [s]", label_of(var, name))
        return fig

    worlds = "; runs of several worlds show the mean over worlds" if var.ndim == 2 and var.shape[1] > 1 else ""
    what = f"{label_of(var, name)} at every step of the whole run (dotted: end of a phase){worlds}, {SIDE_BY_SIDE}"
    return FigureSpec(
        f"{safe(group.key)}/log_{safe(name)}",
        f"{label_of(var, name)} per step",
        caption(what, ideal_of(group.experiment, name, var)),
        draw,
        _inputs(group, maker, name),
        _shows(group),
        maker,
        (name,),
    )
