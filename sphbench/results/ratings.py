"""Rating tables: measures of stored runs -> scores per method -> rows of the rating table
(Akhunov, Winchenbach, Kolb, "Evaluation of particle-based SPH boundary handling approaches in computer
animation", CAVW 34(6) e2138, 2023: its rating scheme and Table 8). Pure numpy; no Warp.

The scale is the paper's and fixed: a physically reasonable value scores in [1, 6] (worst to best), an
unreasonable one in [-6, -1], whatever the number N of methods compared, so that a score means the same
whether 6 or 9 methods are stored and can be set beside the paper's. How the N values of one measure map
onto that scale is the rule (``rule`` in measures.toml; the paper's own procedure is in its supplement):

- ``rule = "linear"`` (the default; relative tie tolerance 15 %): the best value scores 6 and the worst 1;
  a value within the tolerance of the best shares the best's 6, one within the tolerance of the worst the
  worst's 1; every other value is placed linearly by its value between the two,
  ``1 + 5 (worst - v) / (worst - best)``, and rounded to a whole score (``integer_scores``). N does not
  enter at all. Why: the paper's scores are whole numbers (every entry of Table 8 is a mean of integers:
  eighths, fifths, quarters, thirds, halves), and they follow the size of the differences, not only the
  order: in Table 6 a ball's rebound of 0.26 m/s between 0.20 and 0.36 m/s scores 4, and PB+IISPH's
  sheet, b = -1.84 1/s beside PB+DFSPH's -24.9 1/s, keeps the top score of the near-zero PM runs.
  Fed the paper's Tables 1-7 this rule gives 6 of Table 8's 12 rows exactly and both use cases'
  winners (tests/test_rating_rule.py);
- ``rule = "dense"``: the K tie groups (chained within the tolerance, default 5 %) get scores evenly
  spaced from 1 (worst) to 6 (best), a single group 6;
- ``rule = "mean_rank"`` (1 %): k ranked values get evenly spaced scores from 1 to 6 by rank (for six
  methods the ranks 1..6 themselves, for eight steps of 5/7), a single one 6; ties share the mean.

Unreasonable values (``unreasonable = "positive"``: v > 0) are scored the same way on [-6, -1] by their
size (nearer 0 is less unreasonable); under ``linear`` a value that cannot be told from the most
unreasonable one (all of them, when they tie) scores -6, as the paper's tangential single-particle row
does. An unstable run scores -6 (``unstable = "worst"``) or nothing (``"missing"``).

Not rated: a measure that fewer than two methods have a value for (a lone method has nothing to be
compared with, and would otherwise take the top score); a run that did not do what it is rated on
(status ``incomplete``: a trigger phase hit its cap; ``capped``: its relaxation did) or ended in an
``error``: such a run never gets a score, and the rows it feeds say why for that method
(:attr:`RatingsTable.reasons`: "did not reach: <phase>", "error", "not rated: ..."). A row is the mean of
the scores of the measures that feed it; a method with no run for a row is missing there (NaN), never 0.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from sphbench.errors import ConfigError
from sphbench.shipped import DATA, MEASURES_FILE, PAPER_TABLES_FILE, RATINGS  # noqa: F401  (DATA: for importers)

#: the twelve rows, in the order of the paper's Table 8
MOTIONS = ("no_motion", "tangential", "normal", "corner")
CONFIGS = ("single", "sheet", "bulk")
ALL_ROWS = tuple(f"{m}.{c}" for m in MOTIONS for c in CONFIGS)
# the shipped files: configs/ in a checkout, sphbench/data/ when installed (sphbench.shipped)
REFERENCE_FILE = RATINGS["reference"]

#: the paper's fixed scale: reasonable values score in [1, SCALE], unreasonable ones in [-SCALE, -1]
SCALE = 6.0
#: a measure is rated only where at least this many methods have an outcome (a value, or an unstable run)
MIN_METHODS = 2
#: run statuses that are never rated: the run did not do what it is rated on
NOT_RATED_STATUSES = ("incomplete", "capped", "error")
#: the default relative tie tolerance of each rule
DEFAULT_TIE_TOLERANCE = {"linear": 0.15, "dense": 0.05, "mean_rank": 0.01}
RULES = tuple(DEFAULT_TIE_TOLERANCE)
NOT_RUN = "not run"
TOO_FEW = f"not rated: fewer than {MIN_METHODS} methods to compare"


class MeasureSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    experiment: str
    metrics: list[str] = Field(min_length=1)
    direction: Literal["min", "max", "zero"]
    rows: list[str] = Field(min_length=1)
    unreasonable: Literal["none", "positive"] = "none"
    variants: list[str] | None = Field(None, description="the variants rated (default: every variant stored)")


class MeasuresConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)
    rule: Literal["linear", "dense", "mean_rank"] = "linear"
    tie_tolerance: float | None = Field(None, ge=0, lt=1, description="relative; default: the rule's")
    integer_scores: bool | None = Field(
        None, description="round each score to a whole number (default: yes for linear, no for the rank rules)"
    )
    unstable: Literal["worst", "missing"] = "worst"
    measure: list[MeasureSpec] = Field(default_factory=list)

    @property
    def tolerance(self) -> float:
        return DEFAULT_TIE_TOLERANCE[self.rule] if self.tie_tolerance is None else self.tie_tolerance

    @property
    def integer(self) -> bool:
        return self.rule == "linear" if self.integer_scores is None else self.integer_scores


def _read_toml(path: Path, what: str) -> dict:
    from sphbench.config import read_toml_file

    return read_toml_file(path, what)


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
    #: the rated runs: "experiment[-variant]" -> {"setup": hash, method: run config hash}
    runs: dict[str, dict[str, str]] = field(default_factory=dict)
    #: why a cell has no score, where it is not simply "not run": row -> method -> reason
    reasons: dict[str, dict[str, str]] = field(default_factory=dict)

    def row(self, row: str) -> np.ndarray:
        return self.values[ALL_ROWS.index(row)]

    def reason(self, row: str, method: str) -> str:
        """Why (row, method) has no score: "did not reach: <phase>", "error", "not rated: ...", or
        "not run"; empty where it has one."""
        if np.isfinite(self.values[ALL_ROWS.index(row), self.methods.index(method)]):
            return ""
        return self.reasons.get(row, {}).get(method, NOT_RUN)

    def to_toml(self) -> str:
        lines = [f"name = {json.dumps(self.name)}", f"description = {json.dumps(self.description)}"]
        if self.citation:
            lines.append(f"citation = {json.dumps(self.citation)}")
        lines.append(f"methods = {json.dumps(self.methods)}")
        lines.append("# nan: no score; [reasons] says why where it is not that the row's experiments were not run")
        lines.append("\n[ratings]")
        for i, row in enumerate(ALL_ROWS):
            vals = ", ".join("nan" if np.isnan(v) else f"{v:.4f}" for v in self.values[i])
            lines.append(f'"{row}" = [{vals}]')
        if self.reasons:
            lines.append("\n[reasons]")
            for row, by_method in self.reasons.items():
                inline = ", ".join(f"{json.dumps(m)} = {json.dumps(r)}" for m, r in by_method.items())
                lines.append(f"{json.dumps(row)} = {{ {inline} }}")
        if self.runs:
            lines.append("\n# the runs rated, per experiment: their setup hash and each method's run config hash")
            for where, hashes in self.runs.items():
                lines.append(f"[runs.{json.dumps(where)}]")
                lines.extend(f"{json.dumps(k)} = {json.dumps(v)}" for k, v in hashes.items())
        return "\n".join(lines) + "\n"

    def to_dataset(self):
        import xarray as xr

        ds = xr.Dataset(
            {
                "rating": (
                    ("row", "method"),
                    self.values,
                    {"units": "1", "long_name": "rating-table score (NaN: not run)"},
                )
            },
            coords={"row": list(ALL_ROWS), "method": self.methods},
            attrs={
                "sphbench_kind": "ratings",
                "name": self.name,
                "description": self.description,
                "citation": self.citation,
                "measure_scores": json.dumps(self.measure_scores),
                "runs": json.dumps(self.runs),
                "reasons": json.dumps(self.reasons),
            },
        )
        return ds


RATINGS_KEYS = ("name", "description", "citation", "methods", "ratings", "runs", "reasons")


def load_ratings(path: Path) -> RatingsTable:
    """A ratings file (the shipped reference, or what ``sphbench ratings`` wrote). Every value is checked:
    unique method names, one number (or nan: missing) per method in every row, no infinities."""
    raw = _read_toml(path, "ratings file")
    unknown = [k for k in raw if k not in RATINGS_KEYS]
    if unknown:
        raise ConfigError(
            f"ratings file {path}: unknown key(s) {', '.join(map(repr, unknown))}; allowed: {', '.join(RATINGS_KEYS)}"
        )
    methods = raw.get("methods")
    table = raw.get("ratings")
    if not isinstance(methods, list) or not methods or not isinstance(table, dict):
        raise ConfigError(f"ratings file {path} needs a non-empty 'methods' list and a [ratings] table")
    if not all(isinstance(m, str) and m.strip() for m in methods):
        raise ConfigError(f"ratings file {path}: methods must be non-empty names, got {methods!r}")
    repeated = sorted({m for m in methods if methods.count(m) > 1})
    if repeated:
        raise ConfigError(
            f"ratings file {path}: method name(s) {', '.join(repeated)} appear more than once in "
            "'methods'; each column needs its own name"
        )
    for key in ("name", "description", "citation"):
        if key in raw and not isinstance(raw[key], str):
            raise ConfigError(f"ratings file {path}: {key} must be a string, got {raw[key]!r}")
    values = np.full((len(ALL_ROWS), len(methods)), np.nan)
    for row, vals in table.items():
        if row not in ALL_ROWS:
            raise ConfigError(f"ratings file {path}: unknown row {row!r}; rows are {', '.join(ALL_ROWS)}")
        if not isinstance(vals, list) or len(vals) != len(methods):
            raise ConfigError(f"ratings file {path}: row {row!r} needs {len(methods)} values, one per method")
        for m, v in zip(methods, vals, strict=True):
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isinf(v):
                raise ConfigError(
                    f"ratings file {path}: row {row!r}, method {m}: {v!r} is not a rating; "
                    "allowed: a finite number, or nan for a row that was not run"
                )
        values[ALL_ROWS.index(row)] = [float(v) for v in vals]
    runs = raw.get("runs", {})
    if not isinstance(runs, dict) or not all(
        isinstance(t, dict) and all(isinstance(v, str) for v in t.values()) for t in runs.values()
    ):
        raise ConfigError(f"ratings file {path}: [runs] must hold one table of hashes per experiment")
    reasons = raw.get("reasons", {})
    if not isinstance(reasons, dict) or not all(
        r in ALL_ROWS and isinstance(t, dict) and all(m in methods and isinstance(v, str) for m, v in t.items())
        for r, t in reasons.items()
    ):
        raise ConfigError(
            f'ratings file {path}: [reasons] must map rows to {{method = "why it has no score"}} '
            "tables, with rows and methods of this file"
        )
    return RatingsTable(
        [str(m) for m in methods],
        values,
        raw.get("name", Path(path).stem),
        raw.get("description", ""),
        raw.get("citation", ""),
        runs=runs,
        reasons=reasons,
    )


def reference_ratings() -> RatingsTable:
    return load_ratings(REFERENCE_FILE)


def _close(a: float, b: float, tol: float) -> bool:
    """Within the relative tolerance of each other (relative to the larger magnitude)."""
    return abs(a - b) <= tol * max(abs(a), abs(b))


def _tie_groups(order: list[tuple[str, float]], tol: float) -> list[list[str]]:
    """Chained tie groups of ``order`` (worst first): a value within the tolerance of the previous one
    joins its group."""
    groups: list[list[str]] = []
    last = None
    for method, key in order:
        if last is not None and _close(key, last, tol):
            groups[-1].append(method)
        else:
            groups.append([method])
        last = key
    return groups


def _spread(order: list[tuple[str, float]], tol: float, lo: float, hi: float, **_: Any) -> dict[str, float]:
    """mean_rank: evenly spaced scores lo (worst) .. hi (best) over positions; tied methods share their mean."""
    groups = _tie_groups(order, tol)
    count = len(order)
    pos_scores = [hi] if count == 1 else list(np.linspace(lo, hi, count))
    out: dict[str, float] = {}
    k = 0
    for g in groups:
        share = float(np.mean(pos_scores[k : k + len(g)]))
        for m in g:
            out[m] = share
        k += len(g)
    return out


def _dense(order: list[tuple[str, float]], tol: float, lo: float, hi: float, **_: Any) -> dict[str, float]:
    """dense: the K tie groups (worst first) get evenly spaced scores lo .. hi; a single group hi."""
    groups = _tie_groups(order, tol)
    scores = [hi] if len(groups) == 1 else list(np.linspace(lo, hi, len(groups)))
    return {m: float(scores[k]) for k, g in enumerate(groups) for m in g}


def _linear(order: list[tuple[str, float]], tol: float, lo: float, hi: float, doubt: str = "best") -> dict[str, float]:
    """linear: the best value hi, the worst lo, values within the tolerance of either end share its score,
    the others placed linearly by value in between. ``doubt``: the end a value within the tolerance of
    both takes ("best": reasonable values, "worst": unreasonable ones; so all tied is hi, or lo)."""
    keys = dict(order)  # method -> badness (larger is worse)
    worst, best = max(keys.values()), min(keys.values())
    out: dict[str, float] = {}
    for m, k in keys.items():
        at_best, at_worst = _close(k, best, tol), _close(k, worst, tol)
        if at_best and (doubt == "best" or not at_worst):
            out[m] = hi
        elif at_worst:
            out[m] = lo
        else:
            out[m] = lo + (hi - lo) * (worst - k) / (worst - best)
    return out


#: rule -> its spread(order, tol, lo, hi, doubt=...) (mean_rank and dense ignore doubt)
_RULES: dict[str, Callable[..., dict[str, float]]] = {"linear": _linear, "dense": _dense, "mean_rank": _spread}


def _whole(score: float) -> float:
    return float(np.floor(score + 0.5))  # half up: 3.5 -> 4, -3.5 -> -3


def score_measure(
    values: dict[str, float | None],
    direction: str,
    tie_tolerance: float = 0.0,
    unreasonable: str = "none",
    unstable: set[str] | None = None,
    unstable_policy: str = "worst",
    rule: str = "linear",
    integer: bool | None = None,
) -> dict[str, float]:
    """Scores of one measure on the fixed scale. ``values``: method -> value (None: not run);
    ``unstable``: methods whose run blew up. Returns method -> score for the methods that get one;
    nothing when fewer than :data:`MIN_METHODS` methods have an outcome (a value or an unstable run)."""
    if rule not in _RULES:
        raise ValueError(f"unknown rating rule {rule!r}; allowed: {', '.join(_RULES)}")
    integer = rule == "linear" if integer is None else integer
    unstable = {m for m in (unstable or set()) if m in values}
    good: list[tuple[str, float]] = []
    bad: list[tuple[str, float]] = []
    for method, v in values.items():
        if method in unstable or v is None or not np.isfinite(v):
            continue
        if unreasonable == "positive" and v > 0:
            bad.append((method, float(v)))
        else:
            good.append((method, float(v)))
    counted = len(good) + len(bad) + (len(unstable) if unstable_policy == "worst" else 0)
    if counted < MIN_METHODS:
        return {}
    # worst first: a larger "badness" key is worse
    badness_of: dict[str, Callable[[float], float]] = {"min": lambda v: v, "max": lambda v: -v, "zero": abs}
    badness = badness_of[direction]
    good_order = sorted(((m, badness(v)) for m, v in good), key=lambda t: -t[1])
    bad_order = sorted(((m, abs(v)) for m, v in bad), key=lambda t: -t[1])
    spread = _RULES[rule]
    scores: dict[str, float] = {}
    if good_order:
        scores.update(spread(good_order, tie_tolerance, 1.0, SCALE, doubt="best"))
    if bad_order:
        scores.update(spread(bad_order, tie_tolerance, -SCALE, -1.0, doubt="worst"))
    if integer:
        scores = {m: _whole(v) for m, v in scores.items()}
    if unstable_policy == "worst":
        scores.update({m: -SCALE for m in unstable})  # a blown-up run is the worst outcome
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
    config: dict[str, Any] = field(default_factory=dict)
    config_hash: str = ""
    solver: str = ""
    boundary: str = ""
    setup: str = ""  # set when selected (sphbench.results.selection)
    #: the phase a run with status incomplete or capped did not complete (run-file attribute), and why
    unreached_phase: str = ""
    unreached_reason: str = ""
    #: the preset whose overrides changed this run (run-file attribute; "" where none did)
    preset: str = ""

    @property
    def rated(self) -> bool:
        """Whether the run's metrics may be scored (not incomplete, capped or an error)."""
        return self.status not in NOT_RATED_STATUSES

    @property
    def not_rated_reason(self) -> str:
        """What a rating table shows instead of a score for this run ("" if it is rated)."""
        if self.status == "error":
            return "error"
        if self.status == "capped":
            return f"did not reach: {self.unreached_phase or 'relax'}"
        if self.status == "incomplete":
            return f"did not reach: {self.unreached_phase or 'the end of its protocol'}"
        return ""


def method_name(boundary: str, solver: str) -> str:
    return f"{boundary.upper()}+{solver.upper()}"


#: the ending of a run file still being written, or left by a run that stopped (sphbench.run.recorder)
PARTIAL = ".nc.partial"


def _record(path: Path, ds, status: str | None = None) -> RunRecord:
    from sphbench.store import check_run_schema

    a = dict(ds.attrs)
    check_run_schema(ds, path)
    metrics = {n: float(v.values) for n, v in ds.data_vars.items() if v.attrs.get("role") == "metric" and v.ndim == 0}
    return RunRecord(
        a["experiment"],
        a.get("variant", ""),
        method_name(a["boundary"], a["solver"]),
        status or a.get("status", "ok"),
        a.get("created", ""),
        metrics,
        path,
        json.loads(a["config"]),
        a["config_hash"],
        a["solver"],
        a["boundary"],
        unreached_phase=str(a.get("unreached_phase", "")),
        unreached_reason=str(a.get("unreached_reason", "")),
        preset=str(a.get("preset", "")),
    )


def collect_runs(runs_dir: Path, skipped: list[str] | None = None) -> list[RunRecord]:
    """Every run file of a run store (see :func:`sphbench.results.selection.select_runs` for which are compared).
    A ``<name>.nc.partial`` file with no ``<name>.nc`` beside it and no live claim is a run that stopped
    before it finished (it raised, or its process was killed): it comes back with status ``error``. Files
    that are not readable run files of this schema are left out, each with a note in ``skipped``."""

    from sphbench.errors import RunFileError
    from sphbench.store import lock_holder, open_run

    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        what = "is a file, not a folder" if runs_dir.exists() else "does not exist"
        raise ConfigError(f"run store {runs_dir} {what}; run experiments first or pass --ratings FILE")
    records: list[RunRecord] = []
    paths = sorted([*runs_dir.rglob("*.nc"), *runs_dir.rglob("*" + PARTIAL)])
    for path in paths:
        if any(part.startswith("_") for part in path.relative_to(runs_dir).parts[:-1]):
            continue  # _states/ and other internal folders of a run store hold no run files
        if not path.is_file():  # a named pipe or device would block the reader forever; a folder is no file
            if skipped is not None:
                skipped.append(f"{path} is not a regular file (a folder, named pipe or device); left out")
            continue
        partial = path.name.endswith(PARTIAL)
        if partial:
            final = path.with_name(path.name[: -len(".partial")])
            if final.exists() or lock_holder(final) is not None:
                continue  # finished since, or still being written
        try:
            with open_run(path) as ds:
                records.append(_record(path, ds, "error" if partial else None))
        except RunFileError as exc:
            if skipped is not None:
                skipped.append(str(exc))
        except (OSError, KeyError, ValueError, TypeError) as exc:
            if skipped is not None:
                skipped.append(f"{path} is not a readable run file ({type(exc).__name__}: {exc})")
    return records


def ratings_from_runs(records: list[RunRecord], measures: MeasuresConfig, name: str = "runs") -> RatingsTable:
    """Score every configured measure over the methods found in ``records`` and average into rows. Runs
    that are not rated (:data:`NOT_RATED_STATUSES`) take part in no measure, and the rows they feed have
    no score for their method, with the reason in :attr:`RatingsTable.reasons`."""
    methods = sorted({r.method for r in records}, key=_method_sort_key)
    n = len(methods)
    row_scores: dict[str, dict[str, list[float]]] = {row: {m: [] for m in methods} for row in ALL_ROWS}
    blocked: dict[str, dict[str, str]] = {row: {} for row in ALL_ROWS}  # a not-rated run feeds the row
    too_few: dict[str, set[str]] = {row: set() for row in ALL_ROWS}  # had an outcome, but nothing to compare
    measure_scores: dict[str, dict[str, float]] = {}
    for spec in measures.measure:
        exp_records = [r for r in records if r.experiment == spec.experiment]
        for variant in sorted({r.variant for r in exp_records}):
            if spec.variants is not None and variant not in spec.variants:
                continue  # e.g. the symmetric control sites of the planar scenes
            runs = {r.method: r for r in exp_records if r.variant == variant}
            for m, r in runs.items():
                if not r.rated:
                    for row in spec.rows:
                        blocked[row].setdefault(m, r.not_rated_reason)
            by_method = {m: r for m, r in runs.items() if r.rated}
            unstable = {m for m, r in by_method.items() if r.status == "unstable"}
            for metric in spec.metrics:
                values = {m: by_method[m].metrics.get(metric) if m in by_method else None for m in methods}
                scores = score_measure(
                    values,
                    spec.direction,
                    measures.tolerance,
                    spec.unreasonable,
                    unstable,
                    measures.unstable,
                    measures.rule,
                    measures.integer,
                )
                key = f"{spec.experiment}{'-' + variant if variant else ''}.{metric}"
                measure_scores[key] = scores
                had = {m for m, v in values.items() if v is not None and np.isfinite(v)} | unstable
                for row in spec.rows:
                    for m, s in scores.items():
                        row_scores[row][m].append(s)
                    if not scores:
                        too_few[row] |= had
    cells = np.full((len(ALL_ROWS), n), np.nan)
    reasons: dict[str, dict[str, str]] = {}
    for i, row in enumerate(ALL_ROWS):
        for j, m in enumerate(methods):
            if m in blocked[row]:
                reasons.setdefault(row, {})[m] = blocked[row][m]  # never a score from part of a row
            elif row_scores[row][m]:
                cells[i, j] = float(np.mean(row_scores[row][m]))
            elif m in too_few[row]:
                reasons.setdefault(row, {})[m] = TOO_FEW
    rated_runs: dict[str, dict[str, str]] = {}
    for r in sorted(records, key=lambda r: (r.experiment, r.variant, _method_sort_key(r.method))):
        entry = rated_runs.setdefault(f"{r.experiment}{'-' + r.variant if r.variant else ''}", {})
        if r.setup:
            entry.setdefault("setup", r.setup)
        entry[r.method] = r.config_hash
    description = (
        f"ratings computed from stored runs on the paper's fixed scale 1..6 (-6..-1 unreasonable; "
        f"rule {measures.rule}, relative tie tolerance {measures.tolerance:g}"
        f"{', whole scores' if measures.integer else ''})"
    )
    return RatingsTable(methods, cells, name, description, "", measure_scores, rated_runs, reasons)


def load_paper_tables(path: Path = PAPER_TABLES_FILE) -> dict[str, dict[str, dict[str, float]]]:
    """The paper's per-experiment results: "experiment[-variant]" -> metric -> method -> value."""
    raw = _read_toml(path, "paper tables file")
    methods = raw.get("methods")
    if not isinstance(methods, list) or not all(isinstance(m, str) for m in methods):
        raise ConfigError(f"paper tables file {path} needs a 'methods' list of names")
    out: dict[str, dict[str, dict[str, float]]] = {}
    for where, table in raw.items():
        if where == "methods":
            continue
        if not isinstance(table, dict):
            raise ConfigError(f"paper tables file {path}: {where!r} must be a table of metrics")
        experiment, _, variant = where.partition(".")
        key = f"{experiment}-{variant}" if variant else experiment
        for metric, vals in table.items():
            if (
                not isinstance(vals, list)
                or len(vals) != len(methods)
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)
            ):
                raise ConfigError(
                    f"paper tables file {path}: {where}.{metric} needs {len(methods)} numbers, one per method"
                )
            out.setdefault(key, {})[metric] = {m: float(v) for m, v in zip(methods, vals, strict=True)}
    return out


def paper_records(path: Path = PAPER_TABLES_FILE) -> list[RunRecord]:
    """The paper's per-experiment results as run records (one per experiment, variant and method, status
    ok), to feed through :func:`ratings_from_runs` exactly as stored runs are."""
    records: dict[tuple[str, str, str], RunRecord] = {}
    for key, metrics in load_paper_tables(path).items():
        experiment, _, variant = key.partition("-")
        for metric, by_method in metrics.items():
            for method, v in by_method.items():
                rec = records.setdefault(
                    (experiment, variant, method), RunRecord(experiment, variant, method, "ok", "", {}, Path(path))
                )
                rec.metrics[metric] = v
    return list(records.values())


def _method_sort_key(method: str) -> tuple[int, int, str]:
    """The paper's column order (PM, PB, MLS x IISPH, DFSPH) first, then any other method by name."""
    boundary, _, solver = method.partition("+")
    b_order = {"PM": 0, "PB": 1, "MLS": 2}.get(boundary, 9)
    s_order = {"IISPH": 0, "DFSPH": 1}.get(solver, 9)
    return (b_order, s_order, method)
