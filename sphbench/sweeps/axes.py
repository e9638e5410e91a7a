"""Stress axes: what each axis sets in a run config, and the checks of an axis before any run.

| axis | sets | harder |
|---|---|---|
| ``dt`` | ``physics.time_step`` [s] | up |
| ``jitter`` | ``<experiment>.jitter``: the experiment's own parameter (one without it is an error) | up |
| ``radius`` | ``physics.particle_radius`` [m]; ``support_radius`` and ``boundary_spacing`` scaled with it | down |
| ``tolerance`` | the solver's density tolerance (dfsph ``density_tolerance``, iisph ``tolerance``) | up |
| ``max_iterations`` | the solver's cap (dfsph ``density_max_iterations``, iisph ``max_iterations``) | down |
| ``table.field`` | any numeric config field, e.g. ``physics.viscosity``, ``normal_bulk.speed`` | none |

"Harder" is the direction in which a method is expected to break sooner; an axis with a direction is
monotone (early stop and bisection use it); ``--harder AXIS=up|down|none`` overrides it. Values are
``v1,v2,...``, ``start:stop:count`` or ``start:stop:count:log``. Another solver's tolerance fields
(dfsph's ``divergence_tolerance``) are swept by path. A solver the table does not know is swept by its
fields named ``tolerance`` / ``max_iterations`` if it has them.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from sphbench.api import Solver
from sphbench.errors import ConfigError, RegistryError

if TYPE_CHECKING:
    from pydantic import BaseModel

    from sphbench.api import Plugin

#: named axes: the path they set (templated), units, long name, default harder direction
NAMED_AXES: dict[str, tuple[str, str, str, str]] = {
    "dt": ("physics.time_step", "s", "time step", "up"),
    "jitter": ("<experiment>.jitter", "", "initial position jitter (as the experiment defines it)", "up"),
    "radius": (
        "physics.particle_radius",
        "m",
        "particle radius (support radius and boundary spacing scaled with it)",
        "down",
    ),
    "tolerance": ("<solver>.<tolerance>", "1", "pressure solver tolerance", "up"),
    "max_iterations": ("<solver>.<iteration cap>", "1", "pressure solver iteration cap", "down"),
}
CORE_TABLES = ("physics", "relaxation", "recording", "numerics")


@dataclass
class Combination:
    experiment: str
    variant: str
    solver: str
    boundary: str
    raw: dict[str, Any]
    error: str = ""
    classes: dict[str, type[Plugin]] = field(default_factory=dict)  # group -> plugin class

    @property
    def method(self) -> str:
        return f"{self.boundary.upper()}+{self.solver.upper()}"

    @property
    def label(self) -> str:
        exp = f"{self.experiment}/{self.variant}" if self.variant else self.experiment
        return f"{exp} {self.method}"


# -- axes --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Axis:
    """One stress axis: its values (ascending), the direction in which runs get harder (None: not monotone),
    whether its field takes integers, units and a long name."""

    name: str
    values: tuple[float, ...]
    harder: Literal["up", "down"] | None
    integer: bool = False
    units: str = ""
    long_name: str = ""
    log: bool = False

    @property
    def monotone(self) -> bool:
        return self.harder is not None

    def order(self) -> list[int]:
        """Indices of the values from the easiest to the hardest (ascending if not monotone)."""
        idx = list(range(len(self.values)))
        return idx[::-1] if self.harder == "down" else idx

    def fmt(self, v: float) -> str:
        return str(int(v)) if self.integer else f"{v:g}"


#: the most values one axis may have, and the most points of a grid: checked before any value is made, so
#: that a typo (a count of 10^9) is an error, not gigabytes allocated or thousands of configs resolved first
MAX_AXIS_VALUES = 1000
MAX_GRID_POINTS = 10000


def parse_values(spec: str, option: str) -> tuple[tuple[float, ...], bool]:
    """``v1,v2,...`` or ``start:stop:count[:log]`` -> ascending values, and whether they were spaced
    geometrically. Non-numbers, non-finite values, repeats and bad ranges are ConfigErrors."""
    text = spec.strip()
    if not text:
        raise ConfigError(f"{option}: no values; give v1,v2,... or start:stop:count[:log]")
    log = False
    if ":" in text:
        parts = [p.strip() for p in text.split(":")]
        if len(parts) == 4 and parts[3] in ("log", "lin"):
            log = parts[3] == "log"
            parts = parts[:3]
        if len(parts) != 3:
            raise ConfigError(f"{option}: range {text!r} must be start:stop:count or start:stop:count:log")
        start, stop = (_number(p, option) for p in parts[:2])
        try:
            count = int(parts[2])
        except ValueError:
            raise ConfigError(f"{option}: the count {parts[2]!r} of range {text!r} must be a whole number") from None
        if count < 1:
            raise ConfigError(f"{option}: range {text!r} needs a count >= 1")
        if count > MAX_AXIS_VALUES:
            raise ConfigError(
                f"{option}: range {text!r} asks for {count} values; an axis has at most {MAX_AXIS_VALUES}"
            )
        if log and not (start > 0 and stop > 0):
            raise ConfigError(f"{option}: a log range needs positive ends (got {start:g} and {stop:g})")
        values = np.geomspace(start, stop, count) if log else np.linspace(start, stop, count)
        out = [float(v) for v in values]
    else:
        items = [p for p in text.split(",") if p.strip()]
        if len(items) > MAX_AXIS_VALUES:
            raise ConfigError(f"{option}: {len(items)} values given; an axis has at most {MAX_AXIS_VALUES}")
        out = [_number(p, option) for p in items]
        if not out:
            raise ConfigError(f"{option}: no values in {text!r}")
        log = len(out) > 2 and all(v > 0 for v in out) and max(out) / min(out) >= 10.0
    seen = set()
    for v in out:
        key = float(f"{v:.12g}")
        if key in seen:
            raise ConfigError(f"{option}: value {v:g} is given twice")
        seen.add(key)
    return tuple(sorted(out)), log


def _number(text: str, option: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(f"{option}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ConfigError(f"{option}: {text!r} is not a finite number")
    return v


def split_axis(spec: str) -> tuple[str, str]:
    if "=" not in spec:
        raise ConfigError(
            f"--axis {spec!r} must look like NAME=VALUES, e.g. dt=0.0005,0.001,0.002 or "
            f"physics.viscosity=0:0.2:5; named axes: {', '.join(NAMED_AXES)}"
        )
    name, values = spec.split("=", 1)
    name = name.strip()
    if not name:
        raise ConfigError(f"--axis {spec!r} has no axis name")
    return name, values


def _numeric(annotation) -> tuple[bool, bool]:
    """(accepts numbers, integers only) of a pydantic field annotation."""
    args = typing.get_args(annotation)
    kinds = set()
    for a in args if args else (annotation,):
        if a is bool:
            continue
        if a in (int, float):
            kinds.add(a)
        elif typing.get_args(a) and typing.get_origin(a) is not typing.Literal:
            ok, only_int = _numeric(a)
            if ok:
                kinds.add(int if only_int else float)
    return bool(kinds), kinds == {int}


# -- applying an axis to a config -------------------------------------------------------------------------
def apply_axis(raw: dict[str, Any], axis: Axis, value: float, combo: Combination) -> None:
    """Set ``axis = value`` in a raw config of ``combo`` (in place)."""
    v: float | int = int(round(value)) if axis.integer else float(value)
    physics = raw.setdefault("physics", {})
    if axis.name == "dt":
        physics["time_step"] = v
    elif axis.name == "radius":
        base = base_physics(combo)
        factor = float(value) / base.particle_radius
        physics.update(
            particle_radius=float(value),
            support_radius=base.support_radius * factor,
            boundary_spacing=base.boundary_spacing * factor,
        )
    elif axis.name == "jitter":
        raw.setdefault(combo.experiment, {})["jitter"] = v
    elif axis.name in ("tolerance", "max_iterations"):
        raw.setdefault(combo.solver, {})[solver_field(combo, axis.name)] = v
    else:
        table, name = axis.name.split(".", 1)
        raw.setdefault(table, {})[name] = v


def base_physics(combo: Combination):
    """The physics a point of ``combo`` starts from: defaults, the experiment's own, the user's."""
    from sphbench.api import Experiment
    from sphbench.config import PhysicsConfig

    exp = combo.classes["experiments"]
    assert issubclass(exp, Experiment)  # loaded from the experiments group, whose classes the registry checks
    user = combo.raw.get("physics", {}) or {}
    return PhysicsConfig(**{**exp().physics_overrides(combo.variant), **user})


def solver_class(combo: Combination) -> type[Solver]:
    """The combination's solver class (the registry loaded it from the solvers group)."""
    cls = combo.classes["solvers"]
    if not (isinstance(cls, type) and issubclass(cls, Solver)):
        raise TypeError(f"{combo.label}: {cls!r} is not a solver class")
    return cls


def solver_field(combo: Combination, axis: str) -> str:
    solver_cls = solver_class(combo)
    fields = solver_cls.Config.model_fields
    known = solver_cls.sweep_fields.get(axis)  # declared by the solver (sphbench.api.Solver.sweep_fields)
    if known and known in fields:
        return known
    if axis in fields:
        return axis
    declared = ", ".join(f"{k} -> {v}" for k, v in solver_cls.sweep_fields.items()) or "none"
    raise ConfigError(
        f"axis {axis}: solver {combo.solver} has no known {axis.replace('_', ' ')} field (it declares: "
        f"{declared}); sweep its field by path, e.g. --axis {combo.solver}.<field>=..."
    )


def check_axis(name: str, values: tuple[float, ...], combos: list[Combination], registry) -> tuple[bool, str, str]:
    """An axis name against every combination, and its values against what the field allows: (integer
    field, units, long name). ConfigError otherwise."""
    from sphbench.config import NumericsConfig, PhysicsConfig, RecordingConfig, RelaxationConfig

    live = [c for c in combos if not c.error]
    if name in NAMED_AXES:
        _, units, long_name, _ = NAMED_AXES[name]
        positive = {"dt": "a time step", "radius": "a particle radius", "tolerance": "a tolerance"}
        if name in positive and any(v <= 0 for v in values):
            bad = next(v for v in values if v <= 0)
            raise ConfigError(f"axis {name}: value {bad:g} cannot run; {positive[name]} must be > 0")
        if name == "jitter":
            if any(v < 0 for v in values):
                raise ConfigError(f"axis jitter: value {min(values):g} cannot run; a jitter must be >= 0")
            missing = sorted(
                {c.experiment for c in live if "jitter" not in c.classes["experiments"].Config.model_fields}
            )
            if missing:
                have = ", ".join(sorted(live[0].classes["experiments"].Config.model_fields)) if live else ""
                raise ConfigError(
                    f"axis jitter: experiment {', '.join(missing)} has no jitter parameter (the jitter "
                    f"axis sets <experiment>.jitter, which each experiment declares itself; "
                    f"[{missing[0]}] has: {have})"
                )
            return False, units, long_name
        if name == "max_iterations":
            if any(v != int(v) or v < 1 for v in values):
                bad = next(v for v in values if v != int(v) or v < 1)
                raise ConfigError(
                    f"axis max_iterations: value {bad:g} cannot run; an iteration cap is a whole number >= 1"
                )
        if name in ("tolerance", "max_iterations"):
            for c in live:
                solver_field(c, name)
        return name == "max_iterations", units, long_name
    if "." not in name:
        raise ConfigError(
            f"unknown axis {name!r}; named axes: {', '.join(NAMED_AXES)}, or a config path "
            "table.field such as physics.viscosity or normal_bulk.speed"
        )
    table, fld = name.split(".", 1)
    if "." in fld:
        raise ConfigError(f"axis {name!r}: a config path is table.field (one level), e.g. physics.viscosity")
    core: dict[str, type[BaseModel]] = {
        "physics": PhysicsConfig,
        "relaxation": RelaxationConfig,
        "recording": RecordingConfig,
        "numerics": NumericsConfig,
    }
    models: list[type[BaseModel] | None] = []
    for c in live:
        if table in core:
            models.append(core[table])
            continue
        own = {c.experiment: "experiments", c.solver: "solvers", c.boundary: "boundaries"}
        if table not in own:
            kind = "an installed plugin not selected for" if table in registry.all_names() else "not a table of"
            raise ConfigError(
                f"axis {name!r}: [{table}] is {kind} {c.label}, so it would not change its runs; "
                f"allowed tables: {', '.join(CORE_TABLES)}, {c.experiment}, {c.solver}, {c.boundary}"
            )
        models.append(c.classes[own[table]].Config)
    integer = False
    for model in models or [core.get(table)]:
        if model is None:
            continue
        fields = model.model_fields
        if fld not in fields:
            import difflib

            close = difflib.get_close_matches(fld, list(fields), n=2, cutoff=0.6)
            hint = f"; did you mean {' or '.join(f'{table}.{m}' for m in close)}?" if close else ""
            raise ConfigError(f"axis {name!r}: [{table}] has no field {fld!r}{hint} (its fields: {', '.join(fields)})")
        ok, only_int = _numeric(fields[fld].annotation)
        if not ok:
            raise ConfigError(
                f"axis {name!r}: {name} is not a number field ({fields[fld].annotation}); an axis sweeps numbers"
            )
        if only_int:
            integer = True
            not_whole = [v for v in values if v != int(v)]
            if not_whole:
                raise ConfigError(f"axis {name!r}: {name} takes whole numbers, got {not_whole[0]:g}")
    return integer, "", name


def fields_of(name: str, combos: list[Combination]) -> set[str]:
    """The config fields (``table.field``) an axis sets in the runs of ``combos``: how two axes are told to
    be the same (``dt`` and ``physics.time_step``; ``radius`` also sets ``physics.support_radius``)."""
    live = [c for c in combos if not c.error]
    if name == "dt":
        return {"physics.time_step"}
    if name == "radius":
        return {"physics.particle_radius", "physics.support_radius", "physics.boundary_spacing"}
    if name == "jitter":
        return {f"{c.experiment}.jitter" for c in live}
    if name in ("tolerance", "max_iterations"):
        return {f"{c.solver}.{solver_field(c, name)}" for c in live}
    return {name}


def parse_axes(specs: list[str], harder: dict[str, str], combos: list[Combination], registry) -> list[Axis]:
    if not specs:
        raise ConfigError(
            "no --axis given; e.g. --axis dt=0.0005,0.001,0.002,0.004 (named axes: "
            f"{', '.join(NAMED_AXES)}, or a config path such as physics.viscosity)"
        )
    if len(specs) > 2:
        raise ConfigError(f"{len(specs)} axes given; a stress map has one or two")
    axes: list[Axis] = []
    sets: list[set[str]] = []
    for spec in specs:
        name, text = split_axis(spec)
        if name in [a.name for a in axes]:
            raise ConfigError(f"axis {name} is given twice")
        values, log = parse_values(text, f"--axis {name}")
        sizes = [len(a.values) for a in axes] + [len(values), max(len(combos), 1)]
        if math.prod(sizes) > MAX_GRID_POINTS:
            shape = " x ".join(f"{n} values" for n in sizes[:-1]) + f" x {sizes[-1]} combination(s)"
            raise ConfigError(
                f"the sweep has {math.prod(sizes)} points ({shape}); a sweep has at most "
                f"{MAX_GRID_POINTS}: give fewer values or combinations"
            )
        integer, units, long_name = check_axis(name, values, combos, registry)
        mine = fields_of(name, combos)
        for other, theirs in zip(axes, sets, strict=True):
            if mine & theirs:  # one field swept twice: the map's labels would not say what ran
                both = ", ".join(sorted(mine & theirs))
                raise ConfigError(f"axes {other.name} and {name} both set {both}; they are one axis (sweep it once)")
        sets.append(mine)
        harder_way = _harder(NAMED_AXES[name][3]) if name in NAMED_AXES else None
        axes.append(Axis(name, values, harder_way, integer, units, long_name, log))
    for name, direction in harder.items():
        match = [k for k, a in enumerate(axes) if a.name == name]
        if not match:
            swept = ", ".join(a.name for a in axes)
            raise ConfigError(f"--harder {name}={direction}: {name} is not a swept axis ({swept})")
        if direction not in ("up", "down", "none"):
            raise ConfigError(f"--harder {name}={direction!r}: allowed: up, down, none")
        a = axes[match[0]]
        axes[match[0]] = Axis(a.name, a.values, _harder(direction), a.integer, a.units, a.long_name, a.log)
    return axes


def _harder(direction: str) -> Literal["up", "down"] | None:
    """An axis's harder direction from its text (up, down, or none: not monotone)."""
    if direction == "up":
        return "up"
    if direction == "down":
        return "down"
    if direction == "none":
        return None
    raise ValueError(f"harder direction {direction!r}; allowed: up, down, none")


def plan_combinations(
    registry,
    base: dict[str, Any],
    experiments: list[str],
    solvers: list[str] | None,
    boundaries: list[str] | None,
    variants: list[str] | None,
) -> list[Combination]:
    """Every experiment (variant) x solver x boundary of a sweep, with its plugin classes loaded; a
    combination that cannot be prepared carries its error. ConfigError if none can run."""
    from sphbench.sweeps.matrix import plan as matrix_plan

    base = {k: v for k, v in base.items() if k not in ("solver", "boundary", "experiment", "variant")}
    combos = []
    for e in matrix_plan(registry, base, experiments, solvers, boundaries, variants):
        combo = Combination(e.experiment, e.variant, e.solver, e.boundary, e.raw, error=e.message)
        if not combo.error:
            try:
                combo.classes = {
                    g: registry.load(g, n)
                    for g, n in (("experiments", e.experiment), ("solvers", e.solver), ("boundaries", e.boundary))
                }
            except RegistryError as exc:
                combo.error = str(exc)
        combos.append(combo)
    if not any(not c.error for c in combos):
        raise ConfigError("no combination can run: " + "; ".join(sorted({c.error for c in combos})))
    return combos


def result_stem(axes: list[Axis], combos: list[Combination], digest: str) -> str:
    """File name (without suffix) of a sweep's result: its experiments, its axes and the start of the hash of
    its definition, so that an identical sweep rewrites the same file."""
    names = "-".join(a.name.replace(".", "_") for a in axes)
    exps = "+".join(dict.fromkeys(c.experiment for c in combos))
    if len(exps) > 60:
        exps = f"{len(set(c.experiment for c in combos))}exps"
    return f"{exps}-{names}-{digest[:10]}"


def save_result(folder: Path, name: str, ds, draw, plot: bool) -> tuple[Path, Path | None]:
    """Write a sweep's result dataset as ``<folder>/<name>.nc`` (atomically) and, with ``plot``, its figure
    ``<name>.png`` drawn by ``draw(ds, path)``."""
    from sphbench.store import write_run

    nc = folder / f"{name}.nc"
    write_run(ds, nc)
    png = None
    if plot:
        png = folder / f"{name}.png"
        draw(ds, png)
    return nc, png
