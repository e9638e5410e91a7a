"""``sphbench bench``: run time against error.

For chosen experiments and combinations, sweep accuracy axes (solver tolerance, time step, resolution,
or any numeric config field, with the grammar of :mod:`sphbench.sweeps.axes`) and measure for every
point what it cost and how far its results are from a tight reference:

- cost: wall time of the simulation [s], steps/s, mean pressure-solver iterations per step;
- error: the measured density error (time mean of the per-step mean compression by summation, [-]) and
  each scalar metric's relative deviation from the *reference run* of the same scene.

The reference of a point is the same run (same experiment, variant, combination and every axis value
that is not a solver setting, hence the same scene) with the solver's settings at their defaults except
the tolerance, set to ``reference_tolerance`` (for DFSPH the divergence tolerance 10x it, the ratio of
the defaults), and an iteration cap of ``reference_max_iterations``, and, where ``dt`` is swept, at the
smallest swept time step. Every point and
every reference is a normal stored run: a sweep started again computes only what is missing.

The result is a NetCDF file under ``<store>/_bench/`` (attribute ``sphbench_kind = "bench"``), a table,
and a PNG of wall time against error with each experiment's Pareto front (the points that no other point
beats in both).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import xarray as xr

from sphbench.errors import ConfigError, RegistryError
from sphbench.sweeps.axes import (
    Axis,
    Combination,
    apply_axis,
    parse_axes,
    plan_combinations,
    result_stem,
    solver_class,
)

ERROR_MEASURES = ("metrics", "density")


@dataclass
class BenchSpec:
    """What to sweep: ``axes`` are ``NAME=VALUES`` strings (default: the solver tolerance)."""

    experiments: list[str]
    axes: list[str] = field(default_factory=lambda: ["tolerance=0.001,0.0003,0.0001"])
    solvers: list[str] | None = None
    boundaries: list[str] | None = None
    variants: list[str] | None = None
    base: dict[str, Any] = field(default_factory=dict)
    reference_tolerance: float = 1e-6
    reference_max_iterations: int = 1000
    error: Literal["metrics", "density"] = "metrics"


@dataclass
class BenchPoint:
    id: int
    combo: int
    values: tuple[float, ...]
    run: Any = None  # ResolvedRun
    reference: int | None = None  # index into BenchSweep.references
    status: str = "pending"
    message: str = ""
    summary: dict[str, Any] = field(default_factory=dict)
    reused: bool = False
    density_error: float = float("nan")


@dataclass
class Reference:
    combo: int
    values: tuple[float, ...]
    run: Any = None
    status: str = "pending"
    message: str = ""
    metrics: dict[str, float] = field(default_factory=dict)
    reused: bool = False


class BenchSweep:
    """A planned and validated time-against-error sweep (see :func:`plan`)."""

    def __init__(self, spec: BenchSpec, axes: list[Axis], combos: list[Combination], out_dir: Path) -> None:
        self.spec, self.axes, self.combos, self.out_dir = spec, axes, combos, Path(out_dir)
        self.points: list[BenchPoint] = []
        self.references: list[Reference] = []
        self.executor_description = ""

    def values_text(self, values: tuple[float, ...]) -> str:
        return ", ".join(f"{a.name} = {a.fmt(v)}" for a, v in zip(self.axes, values, strict=True))

    def label(self, point: BenchPoint | Reference) -> str:
        what = "reference" if isinstance(point, Reference) else self.values_text(point.values)
        return f"{self.combos[point.combo].label} {what}"

    def to_compute(self) -> int:
        from sphbench.store import is_up_to_date

        runs = [p.run for p in self.points] + [r.run for r in self.references]
        return sum(1 for r in runs if r is not None and not is_up_to_date(r.path, r.config_hash, r.versions))

    def run(
        self,
        redo: bool = False,
        executor: dict[str, Any] | None = None,
        on_start: Callable[[str, str], None] | None = None,
        on_progress: Callable[[str, Any], None] | None = None,
        on_done: Callable[[str, str], None] | None = None,
    ) -> None:
        """Run every point and reference (the executor reuses up-to-date files and shares identical runs)."""
        from sphbench.sweeps.executor import Executor

        items: dict[Hashable, BenchPoint | Reference] = {}  # keyed as the executor hands keys back
        for p in self.points:
            items[f"p{p.id}"] = p
        for k, r in enumerate(self.references):
            items[f"r{k}"] = r
        labels: dict[Hashable, str] = {key: self.label(item) for key, item in items.items()}
        with Executor(
            redo=redo,
            on_start=(lambda k, w: on_start(labels[k], w)) if on_start else None,
            on_progress=(lambda k, pr: on_progress(labels[k], pr)) if on_progress else None,
            **dict(executor or {}),
        ) as ex:
            for key, item in items.items():
                if item.run is not None:
                    ex.submit(key, item.run)
                else:
                    item.status = "error"
            for outcome in ex.as_completed():
                item = items[outcome.key]
                self._record(item, outcome)
                if on_done:
                    on_done(labels[outcome.key], item.status)
            self.executor_description = ex.description

    def _record(self, item: BenchPoint | Reference, outcome) -> None:
        item.status, item.message, item.reused = outcome.status, outcome.message, outcome.reused
        if outcome.status in ("error", "claimed") or not Path(outcome.path).is_file():
            return
        if isinstance(item, Reference):
            item.metrics = scalar_values(outcome.summary)
            return
        item.summary = outcome.summary
        item.density_error = measured_density_error(Path(outcome.path))


def scalar_values(summary: dict[str, Any]) -> dict[str, float]:
    """The finite scalar metrics of a run summary, name -> value."""
    out = {}
    for name, m in (summary.get("metrics") or {}).items():
        v = m.get("value") if isinstance(m, dict) else None
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
            out[name] = float(v)
    return out


def measured_density_error(path: Path) -> float:
    """Time mean over the steps (and worlds) of the per-step mean density error of a run file [-]."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        if "density_error_mean" not in ds:
            return float("nan")
        v = ds["density_error_mean"].values.astype(np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def relative_deviation(value: float, reference: float) -> float:
    """|value - reference| / |reference| (the absolute difference where the reference is 0)."""
    if not (math.isfinite(value) and math.isfinite(reference)):
        return float("nan")
    d = abs(value - reference)
    return d / abs(reference) if reference != 0 else d


def pareto_front(cost: np.ndarray, error: np.ndarray) -> np.ndarray:
    """Mask of the points no other point beats in both cost and error (lower is better in both; a point
    with equal cost and error to another is on the front with it; NaN points are never on it)."""
    cost, error = np.asarray(cost, dtype=float), np.asarray(error, dtype=float)
    ok = np.isfinite(cost) & np.isfinite(error)
    front = np.zeros(cost.shape, dtype=bool)
    for i in np.flatnonzero(ok):
        dominated = ok & (cost <= cost[i]) & (error <= error[i]) & ((cost < cost[i]) | (error < error[i]))
        front[i] = not dominated.any()
    return front


def sweep_id(sweep: BenchSweep) -> str:
    spec = sweep.spec
    ident = {
        "combinations": [c.label for c in sweep.combos],
        "axes": [[a.name, list(a.values)] for a in sweep.axes],
        "reference": [spec.reference_tolerance, spec.reference_max_iterations],
        "error": spec.error,
        "base": spec.base,
    }
    return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()


def result_name(sweep: BenchSweep) -> str:
    return result_stem(sweep.axes, sweep.combos, sweep_id(sweep))


def solver_axis(axis: Axis, combo: Combination) -> bool:
    """Whether the axis sets a parameter of the pressure solve (tolerance, cap or a field of the solver's
    table): the reference replaces such settings by its own, and they do not change the scene."""
    return axis.name in ("tolerance", "max_iterations") or axis.name.split(".")[0] == combo.solver


def _reference_raw(sweep: BenchSweep, combo: Combination, values: tuple[float, ...], tol_axis: Axis) -> dict[str, Any]:
    """The raw config of a point's reference: tight tolerance, raised caps, the solver's other settings
    at their defaults, the smallest swept dt, every other axis at the point's value."""
    spec = sweep.spec
    raw = copy.deepcopy(combo.raw)
    for axis, value in zip(sweep.axes, values, strict=True):
        if solver_axis(axis, combo):
            continue
        apply_axis(raw, axis, min(axis.values) if axis.name == "dt" else value, combo)
    apply_axis(raw, tol_axis, spec.reference_tolerance, combo)
    table = raw.setdefault(combo.solver, {})
    solver_cls = solver_class(combo)  # what a reference run tightens, as the solver declares it
    for name, factor in solver_cls.reference_tolerances.items():
        table[name] = spec.reference_tolerance * factor
    for name in solver_cls.reference_caps:
        table[name] = spec.reference_max_iterations
    return raw


def plan(spec: BenchSpec, registry, out_dir: Path) -> BenchSweep:
    """Validate everything and resolve every point and reference before any run (a bad axis, value or
    config is a ConfigError naming the points it affects)."""
    from sphbench.run.resolve import resolve

    if not spec.experiments:
        raise ConfigError("no experiment given: --exp names the experiments to benchmark, e.g. --exp no_motion_bulk")
    if not (spec.reference_tolerance > 0 and math.isfinite(spec.reference_tolerance)):
        raise ConfigError(f"--reference-tolerance {spec.reference_tolerance!r}: must be a number > 0")
    if spec.reference_max_iterations < 1:
        raise ConfigError(f"--reference-max-iterations {spec.reference_max_iterations!r}: must be >= 1")
    if spec.error not in ERROR_MEASURES:
        raise ConfigError(f"--error {spec.error!r}: allowed: {', '.join(ERROR_MEASURES)}")
    if not spec.axes:
        raise ConfigError("no --axis given: e.g. --axis tolerance=0.001,0.0001 or --axis dt=0.0005,0.001,0.002")
    combos = plan_combinations(registry, spec.base, spec.experiments, spec.solvers, spec.boundaries, spec.variants)
    axes = parse_axes(spec.axes, {}, combos, registry)
    tolerances = [a for a in axes if a.name == "tolerance"]
    if tolerances and min(tolerances[0].values) <= spec.reference_tolerance:
        raise ConfigError(
            f"--reference-tolerance {spec.reference_tolerance:g} is not tighter than the swept "
            f"tolerance {min(tolerances[0].values):g}; the reference must be the most accurate run"
        )
    (tol_axis,) = tolerances or parse_axes([f"tolerance={spec.reference_tolerance}"], {}, combos, registry)
    sweep = BenchSweep(spec, axes, combos, out_dir)
    problems: dict[str, list[str]] = {}
    references: dict[tuple, int] = {}

    def resolved(raw: dict[str, Any], label: str):
        try:
            return resolve(raw, registry, out_dir), ""
        except RegistryError as exc:
            return None, str(exc)
        except ConfigError as exc:
            problems.setdefault(str(exc), []).append(label)
            return None, str(exc)

    for ci, combo in enumerate(combos):
        for index in np.ndindex(*[len(a.values) for a in axes]):
            values = tuple(float(a.values[i]) for a, i in zip(axes, index, strict=True))
            point = BenchPoint(len(sweep.points), ci, values)
            sweep.points.append(point)
            if combo.error:
                point.message = combo.error
                continue
            raw = copy.deepcopy(combo.raw)
            for axis, value in zip(axes, values, strict=True):
                apply_axis(raw, axis, value, combo)
            point.run, point.message = resolved(raw, f"{combo.label} at {sweep.values_text(values)}")
            ref_key = (
                ci,
                tuple(v for a, v in zip(axes, values, strict=True) if a.name != "dt" and not solver_axis(a, combo)),
            )
            if ref_key not in references:
                ref = Reference(ci, values)
                ref.run, ref.message = resolved(
                    _reference_raw(sweep, combo, values, tol_axis), f"{combo.label} reference"
                )
                references[ref_key] = len(sweep.references)
                sweep.references.append(ref)
            point.reference = references[ref_key]
    if problems:
        n = len(sweep.points) + len(sweep.references)
        lines = [
            f"{msg} [at {len(labels)} of {n} runs: {'; '.join(labels[:3])}{'; ...' if len(labels) > 3 else ''}]"
            for msg, labels in problems.items()
        ]
        raise ConfigError("the bench sweep was not started: " + " | ".join(lines))
    return sweep


__all__ = [
    "BenchPoint",
    "BenchSpec",
    "BenchSweep",
    "Reference",
    "measured_density_error",
    "pareto_front",
    "plan",
    "relative_deviation",
    "result_name",
    "scalar_values",
    "solver_axis",
]
