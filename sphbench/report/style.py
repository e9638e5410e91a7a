"""Shared plotting pieces: one colour per boundary method and one line style per solver everywhere in a
report, panel grids with shared axes, scales, axes from run-file coordinates, atomic PNG writing.

Figures are :class:`matplotlib.figure.Figure` objects rendered by the Agg canvas directly: no pyplot, no
global backend state, no display or network needed.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from sphbench.atomic import write_png

#: the boundary methods' colours (the others get the remaining colours of the palette by name)
BOUNDARY_COLORS = {"PM": "#1f77b4", "PB": "#ff7f0e", "MLS": "#2ca02c"}
PALETTE = ("#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")
SOLVER_DASHES = {"IISPH": "-", "DFSPH": "--"}
#: the other methods' curves in a panel: thin and grey, for reference
OTHERS_COLOR = "0.82"
MAX_COLUMNS = 4
PANEL_SIZE = (3.3, 2.5)  # inches
#: left, right, bottom, top margins of a panel figure [inches]: room for the shared labels and the title
MARGINS = (1.0, 0.15, 0.65, 0.6)
#: the figure title's font size [pt], the widest a figure grows to hold it on one line [inches], and the
#: height of each further line where it is wrapped [inches]
TITLE_SIZE = 10.0
MAX_TITLE_WIDTH = 11.0
TITLE_LINE = 0.2


def method_color(method: str) -> str:
    """The boundary method's colour; a solver other than IISPH gets a darker shade of it."""
    from matplotlib.colors import to_hex, to_rgb

    boundary, _, solver = method.partition("+")
    base = BOUNDARY_COLORS.get(boundary) or PALETTE[sum(map(ord, boundary)) % len(PALETTE)]
    if solver == "IISPH":
        return base
    shade = 0.62 if solver == "DFSPH" else 0.8
    red, green, blue = to_rgb(base)
    return to_hex((red * shade, green * shade, blue * shade))


def method_dash(method: str) -> str:
    return SOLVER_DASHES.get(method.partition("+")[2], ":")


def grid_shape(n: int, max_columns: int = MAX_COLUMNS) -> tuple[int, int]:
    cols = max(1, min(n, max_columns))
    return math.ceil(max(n, 1) / cols), cols


def text_width(text: str, size: float = TITLE_SIZE) -> float:
    """Width of one line of ``text`` in the default font at ``size`` points [inches] (from the font's
    metrics, no figure needed)."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextToPath

    width, _, _ = TextToPath().get_text_width_height_descent(text, FontProperties(size=size), ismath=False)
    return width / 72.0


def wrap_to(text: str, width: float, size: float = TITLE_SIZE) -> list[str]:
    """``text`` broken at spaces into lines no wider than ``width`` inches (a single word wider than that
    stays whole on its line)."""
    lines: list[str] = []
    for word in text.split():
        if lines and text_width(f"{lines[-1]} {word}", size) <= width:
            lines[-1] = f"{lines[-1]} {word}"
        else:
            lines.append(word)
    return lines or [""]


def panel_figure(
    n_panels: int, rows_per_panel: int = 1, extra_width: float = 0.0, title: str | None = None
) -> tuple[Figure, np.ndarray]:
    """A figure of ``n_panels`` method panels, each a stack of ``rows_per_panel`` axes (e.g. near above
    bulk), at most :data:`MAX_COLUMNS` methods a row, every axis shared. Returns the figure and an array
    of axes of shape (rows_per_panel, n_panels); unused cells are hidden. ``title`` is the figure's
    title: the figure is made wide enough for it on one line (up to :data:`MAX_TITLE_WIDTH`; a figure of
    one method is narrower than most titles), and beyond that it is wrapped and the top margin grown, so
    that it is never cut at the figure's edge nor drawn over the panels' titles."""
    blocks, cols = grid_shape(n_panels)
    grid_rows = blocks * rows_per_panel
    width = PANEL_SIZE[0] * cols + extra_width
    height = PANEL_SIZE[1] * grid_rows * (0.85 if rows_per_panel > 1 else 1.0)
    lines: list[str] = []
    if title:
        room = 0.3  # inches kept free at either side of the title
        width = max(width, min(text_width(title) + 2 * room, MAX_TITLE_WIDTH))
        lines = wrap_to(title, width - 2 * room)
    top = MARGINS[3] + TITLE_LINE * max(len(lines) - 1, 0)
    height += top - MARGINS[3]
    fig = Figure(figsize=(width, height))
    # Fixed margins in inches instead of a layout engine: the panels share their axes, so only the outer
    # ones carry tick labels, and constrained layout would cost more than drawing the figure itself.
    fig.subplots_adjust(
        left=MARGINS[0] / width,
        right=1 - (MARGINS[1] + extra_width) / width,
        bottom=MARGINS[2] / height,
        top=1 - top / height,
        wspace=0.12,
        hspace=0.3,
    )
    if lines:
        fig.suptitle("\n".join(lines), fontsize=TITLE_SIZE, y=1 - 0.06 / height, va="top")
    grid = fig.subplots(grid_rows, cols, sharex=True, sharey=True, squeeze=False)
    out = np.empty((rows_per_panel, n_panels), dtype=object)
    used = set()
    for j in range(n_panels):
        block, col = divmod(j, cols)
        for r in range(rows_per_panel):
            out[r, j] = grid[block * rows_per_panel + r, col]
            used.add((block * rows_per_panel + r, col))
    for i in range(grid_rows):
        for c in range(cols):
            if (i, c) not in used:
                grid[i, c].set_visible(False)
            elif i + 1 < grid_rows and (i + 1, c) not in used:  # nothing below: keep its time axis labelled
                grid[i, c].xaxis.set_tick_params(labelbottom=True)
    return fig, out


def side_labels(fig: Figure, xlabel: str | None = None, ylabel: str | None = None, size: float = 9.0) -> None:
    """The figure's shared axis labels, never cut at the figure's edge: the x label wrapped to the width;
    the y label (a one-row figure is 2.5 inches tall) in at most two lines, in a smaller font where two
    lines of 9 pt do not hold it, so that it stays clear of the tick labels in the left margin."""
    width, height = fig.get_size_inches()
    if xlabel:
        fig.supxlabel("\n".join(wrap_to(xlabel, width - 0.4, size)), fontsize=size)
    if ylabel:
        bottom, top = fig.subplotpars.bottom, fig.subplotpars.top
        room = (top - bottom) * height + 0.3  # beside the panels: clear of the title above and x label below
        for y_size in (size, size - 1, size - 2, 6.0):
            lines = wrap_to(ylabel, room, y_size)
            if len(lines) <= 2:
                break
        if len(lines) > 2:  # still too long at 6 pt: two lines, the rest left out visibly
            lines = [lines[0], " ".join(lines[1:])]
            while len(lines[1]) > 3 and text_width(lines[1] + " ...", 6.0) > room:
                lines[1] = lines[1][:-1]
            lines[1] += " ..."
        fig.supylabel("\n".join(lines), fontsize=y_size, x=0.08 / width, ha="left", y=(bottom + top) / 2)


def colorbar_axes(fig: Figure, extra_width: float):
    """An axes for a colour bar in the ``extra_width`` inches that :func:`panel_figure` kept on the right."""
    width, height = fig.get_size_inches()
    left = 1 - (extra_width - 0.2) / width
    bottom, top = fig.subplotpars.bottom, fig.subplotpars.top
    return fig.add_axes((left, bottom, 0.15 / width, top - bottom))


def first_in_row(j: int, n_panels: int) -> bool:
    """Whether method panel ``j`` starts a row of the grid (where the row labels go)."""
    return j % grid_shape(n_panels)[1] == 0


def label_of(var: xr.DataArray, name: str) -> str:
    """'long name [units]' for an axis (without the 'over time' or 'bin centre' a run file's long names
    carry, which the axis itself says)."""
    long_name = str(var.attrs.get("long_name") or name)
    for tail in (" over time", " bin centre", " bin center"):
        long_name = long_name[: -len(tail)] if long_name.endswith(tail) else long_name
    units = var.attrs.get("units", "")
    return f"{long_name} [{units}]" if units and units != "1" else str(long_name)


def time_axis(ds: xr.Dataset, var: xr.DataArray) -> tuple[np.ndarray, str]:
    """The values along ``var``'s first dimension as time where the file has a time coordinate for it
    (units of seconds, or a name ending in ``_time``), else the index."""
    dim = var.dims[0]
    candidates = [c for c in ds.coords if ds[c].dims == (dim,)]
    if dim in ds.coords and ds[dim].dims == (dim,):
        candidates.insert(0, dim)
    for name in candidates:
        coord = ds[name]
        if coord.attrs.get("units") == "s" or str(name).endswith("_time") or name == "time":
            return np.asarray(coord.values, dtype=np.float64), "simulated time [s]"
    return np.arange(var.shape[0], dtype=np.float64), f"{dim} (index)"


def value_axis(ds: xr.Dataset, var: xr.DataArray, axis: int = 1) -> tuple[np.ndarray, str]:
    """Bin centres along ``var``'s dimension ``axis``: a 1D coordinate on that dimension (``p_bin_center``
    on ``p_bin``, or the dimension's own coordinate), else the index."""
    dim = var.dims[axis]
    names = ([dim] if dim in ds.coords else []) + [c for c in ds.coords if ds[c].dims == (dim,) and c != dim]
    if dim in ds.data_vars and ds[dim].dims == (dim,):
        names.insert(0, dim)
    for name in names:
        coord = ds[name]
        if coord.dtype.kind in "fiu":
            return np.asarray(coord.values, dtype=np.float64), label_of(coord, str(name))
    return np.arange(var.shape[axis], dtype=np.float64), f"{dim} (index)"


def edges_from_centres(c: np.ndarray) -> np.ndarray:
    """Cell edges around (sorted) centres, for pcolormesh; a single centre gets a unit-wide cell."""
    c = np.asarray(c, dtype=np.float64)
    if c.size == 0:
        return np.array([0.0, 1.0])
    if c.size == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def choose_scale(arrays: list[np.ndarray], hint: str | None = None) -> str:
    """``log`` where the hint asks for it and there is something positive to show, or where all values
    are >= 0 and the positive ones span more than three decades; otherwise ``linear``."""
    values = np.concatenate([np.ravel(a) for a in arrays]) if arrays else np.array([])
    values = values[np.isfinite(values)]
    positive = values[values > 0]
    if hint == "linear" or positive.size == 0:
        return "linear"
    if hint == "log":
        return "log"
    if np.any(values < 0):
        return "linear"
    return "log" if positive.max() / positive.min() > 1e3 else "linear"


def downsample(t: np.ndarray, y: np.ndarray, limit: int = 4000) -> tuple[np.ndarray, np.ndarray]:
    """At most ``limit`` points of a long log, keeping each stride's extremes so spikes stay visible."""
    n = t.size
    if n <= limit:
        return t, y
    stride = math.ceil(n / (limit // 2))
    k = (n // stride) * stride
    tb, yb = t[:k].reshape(-1, stride), y[:k].reshape(-1, stride)
    lo, hi = (
        np.nanargmin(np.where(np.isfinite(yb), yb, np.inf), axis=1),
        np.nanargmax(np.where(np.isfinite(yb), yb, -np.inf), axis=1),
    )
    rows = np.arange(tb.shape[0])
    first, second = np.minimum(lo, hi), np.maximum(lo, hi)
    ts = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    ys = np.column_stack([yb[rows, first], yb[rows, second]]).ravel()
    return np.concatenate([ts, t[k:]]), np.concatenate([ys, y[k:]])


def status_note(status: str, reason: str = "") -> str:
    if status in ("ok", ""):
        return ""
    return f" [{status}{': ' + reason if reason else ''}]"


def no_data(ax, text: str = "no data") -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4", fontsize=9)


def save_png(fig: Figure, path: Path, dpi: int) -> None:
    write_png(fig, Path(path), dpi, software="sphbench report")
