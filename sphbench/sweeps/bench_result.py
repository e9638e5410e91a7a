"""The result of a ``sphbench bench`` sweep: its NetCDF dataset (``<store>/_bench/<name>.nc``,
``sphbench_kind = "bench"``) and the time-against-error figure."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np
import xarray as xr

from sphbench.sweeps.bench import BenchSweep, pareto_front, relative_deviation, result_name

#: outcomes whose metrics count: a finished run (an unstable one has no error to speak of; a capped
#: relaxation still measured its metrics)
USABLE = ("ok", "capped")


def _iterations(summary: dict, solve: str) -> float:
    it = (summary.get("solver_iterations") or {}).get(f"{solve}_iterations") or {}
    v = it.get("mean")
    return float(v) if isinstance(v, int | float) else float("nan")


def _launches(summary: dict, solve: str | None = None) -> float:
    """Kernel launches per step (``solve`` None) or per checked sweep of one solve, where the run counted them."""
    counts = summary.get("launches") or {}
    v = (
        (counts.get("per_step") or {}).get("kernels")
        if solve is None
        else (counts.get("kernels_per_sweep") or {}).get(solve)
    )
    return float(v) if isinstance(v, int | float) else float("nan")


def bench_dataset(sweep: BenchSweep) -> xr.Dataset:
    """One row per point: what it cost, its errors, its metrics beside its reference's, and the front."""
    import sphbench

    points = sweep.points
    metric_names = sorted({name for r in sweep.references for name in r.metrics})
    n, m = len(points), len(metric_names)
    value = np.full((n, m), np.nan)
    reference = np.full((n, m), np.nan)
    deviation = np.full((n, m), np.nan)
    for i, p in enumerate(points):
        ref = sweep.references[p.reference] if p.reference is not None else None
        mine = {
            k: float(v["value"])
            for k, v in (p.summary.get("metrics") or {}).items()
            if isinstance(v, dict) and isinstance(v.get("value"), int | float)
        }
        for j, name in enumerate(metric_names):
            value[i, j] = mine.get(name, np.nan)
            if ref is not None and ref.status in USABLE:
                reference[i, j] = ref.metrics.get(name, np.nan)
            deviation[i, j] = relative_deviation(value[i, j], reference[i, j])
    ok = np.array([p.status in USABLE for p in points])
    metric_error = np.array([np.nanmax(row) if np.isfinite(row).any() else np.nan for row in deviation])
    density_error = np.array([p.density_error for p in points])
    error = metric_error if sweep.spec.error == "metrics" else density_error
    error = np.where(ok, error, np.nan)
    wall = np.array([float(p.summary.get("wall_time_s", np.nan)) if p.summary else np.nan for p in points])
    front = np.zeros(n, dtype=bool)
    scene = [f"{sweep.combos[p.combo].experiment}/{sweep.combos[p.combo].variant}" for p in points]
    for s in set(scene):  # a front per experiment and variant: methods compete on one scene
        idx = np.array([k for k, x in enumerate(scene) if x == s])
        front[idx] = pareto_front(wall[idx], error[idx])

    def text(values) -> tuple[tuple[str], np.ndarray]:
        return ("point",), np.array(values, dtype=object)

    data = {
        "experiment": text([sweep.combos[p.combo].experiment for p in points]),
        "variant": text([sweep.combos[p.combo].variant for p in points]),
        "solver": text([sweep.combos[p.combo].solver for p in points]),
        "boundary": text([sweep.combos[p.combo].boundary for p in points]),
        "method": text([sweep.combos[p.combo].method for p in points]),
        "status": text([p.status for p in points]),
        "message": text([p.message for p in points]),
        "run_file": text([str(p.run.path) if p.run is not None else "" for p in points]),
        "reference_file": text(
            [
                str(sweep.references[p.reference].run.path)
                if p.reference is not None and sweep.references[p.reference].run is not None
                else ""
                for p in points
            ]
        ),
        "wall_time_s": (("point",), wall, {"units": "s", "long_name": "wall time of the simulation"}),
        "steps_per_second": (
            ("point",),
            np.array([float(p.summary.get("steps_per_second", np.nan)) if p.summary else np.nan for p in points]),
            {"units": "1/s", "long_name": "simulated steps per wall-clock second"},
        ),
        "steps": (("point",), np.array([int(p.summary.get("steps", 0)) if p.summary else 0 for p in points])),
        "density_iterations": (
            ("point",),
            np.array([_iterations(p.summary, "density") for p in points]),
            {"long_name": "mean density-solve iterations per step"},
        ),
        "divergence_iterations": (
            ("point",),
            np.array([_iterations(p.summary, "divergence") for p in points]),
            {"long_name": "mean divergence-solve iterations per step (DFSPH)"},
        ),
        "launches_per_step": (
            ("point",),
            np.array([_launches(p.summary) for p in points]),
            {"long_name": "kernel launches per step (NaN: a stored run that did not count them)"},
        ),
        "density_launches_per_sweep": (
            ("point",),
            np.array([_launches(p.summary, "density") for p in points]),
            {"long_name": "kernel launches per checked density sweep"},
        ),
        "divergence_launches_per_sweep": (
            ("point",),
            np.array([_launches(p.summary, "divergence") for p in points]),
            {"long_name": "kernel launches per checked divergence sweep (DFSPH)"},
        ),
        "density_error": (
            ("point",),
            density_error,
            {"units": "1", "long_name": "time mean of the measured mean density error"},
        ),
        "metric_error": (
            ("point",),
            metric_error,
            {"units": "1", "long_name": "largest relative deviation of a metric from the reference"},
        ),
        "error": (("point",), error, {"units": "1", "long_name": f"the front's error measure ({sweep.spec.error})"}),
        "pareto": (
            ("point",),
            front.astype(np.int8),
            {
                "long_name": "on the Pareto front of wall time against error (per experiment/variant)",
                "flag_values": [0, 1],
                "flag_meanings": "dominated front",
            },
        ),
        "metric_value": (("point", "metric"), value),
        "metric_reference": (("point", "metric"), reference),
        "metric_deviation": (
            ("point", "metric"),
            deviation,
            {"units": "1", "long_name": "relative deviation from the reference run"},
        ),
    }
    for k, axis in enumerate(sweep.axes):
        data[f"axis_{k}"] = (
            ("point",),
            np.array([p.values[k] for p in points]),
            {"long_name": axis.name, "units": axis.units or "1"},
        )
    ds = xr.Dataset(data, coords={"metric": np.array(metric_names, dtype=object)})
    spec = sweep.spec
    ds.attrs = {
        "sphbench_kind": "bench",
        "sphbench_version": sphbench.__version__,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "axes": json.dumps([{"name": a.name, "values": list(a.values), "long_name": a.long_name} for a in sweep.axes]),
        "reference_tolerance": spec.reference_tolerance,
        "reference_max_iterations": spec.reference_max_iterations,
        "reference": "same scene and combination, solver tolerance reference_tolerance (DFSPH divergence 10x it), "
        "iteration caps reference_max_iterations, the smallest swept dt",
        "error_measure": spec.error,
        "base": json.dumps(spec.base, default=str),
        "executor": sweep.executor_description,
    }
    return ds


def inert_axes(ds: xr.Dataset) -> list[str]:
    """Notes for the axes whose values made no difference: every point of a combination (the other axes
    fixed) ran the same iterations and got the same metrics, e.g. a tolerance that every solve undercut
    at its minimum sweeps."""
    n_axes = sum(1 for k in ds.data_vars if str(k).startswith("axis_"))
    notes = []
    for k in range(n_axes):
        axis = ds[f"axis_{k}"]
        if len(np.unique(axis.values)) < 2:
            continue
        others = [ds[f"axis_{j}"].values for j in range(n_axes) if j != k]
        keys = list(zip(ds["experiment"].values, ds["variant"].values, ds["method"].values, *others, strict=True))
        same = []
        for key in dict.fromkeys(keys):
            idx = [i for i, x in enumerate(keys) if x == key]
            if len(idx) < 2 or any(ds["status"].values[i] not in USABLE for i in idx):
                continue
            its = ds["density_iterations"].values[idx]
            vals = ds["metric_value"].values[idx]
            if np.allclose(its, its[0], rtol=0, atol=1e-9) and np.allclose(vals, vals[0], rtol=1e-12, equal_nan=True):
                same.append(f"{key[0]}{'/' + key[1] if key[1] else ''} {key[2]}")
        if same:
            notes.append(
                f"{axis.attrs.get('long_name', f'axis {k}')}: its values gave identical runs for "
                f"{', '.join(same)} (same iterations and metrics; a tolerance that every solve meets at "
                "its minimum sweeps changes nothing: lower the minimum or sweep it instead)"
            )
    return notes


def save(sweep: BenchSweep, plot: bool = True) -> tuple[Path, Path | None]:
    """Write the result under ``<store>/_bench/`` (NetCDF, atomically) and its figure."""
    from sphbench.sweeps.axes import save_result

    return save_result(sweep.out_dir / "_bench", result_name(sweep), bench_dataset(sweep), time_error_figure, plot)


def time_error_figure(ds: xr.Dataset, path: Path) -> None:
    """The time-against-error figure (:func:`time_error_plot`) as a PNG, written atomically."""
    from sphbench.atomic import write_png

    write_png(time_error_plot(ds), path, dpi=110, software="sphbench bench")


def time_error_plot(ds: xr.Dataset):
    """Wall time against error, one marker per method, one panel per experiment/variant; the front joined.
    A matplotlib Figure (no pyplot: also drawn by ``sphbench report``)."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, LogLocator

    scenes = list(
        dict.fromkeys(
            f"{e}/{v}".rstrip("/") for e, v in zip(ds["experiment"].values, ds["variant"].values, strict=True)
        )
    )
    fig = Figure(figsize=(5.2 * len(scenes), 4.2))
    axes = fig.subplots(1, len(scenes), squeeze=False)
    methods = list(dict.fromkeys(ds["method"].values))
    markers = "osD^vP*Xh<>"
    label = ds.attrs.get("error_measure", "metrics")
    for ax, scene in zip(axes[0], scenes, strict=True):
        sel = np.array(
            [
                f"{e}/{v}".rstrip("/") == scene
                for e, v in zip(ds["experiment"].values, ds["variant"].values, strict=True)
            ]
        )
        t, err = ds["wall_time_s"].values, ds["error"].values
        positive = bool((err[sel & np.isfinite(err)] > 0).any())
        shown = np.maximum(err, 1e-12) if positive else err  # zeros sit on a log axis's floor
        for k, method in enumerate(methods):
            mine = sel & (ds["method"].values == method) & np.isfinite(t) & np.isfinite(err)
            ax.scatter(t[mine], shown[mine], marker=markers[k % len(markers)], label=method, zorder=3)
        on = sel & (ds["pareto"].values == 1)
        order = np.argsort(t[on])
        ax.plot(
            t[on][order],
            shown[on][order],
            color="0.3",
            lw=1,
            ls="--",
            marker="o",
            mfc="none",
            ms=12,
            label="Pareto front",
            zorder=2,
        )
        ax.set_xscale("log")
        plain = FuncFormatter(lambda v, _: f"{v:g}")  # wall times rarely span a decade: label 1-2-5
        ax.xaxis.set_minor_locator(LogLocator(subs=(2.0, 5.0)))
        ax.xaxis.set_major_formatter(plain)
        ax.xaxis.set_minor_formatter(plain)
        if positive:
            ax.set_yscale("log")
        else:
            ax.text(
                0.5,
                0.9,
                "every error is 0 (no run differs from its reference)",
                transform=ax.transAxes,
                ha="center",
                fontsize=8,
            )
        ax.set_xlabel("wall time [s]")
        ax.set_ylabel("density error [-]" if label == "density" else "largest relative metric deviation [-]")
        ax.set_title(scene)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Run time against error (ideal: bottom left)")
    fig.tight_layout()
    return fig


__all__ = ["USABLE", "bench_dataset", "inert_axes", "save", "time_error_figure", "time_error_plot"]
