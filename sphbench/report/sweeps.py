"""Stability and time-vs-error results, where they exist: NetCDF files with the global attribute
``sphbench_kind = "stress"`` under ``<store>/_stress/`` and ``sphbench_kind = "bench"`` under
``<store>/_bench/`` (written by ``sphbench stress`` and ``sphbench bench``).

Their layout is theirs to define; this module assumes only NetCDF: every scalar data variable goes into
a table, every 1D variable is drawn against its dimension's coordinate (or the index), every 2D variable
as an image over its two coordinates, and the file's short global attributes are listed. A specific
layout can replace this later without touching the rest of the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from sphbench.report.makers import FigureSpec, safe
from sphbench.report.page import Table, cell, number
from sphbench.report.style import edges_from_centres, grid_shape, label_of

#: kind -> (folder under the store, what the section is called, the command that writes it)
KINDS = {"stress": ("_stress", "Stability", "sphbench stress"),
         "bench": ("_bench", "Time versus error", "sphbench bench")}
MAKER = "sweeps.generic/1"
MAX_PANELS = 24


@dataclass
class SweepFile:
    path: Path
    digest: str
    attrs: dict
    scalars: list[tuple[str, float, str]] = field(default_factory=list)
    plotted: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)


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
        for ax in axes[len(info.plotted):]:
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
    cap = (f"Every 1D and 2D variable of {rel} against its coordinates (this report draws {kind} results "
           "generically: their own layout is not known to it). Ideal: what the variable's long name says; see the "
           f"documentation of {KINDS[kind][2]}.")
    inner = path.relative_to(Path(root) / KINDS[kind][0]).with_suffix("")
    slug = f"{kind}/{safe(str(inner))}"
    return FigureSpec(slug, str(rel), cap, draw, [info.digest, MAKER], [str(rel)], MAKER, tuple(info.plotted))
