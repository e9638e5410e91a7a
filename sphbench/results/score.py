"""Use-case scores: user weights over rating-table rows -> a weighted total per method.

Weights files are TOML: ``name``, ``description`` and a ``[weights]`` table keyed by rows
"<motion>.<config>". Weights must be >= 0 with a positive sum; weights that do not sum to 1 are
normalised (with a warning in the result), so "60/40" and "0.6/0.4" mean the same.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sphbench.errors import ConfigError
from sphbench.results.ratings import ALL_ROWS, MIN_METHODS, RatingsTable, _read_toml


@dataclass
class Weights:
    name: str
    description: str
    weights: dict[str, float]  # row -> weight, normalised to sum 1
    warnings: list[str] = field(default_factory=list)


def load_weights(path: Path) -> Weights:
    raw = _read_toml(path, "weights file")
    if not raw:
        raise ConfigError(f"weights file {path} is empty; it needs name, description and a [weights] table")
    unknown = set(raw) - {"name", "description", "weights"}
    if unknown:
        raise ConfigError(f"weights file {path}: unknown key(s) {sorted(unknown)}; allowed: name, description, weights")
    table = raw.get("weights")
    if not isinstance(table, dict) or not table:
        raise ConfigError(f'weights file {path} has no [weights] table (rows like "tangential.sheet" = 0.6)')
    weights: dict[str, float] = {}
    for row, w in table.items():
        if row not in ALL_ROWS:
            raise ConfigError(f"weights file {path}: unknown row {row!r}; rows are {', '.join(ALL_ROWS)}")
        if isinstance(w, bool) or not isinstance(w, int | float):
            raise ConfigError(f"weights file {path}: weight of {row!r} must be a number, got {w!r}")
        if not math.isfinite(w):
            raise ConfigError(f"weights file {path}: weight of {row!r} is {w!r}; weights must be finite numbers >= 0")
        if w < 0:
            raise ConfigError(f"weights file {path}: weight of {row!r} is negative ({w}); weights must be >= 0")
        weights[row] = float(w)
    for key in ("name", "description"):
        if key in raw and not isinstance(raw[key], str):
            raise ConfigError(f"weights file {path}: {key} must be a string, got {raw[key]!r}")
    total = sum(weights.values())
    if not math.isfinite(total):  # each weight is finite, but their sum is past the largest float
        raise ConfigError(
            f"weights file {path}: the weights sum to more than the largest float "
            f"({max(weights.values()):g} is the largest); give weights of an ordinary size, e.g. "
            "fractions that sum to 1"
        )
    if total <= 0:
        raise ConfigError(f"weights file {path}: the weights sum to 0; give at least one row a positive weight")
    warnings = []
    if abs(total - 1.0) > 1e-9:
        warnings.append(f"weights sum to {total:g}, not 1; normalised")
        weights = {k: v / total for k, v in weights.items()}
    return Weights(str(raw.get("name", Path(path).stem)), str(raw.get("description", "")), weights, warnings)


@dataclass
class ScoreResult:
    weights: Weights
    ratings: RatingsTable
    rows: list[str]  # weighted rows, in table order
    totals: dict[str, float]  # NaN where a weighted row is missing for the method
    best_per_row: dict[str, list[str]]
    winner: str | None
    warnings: list[str]

    def to_json(self) -> dict:
        def clean(v: float) -> float | None:
            return None if not np.isfinite(v) else round(float(v), 6)

        return {
            "use_case": self.weights.name,
            "ratings": self.ratings.name,
            "weights": self.weights.weights,
            "rows": {
                row: {m: clean(v) for m, v in zip(self.ratings.methods, self.ratings.row(row), strict=True)}
                for row in self.rows
            },
            "totals": {m: clean(v) for m, v in self.totals.items()},
            "best_per_row": self.best_per_row,
            "not_rated": {
                row: {m: self.ratings.reason(row, m) for m in self.ratings.methods if self.ratings.reason(row, m)}
                for row in self.rows
                if any(self.ratings.reason(row, m) for m in self.ratings.methods)
            },
            "winner": self.winner,
            "warnings": self.warnings,
        }


def _best(values: dict[str, float]) -> list[str]:
    """The methods with the top value; none where fewer than two have a value (a lone method is not
    "best" of anything: a row or total with one method is not compared)."""
    finite = {m: v for m, v in values.items() if np.isfinite(v)}
    if len(finite) < MIN_METHODS:
        return []
    top = max(finite.values())
    return [m for m, v in finite.items() if abs(v - top) <= 1e-9 * max(1.0, abs(top))]


def score(weights: Weights, ratings: RatingsTable) -> ScoreResult:
    rows = [r for r in ALL_ROWS if r in weights.weights]
    totals = {}
    warnings = list(weights.warnings)
    for j, m in enumerate(ratings.methods):
        vals = np.array([ratings.row(r)[j] for r in rows])
        ws = np.array([weights.weights[r] for r in rows])
        totals[m] = float((vals * ws).sum()) if np.all(np.isfinite(vals)) else float("nan")
    missing = [r for r in rows if np.any(~np.isfinite(ratings.row(r)))]
    if missing:
        why = "; ".join(
            f"{r}: " + ", ".join(f"{m} {ratings.reason(r, m)}" for m in ratings.methods if ratings.reason(r, m))
            for r in missing
        )
        warnings.append(f"rows missing for some methods ({why}); their totals are missing")
    best = {r: _best(dict(zip(ratings.methods, ratings.row(r), strict=True))) for r in rows}
    overall = _best(totals)
    if sum(np.isfinite(v) for v in totals.values()) == 1:
        warnings.append("only one method has a total; no winner is named (there is nothing to compare it with)")
    return ScoreResult(
        weights,
        ratings,
        rows,
        totals,
        best,
        overall[0] if len(overall) == 1 else (" = ".join(overall) if overall else None),
        warnings,
    )


@dataclass
class RowComparison:
    row: str
    ours: dict[str, float]
    reference: dict[str, float]
    tau: float | None
    agrees: bool
    swapped: list[tuple[str, str]]
    missing: bool = False  # no method of ours has this row (its experiments have not been run)
    too_few: bool = False  # fewer than two methods rated in both: no order to compare


def compare(ours: RatingsTable, reference: RatingsTable, rows: list[str]) -> list[RowComparison]:
    """Row by row: do the two tables order the common methods the same way? Kendall's tau over the
    methods both tables rate, and the pairs whose order differs (a tie on one side counts as differing).
    A row that fewer than two common methods are rated in is not compared (a lone method always
    "agrees"), and never counts as agreeing."""
    common = [m for m in ours.methods if m in reference.methods]
    out = []
    for row in rows:
        a = {m: float(ours.row(row)[ours.methods.index(m)]) for m in common}
        b = {m: float(reference.row(row)[reference.methods.index(m)]) for m in common}
        both = [m for m in common if np.isfinite(a[m]) and np.isfinite(b[m])]
        swapped = []
        for i, m in enumerate(both):
            for n in both[i + 1 :]:
                if np.sign(a[m] - a[n]) != np.sign(b[m] - b[n]):
                    swapped.append((m, n))
        tau = None
        if len(both) >= 2:
            from scipy.stats import kendalltau  # here: importing scipy.stats costs about a second

            t = kendalltau([a[m] for m in both], [b[m] for m in both]).statistic
            tau = None if not np.isfinite(t) else float(t)
        too_few = 0 < len(both) < 2
        out.append(
            RowComparison(row, a, b, tau, len(both) >= 2 and not swapped, swapped, missing=not both, too_few=too_few)
        )
    return out
