"""Convergence checks of the rated metrics: does a number measure the method, or sphbench's own choices?

Each experiment is run with every chosen solver x boundary at its defaults and with one setting changed at a
time; a metric that moves a lot under these measures the harness, not the method:

- ``tol/10``: the pressure solver's stopping tolerance divided by 10 (DFSPH: density and divergence
  tolerance; IISPH: tolerance), with the sweep cap raised to 1000 so that the tighter tolerance is reached;
- ``sweeps``: the solver's minimum sweep counts x3 (DFSPH density 30, divergence 15; IISPH 30): where the
  tolerance is met before the minimum (lone particles, sheets: the log's iteration counts say so), this is
  the check of the solve's own convergence;
- ``dt/2``: half the time step (physics.time_step);
- ``shifted``: the scene moved to another generic site of the boundary lattice (the experiment's
  ``lattice_offset``, or normal_single's ``grid_offset``): the default site is already off the lattice's
  symmetry lines, so this asks whether the number depends on where on the lattice the fluid starts;
- ``snap``: another snapshot interval (recording.snapshot_interval), for the metrics read from frames.

Every run goes through ``python -m sphbench run ... --device cpu --quiet --json`` into one run store, so a
second invocation reuses the stored runs (``--redo`` recomputes). The table gives, per metric, solver and
boundary, the value of each variant and the largest relative change from the default; a second table the
whole scores the shipped rating rule gives each method under each variant (sphbench.results.ratings.score_measure,
linear, 15 % ties; all solvers and boundaries of the call scored together, as a rating row does), starred
where they differ from the default column's. Runs that are not ``ok`` (incomplete, capped) get no score.
tangential b is also refitted with a = the measured start energy (``b_start_energy``) from the stored run.

    python benchmarks/convergence_checks.py --exp tangential_single corner_single --solvers dfsph \\
        --boundaries pm pb mls [--store runs/convergence] [--json results.json] [--markdown]
    python benchmarks/convergence_checks.py --from-json results.json [more.json ...] --markdown

Runs are sequential; wrap the command in ``nice`` on a shared machine.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: the solvers' tolerance settings at /10, with the sweep caps raised so the tolerance, not the cap, stops
TIGHT = {
    "dfsph": (
        "dfsph.density_tolerance=1e-5",
        "dfsph.divergence_tolerance=1e-4",
        "dfsph.density_max_iterations=1000",
        "dfsph.divergence_max_iterations=1000",
    ),
    "iisph": ("iisph.tolerance=1e-5", "iisph.max_iterations=1000"),
}
#: the solvers' minimum sweep counts x3: with few neighbours (a lone particle, a sheet) the tolerance is met before
#: the minimum, so the minimum, not the tolerance, decides how far each solve goes
SWEEPS = {
    "dfsph": ("dfsph.density_min_iterations=30", "dfsph.divergence_min_iterations=15"),
    "iisph": ("iisph.min_iterations=30",),
}
#: the other generic lattice site the shifted scenes start at (boundary-lattice units; the default is 0.31, 0.17)
SHIFTED_SITE = "[0.62, 0.41]"


@dataclass(frozen=True)
class Check:
    """One experiment's checks: its metrics (name -> rating direction: min, max, zero, or zero+ where b > 0 is
    unreasonable and ranks below every b <= 0), metrics derived from the run file (a name of DERIVED), the
    settings every run of it gets (``base``), the shifted scene's setting, and the default and alternative
    snapshot interval (None: the metrics read no frames that the interval could change)."""

    metrics: dict[str, str]
    derived: str | None = None
    variants: tuple[str, ...] = ("",)
    base: tuple[str, ...] = ()
    shift: str | None = None
    snapshot: tuple[float, float] | None = None
    notes: str = ""


CHECKS: dict[str, Check] = {
    "tangential_single": Check(
        metrics={
            "b": "zero+",
            "b_start_energy": "zero+",
            "v0": "zero",
            "distance": "max",
            "H_rel_std": "min",
            "E_avg_mean": "max",
            "fit_residual": "min",
        },
        derived="b_start_energy",
        variants=("generic",),
        shift=f"tangential_single.lattice_offset={SHIFTED_SITE}",
        snapshot=(0.01, 0.005),
    ),
    "corner_single": Check(
        metrics={"vz_max": "min", "vx_after": "min", "rise": "min"},
        shift=f"corner_single.lattice_offset={SHIFTED_SITE}",
        snapshot=(0.002, 0.001),
    ),
    "no_motion_single": Check(
        metrics={
            "D_rel_mean": "min",
            "H_rel_std": "min",
            "H_shift_mean": "zero",
            "E_avg_mean": "min",
            "E_avg_std": "min",
        },
        variants=("generic",),
        shift=f"no_motion_single.lattice_offset={SHIFTED_SITE}",
        snapshot=(0.01, 0.005),
    ),
    "normal_single": Check(
        metrics={"vz_mean": "min", "vz_max": "min", "vxy_mean": "min", "vxy_max": "min", "div_xy": "min"},
        base=("normal_single.grid=5",),
        shift="normal_single.grid_offset=[0.31, 0.17]",
        snapshot=(0.1, 0.05),
        notes="grid 5 (the catalogue's 31 costs 38x the worlds)",
    ),
    "normal_sheet": Check(
        metrics={"vz_after": "min", "vxy_after": "min", "vz_particle_after": "min", "rebound_start": "min"},
        shift=f"normal_sheet.lattice_offset={SHIFTED_SITE}",
        snapshot=(0.01, 0.005),
    ),
    "no_motion_sheet": Check(
        metrics={
            "D_rel_mean": "min",
            "H_rel_std": "min",
            "E_avg_mean": "min",
            "E_avg_std": "min",
            "H_shift_mean": "zero",
        },
        variants=("ring1", "ring2"),
        shift=f"no_motion_sheet.lattice_offset={SHIFTED_SITE}",
        snapshot=(0.01, 0.005),
    ),
    "tangential_sheet": Check(
        metrics={"b": "zero+", "b_start_energy": "zero+", "v0": "zero", "distance": "max", "H_rel_std": "min"},
        derived="b_start_energy",
        variants=("ring1", "ring2"),
        shift=f"tangential_sheet.lattice_offset={SHIFTED_SITE}",
        snapshot=(0.01, 0.005),
    ),
}


def b_start_energy(path: str) -> dict[str, float]:
    """b of the stored coast refitted with a = the measured start energy (fit_amplitude = 'start_energy') from the
    run file's own series: without the push trigger's overshoot of the nominal speed in the amplitude."""
    import xarray as xr

    from sphbench_experiments.tangential import exponential_rate

    with xr.open_dataset(path) as ds:
        b, _ = exponential_rate(ds["eval_frame_time"].values, ds["E_avg_series"].values, float(ds["E_start"]))
    return {"b_start_energy": b}


DERIVED = {"b_start_energy": b_start_energy}
#: relative difference under which two neighbours count as tied in order() (the shipped linear rule's tie_tolerance)
TIE = 0.15

COLUMNS = ("default", "tol/10", "sweeps", "dt/2", "shifted", "snap")


def variant_settings(check: Check, solver: str, column: str) -> tuple[str, ...] | None:
    """The --set items of one variant column (None: the column does not apply to this experiment)."""
    if column == "default":
        return ()
    if column == "tol/10":
        return TIGHT[solver]
    if column == "sweeps":
        return SWEEPS[solver]
    if column == "dt/2":
        return ("physics.time_step=0.0005",)
    if column == "shifted":
        return (check.shift,) if check.shift else None
    if column == "snap":
        return (f"recording.snapshot_interval={check.snapshot[1]}",) if check.snapshot else None
    raise ValueError(f"unknown column {column!r}; allowed: {', '.join(COLUMNS)}")


def run_one(
    exp: str,
    variant: str,
    solver: str,
    boundary: str,
    settings: tuple[str, ...],
    store: Path,
    redo: bool,
    timeout: float,
    derived: str | None = None,
) -> dict:
    """One sphbench run through the CLI; its --json summary (or an error record)."""
    cmd = [
        sys.executable,
        "-m",
        "sphbench",
        "run",
        "--exp",
        exp,
        "--solver",
        solver,
        "--boundary",
        boundary,
        "--device",
        "cpu",
        "--quiet",
        "--json",
        "--out",
        str(store),
    ]
    if variant:
        cmd += ["--variant", variant]
    for item in settings:
        cmd += ["--set", item]
    if redo:
        cmd.append("--redo")
    start = time.monotonic()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"status": "timeout", "metrics": {}, "wall": time.monotonic() - start, "cmd": cmd}
    wall = time.monotonic() - start
    try:
        out = json.loads(proc.stdout[proc.stdout.index("{") :])
    except ValueError:
        return {"status": "error", "metrics": {}, "wall": wall, "cmd": cmd, "stderr": proc.stderr[-2000:]}
    out["wall"] = wall
    out["cmd"] = cmd
    if derived and out.get("path") and out.get("status") in ("ok", "incomplete"):
        for name, val in DERIVED[derived](out["path"]).items():
            out.setdefault("metrics", {})[name] = {"value": val}
    return out


def value(record: dict, name: str) -> float:
    m = record.get("metrics", {}).get(name)
    return float(m["value"]) if isinstance(m, dict) and isinstance(m.get("value"), (int, float)) else math.nan


def rel_change(x: float, ref: float) -> float:
    """|x - ref| / |ref| (inf where ref is 0 and x is not; NaN where either is missing)."""
    if not (math.isfinite(x) and math.isfinite(ref)):
        return math.nan
    if ref == 0.0:
        return 0.0 if x == 0.0 else math.inf
    return abs(x - ref) / abs(ref)


def order(values: dict[str, float], direction: str) -> str:
    """The boundary methods from best to worst by the rating's direction ('zero': by |x|; 'zero+': b > 0 below
    every b <= 0, as the rating's unreasonable scale puts it), neighbours within TIE of each other (relative)
    joined by '=' (the rating cannot tell them apart), e.g. 'pb<pm=mls'."""
    finite = {k: v for k, v in values.items() if math.isfinite(v)}
    if not finite:
        return "-"
    if direction == "max":
        key = {k: (0, -v) for k, v in finite.items()}
    elif direction in ("zero", "zero+"):
        key = {k: (int(direction == "zero+" and v > 0), abs(v)) for k, v in finite.items()}
    else:
        key = {k: (0, v) for k, v in finite.items()}
    names = sorted(key, key=key.get)
    groups = [[names[0]]]
    for prev, name in zip(names, names[1:], strict=False):
        (cp, xp), (cn, xn) = key[prev], key[name]
        if cp == cn and abs(xn - xp) <= TIE * max(abs(xp), abs(xn)):
            groups[-1].append(name)
        else:
            groups.append([name])
    return "<".join("=".join(sorted(g)) for g in groups)


def ok_values(runs: dict[str, dict], metric: str) -> dict[str, float]:
    """method -> the metric's value, of the runs that ended ok (incomplete, capped and error runs are not rated)."""
    return {m: value(rec, metric) for m, rec in runs.items() if rec.get("status") == "ok"}


def unstable(runs: dict[str, dict]) -> set[str]:
    return {m for m, rec in runs.items() if rec.get("status") == "unstable"}


def scores(values: dict[str, float], direction: str, unstable: set[str]) -> dict[str, float]:
    """The shipped rule's scores of one measure (sphbench.results.ratings.score_measure with the rule, tie tolerance and
    rounding of configs/measures.toml); 'zero+' is direction zero with b > 0 unreasonable."""
    from sphbench.results.ratings import load_measures, score_measure

    shipped = load_measures()
    return score_measure(
        {m: (v if math.isfinite(v) else None) for m, v in values.items()},
        "zero" if direction == "zero+" else direction,
        tie_tolerance=shipped.tolerance,
        unreasonable="positive" if direction == "zero+" else "none",
        unstable=unstable,
        unstable_policy=shipped.unstable,
        rule=shipped.rule,
        integer=shipped.integer,
    )


def text(scored: dict[str, float]) -> str:
    """Scores as 'D pm 6 pb 1 mls 6; I ...' (D: dfsph, I: iisph; boundaries in the order run)."""
    by_solver: dict[str, list[str]] = {}
    rank = {"pm": 0, "pb": 1, "mls": 2}
    for m, v in sorted(scored.items(), key=lambda kv: (kv[0].split("+")[0], rank.get(kv[0].split("+")[1], 9), kv[0])):
        solver, boundary = m.split("+", 1)
        by_solver.setdefault(solver, []).append(f"{boundary} {v:g}")
    return "; ".join(f"{solver[0].upper()} {' '.join(parts)}" for solver, parts in by_solver.items()) or "-"


def fmt(x: float) -> str:
    if not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    return f"{x:.4g}"


def collect(
    exps: list[str],
    solvers: list[str],
    boundaries: list[str],
    columns: list[str],
    store: Path,
    redo: bool,
    timeout: float,
    log,
    variants: list[str] | None = None,
    save: Path | None = None,
    extra: tuple[str, ...] = (),
) -> list[dict]:
    """Every run of the checks, in order; with ``save``, the summaries so far are written there after each run
    (a stopped call keeps what it measured)."""
    results = []
    for exp in exps:
        check = CHECKS[exp]
        for variant in (v for v in check.variants if not variants or not v or v in variants):
            for solver in solvers:
                for boundary in boundaries:
                    for column in columns:
                        settings = variant_settings(check, solver, column)
                        if settings is None:
                            continue
                        items = check.base + extra + settings
                        rec = run_one(exp, variant, solver, boundary, items, store, redo, timeout, check.derived)
                        rec.update(
                            exp=exp,
                            variant=variant,
                            column=column,
                            solver_name=solver,
                            boundary_name=boundary,
                            settings=list(items),
                        )
                        iters = rec.get("solver_iterations") or {}
                        log(
                            f"{exp}:{variant or '-'} {solver}+{boundary} {column}: {rec.get('status')} "
                            f"({rec['wall']:.1f} s; iterations {json.dumps(iters)})"
                        )
                        results.append(rec)
                        if save:
                            save.write_text(json.dumps(results, indent=1, default=str))
    return results


def tables(results: list[dict], markdown: bool) -> str:
    """The value table and the order table of the results."""
    lines = []
    sep = " | " if markdown else "  "
    head = ["experiment", "metric", "solver", "boundary", *COLUMNS, "max rel", "runs not ok"]
    lines.append(("| " if markdown else "") + sep.join(head) + (" |" if markdown else ""))
    if markdown:
        lines.append("|" + "---|" * len(head))
    by_key: dict[tuple, dict[str, dict]] = {}
    for r in results:
        by_key.setdefault((r["exp"], r["variant"], r["solver_name"], r["boundary_name"]), {})[r["column"]] = r
    order_rows = []
    for (exp, variant, solver, boundary), cols in by_key.items():
        check = CHECKS[exp]
        for metric in check.metrics:
            vals = {c: value(cols[c], metric) if c in cols else math.nan for c in COLUMNS}
            ref = vals["default"]
            changes = [rel_change(vals[c], ref) for c in COLUMNS[1:] if c in cols]
            finite = [c for c in changes if not math.isnan(c)]
            worst = max(finite) if finite else math.nan
            bad = ",".join(f"{c}:{cols[c].get('status')}" for c in cols if cols[c].get("status") != "ok") or "-"
            name = f"{exp}:{variant}" if variant else exp
            row = [
                name,
                metric,
                solver,
                boundary,
                *(fmt(vals[c]) if c in cols else "" for c in COLUMNS),
                fmt(worst),
                bad,
            ]
            lines.append(("| " if markdown else "") + sep.join(row) + (" |" if markdown else ""))
    lines.append("")
    head = ["experiment", "metric", *COLUMNS]
    lines.append(("| " if markdown else "") + sep.join(head) + (" |" if markdown else ""))
    if markdown:
        lines.append("|" + "---|" * len(head))
    groups: dict[tuple, dict[str, dict[str, dict]]] = {}
    for r in results:
        groups.setdefault((r["exp"], r["variant"]), {}).setdefault(r["column"], {})[
            f"{r['solver_name']}+{r['boundary_name']}"
        ] = r
    for (exp, variant), cols in groups.items():
        for metric, direction in CHECKS[exp].metrics.items():
            cells = []
            for c in COLUMNS:
                if c not in cols:
                    cells.append("")
                    continue
                here = scores(ok_values(cols[c], metric), direction, unstable(cols[c]))
                # starred where the scores of the methods rated in both this column and the default differ when
                # those methods alone are scored (a column run, or rated, for fewer methods is compared with the
                # default column of the same methods)
                default = cols.get("default", {})
                common = (set(ok_values(cols[c], metric)) | unstable(cols[c])) & (
                    set(ok_values(default, metric)) | unstable(default)
                )
                mine = scores(
                    {m: v for m, v in ok_values(cols[c], metric).items() if m in common},
                    direction,
                    unstable(cols[c]) & common,
                )
                base = scores(
                    {m: v for m, v in ok_values(default, metric).items() if m in common},
                    direction,
                    unstable(default) & common,
                )
                cells.append(text(here) + ("" if c == "default" or mine == base else " *"))
            name = f"{exp}:{variant}" if variant else exp
            order_rows.append(
                ("| " if markdown else "") + sep.join([name, metric, *cells]) + (" |" if markdown else "")
            )
    lines.extend(order_rows)
    lines.append("")
    lines.append(
        "max rel: the largest |variant - default| / |default| over the columns run; "
        "second table: the scores the shipped rating rule (configs/measures.toml: linear, 15 % ties, whole "
        "scores) gives each run of a column, over all solvers and boundaries run together; * where they "
        "differ from the default column's"
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--exp",
        nargs="+",
        default=["tangential_single", "corner_single", "no_motion_single", "normal_single", "normal_sheet"],
        choices=sorted(CHECKS),
    )
    ap.add_argument("--solvers", nargs="+", default=["dfsph"], choices=sorted(TIGHT))
    ap.add_argument("--boundaries", nargs="+", default=["pm", "pb", "mls"])
    ap.add_argument(
        "--set",
        dest="extra",
        action="append",
        default=[],
        help="a setting for every run, after the experiment's own (e.g. normal_single.grid=31)",
    )
    ap.add_argument("--variants", nargs="+", help="only these experiment variants (e.g. ring1)")
    ap.add_argument("--columns", nargs="+", default=list(COLUMNS), choices=COLUMNS)
    ap.add_argument("--store", type=Path, default=Path("runs/convergence"), help="run store (reused between calls)")
    ap.add_argument("--json", type=Path, help="write every run's summary here")
    ap.add_argument("--markdown", action="store_true", help="tables as Markdown")
    ap.add_argument("--redo", action="store_true", help="recompute stored runs")
    ap.add_argument("--from-json", type=Path, nargs="+", help="print the tables of earlier --json files (no runs)")
    ap.add_argument("--timeout", type=float, default=1800.0, help="per run [s]")
    args = ap.parse_args(argv)
    if "default" not in args.columns:
        args.columns = ["default", *args.columns]

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    if args.from_json:
        results = [r for p in args.from_json for r in json.loads(p.read_text())]
        for r in results:  # derived metrics added since the file was written, from the stored runs
            derived = CHECKS[r["exp"]].derived
            if derived and r.get("path") and Path(r["path"]).exists() and r.get("status") in ("ok", "incomplete"):
                for name, val in DERIVED[derived](r["path"]).items():
                    r.setdefault("metrics", {}).setdefault(name, {"value": val})
        print(tables(results, args.markdown))
        return 0
    results = collect(
        args.exp,
        args.solvers,
        args.boundaries,
        args.columns,
        args.store,
        args.redo,
        args.timeout,
        log,
        args.variants,
        args.json,
        tuple(args.extra),
    )
    print(tables(results, args.markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
