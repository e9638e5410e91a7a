"""The rating rule on synthetic measures, against scores computed by hand.

dense (default, 5 %): worst to best, values within the relative tolerance of their neighbour are one
group (chained); K groups score evenly spaced from 1 to N (one group: N); unreasonable groups on
[-N, -1] (one group: -1); an unstable run -N. mean_rank (1 %): evenly spaced by rank, ties share the mean.
"""

from pathlib import Path

import numpy as np
import pytest

from sphbench.ratings import MEASURES_FILE, MeasuresConfig, MeasureSpec, RunRecord, load_measures, ratings_from_runs
from sphbench.ratings import score_measure as rate


def dense(values, direction="min", n=None, **kw):
    return rate(values, direction, n or len(values), kw.pop("tol", 0.05), rule="dense", **kw)


def mean_rank(values, direction="min", n=None, **kw):
    return rate(values, direction, n or len(values), kw.pop("tol", 0.01), rule="mean_rank", **kw)


def test_n2_order_tie_and_a_single_value():
    assert dense({"A": 1.0, "B": 2.0}) == {"A": 2.0, "B": 1.0}
    assert dense({"A": 1.0, "B": 1.04}) == {"A": 2.0, "B": 2.0}  # within 5 %: one group scores N
    assert dense({"A": 1.0, "B": None}) == {"A": 2.0}  # not run: no score


def test_n3_a_tie_at_the_bottom():
    # worst to best: A 2.05 ~ C 2.0 (|0.05| <= 5 % of 2.05), then B; K = 2 groups on [1, 3]
    values = {"A": 2.05, "B": 1.0, "C": 2.0}
    assert dense(values) == {"A": 1.0, "C": 1.0, "B": 3.0}
    # mean_rank with the same tolerance: positions 1, 2, 3; A and C share 1.5
    assert mean_rank(values, tol=0.05) == {"A": 1.5, "C": 1.5, "B": 3.0}


def test_n4_the_two_rules_differ_on_a_tie_at_the_top():
    values = {"A": 4.0, "B": 1.0, "C": 1.02, "D": 1.01}  # C, D, B chained within 5 %
    assert dense(values) == {"A": 1.0, "B": 4.0, "C": 4.0, "D": 4.0}
    assert mean_rank(values, tol=0.05) == {"A": 1.0, "B": 3.0, "C": 3.0, "D": 3.0}  # mean of 2, 3, 4


def test_n5_unreasonable_values_score_on_minus_n_to_minus_1():
    # closer to zero is better; positive values are unreasonable. Reasonable: A (|-0.5|) worse than B.
    # Unreasonable, worst first: D 0.8, then E 0.21 ~ C 0.2 (0.01 <= 5 % of 0.21): two groups on [-5, -1]
    values = {"A": -0.5, "B": -0.1, "C": 0.2, "D": 0.8, "E": 0.21}
    assert dense(values, "zero", unreasonable="positive") == {"A": 1.0, "B": 5.0, "D": -5.0, "E": -1.0, "C": -1.0}
    assert mean_rank(values, "zero", unreasonable="positive", tol=0.05) == {
        "A": 1.0, "B": 5.0, "D": -5.0, "E": -2.0, "C": -2.0}


def test_n6_ties_chain_through_neighbours():
    # 1.00 ~ 1.04 ~ 1.08 (each within 5 % of its neighbour, though 1.00 and 1.08 differ by 7.4 %)
    values = {"A": 1.00, "B": 1.04, "C": 1.08, "D": 1.5, "E": 2.0, "F": 3.0}
    s = dense(values)
    assert s["F"] == 1.0 and s["E"] == pytest.approx(8 / 3) and s["D"] == pytest.approx(13 / 3)
    assert s["A"] == s["B"] == s["C"] == 6.0


def test_n7_larger_is_better_and_an_unstable_run_scores_minus_n():
    values = {"A": 10.0, "B": 20.0, "C": 30.0, "D": 40.0, "E": 50.0, "F": 60.0, "G": 70.0}
    s = dense(values, "max", unstable={"G"})
    assert s == pytest.approx({"A": 1.0, "B": 2.2, "C": 3.4, "D": 4.6, "E": 5.8, "F": 7.0, "G": -7.0})
    assert "G" not in dense(values, "max", unstable={"G"}, unstable_policy="missing")


def test_n8_one_group_each_side():
    values = {m: 0.0 for m in "ABCDEFG"} | {"H": 5.0}
    s = dense(values, "zero", unreasonable="positive")
    assert all(s[m] == 8.0 for m in "ABCDEFG") and s["H"] == -1.0


@pytest.mark.parametrize("n", range(2, 9))
def test_distinct_values_span_1_to_n_evenly_for_any_n(n):
    values = {f"M{k}": float(2**k) for k in range(n)}  # every neighbour differs by 100 %
    s = dense(values)
    assert [s[f"M{k}"] for k in range(n)] == pytest.approx(list(np.linspace(n, 1, n)))
    assert mean_rank(values) == pytest.approx(s)  # no ties: the rules agree


def test_the_shipped_rule_is_dense_at_5_percent_and_mean_rank_stays_available():
    shipped = load_measures(MEASURES_FILE)
    assert shipped.rule == "dense" and shipped.tolerance == 0.05
    assert MeasuresConfig(rule="mean_rank").tolerance == 0.01
    spec = MeasureSpec(experiment="no_motion_single", metrics=["m"], direction="min", rows=["no_motion.single"])
    records = [RunRecord("no_motion_single", "", m, "ok", "t", {"m": v}, Path("x"))
               for m, v in (("A", 4.0), ("B", 1.0), ("C", 1.02), ("D", 1.01))]
    by_rule = {rule: ratings_from_runs(records, MeasuresConfig(rule=rule, tie_tolerance=0.05, measure=[spec]))
               for rule in ("dense", "mean_rank")}
    order = by_rule["dense"].methods
    assert dict(zip(order, by_rule["dense"].row("no_motion.single"), strict=True)) == {
        "A": 1.0, "B": 4.0, "C": 4.0, "D": 4.0}
    assert dict(zip(order, by_rule["mean_rank"].row("no_motion.single"), strict=True)) == {
        "A": 1.0, "B": 3.0, "C": 3.0, "D": 3.0}
    assert "rule dense" in by_rule["dense"].description


@pytest.mark.parametrize("row", ["no_motion.single", "corner.single", "normal.single"])
def test_dense_ranking_reproduces_the_papers_two_group_rows(row):
    # In the published Table 8 these rows hold two tie groups of the six methods (scores 1 and 6 only).
    # One measure with the same split gives exactly the published row under dense ranking, and not
    # under shared mean ranks (which would give 2.5 and 5.5 for a 4-2 split).
    from sphbench.ratings import reference_ratings

    ref = reference_ratings()
    published = dict(zip(ref.methods, ref.row(row), strict=True))
    assert set(published.values()) == {1.0, 6.0}
    values = {m: (0.0 if s == 6.0 else 1.0) for m, s in published.items()}  # best group: value 0 (min)
    assert dense(values) == published
    assert set(mean_rank(values).values()) != {1.0, 6.0}
