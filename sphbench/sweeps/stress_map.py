"""The result of a stress sweep: the stability map as a dataset (NetCDF under ``<store>/_stress/``,
attribute ``sphbench_kind = "stress"``) and as a heat map PNG."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import xarray as xr

from sphbench.sweeps.axes import NAMED_AXES, result_stem, save_result

if TYPE_CHECKING:
    from sphbench.sweeps.stress import StressSweep

#: codes of the map's ``state`` variable (CF flag_values / flag_meanings)
STATE_CODES = {"stable": 0, "degraded": 1, "unstable": 2, "skipped": -1, "error": -2, "claimed": -3, "not_run": -4}
#: colours of the classes in the heat map (colour-blind-safe: Okabe-Ito where it has them)
STATE_COLOURS = {
    "not_run": "#ffffff",
    "claimed": "#cc79a7",
    "error": "#404040",
    "skipped": "#d9d9d9",
    "stable": "#009e73",
    "degraded": "#e69f00",
    "unstable": "#d55e00",
}
#: short names of the detectors, for map cells
DETECTOR_SHORT = {
    "penetration": "pen",
    "energy_growth": "E+",
    "iteration_cap": "cap",
    "density_error": "rho",
    "relaxation_capped": "relax",
    "incomplete": "trig",
    "non_finite": "nan",
    "neighbour_overflow": "nbrs",
    "left_domain": "out",
    "max_speed": "vmax",
    "density_blowup": "rho!",
    "unstable": "?",
}


# -- the map -----------------------------------------------------------------------------------------------
def sweep_id(sweep: StressSweep) -> str:
    """Hash of what defines the sweep (combinations, axes, bounds, early stop, bisection, shared config)."""
    spec = sweep.spec
    ident = {
        "combinations": [c.label for c in sweep.combos],
        "axes": [[a.name, list(a.values), a.harder] for a in sweep.axes],
        "bounds": spec.bounds.model_dump(),
        "early_stop": spec.early_stop,
        "stop_on": spec.stop_on,
        "bisect": [spec.bisect, spec.bisect_rtol, spec.bisect_steps],
        "base": spec.base,
    }
    return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def map_name(sweep: StressSweep) -> str:
    return result_stem(sweep.axes, sweep.combos, sweep_id(sweep))


def map_dataset(sweep: StressSweep) -> xr.Dataset:
    """The stability map: per combination and grid point the class (``state``, CF flags), the detector
    that decided it, every detector that fired, the reason, the measured values of the degraded detectors,
    the run file, its config hash and wall time; with ``bisect``, the bracket per combination (and value
    of the other axis)."""
    import sphbench

    axes, combos = sweep.axes, sweep.combos
    dims = ("combination",) + tuple(f"axis_{k}" for k in range(len(axes)))
    shape = (len(combos),) + tuple(len(a.values) for a in axes)
    state = np.full(shape, STATE_CODES["not_run"], dtype=np.int8)
    text = {
        name: np.full(shape, "", dtype=object) for name in ("detector", "fired", "reason", "run_file", "config_hash")
    }
    num = {
        name: np.full(shape, np.nan)
        for name in ("energy_growth", "penetration_fraction", "cap_fraction", "density_error", "wall_time_s")
    }
    for p in sweep.grid_points():
        assert p.index is not None  # a grid point
        at = (p.combo,) + p.index
        state[at] = STATE_CODES.get(p.result, STATE_CODES["not_run"])
        c = p.classification
        text["reason"][at] = p.message
        if c is not None:
            text["detector"][at] = c.detector
            text["fired"][at] = ",".join(c.fired)
            for measure, v in c.measures.items():
                num[measure][at] = v
        if p.run is not None:
            text["config_hash"][at] = p.run.config_hash
            if p.outcome is not None and p.result not in ("skipped",):
                text["run_file"][at] = str(p.outcome.path)
                num["wall_time_s"][at] = p.outcome.summary.get("wall_time_s", np.nan) if p.outcome.summary else np.nan
    flags = sorted(STATE_CODES.items(), key=lambda kv: kv[1])
    data = {
        "state": (
            dims,
            state,
            {
                "long_name": "stability class of the point",
                "units": "1",
                "flag_values": np.array([v for _, v in flags], dtype=np.int8),
                "flag_meanings": " ".join(k for k, _ in flags),
            },
        ),
        "detector": (
            dims,
            text["detector"],
            {"long_name": "the detector that decided the class ('' if stable)", "units": "1"},
        ),
        "fired": (dims, text["fired"], {"long_name": "every detector that fired, comma-separated", "units": "1"}),
        "reason": (
            dims,
            text["reason"],
            {
                "long_name": "why: the detector's finding, the error, or the failure a skipped point is beyond",
                "units": "1",
            },
        ),
        "run_file": (dims, text["run_file"], {"long_name": "the point's run file", "units": "1"}),
        "config_hash": (dims, text["config_hash"], {"long_name": "config hash of the point's run", "units": "1"}),
        "energy_growth": (
            dims,
            num["energy_growth"],
            {"long_name": "energy created with no work done, as the speed every particle would gain", "units": "m/s"},
        ),
        "penetration_fraction": (
            dims,
            num["penetration_fraction"],
            {"long_name": "fraction of steps with a fluid particle behind a wall", "units": "1"},
        ),
        "cap_fraction": (
            dims,
            num["cap_fraction"],
            {
                "long_name": "fraction of steps whose pressure solve stopped at the iteration cap unconverged",
                "units": "1",
            },
        ),
        "density_error": (
            dims,
            num["density_error"],
            {"long_name": "time mean of the measured mean density error", "units": "1"},
        ),
        "wall_time_s": (dims, num["wall_time_s"], {"long_name": "wall-clock time of the run's steps", "units": "s"}),
    }
    coords: dict[str, Any] = {
        "method": ("combination", [c.method for c in combos], {"long_name": "boundary+solver"}),
        "experiment": ("combination", [c.experiment for c in combos], {"long_name": "experiment"}),
        "variant": ("combination", [c.variant for c in combos], {"long_name": "experiment variant"}),
        "solver": ("combination", [c.solver for c in combos], {"long_name": "pressure solver"}),
        "boundary": ("combination", [c.boundary for c in combos], {"long_name": "boundary method"}),
    }
    for j, a in enumerate(axes):
        coords[f"axis_{j}"] = (
            f"axis_{j}",
            np.asarray(a.values),
            {
                "long_name": a.long_name or a.name,
                "units": a.units or "1",
                "axis_name": a.name,
                "harder": a.harder or "none",
                "config_path": NAMED_AXES[a.name][0] if a.name in NAMED_AXES else a.name,
            },
        )
    ds = xr.Dataset(
        {k: xr.Variable(*v) for k, v in data.items()}, coords={k: xr.Variable(*v) for k, v in coords.items()}
    )
    k = sweep.bisect_axis()
    if k is not None:
        axis = axes[k]
        bdims = ("combination",) + tuple(f"axis_{j}" for j in range(len(axes)) if j != k)
        bshape = (len(combos),) + tuple(len(a.values) for j, a in enumerate(axes) if j != k)
        stable, failing = np.full(bshape, np.nan), np.full(bshape, np.nan)
        status = np.full(bshape, "", dtype=object)
        note = np.full(bshape, "", dtype=object)
        probes = np.zeros(bshape, dtype=np.int32)
        for (ci, other), line in sweep.lines.items():
            at = (ci,) + other
            stable[at], failing[at], status[at], note[at] = line.easy, line.hard, line.status, line.note
            probes[at] = len(line.probes)
        word = "largest" if axis.harder == "up" else "smallest"
        ds["bisect_stable"] = (
            bdims,
            stable,
            {"long_name": f"{word} stable {axis.name} found", "units": axis.units or "1"},
        )
        ds["bisect_failing"] = (
            bdims,
            failing,
            {"long_name": f"closest {axis.name} beyond it that is not stable", "units": axis.units or "1"},
        )
        ds["bisect_status"] = (
            bdims,
            status,
            {"long_name": "bracketed | all_stable | none_stable | error | not_run", "units": "1"},
        )
        ds["bisect_note"] = (bdims, note, {"long_name": "what limited the bisection", "units": "1"})
        ds["bisect_probes"] = (bdims, probes, {"long_name": "bisection runs", "units": "1"})
    spec = sweep.spec
    ds.attrs = {
        "sphbench_kind": "stress",
        "Conventions": "CF-1.10",
        "title": "sphbench stress map: " + " x ".join(a.name for a in axes),
        "source": f"sphbench {sphbench.__version__}",
        "sweep_id": sweep_id(sweep),
        "axes": json.dumps(
            [{"name": a.name, "values": list(a.values), "harder": a.harder, "units": a.units} for a in axes]
        ),
        "bounds": json.dumps(spec.bounds.model_dump()),
        "early_stop": int(spec.early_stop),
        "stop_on": spec.stop_on,
        "bisect_axis": spec.bisect or "",
        "bisect_rtol": spec.bisect_rtol,
        "bisect_steps": spec.bisect_steps,
        "bisection": json.dumps(
            [
                {
                    "combination": sweep.combos[ci].label,
                    "other": list(other),
                    "probes": [{"value": v, "result": r, "run_file": f} for v, r, f in line.probes],
                }
                for (ci, other), line in sweep.lines.items()
            ]
        ),
        "base_config": json.dumps(spec.base, sort_keys=True, default=str),
        "combination_errors": json.dumps({c.label: c.error for c in combos if c.error}),
        "executor": sweep.executor_description,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    return ds


def save(sweep: StressSweep, plot: bool = True) -> tuple[Path, Path | None]:
    """Write the map under ``<store>/_stress/`` (NetCDF, atomically) and its heat map PNG."""
    return save_result(sweep.out_dir / "_stress", map_name(sweep), map_dataset(sweep), heat_map, plot)


def heat_map(ds: xr.Dataset, path: Path) -> None:
    """The map as a PNG (:func:`heat_map_figure`), written atomically."""
    from sphbench.atomic import write_png

    write_png(heat_map_figure(ds), Path(path), dpi=130, software="sphbench stress")


def heat_map_figure(ds: xr.Dataset):
    """The map as a matplotlib Figure (no pyplot: also drawn by ``sphbench report``): one axis:
    combinations x values in one panel; two axes: one panel per combination (axis 0 across, axis 1 up).
    Cells are coloured by class and name the detector that decided it; the bisection's result, if any, is
    written beside each combination."""
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    names = list(STATE_COLOURS)
    cmap = ListedColormap([STATE_COLOURS[n] for n in names])
    index = {STATE_CODES[n]: k for k, n in enumerate(names)}
    state = np.vectorize(lambda c: index.get(int(c), 0))(ds["state"].values)
    axes = [ds[f"axis_{k}"] for k in range(ds["state"].ndim - 1)]
    labels = [
        f"{m} {e}{'/' + v if v else ''}"
        for m, e, v in zip(ds["method"].values, ds["experiment"].values, ds["variant"].values, strict=True)
    ]
    detector = ds["detector"].values
    has_bisect = "bisect_stable" in ds

    def tick(a) -> list[str]:
        return [f"{v:g}" for v in a.values]

    def axis_label(a) -> str:
        units = a.attrs.get("units", "1")
        return f"{a.attrs.get('axis_name')} [{units}]" if units not in ("", "1") else str(a.attrs.get("axis_name"))

    def annotate(axe, cells, det) -> None:
        for (r, c), v in np.ndenumerate(cells):
            short = DETECTOR_SHORT.get(str(det[r, c]), str(det[r, c]))
            if names[v] == "skipped":
                short = "skip"
            if short:
                axe.text(
                    c,
                    r,
                    short,
                    ha="center",
                    va="center",
                    fontsize=7,
                    color="white" if names[v] in ("error", "unstable", "stable") else "black",
                )

    if len(axes) == 1:
        n, m = state.shape
        fig = Figure(figsize=(max(5.0, 0.9 * m + 4.5), max(2.0, 0.45 * n + 1.6)))
        axe = fig.subplots()
        axe.imshow(state, cmap=cmap, vmin=-0.5, vmax=len(names) - 0.5, aspect="auto")
        annotate(axe, state, detector)
        axe.set_xticks(range(m), tick(axes[0]), rotation=45, ha="right")
        axe.set_yticks(range(n), labels)
        axe.set_xlabel(axis_label(axes[0]))
        if has_bisect:
            for r in range(n):
                best = float(ds["bisect_stable"].values[r])
                status = str(ds["bisect_status"].values[r])
                text = f"{best:.4g}" if np.isfinite(best) else "-"
                axe.text(m - 0.4, r, f"  {status}: {text}", va="center", fontsize=7, clip_on=False)
    else:
        n = state.shape[0]
        cols = min(3, n)
        rows = int(np.ceil(n / cols))
        fig = Figure(figsize=(4.2 * cols, 3.4 * rows + 0.6))
        panels = fig.subplots(rows, cols, squeeze=False)
        for k in range(rows * cols):
            axe = panels[k // cols][k % cols]
            if k >= n:
                axe.axis("off")
                continue
            cells = state[k].T  # axis 1 up, axis 0 across
            axe.imshow(cells, cmap=cmap, vmin=-0.5, vmax=len(names) - 0.5, origin="lower", aspect="auto")
            annotate(axe, cells, detector[k].T)
            axe.set_xticks(range(cells.shape[1]), tick(axes[0]), rotation=45, ha="right", fontsize=7)
            axe.set_yticks(range(cells.shape[0]), tick(axes[1]), fontsize=7)
            axe.set_xlabel(axis_label(axes[0]), fontsize=8)
            axe.set_ylabel(axis_label(axes[1]), fontsize=8)
            axe.set_title(labels[k], fontsize=9)
    present = sorted({int(v) for v in np.unique(state)})
    fig.legend(
        handles=[
            Patch(facecolor=STATE_COLOURS[names[v]], edgecolor="black", label=names[v].replace("_", " "))
            for v in present
        ],
        loc="lower center",
        ncol=len(present),
        fontsize=8,
        frameon=False,
    )
    fig.suptitle(ds.attrs.get("title", "stress map"), fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 0.95))
    return fig
