"""The rating rule on the paper's fixed scale, against scores computed by hand, and against the paper.

linear (default, 15 %): best value 6, worst 1, values within the tolerance of either end share its
score, the rest placed linearly by value and rounded to whole scores; unreasonable values the same on
[-6, -1] (all tied: -6); an unstable run -6; fewer than two methods: not rated. dense (5 %) and
mean_rank (1 %) spread tie groups / ranks evenly over the same fixed 1..6.
"""

from pathlib import Path

import numpy as np
import pytest

from sphbench.results.ratings import (
    ALL_ROWS,
    MEASURES_FILE,
    TOO_FEW,
    MeasuresConfig,
    MeasureSpec,
    RunRecord,
    load_measures,
    paper_records,
    ratings_from_runs,
    reference_ratings,
)
from sphbench.results.ratings import score_measure as rate
from sphbench.results.score import load_weights, score
from sphbench.shipped import WEIGHTS_DIR


def linear(values, direction="min", **kw):
    return rate(values, direction, kw.pop("tol", 0.15), rule="linear", **kw)


def dense(values, direction="min", **kw):
    return rate(values, direction, kw.pop("tol", 0.05), rule="dense", **kw)


def mean_rank(values, direction="min", **kw):
    return rate(values, direction, kw.pop("tol", 0.01), rule="mean_rank", **kw)


def test_linear_places_values_between_the_best_and_the_worst_and_rounds():
    # the paper's Table 6 (sheet): 0.20 and 0.22 tie (10 % < 15 %) at 6; 0.36 is the worst, 1;
    # 0.26: 1 + 5 (0.36 - 0.26) / (0.36 - 0.20) = 4.125 -> 4
    values = {"A": 0.26, "B": 0.26, "C": 0.22, "D": 0.20, "E": 0.36, "F": 0.36}
    assert linear(values) == {"A": 4.0, "B": 4.0, "C": 6.0, "D": 6.0, "E": 1.0, "F": 1.0}
    assert linear(values, integer=False)["A"] == pytest.approx(4.125)
    # larger is better: 1 + 5 (30 - 10) / (50 - 10) = 3.5 -> 4 (half up)
    assert linear({"A": 10.0, "B": 30.0, "C": 50.0}, "max") == {"A": 1.0, "B": 4.0, "C": 6.0}


def test_linear_unreasonable_values_score_on_minus_6_to_minus_1_and_all_tied_is_minus_6():
    # closer to 0 is better; b > 0 is unreasonable. Reasonable: -0.5 worst (1), -0.1 best (6).
    # Unreasonable by size: 0.8 the most unreasonable (-6); 0.21 ~ 0.2 the least (-1)
    values = {"A": -0.5, "B": -0.1, "C": 0.2, "D": 0.8, "E": 0.21}
    assert linear(values, "zero", unreasonable="positive") == {"A": 1.0, "B": 6.0, "C": -1.0, "D": -6.0, "E": -1.0}
    # the paper's tangential single particle: four unreasonable values that tie score -6, the two
    # reasonable ones (tied) 6
    b = {"PM": 0.0339, "MLS": 0.0315, "PB+I": -1.4, "PB+D": -1.4}
    assert linear(b, "zero", unreasonable="positive") == {"PM": -6.0, "MLS": -6.0, "PB+I": 6.0, "PB+D": 6.0}


def test_an_unstable_run_scores_minus_6_or_nothing():
    values = {"A": 1.0, "B": 2.0, "C": 3.0}
    assert linear(values, unstable={"C"}) == {"A": 6.0, "B": 1.0, "C": -6.0}
    assert linear(values, unstable={"C"}, unstable_policy="missing") == {"A": 6.0, "B": 1.0}


@pytest.mark.parametrize("rule", ["linear", "dense", "mean_rank"])
def test_the_scale_is_1_to_6_for_six_methods_and_for_eight(rule):
    for n in (6, 8):
        values = {f"M{k}": float(2**k) for k in range(n)}  # every neighbour differs by 100 %
        s = rate(values, "min", 0.01, rule=rule)
        assert max(s.values()) == 6.0 and min(s.values()) == 1.0, (rule, n, s)
        bad = rate({k: v for k, v in values.items()}, "zero", 0.01, unreasonable="positive", rule=rule)
        assert max(bad.values()) == -1.0 and min(bad.values()) == -6.0, (rule, n, bad)
    # six methods under mean_rank: the ranks 1..6 themselves; eight: steps of 5/7
    six = mean_rank({f"M{k}": float(2**k) for k in range(6)})
    assert sorted(six.values()) == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    eight = mean_rank({f"M{k}": float(2**k) for k in range(8)})
    assert sorted(eight.values()) == pytest.approx(list(np.linspace(1, 6, 8)))


@pytest.mark.parametrize("rule", ["linear", "dense", "mean_rank"])
def test_one_method_is_not_rated(rule):
    assert rate({"A": 1.0}, "min", 0.05, rule=rule) == {}
    assert rate({"A": 1.0, "B": None, "C": float("nan")}, "min", 0.05, rule=rule) == {}
    assert rate({"A": 1.0, "B": 2.0}, "min", 0.05, rule=rule) == {"A": 6.0, "B": 1.0}


def test_a_row_with_one_method_is_not_rated_and_says_so():
    spec = MeasureSpec(experiment="no_motion_single", metrics=["m"], direction="min", rows=["no_motion.single"])
    records = [RunRecord("no_motion_single", "", "PB+IISPH", "ok", "t", {"m": 1.0}, Path("x"))]
    table = ratings_from_runs(records, MeasuresConfig(measure=[spec]))
    assert np.isnan(table.row("no_motion.single")).all()
    assert table.reason("no_motion.single", "PB+IISPH") == TOO_FEW
    assert table.reason("corner.bulk", "PB+IISPH") == "not run"


def test_dense_and_mean_rank_on_the_fixed_scale():
    values = {"A": 4.0, "B": 1.0, "C": 1.02, "D": 1.01}  # C, D, B chained within 5 %
    assert dense(values) == {"A": 1.0, "B": 6.0, "C": 6.0, "D": 6.0}
    # mean_rank: positions 1, 8/3, 13/3, 6; the three tied share the mean of the top three
    assert mean_rank(values, tol=0.05) == pytest.approx({"A": 1.0, "B": 13 / 3, "C": 13 / 3, "D": 13 / 3})
    one_group = {m: 0.0 for m in "ABCDEFG"} | {"H": 5.0}
    s = dense(one_group, "zero", unreasonable="positive")
    assert all(s[m] == 6.0 for m in "ABCDEFG") and s["H"] == -1.0


def test_the_shipped_rule_is_linear_at_15_percent_with_whole_scores():
    shipped = load_measures(MEASURES_FILE)
    assert shipped.rule == "linear" and shipped.tolerance == 0.15 and shipped.integer
    assert MeasuresConfig(rule="mean_rank").tolerance == 0.01 and not MeasuresConfig(rule="dense").integer


#: the rows of Table 8 that the shipped rule and measure map give back exactly from Tables 1-7; the
#: others are not rebuilt by any rule (README, "Ratings")
REBUILT = {"no_motion.single", "normal.single", "normal.sheet", "normal.bulk", "corner.single", "corner.sheet"}


def test_the_papers_tables_through_the_shipped_rule_give_back_table_8():
    ours = ratings_from_runs(paper_records(), load_measures())  # what `sphbench ratings` does with run metrics
    ref = reference_ratings()
    assert ours.methods == ref.methods
    exact = set()
    print("\nrow                 ours                                 minus Table 8")
    for row in ALL_ROWS:
        a = np.round(ours.row(row), 2)
        if np.allclose(a, ref.row(row), atol=0.006):
            exact.add(row)
        print(f"{row:18s}  {' '.join(f'{v:5.2f}' for v in a)}   {' '.join(f'{v:+5.2f}' for v in a - ref.row(row))}")
    assert exact == REBUILT
    for case, winner in (("shallow", "PB+IISPH"), ("pouring", "MLS+DFSPH")):
        w = load_weights(WEIGHTS_DIR / f"{case}.toml")
        assert score(w, ours).winner == score(w, ref).winner == winner


def test_a_ninth_and_tenth_method_leave_the_papers_methods_scale_alone():
    # the case: with two plugin methods in the store PB's 6.00 became 8.00 under an N-wide scale
    records = paper_records()
    extra = [
        RunRecord(
            r.experiment, r.variant, f"X{k}+IISPH", "ok", "", {m: v * (3 + k) for m, v in r.metrics.items()}, r.path
        )
        for k in (1, 2)
        for r in records
        if r.method == "PM+IISPH"
    ]
    six = ratings_from_runs(records, load_measures())
    eight = ratings_from_runs(records + extra, load_measures())
    assert len(eight.methods) == 8
    for table in (six, eight):
        finite = table.values[np.isfinite(table.values)]
        assert finite.max() <= 6.0 and finite.min() >= -6.0
    pb = eight.methods.index("PB+IISPH")
    assert eight.row("no_motion.single")[pb] == six.row("no_motion.single")[six.methods.index("PB+IISPH")] == 6.0
