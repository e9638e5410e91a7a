"""Rating tables, weights and use-case scores (Akhunov et al. 2023, rating tables)."""

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sphbench.cli import app
from sphbench.errors import ConfigError
from sphbench.results.ratings import (
    ALL_ROWS,
    MeasuresConfig,
    MeasureSpec,
    RunRecord,
    load_ratings,
    ratings_from_runs,
    reference_ratings,
    score_measure,
)
from sphbench.results.score import Weights, compare, load_weights, score
from sphbench.shipped import RATINGS, WEIGHTS_DIR

SHALLOW = WEIGHTS_DIR / "shallow.toml"
POURING = WEIGHTS_DIR / "pouring.toml"
REFERENCE = RATINGS["reference"]
runner = CliRunner()


def test_reference_table_is_the_papers_table_8():
    ref = load_ratings(REFERENCE)
    assert ref.methods == ["PM+IISPH", "PM+DFSPH", "PB+IISPH", "PB+DFSPH", "MLS+IISPH", "MLS+DFSPH"]
    assert list(ref.row("tangential.single")) == [-6, -6, 3, 3, -6, -6]
    assert ref.row("corner.bulk")[4] == 4.5 and "Akhunov" in ref.citation
    assert np.isfinite(ref.values).all() and ref.values.shape == (12, 6)


@pytest.mark.parametrize(
    "weights, totals, winner",
    [
        (SHALLOW, [4.40, 4.00, 5.60, 4.20, 2.43, 2.03], "PB+IISPH"),
        (POURING, [2.20, 3.20, 3.80, 3.52, 5.02, 5.72], "MLS+DFSPH"),
    ],
)
def test_published_use_cases(weights, totals, winner):
    result = score(load_weights(weights), reference_ratings())
    assert [round(result.totals[m], 2) for m in result.ratings.methods] == totals
    assert result.winner == winner


def test_score_cli_json(tmp_path):
    out = runner.invoke(app, ["score", "--weights", str(SHALLOW), "--ratings", str(REFERENCE), "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.output)
    assert doc["winner"] == "PB+IISPH" and doc["totals"]["PB+IISPH"] == pytest.approx(5.6)
    assert doc["best_per_row"]["corner.sheet"] == ["PB+DFSPH"]
    text = runner.invoke(app, ["score", "--weights", str(POURING), "--ratings", str(REFERENCE)])
    assert text.exit_code == 0 and "MLS+DFSPH" in text.output and "winner" in text.output


def write(tmp_path, text: str) -> Path:
    p = tmp_path / "w.toml"
    p.write_text(text)
    return p


def test_weights_are_normalised_with_a_warning(tmp_path):
    w = load_weights(write(tmp_path, 'name = "x"\n[weights]\n"tangential.sheet" = 60\n"corner.sheet" = 40\n'))
    assert w.weights == pytest.approx({"tangential.sheet": 0.6, "corner.sheet": 0.4})
    assert w.warnings and "normalised" in w.warnings[0]
    assert score(w, reference_ratings()).winner == "PB+IISPH"


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "is empty"),
        ('name = "x"\n', "no [weights] table"),
        ('[weights]\n"sideways.sheet" = 1\n', "unknown row 'sideways.sheet'"),
        ('[weights]\n"corner.sheet" = -0.5\n"normal.bulk" = 1.5\n', "negative"),
        ('[weights]\n"corner.sheet" = 0\n', "sum to 0"),
        ('[weights]\n"corner.sheet" = "a lot"\n', "must be a number"),
        ('colour = "blue"\n[weights]\n"corner.sheet" = 1\n', "unknown key"),
    ],
)
def test_bad_weights_are_clear_errors(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_weights(write(tmp_path, text))
    out = runner.invoke(app, ["score", "--weights", str(tmp_path / "w.toml"), "--ratings", str(REFERENCE)])
    assert out.exit_code == 2 and "Traceback" not in out.output


def test_score_measure_mean_rank_ranks_ties_and_unreasonable_values():
    # the rank rule, kept as an option (tests/test_rating_rule.py covers the linear default); fixed scale:
    # four values sit at 1, 8/3, 13/3, 6; C and D tie within 1 % and share the mean of theirs
    s = score_measure({"A": 3.0, "B": 1.0, "C": 2.0, "D": 2.01}, "min", tie_tolerance=0.01, rule="mean_rank")
    assert s == pytest.approx({"A": 1.0, "C": 3.5, "D": 3.5, "B": 6.0})
    # closer to zero is better; positive values are unreasonable and score in [-6, -1]
    s = score_measure({"A": -0.5, "B": -0.1, "C": 0.2, "D": 0.8}, "zero", unreasonable="positive", rule="mean_rank")
    assert s == {"B": 6.0, "A": 1.0, "C": -1.0, "D": -6.0}
    # larger is better, a single reasonable value beside an unstable run scores 6, a missing one nothing,
    # the unstable one -6; left out as 'missing', one method is left: not rated
    s = score_measure({"A": 2.0, "B": None, "C": 5.0}, "max", unstable={"C"}, rule="mean_rank")
    assert s == {"A": 6.0, "C": -6.0}
    s = score_measure({"A": 2.0, "C": 5.0}, "max", unstable={"C"}, unstable_policy="missing", rule="mean_rank")
    assert s == {}
    # three tied values: mean_rank shares the mean of their positions, dense gives the group one score
    tied = {"A": 1.0, "B": 1.005, "C": 1.008, "D": 9.0}
    assert score_measure(tied, "min", 0.01, rule="mean_rank")["A"] == pytest.approx(13 / 3)
    assert score_measure(tied, "min", 0.01, rule="dense")["A"] == 6.0


def rec(exp, variant, method, status="ok", phase="", **metrics):
    return RunRecord(exp, variant, method, status, "t", metrics, Path("x"), unreached_phase=phase)


def test_ratings_from_runs_average_measures_and_leave_missing_rows_missing():
    measures = MeasuresConfig(
        tie_tolerance=0.0,
        measure=[
            MeasureSpec(
                experiment="no_motion_single", metrics=["m1", "m2"], direction="min", rows=["no_motion.single"]
            ),
            MeasureSpec(experiment="no_motion_sheet", metrics=["m1"], direction="min", rows=["no_motion.sheet"]),
        ],
    )
    records = [
        rec("no_motion_single", "", "PM+IISPH", m1=1.0, m2=4.0),
        rec("no_motion_single", "", "PB+IISPH", m1=2.0, m2=3.0),
        rec("no_motion_single", "", "MY+SOLVER", m1=3.0, m2=1.0),  # a plugin method joins the ranking
        rec("no_motion_sheet", "ring1", "PM+IISPH", m1=1.0),
        rec("no_motion_sheet", "ring1", "PB+IISPH", m1=2.0),
    ]
    table = ratings_from_runs(records, measures)
    assert table.methods == ["PM+IISPH", "PB+IISPH", "MY+SOLVER"]
    # linear: m1 PM 6, PB 1 + 5 (3 - 2) / 2 = 3.5 -> 4, MY 1; m2 MY 6, PB 1 + 5 (4 - 3) / 3 = 2.67 -> 3, PM 1
    np.testing.assert_allclose(table.row("no_motion.single"), [(6 + 1) / 2, (4 + 3) / 2, (1 + 6) / 2])
    sheet = table.row("no_motion.sheet")
    assert sheet[0] == 6.0 and sheet[1] == 1.0 and np.isnan(sheet[2])  # not run: missing, not zero
    assert table.reason("no_motion.sheet", "MY+SOLVER") == "not run"
    assert np.isnan(table.row("corner.bulk")).all()
    text = table.to_toml()
    assert "nan" in text and '"no_motion.single"' in text


MEASURE = MeasuresConfig(
    measure=[
        MeasureSpec(experiment="normal_sheet", metrics=["vz_after"], direction="min", rows=["normal.sheet"]),
        MeasureSpec(experiment="no_motion_sheet", metrics=["D_rel_mean"], direction="min", rows=["no_motion.sheet"]),
    ]
)


def test_runs_that_did_not_reach_a_phase_or_ended_in_error_are_never_rated(tmp_path):
    records = [
        rec("normal_sheet", "", "PM+IISPH", vz_after=0.26),
        rec("normal_sheet", "", "PB+IISPH", vz_after=0.20),
        # its push never reached the target speed: a value is there, but it must not be scored
        rec("normal_sheet", "", "MLS+IISPH", "incomplete", "push", vz_after=0.01),
        rec("no_motion_sheet", "ring1", "PM+IISPH", D_rel_mean=1.0),
        rec("no_motion_sheet", "ring1", "PB+IISPH", D_rel_mean=2.0),
        rec("no_motion_sheet", "ring1", "MLS+IISPH", "capped", D_rel_mean=0.5),  # no phase named: relax
        rec("no_motion_sheet", "ring2", "PM+IISPH", D_rel_mean=1.0),
        rec("no_motion_sheet", "ring2", "PB+IISPH", "error"),
        rec("no_motion_sheet", "ring2", "MLS+IISPH", D_rel_mean=3.0),
    ]
    table = ratings_from_runs(records, MEASURE)
    got = dict(zip(table.methods, table.row("normal.sheet"), strict=True))
    assert got["PM+IISPH"] == 1.0 and got["PB+IISPH"] == 6.0 and np.isnan(got["MLS+IISPH"])  # ranked without it
    assert table.reason("normal.sheet", "MLS+IISPH") == "did not reach: push"
    assert "MLS+IISPH" not in table.measure_scores["normal_sheet.vz_after"]
    # a row is never scored from part of its runs: ring2 alone would give MLS a score
    assert table.reason("no_motion.sheet", "MLS+IISPH") == "did not reach: relax"
    assert table.reason("no_motion.sheet", "PB+IISPH") == "error"
    assert table.row("no_motion.sheet")[table.methods.index("PM+IISPH")] == 6.0
    # the reasons travel through the ratings file, score's totals and JSON
    (tmp_path / "r.toml").write_text(table.to_toml())
    again = load_ratings(tmp_path / "r.toml")
    assert again.reason("normal.sheet", "MLS+IISPH") == "did not reach: push"
    w = Weights("x", "", {"normal.sheet": 0.5, "no_motion.sheet": 0.5})
    result = score(w, again)
    assert np.isnan(result.totals["MLS+IISPH"]) and np.isnan(result.totals["PB+IISPH"])
    assert any("MLS+IISPH did not reach: push" in m for m in result.warnings)
    assert result.to_json()["not_rated"]["no_motion.sheet"] == {
        "PB+IISPH": "error",
        "MLS+IISPH": "did not reach: relax",
    }


def _run_file(path: Path, boundary: str, status: str, **attrs) -> None:
    import xarray as xr

    from sphbench.store import SCHEMA_VERSION

    config = {"solver": "iisph", "boundary": boundary, "experiment": "normal_sheet", "variant": ""}
    ds = xr.Dataset(
        {"vz_after": ((), 0.2 if boundary == "pb" else 0.3, {"role": "metric", "units": "m/s"})},
        attrs={
            "schema_version": SCHEMA_VERSION,
            "experiment": "normal_sheet",
            "variant": "",
            "solver": "iisph",
            "boundary": boundary,
            "status": status,
            "config": json.dumps(config),
            "config_hash": f"{boundary}00000000000",
            "versions": "{}",
            "created": "t",
            **attrs,
        },
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path, engine="netcdf4")


def test_collect_runs_reads_the_unreached_phase_and_a_stopped_run_as_an_error(tmp_path):
    from sphbench.results.ratings import collect_runs
    from sphbench.results.selection import select_runs

    store = tmp_path / "runs"
    _run_file(store / "a" / "pm.nc", "pm", "ok")
    _run_file(
        store / "a" / "mls.nc",
        "mls",
        "incomplete",
        unreached_phase="push",
        unreached_reason="the mean speed stayed below 0.99 m/s at the cap",
    )
    _run_file(store / "a" / "pb.nc.partial", "pb", "incomplete")  # a run that raised: only its partial file
    _run_file(store / "a" / "pm.nc.partial", "pm", "incomplete")  # finished since: its .nc wins
    records = {r.method: r for r in select_runs(collect_runs(store))}
    assert sorted(records) == ["MLS+IISPH", "PB+IISPH", "PM+IISPH"]
    assert records["MLS+IISPH"].unreached_phase == "push" and "0.99" in records["MLS+IISPH"].unreached_reason
    assert records["PB+IISPH"].status == "error" and records["PM+IISPH"].status == "ok"
    table = ratings_from_runs(list(records.values()), MEASURE)
    assert table.reason("normal.sheet", "PB+IISPH") == "error"
    assert table.reason("normal.sheet", "MLS+IISPH") == "did not reach: push"
    # one method left to rate: the row is not rated, and no star goes to a lone method
    assert table.reason("normal.sheet", "PM+IISPH").startswith("not rated")


def test_compare_finds_agreeing_and_differing_rows():
    ref = reference_ratings()
    ours = reference_ratings()
    ours.values = ours.values.copy()
    ours.values[ALL_ROWS.index("corner.sheet")] = [6, 5, 4, 3, 2, 1]
    rows = ["tangential.sheet", "corner.sheet"]
    result = {c.row: c for c in compare(ours, ref, rows)}
    assert result["tangential.sheet"].agrees and result["tangential.sheet"].tau == pytest.approx(1.0)
    assert not result["corner.sheet"].agrees and ("PM+IISPH", "PB+IISPH") in result["corner.sheet"].swapped
    # a row that only one common method is rated in is not compared, and never 'agrees'
    lone = reference_ratings()
    lone.values = np.full_like(lone.values, np.nan)
    lone.values[ALL_ROWS.index("corner.sheet"), 2] = 6.0
    (c,) = compare(lone, ref, ["corner.sheet"])
    assert c.too_few and not c.agrees and not c.missing
    out = runner.invoke(
        app, ["score", "--weights", str(SHALLOW), "--ratings", str(REFERENCE), "--compare", "reference", "--json"]
    )
    doc = json.loads(out.output)
    assert all(r["agrees"] for r in doc["compare"]["rows"]) and doc["compare"]["reference_winner"] == "PB+IISPH"


def test_ratings_command_from_a_run_store(tmp_path):
    from conftest import FAST_RELAXATION

    runs = tmp_path / "runs"
    fast = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]
    res = runner.invoke(
        app,
        [
            "matrix",
            "--exp",
            "no_motion_single",
            "--solvers",
            "iisph,dfsph",
            "--boundaries",
            "pm,mls",
            "--device",
            "cpu",
            "--out",
            str(runs),
            *fast,
        ],
    )
    assert res.exit_code == 0, res.output
    out = runner.invoke(app, ["ratings", "--runs", str(runs), "--out", str(tmp_path / "reports")])
    assert out.exit_code == 0, out.output
    table = load_ratings(tmp_path / "reports/ratings.toml")
    assert sorted(table.methods) == ["MLS+DFSPH", "MLS+IISPH", "PM+DFSPH", "PM+IISPH"]
    single = table.row("no_motion.single")
    assert np.isfinite(single).all() and single.min() >= 1 and single.max() <= 6  # the fixed scale
    assert np.isnan(table.row("no_motion.bulk")).all()
    assert (tmp_path / "reports/ratings.nc").is_file()
    # a use case whose rows the store holds in part: scored, the missing row's totals missing, with a warning
    part = tmp_path / "part.toml"
    part.write_text('name = "drop and tank"\n[weights]\n"no_motion.single" = 0.5\n"no_motion.bulk" = 0.5\n')
    sc = runner.invoke(app, ["score", "--weights", str(part), "--runs", str(runs), "--json"])
    assert sc.exit_code == 0, sc.output
    doc = json.loads(sc.stdout)
    assert doc["winner"] is None and any("missing" in w for w in doc["warnings"])
    assert all(v is not None for v in doc["rows"]["no_motion.single"].values())
    # one whose rows the store holds none of (pouring: normal.bulk, no_motion.bulk): an error, not a table of
    # missing cells
    none = runner.invoke(app, ["score", "--weights", str(POURING), "--runs", str(runs), "--json"])
    assert none.exit_code == 2 and "nothing to score" in none.output and not none.stdout.strip()
    empty = runner.invoke(app, ["score", "--weights", str(POURING), "--runs", str(tmp_path / "nothing")])
    assert empty.exit_code == 2 and "does not exist" in empty.output


def test_selection_counts_one_config_on_two_devices_once_and_keeps_the_newest():
    from sphbench.results.selection import Selection, matches, select_runs

    def rec(method, solver, boundary, created, config_hash, device="cpu", dt=0.001):
        config = {
            "solver": solver,
            "boundary": boundary,
            "experiment": "no_motion_single",
            "variant": "",
            "device": device,
            "physics": {"time_step": dt},
            solver: {},
            boundary: {},
            "no_motion_single": {},
        }
        return RunRecord(
            "no_motion_single", "", method, "ok", created, {}, Path("x"), config, config_hash, solver, boundary
        )

    cpu = rec("PM+DFSPH", "dfsph", "pm", "2026-01-01", "aaaa1111", "cpu")
    gpu = rec("PM+DFSPH", "dfsph", "pm", "2026-02-01", "bbbb2222", "cuda:0")
    other = rec("PM+IISPH", "iisph", "pm", "2026-01-01", "cccc3333")
    chosen = select_runs([cpu, gpu, other])
    assert sorted(r.config_hash for r in chosen) == ["bbbb2222", "cccc3333"]
    assert len({r.setup for r in chosen}) == 1  # the method tables and the device are not part of the setup
    picked = select_runs([cpu, gpu, other], Selection(prefixes=["aaaa"]))  # one run of PM+DFSPH; IISPH stays
    assert sorted(r.config_hash for r in picked) == ["aaaa1111", "cccc3333"]
    assert matches(cpu, {"physics": {"time_step": 0.001}, "iisph": {"omega": 0.5}})  # unused plugin tables: ignored
    assert not matches(cpu, {"physics": {"time_step": 0.002}})


def test_a_lone_method_gets_no_star_and_is_no_winner():
    table = reference_ratings()
    table.values = np.full_like(table.values, np.nan)
    table.values[ALL_ROWS.index("corner.sheet"), 3] = 6.0
    table.values[ALL_ROWS.index("tangential.sheet"), 3] = 6.0
    result = score(load_weights(SHALLOW), table)
    assert result.best_per_row == {"tangential.sheet": [], "corner.sheet": []}
    assert result.totals["PB+DFSPH"] == pytest.approx(6.0) and result.winner is None
    assert any("only one method has a total" in w for w in result.warnings)
