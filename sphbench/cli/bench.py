"""`sphbench bench`: run time against error over solver tolerance, time step and resolution."""

from __future__ import annotations

import json
import math
import os
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Literal, cast

import typer
from rich.console import Console
from rich.table import Table

from sphbench.cli.common import (
    EXIT_NOT_STARTED,
    _raw_config,
    _registry,
    _split,
    _warn,
    claim_timeout_option,
    claimed_option,
    command,
    confirm_sweep,
    console,
    dask_option,
    err_console,
    executor_options,
    json_plain,
    scheduler_option,
    sweep_experiments,
    warn_plan,
    workers_option,
)
from sphbench.cli.progress import SweepView
from sphbench.defaults import SWEEP_CONFIRM_LIMIT


@command()
def bench(
    exp: str = typer.Option(None, "--exp", help="comma-separated experiments to benchmark (required)"),
    solvers: str = typer.Option(
        None, "--solvers", "--solver", help="comma-separated solvers (default: all registered)"
    ),
    boundaries: str = typer.Option(
        None, "--boundaries", "--boundary", help="comma-separated boundaries (default: all)"
    ),
    variants: str = typer.Option(
        None, "--variants", "--variant", help="comma-separated variants (default: all of each)"
    ),
    axis: list[str] = typer.Option(
        [],
        "--axis",
        help="NAME=VALUES, once or twice (default: tolerance=0.001,"
        "0.0003,0.0001). NAME: tolerance, dt, radius or a config path; VALUES: v1,v2,... "
        "or start:stop:count[:log]",
    ),
    reference_tolerance: float = typer.Option(
        1e-6,
        "--reference-tolerance",
        help="solver tolerance of the reference runs (DFSPH's divergence tolerance is 10x it)",
    ),
    reference_max_iterations: int = typer.Option(
        1000, "--reference-max-iterations", help="iteration caps of the reference runs"
    ),
    error: str = typer.Option(
        "metrics",
        "--error",
        help="error measure of the Pareto front: metrics (largest "
        "relative deviation of a scalar metric from the reference) or density (measured "
        "density error)",
    ),
    limit: int = typer.Option(SWEEP_CONFIRM_LIMIT, "--limit", help="ask before computing more runs than this"),
    yes: bool = typer.Option(False, "--yes", "-y", help="do not ask, however large the sweep"),
    device: str = typer.Option(None, "--device", help="auto, cpu, cuda:N"),
    out: Path = typer.Option(Path("runs"), "--out", help="run store directory"),
    config: Path = typer.Option(None, "--config", help="base run config (a TOML file or a shipped name)"),
    sets: list[str] = typer.Option([], "--set", help="override one parameter: section.key=value (repeatable)"),
    redo: bool = typer.Option(False, "--redo", help="recompute runs that are up to date"),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="draw the time-against-error PNG"),
    quiet_flag: bool = typer.Option(
        False,
        "--quiet",
        help="no progress view, no progress lines and no summary "
        "table (warnings and errors still go to stderr; --json still prints)",
    ),
    as_json: bool = typer.Option(False, "--json", help="print the result as JSON on stdout"),
    workers: int = workers_option(),
    scheduler: str = scheduler_option(),
    dask: bool = dask_option(),
    claimed: str = claimed_option(),
    claim_timeout: float | None = claim_timeout_option(),
) -> None:
    """Run time against error: sweep solver tolerance, time step or resolution and measure each point.

    Every point is a normal stored run, measured for wall time, steps/s, solver iterations, the measured
    density error and each scalar metric's relative deviation from a reference run of the same scene
    (tight tolerance, raised iteration caps, the smallest swept time step). A sweep started again
    computes only what is missing. Writes <out>/_bench/<name>.nc and a PNG of wall time against error
    with the Pareto front. Exit code 0: complete; 1: some runs could not run; 2: bad input or a large
    sweep not confirmed, nothing run."""
    from sphbench.cli.stress import check_result_targets
    from sphbench.sweeps.bench import BenchPoint, BenchSpec, Reference, plan, result_name
    from sphbench.sweeps.bench_result import inert_axes, save

    options = executor_options(workers, scheduler, dask, claimed, claim_timeout)
    experiments = sweep_experiments(exp, limit, "benchmark")
    base = _raw_config(config, None, None, None, None, device, sets)
    spec = BenchSpec(
        experiments=experiments,
        axes=list(axis) or BenchSpec(experiments=[]).axes,
        solvers=_split(solvers, "--solvers"),
        boundaries=_split(boundaries, "--boundaries"),
        variants=_split(variants, "--variants"),
        base=base,
        reference_tolerance=reference_tolerance,
        reference_max_iterations=reference_max_iterations,
        error=cast(Literal["metrics", "density"], error),
    )
    sweep = plan(spec, _registry(), out)
    check_result_targets(out / "_bench", result_name(sweep), plot)
    measured: list[BenchPoint | Reference] = [*sweep.points, *sweep.references]
    warn_plan([item.run for item in measured], sweep.combos)
    todo = sweep.to_compute() if not redo else len(sweep.points) + len(sweep.references)
    confirm_sweep(
        f"{todo} run(s) to compute ({len(sweep.points)} points and {len(sweep.references)} references)",
        todo,
        limit,
        yes,
        sys.stdin.isatty(),
    )
    quiet = quiet_flag or as_json or not sys.stderr.isatty()
    view = Console(stderr=True, markup=False, emoji=False)
    with (
        SweepView(
            view,
            "bench",
            len(sweep.points) + len(sweep.references),
            disable=quiet,
            plain=not quiet_flag and not as_json and not sys.stderr.isatty(),
        ) as bar,
        _counting_launches(),
    ):
        sweep.run(
            redo=redo,
            executor=options,
            on_start=lambda label, worker: bar.start(label, label, worker),
            on_progress=lambda label, pr: bar.update(label, pr),
            on_done=lambda label, status: bar.done(label, label, status),
        )
    nc, png = save(sweep, plot=plot)
    ds = xr_open(nc)
    if as_json:
        print(json.dumps(_json_doc(ds, nc, png), indent=2, default=json_plain))
    elif not quiet_flag:
        _table(ds)
        console.print(f"bench result: {nc}" + (f"  figure: {png}" if png else ""))
        if sweep.executor_description:
            err_console.print(f"ran on {sweep.executor_description}")
    for note in inert_axes(ds):
        _warn(note)
    failed = [p for p in measured if p.status in ("error", "claimed")]
    if failed:
        err_console.print(
            f"{len(failed)} run(s) could not run (see the result's message column); the others are measured"
        )
        raise typer.Exit(code=EXIT_NOT_STARTED)


@contextmanager
def _counting_launches():
    """The runs of a bench sweep count their kernel launches (sphbench.core.launches: during the step's
    capture, or per eager step); worker processes inherit the setting."""
    from sphbench.core.launches import ENV

    before = os.environ.get(ENV)
    os.environ[ENV] = "1"
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(ENV, None)
        else:
            os.environ[ENV] = before


def xr_open(path: Path):
    import xarray as xr

    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def _json_doc(ds, nc: Path, png: Path | None) -> dict:
    n_axes = sum(1 for k in ds.data_vars if k.startswith("axis_"))
    names = [ds[f"axis_{k}"].attrs["long_name"] for k in range(n_axes)]
    points = []
    for i in range(ds.sizes["point"]):
        row = {
            k: ds[k].values[i]
            for k in (
                "experiment",
                "variant",
                "solver",
                "boundary",
                "status",
                "message",
                "wall_time_s",
                "steps_per_second",
                "density_iterations",
                "divergence_iterations",
                "launches_per_step",
                "density_launches_per_sweep",
                "divergence_launches_per_sweep",
                "density_error",
                "metric_error",
                "error",
                "run_file",
                "reference_file",
            )
        }
        row["axes"] = {name: float(ds[f"axis_{k}"].values[i]) for k, name in enumerate(names)}
        row["pareto"] = bool(ds["pareto"].values[i])
        row["metric_deviation"] = {
            str(m): float(v) for m, v in zip(ds["metric"].values, ds["metric_deviation"].values[i], strict=True)
        }
        points.append(row)
    return {
        "result": str(nc),
        "png": str(png) if png else None,
        "axes": names,
        "error_measure": ds.attrs["error_measure"],
        "reference_tolerance": ds.attrs["reference_tolerance"],
        "points": points,
    }


def _fmt(v: float, digits: int = 3) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}g}"


def _table(ds) -> None:
    n_axes = sum(1 for k in ds.data_vars if k.startswith("axis_"))
    table = Table(
        title=f"run time against error (error: {ds.attrs['error_measure']}; reference tolerance "
        f"{ds.attrs['reference_tolerance']:g})",
        header_style="bold",
    )
    for col in [
        "combination",
        *[ds[f"axis_{k}"].attrs["long_name"] for k in range(n_axes)],
        "status",
        "wall [s]",
        "steps/s",
        "iterations",
        "launches/step",
        "launches/sweep",
        "density error",
        "metric dev.",
        "front",
    ]:
        table.add_column(col)
    for i in range(ds.sizes["point"]):
        exp, var = str(ds["experiment"].values[i]), str(ds["variant"].values[i])
        its = _fmt(float(ds["density_iterations"].values[i]))
        div = float(ds["divergence_iterations"].values[i])
        if math.isfinite(div):
            its += f" + {_fmt(div)}"
        sweeps = _fmt(float(ds["density_launches_per_sweep"].values[i]))
        div_sweep = float(ds["divergence_launches_per_sweep"].values[i])
        if math.isfinite(div_sweep):
            sweeps += f" / {_fmt(div_sweep)}"
        table.add_row(
            f"{exp}{'/' + var if var else ''} {ds['method'].values[i]}",
            *[f"{float(ds[f'axis_{k}'].values[i]):g}" for k in range(n_axes)],
            str(ds["status"].values[i]),
            _fmt(float(ds["wall_time_s"].values[i])),
            _fmt(float(ds["steps_per_second"].values[i]), 4),
            its,
            _fmt(float(ds["launches_per_step"].values[i]), 4),
            sweeps,
            _fmt(float(ds["density_error"].values[i])),
            _fmt(float(ds["metric_error"].values[i])),
            "*" if ds["pareto"].values[i] else "",
        )
    console.print(table)
    console.print(
        "launches: kernel launches per step and per checked sweep (density / divergence), counted at "
        "the launch point ('-': a stored run from before counting)",
        style="dim",
    )
    console.print(
        "metric dev.: largest relative deviation of a scalar metric from the reference run; "
        "front: on the Pareto front of wall time against error",
        style="dim",
    )
