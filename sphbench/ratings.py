"""Rating tables: measures of stored runs -> scores per method -> rows of the rating table
(experiments.md, "Rating scheme"). Pure numpy; no Warp.

Scoring one measure over N compared methods (sphbench's own rule, configurable in measures.toml):
- split values into physically reasonable and unreasonable ones (``unreasonable = "positive"``: v > 0);
  an unstable run scores -N (``unstable = "worst"``, the default) or nothing (``unstable = "missing"``);
- order each group from worst to best by the measure's direction (min, max, zero; unreasonable
  values: closer to zero is better);
- k reasonable values get evenly spaced scores from 1 (worst) to N (best), a single one N;
  m unreasonable values from -N (worst) to -1 (best), a single one -1;
- values within a relative ``tie_tolerance`` of their neighbour in that order are tied and share the
  mean of their scores.
A row is the mean of the scores of the measures that feed it; a method with no run for a row is
missing there (NaN), never zero.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import tomllib
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sphbench.errors import ConfigError

#: the twelve rows, in the order of the paper's Table 8
MOTIONS = ("no_motion", "tangential", "normal", "corner")
CONFIGS = ("single", "sheet", "bulk")
ALL_ROWS = tuple(f"{m}.{c}" for m in MOTIONS for c in CONFIGS)
DATA = Path(__file__).parent / "data"
REFERENCE_FILE = DATA / "akhunov2023.toml"
MEASURES_FILE = DATA / "measures.toml"


class MeasureSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    experiment: str
    metrics: list[str] = Field(min_length=1)
    direction: Literal["min", "max", "zero"]
    rows: list[str] = Field(min_length=1)
    unreasonable: Literal["none", "positive"] = "none"


class MeasuresConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    tie_tolerance: float = Field(0.01, ge=0)
    unstable: Literal["worst", "missing"] = "worst"
    measure: list[MeasureSpec] = Field(default_factory=list)


def _read_toml(path: Path, what: str) -> dict:
    try:
        return tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{what} {path} is not valid TOML: {exc}") from None


def load_measures(path: Path = MEASURES_FILE) -> MeasuresConfig:
    from sphbench.config import format_validation_error

    try:
        cfg = MeasuresConfig(**_read_toml(path, "measures file"))
    except ValidationError as exc:
        raise ConfigError(f"invalid measures file {path}: {format_validation_error(exc)}") from None
    for m in cfg.measure:
        bad = [r for r in m.rows if r not in ALL_ROWS]
        if bad:
            raise ConfigError(f"measures file {path}: unknown row(s) {bad}; rows are {', '.join(ALL_ROWS)}")
    return cfg


@dataclass
class RatingsTable:
    """Scores per (row, method); NaN where a row is missing for a method."""

    methods: list[str]
    values: np.ndarray  # (len(ALL_ROWS), len(methods))
    name: str = ""
    description: str = ""
    citation: str = ""
    measure_scores: dict[str, dict[str, float]] = field(default_factory=dict)

    def row(self, row: str) -> np.ndarray:
        return self.values[ALL_ROWS.index(row)]

    def to_toml(self) -> str:
        lines = [f"name = {json.dumps(self.name)}", f"description = {json.dumps(self.description)}"]
        if self.citation:
            lines.append(f"citation = {json.dumps(self.citation)}")
        lines.append(f"methods = {json.dumps(self.methods)}")
        lines.append("# nan: the row's experiments have not been run for that method")
        lines.append("\n[ratings]")
        for i, row in enumerate(ALL_ROWS):
            vals = ", ".join("nan" if np.isnan(v) else f"{v:.4f}" for v in self.values[i])
            lines.append(f'"{row}" = [{vals}]')
        return "\n".join(lines) + "\n"

    def to_dataset(self):
        import xarray as xr

        ds = xr.Dataset(
            {"rating": (("row", "method"), self.values,
                        {"units": "1", "long_name": "rating-table score (NaN: not run)"})},
            coords={"row": list(ALL_ROWS), "method": self.methods},
            attrs={"name": self.name, "description": self.description, "citation": self.citation,
                   "measure_scores": json.dumps(self.measure_scores)},
        )
        return ds


def load_ratings(path: Path) -> RatingsTable:
    """A ratings file (the shipped reference, or what ``sphbench ratings`` wrote)."""
    raw = _read_toml(path, "ratings file")
    methods = raw.get("methods")
    table = raw.get("ratings")
    if not isinstance(methods, list) or not methods or not isinstance(table, dict):
        raise ConfigError(f"ratings file {path} needs a non-empty 'methods' list and a [ratings] table")
    values = np.full((len(ALL_ROWS), len(methods)), np.nan)
    for row, vals in table.items():
        if row not in ALL_ROWS:
            raise ConfigError(f"ratings file {path}: unknown row {row!r}; rows are {', '.join(ALL_ROWS)}")
        if not isinstance(vals, list) or len(vals) != len(methods):
            raise ConfigError(f"ratings file {path}: row {row!r} needs {len(methods)} values, one per method")
        values[ALL_ROWS.index(row)] = [float(v) for v in vals]
    return RatingsTable([str(m) for m in methods], values, raw.get("name", Path(path).stem),
                        raw.get("description", ""), raw.get("citation", ""))


def reference_ratings() -> RatingsTable:
    return load_ratings(REFERENCE_FILE)


def _tie_groups(order: list[tuple[str, float]], tol: float) -> list[list[str]]:
    groups: list[list[str]] = []
    last = None
    for method, key in order:
        if last is not None and abs(key - last) <= tol * max(abs(key), abs(last)):
            groups[-1].append(method)
        else:
            groups.append([method])
        last = key
    return groups


def _spread(groups: list[list[str]], lo: float, hi: float) -> dict[str, float]:
    """Evenly spaced scores lo (worst) .. hi (best) over positions; tied methods share their mean."""
    count = sum(len(g) for g in groups)
    pos_scores = [hi] if count == 1 else list(np.linspace(lo, hi, count))
    out: dict[str, float] = {}
    k = 0
    for g in groups:
        share = float(np.mean(pos_scores[k:k + len(g)]))
        for m in g:
            out[m] = share
        k += len(g)
    return out


def score_measure(values: dict[str, float | None], direction: str, n_methods: int, tie_tolerance: float = 0.0,
                  unreasonable: str = "none", unstable: set[str] | None = None,
                  unstable_policy: str = "worst") -> dict[str, float]:
    """Scores of one measure. ``values``: method -> value (None: not run); ``unstable``: methods whose
    run blew up. Returns method -> score for the methods that get one."""
    unstable = unstable or set()
    good: list[tuple[str, float]] = []
    bad: list[tuple[str, float]] = []
    for method, v in values.items():
        if method in unstable:
            continue
        if v is None or not np.isfinite(v):
            continue
        if unreasonable == "positive" and v > 0:
            bad.append((method, float(v)))
        else:
            good.append((method, float(v)))
    # worst first: a larger "badness" key is worse
    badness = {"min": lambda v: v, "max": lambda v: -v, "zero": abs}[direction]
    good_order = sorted(((m, badness(v)) for m, v in good), key=lambda t: -t[1])
    bad_order = sorted(((m, abs(v)) for m, v in bad), key=lambda t: -t[1])
    scores: dict[str, float] = {}
    n = float(n_methods)
    if good_order:
        scores.update(_spread(_tie_groups(good_order, tie_tolerance), 1.0, n))
    bad_groups = _tie_groups(bad_order, tie_tolerance)
    if bad_groups:
        scores.update(_spread(bad_groups, -n, -1.0))
    if unstable_policy == "worst":
        scores.update({m: -n for m in values if m in unstable})  # a blown-up run is the worst outcome
    return scores


@dataclass
class RunRecord:
    experiment: str
    variant: str
    method: str
    status: str
    created: str
    metrics: dict[str, float]
    path: Path


def method_name(boundary: str, solver: str) -> str:
    return f"{boundary.upper()}+{solver.upper()}"


def collect_runs(runs_dir: Path) -> list[RunRecord]:
    """The newest run file per (experiment, variant, method) in a run store."""
    import xarray as xr

    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        raise ConfigError(f"run store {runs_dir} does not exist; run experiments first or pass --ratings FILE")
    newest: dict[tuple[str, str, str], RunRecord] = {}
    for path in sorted(runs_dir.rglob("*.nc")):
        try:
            with xr.open_dataset(path, engine="netcdf4") as ds:
                a = ds.attrs
                if "schema_version" not in a:
                    continue
                metrics = {n: float(v.values) for n, v in ds.data_vars.items()
                           if v.attrs.get("role") == "metric" and v.ndim == 0}
                rec = RunRecord(a["experiment"], a.get("variant", ""), method_name(a["boundary"], a["solver"]),
                                a.get("status", "ok"), a.get("created", ""), metrics, path)
        except (OSError, KeyError, ValueError):
            continue  # not a readable run file: not ours to rate
        key = (rec.experiment, rec.variant, rec.method)
        if key not in newest or rec.created >= newest[key].created:
            newest[key] = rec
    return list(newest.values())


def ratings_from_runs(records: list[RunRecord], measures: MeasuresConfig, name: str = "runs") -> RatingsTable:
    """Score every configured measure over the methods found in ``records`` and average into rows."""
    methods = sorted({r.method for r in records}, key=_method_sort_key)
    n = len(methods)
    row_scores: dict[str, dict[str, list[float]]] = {row: {m: [] for m in methods} for row in ALL_ROWS}
    measure_scores: dict[str, dict[str, float]] = {}
    for spec in measures.measure:
        exp_records = [r for r in records if r.experiment == spec.experiment]
        for variant in sorted({r.variant for r in exp_records}):
            by_method = {r.method: r for r in exp_records if r.variant == variant}
            unstable = {m for m, r in by_method.items() if r.status != "ok"}
            for metric in spec.metrics:
                values = {m: by_method[m].metrics.get(metric) if m in by_method else None for m in methods}
                scores = score_measure(values, spec.direction, n, measures.tie_tolerance, spec.unreasonable,
                                       unstable, measures.unstable)
                key = f"{spec.experiment}{'-' + variant if variant else ''}.{metric}"
                measure_scores[key] = scores
                for row in spec.rows:
                    for m, s in scores.items():
                        row_scores[row][m].append(s)
    values = np.full((len(ALL_ROWS), n), np.nan)
    for i, row in enumerate(ALL_ROWS):
        for j, m in enumerate(methods):
            if row_scores[row][m]:
                values[i, j] = float(np.mean(row_scores[row][m]))
    return RatingsTable(methods, values, name, "ratings computed from stored runs", "", measure_scores)


def _method_sort_key(method: str) -> tuple[int, int, str]:
    """The paper's column order (PM, PB, MLS x IISPH, DFSPH) first, then any other method by name."""
    boundary, _, solver = method.partition("+")
    b_order = {"PM": 0, "PB": 1, "MLS": 2}.get(boundary, 9)
    s_order = {"IISPH": 0, "DFSPH": 1}.get(solver, 9)
    return (b_order, s_order, method)
