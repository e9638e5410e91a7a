"""`sphbench stress`: stability maps over one or two stress axes (time step, speed, jitter, resolution,
solver tolerance and iteration cap, or any numeric config field)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Literal, cast

import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from sphbench.cli.common import (
    EXIT_NOT_STARTED,
    _fail,
    _raw_config,
    _registry,
    _split,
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

STYLE = {
    "stable": "green",
    "degraded": "yellow",
    "unstable": "bold red",
    "skipped": "dim",
    "error": "magenta",
    "claimed": "magenta",
    "not_run": "dim",
}


@command()
def stress(
    exp: str = typer.Option(None, "--exp", help="comma-separated experiments to stress (required)"),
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
        help="NAME=VALUES, once or twice. NAME: dt, jitter, radius, "
        "tolerance, max_iterations or a config path such as physics.viscosity; VALUES: "
        "v1,v2,... or start:stop:count[:log]",
    ),
    harder: list[str] = typer.Option(
        [],
        "--harder",
        help="AXIS=up|down|none: the direction in which runs get "
        "harder (monotone axes allow early stop and bisection); named axes have one",
    ),
    bisect: str = typer.Option(
        None,
        "--bisect",
        help="a monotone swept axis (e.g. dt) whose stability boundary "
        "is bisected per combination: the largest stable time step",
    ),
    bisect_rtol: float = typer.Option(
        0.05, "--bisect-rtol", help="bisection ends when the bracket is within this fraction of its stable end"
    ),
    bisect_steps: int = typer.Option(8, "--bisect-steps", help="most bisection runs per combination (and line)"),
    early_stop: bool = typer.Option(
        True,
        "--early-stop/--no-early-stop",
        help="skip points beyond a failed one on monotone axes (recorded as skipped)",
    ),
    stop_on: str = typer.Option(
        "unstable",
        "--stop-on",
        help="what counts as failed for early stop: unstable, or degraded (degraded or unstable)",
    ),
    energy_growth: float = typer.Option(
        None,
        "--energy-growth",
        help="degraded above this energy created with "
        "no work done, as the speed every particle would gain [m/s] (default 0.1)",
    ),
    energy_reference: str = typer.Option(
        "start",
        "--energy-reference",
        help="energy growth above the phase's "
        "first step (start) or above the running minimum (minimum: also flags "
        "elastic rebounds from walls)",
    ),
    penetration_fraction: float = typer.Option(
        None,
        "--penetration-fraction",
        help="degraded above this fraction of steps with a particle behind a wall (default 0.01)",
    ),
    cap_fraction: float = typer.Option(
        None,
        "--cap-fraction",
        help="degraded above this fraction of steps whose solve stops at its iteration cap unconverged (default 0.05)",
    ),
    density_error: float = typer.Option(
        None, "--density-error", help="degraded above this time-mean measured density error (default 0.01)"
    ),
    capped_ok: bool = typer.Option(False, "--capped-ok", help="a relaxation that hits its cap is not degraded"),
    limit: int = typer.Option(
        SWEEP_CONFIRM_LIMIT, "--limit", help="ask for confirmation above this many runs to compute"
    ),
    yes: bool = typer.Option(False, "--yes", "-y", help="do not ask for confirmation"),
    device: str = typer.Option(None, "--device", help="auto, cpu, cuda:N"),
    out: Path = typer.Option(Path("runs"), "--out", help="run store directory (maps go to <out>/_stress/)"),
    config: Path = typer.Option(None, "--config", help="TOML with shared parameters ([physics], plugin tables)"),
    sets: list[str] = typer.Option([], "--set", help="override one parameter: section.key=value (repeatable)"),
    redo: bool = typer.Option(False, "--redo", help="recompute runs that are up to date"),
    plot: bool = typer.Option(True, "--plot/--no-plot", help="write the heat map PNG beside the map"),
    quiet_flag: bool = typer.Option(
        False,
        "--quiet",
        help="no progress view, no progress lines and no summary "
        "table (warnings and errors still go to stderr; --json still prints)",
    ),
    as_json: bool = typer.Option(False, "--json", help="print the map as JSON on stdout"),
    workers: int = workers_option(),
    scheduler: str = scheduler_option(),
    dask: bool = dask_option(),
    claimed: str = claimed_option(),
    claim_timeout: float | None = claim_timeout_option(),
) -> None:
    """Map where each method breaks: sweep stress axes, classify every point stable / degraded / unstable.

    Every point is a normal run (stored and reused). Unstable: the run blew up (non-finite values, density
    error or speed past numerics bounds, a particle leaving the domain, neighbour-list overflow).
    Degraded: it finished, but a particle went behind a wall on too many steps, mechanical energy grew
    with no work done, the solve hit its iteration cap unconverged on too many steps, the mean density
    error was too high, or a relaxation hit its cap. Writes <out>/_stress/<name>.nc and .png.
    Exit code 0: the map is complete; 1: some points could not run (errors, claimed elsewhere); 2: bad
    input or a large sweep not confirmed, nothing run."""
    from pydantic import ValidationError

    from sphbench.run.stability import Bounds
    from sphbench.sweeps.stress import StressSpec, plan
    from sphbench.sweeps.stress_map import map_dataset, map_name, save

    options = executor_options(workers, scheduler, dask, claimed, claim_timeout)
    given = {
        k: v
        for k, v in (
            ("energy_growth", energy_growth),
            ("penetration_fraction", penetration_fraction),
            ("cap_fraction", cap_fraction),
            ("density_error", density_error),
        )
        if v is not None
    }
    try:
        bounds = Bounds(**given, energy_reference=energy_reference, relaxation_capped=not capped_ok)
    except ValidationError as exc:
        first = exc.errors()[0]
        _fail(
            f"--{str(first['loc'][0]).replace('_', '-')} {first.get('input')!r}: "
            f"{first['msg'].removeprefix('Value error, ')}"
        )
    experiments = sweep_experiments(exp, limit, "stress")
    harder_map = {}
    for item in harder:
        if "=" not in item:
            _fail(f"--harder {item!r} must look like AXIS=up, AXIS=down or AXIS=none")
        name, direction = item.split("=", 1)
        harder_map[name.strip()] = direction.strip()
    base = _raw_config(config, None, None, None, None, device, sets)
    spec = StressSpec(
        experiments=experiments,
        axes=list(axis),
        solvers=_split(solvers, "--solvers"),
        boundaries=_split(boundaries, "--boundaries"),
        variants=_split(variants, "--variants"),
        base=base,
        bounds=bounds,
        harder=harder_map,
        early_stop=early_stop,
        # as typed on the command line: plan() rejects any other value, naming the allowed ones
        stop_on=cast(Literal["unstable", "degraded"], stop_on),
        bisect=bisect,
        bisect_rtol=bisect_rtol,
        bisect_steps=bisect_steps,
    )
    reg = _registry()
    sweep = plan(spec, reg, out)
    check_result_targets(out / "_stress", map_name(sweep), plot)
    warn_plan([p.run for p in sweep.points], sweep.combos)
    todo, probes = sweep.to_compute()
    if redo:
        todo = sum(p.run is not None for p in sweep.grid_points())
    what = f"{todo} run(s) to compute for {len(sweep.grid_points())} grid points" + (
        f" and up to {probes} bisection run(s)" if probes else ""
    )
    confirm_sweep(what, todo + probes, limit, yes, _interactive())
    quiet = quiet_flag or as_json or not sys.stderr.isatty()
    view = Console(stderr=True, markup=False, emoji=False)

    def label(point) -> str:
        return f"{sweep.combos[point.combo].label} {sweep._values_text(point)}"

    with SweepView(
        view,
        "stress",
        len(sweep.grid_points()),
        disable=quiet,
        plain=not quiet_flag and not as_json and not sys.stderr.isatty(),
    ) as bar:
        sweep.run(
            redo=redo,
            executor=options,
            on_start=lambda p, worker: bar.start(p.id, label(p), worker),
            on_progress=lambda p, pr: bar.update(p.id, pr),
            on_done=lambda p: bar.done(p.id, label(p), p.result),
            on_plan=bar.grow,
        )
    nc, png = save(sweep, plot=plot)
    ds = map_dataset(sweep)
    if as_json:
        print(json.dumps(_json_doc(sweep, nc, png), indent=2, default=json_plain))
    elif not quiet_flag:
        _tables(ds)
        console.print(f"stress map: {nc}" + (f"  heat map: {png}" if png else ""))
        if sweep.executor_description:
            err_console.print(f"ran on {sweep.executor_description}")
    failed = [p for p in sweep.points if p.result in ("error", "claimed")]
    if failed:
        err_console.print(f"{len(failed)} point(s) could not run (see the map's reason column); the others are mapped")
        raise typer.Exit(code=EXIT_NOT_STARTED)


def check_result_targets(folder: Path, name: str, plot: bool) -> None:
    """Where a sweep's result goes (``<folder>/<name>.nc`` and, with ``plot``, its PNG), checked before any
    run: a folder, a pipe or an unwritable place there is found at once, not after the sweep."""
    from sphbench.run.preflight import check_output_dir, check_output_file

    check_output_dir(folder, "result folder")
    for suffix in (".nc", ".png") if plot else (".nc",):
        check_output_file(folder / f"{name}{suffix}", "result file")


def _interactive() -> bool:
    """Whether a person can answer the confirmation (standard input is a terminal)."""
    return sys.stdin.isatty()


def _finite(v: float) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _json_doc(sweep, nc: Path, png: Path | None) -> dict:
    points = []
    for p in sweep.points:
        c = sweep.combos[p.combo]
        cls = p.classification
        points.append(
            {
                "experiment": c.experiment,
                "variant": c.variant,
                "solver": c.solver,
                "boundary": c.boundary,
                "axes": {a.name: v for a, v in zip(sweep.axes, p.values, strict=True)},
                "bisection_probe": p.line is not None,
                "result": p.result,
                "detector": cls.detector if cls else None,
                "fired": cls.fired if cls else [],
                "reason": p.message or None,
                "measures": {k: _finite(v) for k, v in cls.measures.items()} if cls else {},
                "run_file": str(p.outcome.path) if p.outcome is not None else None,
                "reused": bool(p.outcome.reused) if p.outcome is not None else False,
            }
        )
    lines = [
        {
            "experiment": sweep.combos[ci].experiment,
            "variant": sweep.combos[ci].variant,
            "solver": sweep.combos[ci].solver,
            "boundary": sweep.combos[ci].boundary,
            "other": {
                a.name: a.values[i]
                for a, i in zip([a for a in sweep.axes if a.name != sweep.spec.bisect], other, strict=True)
            },
            "status": line.status,
            "stable": _finite(line.easy),
            "failing": _finite(line.hard),
            "probes": len(line.probes),
            "note": line.note or None,
        }
        for (ci, other), line in sweep.lines.items()
    ]
    counts: dict[str, int] = {}
    for p in sweep.points:
        counts[p.result] = counts.get(p.result, 0) + 1
    return {
        "map": str(nc),
        "png": str(png) if png else None,
        "axes": [a.name for a in sweep.axes],
        "bisect": sweep.spec.bisect,
        "counts": counts,
        "points": points,
        "bisection": lines,
    }


def _cell(state: str, detector: str) -> Text:
    from sphbench.sweeps.stress_map import DETECTOR_SHORT

    short = DETECTOR_SHORT.get(detector, detector)
    text = {"stable": "stable", "skipped": "skipped", "error": "error", "claimed": "claimed", "not_run": "-"}.get(
        state, f"{state}: {short}" if short else state
    )
    return Text(text, style=STYLE.get(state, ""))


def _tables(ds) -> None:
    """The map on the terminal: one axis: a row per combination; two axes: a table per combination."""
    from sphbench.sweeps.stress_map import STATE_CODES

    names = {v: k for k, v in STATE_CODES.items()}
    state, det = ds["state"].values, ds["detector"].values
    axes = [ds[f"axis_{k}"] for k in range(state.ndim - 1)]
    labels = [
        f"{e}{'/' + v if v else ''} {m}"
        for m, e, v in zip(ds["method"].values, ds["experiment"].values, ds["variant"].values, strict=True)
    ]

    def head(a) -> str:
        units = a.attrs.get("units", "1")
        return f"{a.attrs['axis_name']}" + (f" [{units}]" if units not in ("", "1") else "")

    bisect = "bisect_stable" in ds
    if len(axes) == 1:
        table = Table(title=f"stress map: {head(axes[0])}", header_style="bold")
        table.add_column("combination")
        for v in axes[0].values:
            table.add_column(f"{v:g}")
        if bisect:
            table.add_column(str(ds["bisect_stable"].attrs["long_name"]))
        for r, lab in enumerate(labels):
            row = [Text(lab)] + [_cell(names[int(s)], str(d)) for s, d in zip(state[r], det[r], strict=True)]
            if bisect:
                row.append(Text(_bisect_text(ds, r)))
            table.add_row(*row)
        console.print(table)
    else:
        for r, lab in enumerate(labels):
            table = Table(title=f"{lab}: {head(axes[1])} (rows) x {head(axes[0])} (columns)", header_style="bold")
            table.add_column(head(axes[1]))
            for v in axes[0].values:
                table.add_column(f"{v:g}")
            for j, v1 in enumerate(axes[1].values):
                table.add_row(
                    Text(f"{v1:g}"),
                    *[_cell(names[int(state[r, i, j])], str(det[r, i, j])) for i in range(len(axes[0].values))],
                )
            console.print(table)
            if bisect:
                console.print(
                    f"  {ds['bisect_stable'].attrs['long_name']}: "
                    + "; ".join(_bisect_text(ds, (r, k)) for k in range(ds["bisect_stable"].shape[1]))
                )
    console.print(
        Text(
            "classes: stable; degraded: pen (behind a wall), E+ (energy with no work), cap (iteration cap), "
            "rho (density error), relax (relaxation capped); unstable: nan, rho!, vmax, out (left the "
            "domain), nbrs (neighbour overflow); skipped: beyond a failure",
            style="dim",
        )
    )


def _bisect_text(ds, at) -> str:
    stable = float(ds["bisect_stable"].values[at])
    failing = float(ds["bisect_failing"].values[at])
    status = str(ds["bisect_status"].values[at])
    if status == "bracketed":
        return f"{stable:.4g} (fails at {failing:.4g})"
    if status == "all_stable":
        return f">= {stable:.4g} (no failure in range)"
    if status == "none_stable":
        return f"none (fails at {failing:.4g})"
    return f"{status}: {ds['bisect_note'].values[at]}"
