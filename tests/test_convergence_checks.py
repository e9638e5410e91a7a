"""benchmarks/convergence_checks.py: every variant column it runs is a valid config that changes what it says it
changes (a renamed key or a no-op setting would make a column silently equal the default), and its score table
follows the shipped rule (b > 0 unreasonable)."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from sphbench.config import apply_override, build_run_config, parse_override
from sphbench.registry import Registry
from sphbench.results.ratings import load_measures

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "convergence_checks.py"
spec = importlib.util.spec_from_file_location("convergence_checks", SCRIPT)
cc = importlib.util.module_from_spec(spec)
sys.modules.setdefault("convergence_checks", cc)  # dataclasses look their module up while the file runs
spec.loader.exec_module(cc)
REGISTRY = Registry()


def config_of(exp: str, variant: str, solver: str, settings: tuple[str, ...]) -> dict:
    raw = {"solver": solver, "boundary": "pm", "experiment": exp}
    if variant:
        raw["variant"] = variant
    for item in settings:
        path, value = parse_override(item)
        apply_override(raw, path, value)
    classes = [
        REGISTRY.load(kind, name) for kind, name in (("solvers", solver), ("boundaries", "pm"), ("experiments", exp))
    ]
    return build_run_config(raw, *classes, REGISTRY.all_names()).normalized()


def changed(a: dict, b: dict, prefix: str = "") -> set[str]:
    """Dotted keys whose values differ between two normalized configs."""
    out = set()
    for key in set(a) | set(b):
        x, y = a.get(key), b.get(key)
        if isinstance(x, dict) and isinstance(y, dict):
            out |= changed(x, y, f"{prefix}{key}.")
        elif x != y:
            out.add(f"{prefix}{key}")
    return out


@pytest.mark.parametrize("exp", sorted(cc.CHECKS))
@pytest.mark.parametrize("solver", sorted(cc.TIGHT))
def test_every_column_is_a_valid_config_that_changes_exactly_its_settings(exp, solver):
    check = cc.CHECKS[exp]
    variant = check.variants[0]
    default = config_of(exp, variant, solver, check.base)
    for column in cc.COLUMNS[1:]:
        settings = cc.variant_settings(check, solver, column)
        if settings is None:
            continue
        keys = {item.split("=", 1)[0] for item in settings}
        # the tolerance column also raises the sweep caps; every key it names must move, none other
        moved = changed(config_of(exp, variant, solver, check.base + settings), default)
        assert moved == keys, (column, moved, keys)
    # the metrics it reads are ones the experiment's runs have: checked on the run files by the script, here
    # only that each check names at least one rated metric of configs/measures.toml
    rated = {m for measure in load_measures().measure if measure.experiment == exp for m in measure.metrics}
    assert rated & set(check.metrics), (exp, rated)


def test_scores_follow_the_shipped_rule_with_b_above_zero_unreasonable():
    scored = cc.scores({"dfsph+pm": 0.003, "dfsph+pb": -28.0, "dfsph+mls": 0.003}, "zero+", set())
    assert scored == {"dfsph+pm": -6.0, "dfsph+pb": 6.0, "dfsph+mls": -6.0}
    flipped = cc.scores({"dfsph+pm": -0.002, "dfsph+pb": -28.0, "dfsph+mls": -0.002}, "zero+", set())
    assert flipped == {"dfsph+pm": 6.0, "dfsph+pb": 1.0, "dfsph+mls": 6.0}
    assert cc.text(scored) == "D pm -6 pb 6 mls -6"


def test_relative_change_and_order():
    assert cc.rel_change(1.1, 1.0) == pytest.approx(0.1)
    assert math.isinf(cc.rel_change(1.0, 0.0)) and cc.rel_change(0.0, 0.0) == 0.0
    assert math.isnan(cc.rel_change(math.nan, 1.0))
    assert cc.order({"pm": 0.03, "pb": 1e-4, "mls": 0.0301}, "min") == "pb<mls=pm"
    assert cc.order({"pm": 0.003, "pb": -28.0}, "zero+") == "pb<pm"
