"""Stress sweeps: where does each method break? One or two stress axes swept for chosen experiments and
combinations, every point a normal run (stored, reused, hashed), classified stable / degraded / unstable
(:mod:`sphbench.run.stability`), with early stop along monotone axes and a bisection for the boundary of
the stable range.

Axes: :mod:`sphbench.sweeps.axes` (``dt``, ``jitter``, ``radius``, ``tolerance``, ``max_iterations`` or
any numeric config path such as ``normal_bulk.speed``). Results: :mod:`sphbench.sweeps.stress_map`.

"Harder" is the direction in which a method is expected to break sooner; it makes an axis monotone. With
early stop (default on), a point that is harder than or as hard as a failed point on every monotone
axis (and equal on the others) is not run and is recorded as ``skipped`` (beyond a failure); "failed" is
``unstable`` (or, with ``stop_on = "degraded"``, degraded or unstable). Points therefore run in order
of difficulty along monotone axes (the sweep's parallelism is across combinations and lines); without
early stop every point runs at once.

Bisection (``bisect = AXIS``, a monotone swept axis): per combination (and value of the other axis), the
last stable grid point and the first one after it that is not stable bracket the boundary, which is
then halved (geometric midpoints for positive values, integers for integer fields) until the bracket is
within ``bisect_rtol`` or ``bisect_steps`` probes were run. Each probe is a normal run too.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from sphbench.defaults import SWEEP_CONFIRM_LIMIT as DEFAULT_LIMIT
from sphbench.errors import ConfigError, RegistryError, SphbenchError
from sphbench.run.stability import Bounds, Classification, classify, solver_limits
from sphbench.store import open_run
from sphbench.sweeps.axes import Axis, Combination, apply_axis, parse_axes, plan_combinations


# -- combinations and points -------------------------------------------------------------------------------
@dataclass
class Point:
    """A point of the sweep: a grid point (``index``: the position on each axis) or a bisection probe
    (``line``: the bisection it belongs to)."""

    id: int
    combo: int
    values: tuple[float, ...]
    index: tuple[int, ...] | None = None
    line: tuple | None = None
    run: Any = None
    result: str = "pending"  # pending | running | stable | degraded | unstable | skipped | error | claimed
    classification: Classification | None = None
    outcome: Any = None
    message: str = ""
    beyond: Point | None = None  # for a skipped point: the failed point it is beyond


@dataclass
class BisectLine:
    """The bisection of one combination along the bisect axis at fixed values of the other axis."""

    combo: int
    other: tuple[int, ...]  # indices of the other axes (empty for a one-axis sweep)
    status: str = "waiting"  # waiting | running | bracketed | all_stable | none_stable | error | not_run
    easy: float = math.nan  # the stable end of the bracket (largest stable for an "up" axis)
    hard: float = math.nan  # the failing end
    probes: list[tuple[float, str, str]] = field(default_factory=list)  # value, result, run file
    note: str = ""


class Bisection:
    """Halve a bracket [easy (stable), hard (not stable)] of a monotone axis. Geometric midpoints for
    positive ends (time steps span octaves), integer midpoints for integer fields; done when the bracket
    is within ``rtol`` of the stable end (integers: adjacent) or after ``max_steps`` probes."""

    def __init__(
        self, easy: float, hard: float, rtol: float, max_steps: int, integer: bool = False, geometric: bool = True
    ) -> None:
        self.easy, self.hard = float(easy), float(hard)
        self.rtol, self.max_steps, self.integer = rtol, max_steps, integer
        self.geometric = geometric and easy > 0 and hard > 0
        self.steps = 0

    def converged(self) -> bool:
        if self.integer:
            return abs(self.hard - self.easy) <= 1
        scale = abs(self.easy) if self.easy != 0 else abs(self.hard)
        return abs(self.hard - self.easy) <= self.rtol * scale

    def next_value(self) -> float | None:
        """The next value to probe, or None when done."""
        if self.steps >= self.max_steps or self.converged():
            return None
        mid = math.sqrt(self.easy * self.hard) if self.geometric else 0.5 * (self.easy + self.hard)
        if self.integer:
            mid = float(round(mid))
            if mid in (self.easy, self.hard):
                return None
        return mid

    def record(self, value: float, stable: bool) -> None:
        self.steps += 1
        if stable:
            self.easy = value
        else:
            self.hard = value


def bisect(
    easy: float,
    hard: float,
    is_stable: Callable[[float], bool],
    rtol: float = 0.05,
    max_steps: int = 8,
    integer: bool = False,
) -> tuple[float, float, int]:
    """Run a bisection to the end with a stability function: (stable end, failing end, probes)."""
    b = Bisection(easy, hard, rtol, max_steps, integer)
    while (v := b.next_value()) is not None:
        b.record(v, is_stable(v))
    return b.easy, b.hard, b.steps


# -- the sweep -------------------------------------------------------------------------------------------
@dataclass
class StressSpec:
    """What to sweep. ``axes`` are ``NAME=VALUES`` strings; ``harder`` overrides an axis's direction
    (``up``, ``down`` or ``none``); ``base`` is the shared raw config (``--config``/``--set``)."""

    experiments: list[str]
    axes: list[str]
    solvers: list[str] | None = None
    boundaries: list[str] | None = None
    variants: list[str] | None = None
    base: dict[str, Any] = field(default_factory=dict)
    bounds: Bounds = field(default_factory=Bounds)
    harder: dict[str, str] = field(default_factory=dict)
    early_stop: bool = True
    stop_on: Literal["unstable", "degraded"] = "unstable"
    bisect: str | None = None
    bisect_rtol: float = 0.05
    bisect_steps: int = 8


class StressSweep:
    """A planned and validated stress sweep (see :func:`plan`); :meth:`run` runs it."""

    def __init__(self, spec: StressSpec, axes: list[Axis], combos: list[Combination], registry, out_dir: Path) -> None:
        self.spec, self.axes, self.combos, self.registry, self.out_dir = spec, axes, combos, registry, Path(out_dir)
        self.points: list[Point] = []
        self.lines: dict[tuple, BisectLine] = {}
        self._bisections: dict[tuple, Bisection] = {}
        self._limits: dict[int, dict] = {}
        self.executor_description = ""

    # -- planning
    def grid_points(self) -> list[Point]:
        return [p for p in self.points if p.index is not None]

    def point_raw(self, combo: Combination, values: tuple[float, ...]) -> dict[str, Any]:
        raw = copy.deepcopy(combo.raw)
        for axis, value in zip(self.axes, values, strict=True):
            apply_axis(raw, axis, value, combo)
        return raw

    def bisect_axis(self) -> int | None:
        names = [a.name for a in self.axes]
        return names.index(self.spec.bisect) if self.spec.bisect else None

    def to_compute(self) -> tuple[int, int]:
        """(grid points without an up-to-date run file, the most bisection probes that may follow)."""
        from sphbench.store import is_up_to_date

        todo = sum(
            1
            for p in self.grid_points()
            if p.run is not None and not is_up_to_date(p.run.path, p.run.config_hash, p.run.versions)
        )
        lines = len([c for c in self.combos if not c.error])
        k = self.bisect_axis()
        if k is None:
            return todo, 0
        for j, axis in enumerate(self.axes):
            if j != k:
                lines *= len(axis.values)
        return todo, lines * self.spec.bisect_steps

    # -- running
    def run(
        self,
        redo: bool = False,
        executor: dict[str, Any] | None = None,
        on_start: Callable[[Point, str], None] | None = None,
        on_progress: Callable[[Point, Any], None] | None = None,
        on_done: Callable[[Point], None] | None = None,
        on_plan: Callable[[int], None] | None = None,
    ) -> None:
        """Run every point that is not skipped; ``on_plan(n)`` is told when n more points are planned
        (bisection probes)."""
        from sphbench.sweeps.executor import Executor

        self._on_done, self._on_plan = on_done, on_plan
        by_id: dict[Hashable, Point] = {p.id: p for p in self.points}  # keyed as the executor hands keys back
        options = dict(executor or {})
        with Executor(
            redo=redo,
            on_start=(lambda k, w: on_start(by_id[k], w)) if on_start else None,
            on_progress=(lambda k, pr: on_progress(by_id[k], pr)) if on_progress else None,
            **options,
        ) as ex:
            for p in self.points:
                if p.result == "pending" and p.run is None:
                    self._finish(p, "error", p.message or "could not be prepared")
            self._advance(ex)
            for outcome in ex.as_completed():
                point = by_id[outcome.key]
                self._record(point, outcome)
                for q in self._advance(ex):
                    by_id[q.id] = q
            self.executor_description = ex.description
        for line in self.lines.values():
            if line.status in ("waiting", "running"):
                line.status = "not_run"

    def _record(self, point: Point, outcome) -> None:
        point.outcome = outcome
        if outcome.status in ("error", "claimed"):
            self._finish(point, outcome.status, outcome.message)
            return
        try:
            cls = self.classify_run(point, outcome.path)
        except (OSError, KeyError, ValueError, SphbenchError) as exc:
            self._finish(point, "error", f"cannot classify {outcome.path}: {exc}")
            return
        point.classification = cls
        self._finish(point, cls.state, cls.reason)

    def classify_run(self, point: Point, path: Path) -> Classification:
        """The class of a point's run file (the solver's limits are looked up once per combination)."""
        if point.combo not in self._limits:
            with open_run(path) as ds:
                self._limits[point.combo] = solver_limits(ds, self.registry)
        return classify(path, self.spec.bounds, self._limits[point.combo])

    def _finish(self, point: Point, result: str, message: str = "") -> None:
        point.result, point.message = result, message
        if point.line is not None:
            self._feed_probe(point)
        if self._on_done:
            self._on_done(point)

    def _feed_probe(self, point: Point) -> None:
        """A finished bisection probe narrows its bracket (or ends the bisection if it could not run)."""
        if point.line not in self._bisections:
            return
        line = self.lines[point.line]
        k = self.bisect_axis()
        assert k is not None  # bisections exist only along a bisection axis
        value = point.values[k]
        line.probes.append((value, point.result, str(point.outcome.path) if point.outcome is not None else ""))
        b = self._bisections[point.line]
        if point.result in ("error", "claimed", "skipped"):
            line.status, line.easy, line.hard = "error", b.easy, b.hard
            line.note = f"probe {self.axes[k].name} = {self.axes[k].fmt(value)}: {point.result} ({point.message})"
            return
        b.record(value, point.result == "stable")
        line.easy, line.hard = b.easy, b.hard

    def _failed(self, point: Point) -> bool:
        fail = {"unstable"} if self.spec.stop_on == "unstable" else {"unstable", "degraded"}
        return point.result in fail or point.result == "skipped"

    def _predecessors(self, point: Point, grid: dict) -> list[Point]:
        """The next easier grid point along each monotone axis."""
        assert point.index is not None  # a grid point
        out = []
        for k, axis in enumerate(self.axes):
            if not axis.monotone:
                continue
            order = axis.order()
            pos = order.index(point.index[k])
            if pos > 0:
                idx = list(point.index)
                idx[k] = order[pos - 1]
                out.append(grid[(point.combo, tuple(idx))])
        return out

    def _advance(self, ex) -> list[Point]:
        """Submit the grid points whose easier neighbours are answered (skipping those beyond a failure),
        and the next bisection probes. Returns new points."""
        grid = {(p.combo, p.index): p for p in self.grid_points()}
        changed = True
        while changed:
            changed = False
            for p in self.grid_points():
                if p.result != "pending":
                    continue
                preds = self._predecessors(p, grid) if self.spec.early_stop else []
                if any(q.result in ("pending", "running") for q in preds):
                    continue
                beyond = [q for q in preds if self._failed(q)]
                if beyond:
                    root = beyond[0].beyond or beyond[0]  # the failed point itself, not a skipped one after it
                    p.beyond = root
                    self._finish(p, "skipped", f"beyond a failure: {self._values_text(root)} was {root.result}")
                    changed = True
                    continue
                p.result = "running"
                ex.submit(p.id, p.run)
        return self._advance_bisections(ex, grid)

    def _values_text(self, point: Point) -> str:
        return ", ".join(f"{a.name} = {a.fmt(v)}" for a, v in zip(self.axes, point.values, strict=True))

    def _advance_bisections(self, ex, grid) -> list[Point]:
        k = self.bisect_axis()
        if k is None:
            return []
        new = []
        axis = self.axes[k]
        for (combo, other), line in self.lines.items():
            if line.status == "waiting":
                members = [grid[(combo, _with(other, k, i))] for i in axis.order()]
                if any(m.result in ("pending", "running") for m in members):
                    continue
                self._start_line(line, members, axis)
            if line.status != "running":
                continue
            running = [p for p in self.points if p.line == (combo, other) and p.result in ("pending", "running")]
            if running:
                continue
            b = self._bisections[(combo, other)]
            value = b.next_value()
            if value is None:
                line.status, line.easy, line.hard = "bracketed", b.easy, b.hard
                continue
            template = next(m for m in grid.values() if m.combo == combo and _other(m.index, k) == other)
            values = tuple(value if j == k else v for j, v in enumerate(template.values))
            point = Point(len(self.points), combo, values, line=(combo, other))
            self.points.append(point)
            new.append(point)
            if self._on_plan:
                self._on_plan(1)
            try:
                from sphbench.run.resolve import resolve

                point.run = resolve(self.point_raw(self.combos[combo], values), self.registry, self.out_dir)
            except SphbenchError as exc:
                self._finish(point, "error", str(exc))
                line.status, line.note = "error", f"probe {axis.name} = {axis.fmt(value)} could not run: {exc}"
                line.easy, line.hard = b.easy, b.hard
                continue
            point.result = "running"
            ex.submit(point.id, point.run)
        return new

    def _start_line(self, line: BisectLine, members: list[Point], axis: Axis) -> None:
        """Bracket from the grid (``members`` from the easiest to the hardest): the hardest stable point and
        the next point after it that is not stable (or was skipped beyond a failure). Errors are left out.
        A point below the stable end that is not stable is named in the note (the axis is not monotone
        there)."""
        k = axis_index(self, axis)
        known = [m for m in members if m.result in ("stable", "degraded", "unstable", "skipped")]
        stable = [i for i, m in enumerate(known) if m.result == "stable"]
        if not known:
            line.status, line.note = "error", "no grid point of this line could be classified"
            return
        if not stable:
            line.status, line.hard = "none_stable", known[0].values[k]
            line.note = f"not stable at the easiest value run ({axis.fmt(line.hard)}: {known[0].result})"
            return
        top = stable[-1]
        below = [m for m in known[:top] if m.result != "stable"]
        if below:
            line.note = (
                f"not monotone: {axis.name} = {axis.fmt(below[0].values[k])} was {below[0].result}, below "
                f"the stable {axis.fmt(known[top].values[k])}"
            )
        if top == len(known) - 1:
            line.status, line.easy = "all_stable", known[top].values[k]
            line.note = "; ".join(
                filter(
                    None,
                    [f"stable up to the hardest value run ({axis.fmt(line.easy)}); no failure bracketed", line.note],
                )
            )
            return
        easy, hard = known[top].values[k], known[top + 1].values[k]
        self._bisections[(line.combo, line.other)] = Bisection(
            easy, hard, self.spec.bisect_rtol, self.spec.bisect_steps, axis.integer
        )
        line.status, line.easy, line.hard = "running", easy, hard


def _with(other: tuple[int, ...], k: int, i: int) -> tuple[int, ...]:
    idx = list(other)
    idx.insert(k, i)
    return tuple(idx)


def _other(index: tuple[int, ...], k: int) -> tuple[int, ...]:
    return tuple(v for j, v in enumerate(index) if j != k)


def axis_index(sweep: StressSweep, axis: Axis) -> int:
    return [a.name for a in sweep.axes].index(axis.name)


def plan(spec: StressSpec, registry, out_dir: Path) -> StressSweep:
    """Validate everything and resolve every grid point before any run: a bad axis, value or config is a
    ConfigError naming the points it affects; a plugin that cannot be loaded marks its combinations."""
    from sphbench.run.resolve import resolve

    if not spec.experiments:
        raise ConfigError("no experiment given: --exp names the experiments to stress, e.g. --exp no_motion_sheet")
    if spec.stop_on not in ("unstable", "degraded"):
        raise ConfigError(f"--stop-on {spec.stop_on!r}: allowed: unstable, degraded")
    if not spec.bisect_rtol > 0 or not math.isfinite(spec.bisect_rtol):
        raise ConfigError(f"--bisect-rtol {spec.bisect_rtol!r}: must be > 0")
    if spec.bisect_steps < 1:
        raise ConfigError(f"--bisect-steps {spec.bisect_steps!r}: must be >= 1")
    combos = plan_combinations(registry, spec.base, spec.experiments, spec.solvers, spec.boundaries, spec.variants)
    axes = parse_axes(spec.axes, spec.harder, combos, registry)
    if spec.bisect is not None:
        names = [a.name for a in axes]
        if spec.bisect not in names:
            raise ConfigError(
                f"--bisect {spec.bisect}: not a swept axis ({', '.join(names)}); sweep it with "
                f"--axis {spec.bisect}=... to bracket its boundary"
            )
        if not axes[names.index(spec.bisect)].monotone:
            raise ConfigError(
                f"--bisect {spec.bisect}: the axis is not monotone; say in which direction runs get "
                f"harder with --harder {spec.bisect}=up (or down)"
            )
    sweep = StressSweep(spec, axes, combos, registry, out_dir)
    problems: dict[str, list[str]] = {}
    for ci, combo in enumerate(combos):
        for index in np.ndindex(*[len(a.values) for a in axes]):
            values = tuple(a.values[i] for a, i in zip(axes, index, strict=True))
            point = Point(len(sweep.points), ci, values, index=tuple(int(i) for i in index))
            sweep.points.append(point)
            if combo.error:
                point.message = combo.error
                continue
            try:
                point.run = resolve(sweep.point_raw(combo, values), registry, out_dir)
            except RegistryError as exc:
                point.message = str(exc)
            except ConfigError as exc:
                label = f"{combo.label} at {sweep._values_text(point)}"
                problems.setdefault(str(exc), []).append(label)
    if problems:
        n = len(sweep.points)
        lines = [
            f"{msg} [at {len(labels)} of {n} points: {'; '.join(labels[:3])}{'; ...' if len(labels) > 3 else ''}]"
            for msg, labels in problems.items()
        ]
        raise ConfigError("the stress sweep was not started: " + " | ".join(lines))
    k = sweep.bisect_axis()
    if k is not None:
        for ci, combo in enumerate(combos):
            if combo.error:
                continue
            for other in np.ndindex(*[len(a.values) for j, a in enumerate(axes) if j != k]):
                key = (ci, tuple(int(i) for i in other))
                sweep.lines[key] = BisectLine(ci, key[1])
    return sweep


__all__ = ["DEFAULT_LIMIT", "BisectLine", "Bisection", "Point", "StressSpec", "StressSweep", "bisect", "plan"]
