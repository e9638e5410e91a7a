"""Stability and time-vs-error results, where they exist: NetCDF files with the global attribute
``sphbench_kind = "stress"`` under ``<store>/_stress/`` and ``sphbench_kind = "bench"`` under
``<store>/_bench/`` (written by ``sphbench stress`` and ``sphbench bench``).

A file of the layout those commands write is shown as they show it: a stress map by what was swept
(each axis with its units), one row per combination counting the classes and giving the bisection's
result, and the heat map that ``sphbench stress`` draws; a bench result by its points (the swept values
under their names and units, wall time, error, whether on the Pareto front) and the time-against-error
figure that ``sphbench bench`` draws. A file of another layout (an older version, a hand-made file) is
drawn generically: every scalar data variable in a table, every 1D variable against its dimension's
coordinate, every 2D variable as an image over its two coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from sphbench.report.makers import FigureSpec, safe
from sphbench.report.page import Paragraph, Table, cell, number
from sphbench.report.style import edges_from_centres, grid_shape, label_of

#: kind -> (folder under the store, what the section is called, the command that writes it)
KINDS = {
    "stress": ("_stress", "Stability", "sphbench stress"),
    "bench": ("_bench", "Time versus error", "sphbench bench"),
}
MAKER = "sweeps.generic/1"
STRESS_MAKER = "sweeps.stress/1"
BENCH_MAKER = "sweeps.bench/1"
MAX_PANELS = 24
#: the most bench points listed in the page's table (the figure shows them all)
MAX_BENCH_ROWS = 200
#: the stress classes in the order the section's table lists them (those that occur)
CLASS_ORDER = ("stable", "degraded", "unstable", "skipped", "error", "claimed", "not_run")
#: what a file of each kind must hold to be shown in that command's own layout
LAYOUT = {
    "stress": ("state", "method", "experiment", "variant", "detector"),
    "bench": ("method", "experiment", "variant", "status", "wall_time_s", "error", "pareto"),
}


@dataclass
class SweepFile:
    path: Path
    digest: str
    attrs: dict
    scalars: list[tuple[str, float, str]] = field(default_factory=list)
    plotted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    #: the kind whose own layout the file has ("stress", "bench"), or "" (drawn generically)
    layout: str = ""


def find(root: Path, kind: str) -> tuple[list[Path], list[str]]:
    """Files of ``kind`` under the store; notes for NetCDF files there that are something else."""
    folder = Path(root) / KINDS[kind][0]
    found, notes = [], []
    for path in sorted(folder.rglob("*.nc")) if folder.is_dir() else []:
        try:
            with xr.open_dataset(path, engine="netcdf4") as ds:
                if ds.attrs.get("sphbench_kind") == kind:
                    found.append(path)
                else:
                    notes.append(f"{path}: not a {kind} result (sphbench_kind = {ds.attrs.get('sphbench_kind')!r})")
        except (OSError, ValueError) as exc:
            notes.append(f"{path}: cannot be read ({type(exc).__name__}: {exc})")
    return found, notes


def describe(path: Path, digest: str) -> SweepFile:
    with xr.open_dataset(path, engine="netcdf4") as ds:
        attrs = {k: v for k, v in ds.attrs.items() if len(str(v)) <= 200}
        out = SweepFile(path, digest, attrs)
        kind = str(ds.attrs.get("sphbench_kind", ""))
        if kind in LAYOUT and all(name in ds.variables for name in LAYOUT[kind]):
            out.layout = kind
            return out
        for name, var in ds.data_vars.items():
            if var.ndim == 0 and var.dtype.kind in "fiub":
                out.scalars.append((str(name), float(var.values), var.attrs.get("units", "")))
            elif var.ndim in (1, 2) and var.dtype.kind in "fiub" and len(out.plotted) < MAX_PANELS:
                out.plotted.append(str(name))
            else:
                out.skipped.append(str(name))
    return out


def scalar_table(info: SweepFile) -> Table:
    rows = [[cell(n), number(v, "{:.6g}", missing="nan"), cell(u if u != "1" else "")] for n, v, u in info.scalars]
    return Table(["quantity", "value", "units"], rows)


def attribute_table(info: SweepFile) -> Table:
    return Table(["attribute", "value"], [[cell(str(k)), cell(str(v))] for k, v in info.attrs.items()])


def _coord(ds: xr.Dataset, var: xr.DataArray, axis: int) -> tuple[np.ndarray, str]:
    dim = var.dims[axis]
    for name in [dim] + [c for c in ds.coords if ds[c].dims == (dim,)]:
        if name in ds.variables and ds[name].dims == (dim,) and ds[name].dtype.kind in "fiu":
            return np.asarray(ds[name].values, dtype=np.float64), label_of(ds[name], str(name))
    return np.arange(var.shape[axis], dtype=np.float64), f"{dim} (index)"


def figure(kind: str, info: SweepFile, root: Path) -> FigureSpec | None:
    if not info.plotted:
        return None
    path = info.path

    def draw() -> Figure:
        rows, cols = grid_shape(len(info.plotted), 3)
        fig = Figure(figsize=(4.0 * cols, 3.0 * rows), layout="constrained")
        axes = fig.subplots(rows, cols, squeeze=False).ravel()
        for ax in axes[len(info.plotted) :]:
            ax.set_visible(False)
        with xr.open_dataset(path, engine="netcdf4") as ds:
            for ax, name in zip(axes, info.plotted, strict=False):
                var = ds[name]
                values = np.asarray(var.values, dtype=np.float64)
                x, xlabel = _coord(ds, var, 0)
                if var.ndim == 1:
                    ax.plot(x, values, marker="o", ms=3)
                    positive = values[np.isfinite(values)]
                    if positive.size and positive.min() > 0 and positive.max() / positive.min() > 1e3:
                        ax.set_yscale("log")
                    ax.set_ylabel(label_of(var, name), fontsize=8)
                else:
                    y, ylabel = _coord(ds, var, 1)
                    image = ax.pcolormesh(edges_from_centres(x), edges_from_centres(y), values.T, shading="flat")
                    fig.colorbar(image, ax=ax, label=label_of(var, name))
                    ax.set_ylabel(ylabel, fontsize=8)
                ax.set_xlabel(xlabel, fontsize=8)
                ax.set_title(name, fontsize=9)
                ax.grid(True, alpha=0.3)
        fig.suptitle(str(path.relative_to(root)), fontsize=9)
        return fig

    rel = path.relative_to(root)
    cap = (
        f"Every 1D and 2D variable of {rel} against its coordinates (this report draws {kind} results "
        "generically: their own layout is not known to it). Ideal: what the variable's long name says; see the "
        f"documentation of {KINDS[kind][2]}."
    )
    inner = path.relative_to(Path(root) / KINDS[kind][0]).with_suffix("")
    slug = f"{kind}/{safe(str(inner))}"
    return FigureSpec(slug, str(rel), cap, draw, [info.digest, MAKER], [str(rel)], MAKER, tuple(info.plotted))


# -- the layouts of sphbench stress and sphbench bench ----------------------------------------------------
def axis_label(var: xr.DataArray, fallback: str) -> str:
    """'name [units]' of a swept axis (its ``axis_name`` or ``long_name``; units left out where 1)."""
    name = str(var.attrs.get("axis_name") or var.attrs.get("long_name") or fallback)
    units = str(var.attrs.get("units", ""))
    return f"{name} [{units}]" if units and units != "1" else name


def _axes(ds: xr.Dataset) -> list[str]:
    """The dataset's swept axes, ``axis_0``, ``axis_1``, ... in order."""
    out: list[str] = []
    while f"axis_{len(out)}" in ds.variables:
        out.append(f"axis_{len(out)}")
    return out


def _values_text(values: np.ndarray) -> str:
    return ", ".join(f"{float(v):g}" for v in values)


def _scene(experiment: str, variant: str) -> str:
    return f"{experiment}/{variant}" if variant else str(experiment)


def made_by(info: SweepFile) -> Paragraph:
    """Where the file came from, in one sentence (instead of a table of its raw attributes)."""
    source = info.attrs.get("source") or (
        f"sphbench {info.attrs['sphbench_version']}" if "sphbench_version" in info.attrs else "sphbench"
    )
    when = f" on {info.attrs['created']}" if info.attrs.get("created") else ""
    where = f", executor: {info.attrs['executor']}" if info.attrs.get("executor") else ""
    return Paragraph(f"Written by {source}{when}{where}.")


def stress_blocks(info: SweepFile) -> list:
    """A stress map as ``sphbench stress`` shows it: the swept axes with their units and values, then one
    row per combination with how many points fell in each class, the first failing value along a single
    axis, and the bisection's bracket where it ran."""
    from sphbench.sweeps.stress_map import STATE_CODES

    with xr.open_dataset(info.path, engine="netcdf4") as ds:
        axes = _axes(ds)
        swept = [
            f"{axis_label(ds[a], a)} = {_values_text(ds[a].values)} (harder: {ds[a].attrs.get('harder', 'none')})"
            for a in axes
        ]
        state = np.asarray(ds["state"].values)
        classes = [name for name in CLASS_ORDER if (state == STATE_CODES[name]).any()]
        header = ["combination", "scene", *classes]
        one_axis = len(axes) == 1
        if one_axis:
            header.append(f"first not stable: {axis_label(ds[axes[0]], axes[0])}")
        bisect = "bisect_stable" in ds and ds["bisect_stable"].ndim == 1
        if bisect:
            header += [
                ds["bisect_stable"].attrs.get("long_name", "largest stable value found") + _units(ds["bisect_stable"]),
                "bisection",
            ]
        rows = []
        for c in range(state.shape[0]):
            cells = state[c].ravel()
            row = [cell(str(ds["method"].values[c])), cell(_scene(ds["experiment"].values[c], ds["variant"].values[c]))]
            row += [
                cell(
                    str(int((cells == STATE_CODES[k]).sum())),
                    bad=k in ("unstable", "error") and bool((cells == STATE_CODES[k]).any()),
                )
                for k in classes
            ]
            if one_axis:
                row.append(_first_failure(ds, c, axes[0]))
            if bisect:
                row += [
                    number(float(ds["bisect_stable"].values[c]), "{:.4g}", missing="-"),
                    cell(str(ds["bisect_status"].values[c])),
                ]
            rows.append(row)
    text = (
        "Points per stability class (stable: no detector fired; degraded: a bound was crossed; unstable: "
        "the run failed; skipped: beyond a failure along a monotone axis, not run)."
    )
    blocks: list = [Paragraph("Swept: " + "; ".join(swept) + "." if swept else "Swept: nothing (one point).")]
    bounds = _json_dict(info.attrs.get("bounds"))
    if bounds:
        blocks.append(Paragraph("Bounds of the classes: " + ", ".join(f"{k} = {v}" for k, v in bounds.items()) + "."))
    return [*blocks, Table(header, rows, text)]


def _json_dict(text) -> dict:
    import json

    try:
        value = json.loads(text) if isinstance(text, str) else None
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def _units(var: xr.DataArray) -> str:
    units = str(var.attrs.get("units", ""))
    return f" [{units}]" if units and units != "1" else ""


def _first_failure(ds: xr.Dataset, c: int, axis: str):
    """The first value along the single axis, in its harder direction, at which combination ``c`` is not
    stable (the detector that decided it in brackets), or '-' if every point run was stable."""
    from sphbench.sweeps.stress_map import STATE_CODES

    values = np.asarray(ds[axis].values, dtype=np.float64)
    order = np.argsort(values)
    if str(ds[axis].attrs.get("harder", "none")) == "down":
        order = order[::-1]
    for i in order:
        code = int(ds["state"].values[c, i])
        if code in (STATE_CODES["degraded"], STATE_CODES["unstable"], STATE_CODES["error"]):
            detector = str(ds["detector"].values[c, i]) or "error"
            return cell(f"{values[i]:g} ({detector})", bad=True)
    return cell("-")


def bench_blocks(info: SweepFile) -> list:
    """A bench result as ``sphbench bench`` shows it: one row per point with the swept values under their
    names and units, its status, wall time, error and whether it is on the Pareto front."""
    with xr.open_dataset(info.path, engine="netcdf4") as ds:
        axes = _axes(ds)
        measure = str(ds.attrs.get("error_measure", "metrics"))
        error_name = "density error [-]" if measure == "density" else "largest relative metric deviation [-]"
        header = [
            "method",
            "scene",
            *[axis_label(ds[a], a) for a in axes],
            "status",
            "wall time [s]",
            error_name,
            "Pareto front",
        ]
        n = ds.sizes.get("point", 0)
        rows = []
        for i in range(min(n, MAX_BENCH_ROWS)):
            status = str(ds["status"].values[i])
            rows.append(
                [
                    cell(str(ds["method"].values[i])),
                    cell(_scene(ds["experiment"].values[i], ds["variant"].values[i])),
                    *[number(float(ds[a].values[i]), "{:g}") for a in axes],
                    cell(status, bad=status not in ("ok", "capped")),
                    number(float(ds["wall_time_s"].values[i]), "{:.3g}", missing="-"),
                    number(float(ds["error"].values[i]), "{:.3g}", missing="-"),
                    cell("yes" if int(ds["pareto"].values[i]) else ""),
                ]
            )
    settings = ", ".join(
        f"{k} = {info.attrs[k]:g}"
        for k in ("reference_tolerance", "reference_max_iterations")
        if isinstance(info.attrs.get(k), int | float | np.integer | np.floating)
    )
    text = (
        f"Each point against its reference run ({info.attrs.get('reference', 'a tighter solve')}"
        f"{'; ' + settings if settings else ''}). Pareto front: no other point of its scene is both faster "
        "and more accurate."
    )
    blocks: list = [Table(header, rows, text)]
    if n > MAX_BENCH_ROWS:
        blocks.append(Paragraph(f"{n - MAX_BENCH_ROWS} more points are in {info.path.name} and the figure."))
    return blocks


def layout_figure(kind: str, info: SweepFile, root: Path) -> FigureSpec:
    """The figure the command itself draws: the stress heat map, or bench's time against error."""
    path = info.path

    def draw() -> Figure:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            ds = ds.load()
        if kind == "stress":
            from sphbench.sweeps.stress_map import heat_map_figure

            return heat_map_figure(ds)
        from sphbench.sweeps.bench_result import time_error_plot

        return time_error_plot(ds)

    rel = path.relative_to(root)
    if kind == "stress":
        cap = (
            f"Stability map of {rel}: each point's class (colour) and the detector that decided it (text); "
            "for two axes one panel per combination. Ideal: every point stable (green) up to the hardest "
            "value swept."
        )
        maker = STRESS_MAKER
    else:
        cap = (
            f"Wall time against error of {rel}, one marker per method, one panel per scene, the Pareto front "
            "dashed. Ideal: bottom left (fast and accurate)."
        )
        maker = BENCH_MAKER
    inner = path.relative_to(Path(root) / KINDS[kind][0]).with_suffix("")
    return FigureSpec(f"{kind}/{safe(str(inner))}", str(rel), cap, draw, [info.digest, maker], [str(rel)], maker)
