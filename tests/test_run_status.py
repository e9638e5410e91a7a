"""What a run's status says: a phase that the experiment needs to end by its trigger and that ended at its
cap makes the run ``incomplete`` (with the phase and the reason), a relaxation at its cap ``capped``; a cap
that is part of the protocol changes nothing; a half-written file is ``partial``; the final state is
always a frame; settings that make a trigger impossible are config errors."""

from __future__ import annotations

import json

import pytest
import xarray as xr
from typer.testing import CliRunner

from conftest import FAST_RELAXATION
from sphbench.cli import app
from sphbench.errors import ConfigError
from sphbench.protocol import Phase, Trigger
from sphbench.results.recompute import recompute
from sphbench.run.resolve import resolve
from sphbench.run.session import execute
from sphbench.run.stability import Bounds, classify
from sphbench.store import is_partial, read_run, stored_run
from sphbench_experiments.tangential import TangentialSingle

#: the phases each experiment needs to end by their trigger (documented in the experiments' docstrings)
MUST_TRIGGER = {
    "no_motion_single": [],
    "no_motion_sheet": [],
    "no_motion_bulk": [],
    "tangential_single": ["push"],
    "tangential_sheet": ["push"],
    "tangential_bulk": [],
    "normal_single": ["approach"],
    "normal_sheet": ["approach"],
    "normal_bulk": ["approach"],
    "corner_single": ["push", "coast"],
    "corner_sheet": ["push", "coast"],
    "corner_bulk": [],
    "usecase_sloshing": [],
    "usecase_pouring": [],
}


def raw_config(experiment: str, boundary: str = "pm", **extra) -> dict:
    raw = {
        "solver": "dfsph",
        "boundary": boundary,
        "experiment": experiment,
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
    }
    raw.update(extra)
    return raw


def test_each_experiment_declares_the_phases_that_must_end_by_their_trigger(registry):
    from sphbench.config import PhysicsConfig

    assert set(MUST_TRIGGER) == set(registry.names("experiments"))
    for name, expected in MUST_TRIGGER.items():
        cls = registry.load("experiments", name)
        exp = cls(cls.Config())
        protocol = exp.protocol(PhysicsConfig(), exp.default_variant())
        assert [ph.name for ph in protocol.phases if ph.must_trigger] == expected, name


def test_must_trigger_needs_a_trigger():
    with pytest.raises(ValueError, match="must_trigger but no trigger"):
        Phase(name="flow", duration=1.0, must_trigger=True)


@pytest.fixture
def unreachable_push(monkeypatch):
    """tangential_single with a push whose trigger cannot fire (50 m/s within a 0.05 s cap)."""
    real = TangentialSingle.protocol

    def protocol(self, physics, variant):
        p = real(self, physics, variant)
        phases = tuple(
            ph.model_copy(update={"until": Trigger(probe="v_mean_x", op=">=", value=50.0), "max_duration": 0.05})
            if ph.name == "push"
            else ph
            for ph in p.phases
        )
        return p.model_copy(update={"phases": phases})

    monkeypatch.setattr(TangentialSingle, "protocol", protocol)


def test_a_push_that_ends_at_its_cap_makes_the_run_incomplete(unreachable_push, registry, tmp_path):
    result = execute(
        resolve(raw_config("tangential_single", tangential_single={"measure_time": 0.02}), registry, tmp_path)
    )
    assert result.status == "incomplete"
    ds = read_run(result.path)
    a = ds.attrs
    assert a["status"] == "incomplete" and a["unreached_phase"] == "push"
    reason = a["unreached_reason"]
    assert reason.startswith("push: v_mean_x = ") and "after the 0.05 s cap" in reason
    assert "needs v_mean_x >= 50 m/s" in reason
    push = next(p for p in json.loads(a["phases"]) if p["name"] == "push")
    assert push["capped"] and push["duration"] == pytest.approx(0.05)
    # the 0.05 s push at 10 m/s^2 reached about 0.5 m/s: the reason reports the probe's value at the cap
    assert 0.3 < float(reason.split("v_mean_x = ")[1].split()[0]) < 0.6
    # metrics are still computed and stored, but the status says what happened
    assert result.summary["metrics"] and result.summary["unreached_phase"] == "push"
    # a stored incomplete run is a finished result: reused, not recomputed
    assert stored_run(result.path, a["config_hash"], json.loads(a["versions"])) is not None
    # stress classifies it degraded by the same detector name as the status
    c = classify(ds, Bounds(), registry=registry)
    assert c.state == "degraded" and c.detector == "incomplete" and "push" in c.reason
    # ... and the run file says the same (what run and matrix print)
    assert a["stability"] == "degraded" and a["stability_detectors"].split(",")[0] == "incomplete"
    assert result.summary["stability_reason"] == c.reason
    assert classify(ds, Bounds(incomplete=False), registry=registry).detector != "incomplete"
    # metrics of an incomplete run can be recomputed (a partial file's cannot)
    assert not recompute(result.path, registry, write=False).skipped


def test_run_prints_an_incomplete_status_with_its_reason(unreachable_push, tmp_path):
    args = [
        "run",
        "--solver",
        "dfsph",
        "--boundary",
        "pm",
        "--exp",
        "tangential_single",
        "--device",
        "cpu",
        "--out",
        str(tmp_path),
        "--set",
        "tangential_single.measure_time=0.02",
    ]
    for key, value in FAST_RELAXATION.items():
        args += ["--set", f"relaxation.{key}={value}"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "incomplete: push: v_mean_x = " in res.output
    assert "stability: degraded: incomplete: push" in res.output
    quiet = CliRunner().invoke(app, [*args, "--quiet"])
    assert quiet.exit_code == 0 and "incomplete: push: v_mean_x" in quiet.output


def test_matrix_counts_incomplete_runs_on_their_own(unreachable_push, tmp_path):
    args = [
        "matrix",
        "--exp",
        "tangential_single",
        "--variants",
        "generic",
        "--solvers",
        "dfsph",
        "--boundaries",
        "pm",
        "--device",
        "cpu",
        "--out",
        str(tmp_path),
        "--workers",
        "1",
        "--set",
        "tangential_single.measure_time=0.02",
    ]
    for key, value in FAST_RELAXATION.items():
        args += ["--set", f"relaxation.{key}={value}"]
    res = CliRunner().invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    row = json.loads(res.stdout)[0]
    assert row["status"] == "incomplete" and row["reason"].startswith("push: v_mean_x = ")
    assert "1 of 1 runs were incomplete" in res.stderr
    again = CliRunner().invoke(app, [*args, "--json"])  # reused, and still counted
    assert json.loads(again.stdout)[0]["status"] == "skipped-incomplete"
    assert "1 of 1 runs were incomplete" in again.stderr


def test_a_cap_that_is_part_of_the_protocol_leaves_the_run_ok_and_the_final_state_is_a_frame(registry, tmp_path):
    # normal_single's contact phase stops an impact still in contact after contact_time (the paper's "or
    # for 1 s if it stays in interaction distance"): with PM the particle stays, the phase ends at its cap,
    # and the run is ok. Frames every 0.5 s: every impact ends before the first one is due, so the metrics
    # read the final frame that the run session always takes.
    raw = raw_config(
        "normal_single", normal_single={"grid": 2, "contact_time": 0.05}, recording={"snapshot_interval": 0.5}
    )
    result = execute(resolve(raw, registry, tmp_path))
    ds = read_run(result.path)
    contact = next(p for p in json.loads(ds.attrs["phases"]) if p["name"] == "contact")
    assert contact["capped"]
    assert result.status == "ok" and ds.attrs["unreached_phase"] == "" and ds.attrs["unreached_reason"] == ""
    assert ds.sizes["frame_time"] == 1
    assert float(ds["frame_time"].values[-1]) == pytest.approx(ds.attrs["simulated_time_s"])
    assert "vz_mean" in result.summary["metrics"]
    # run, matrix and stress tell one story about the file: the stored class is classify's at the defaults
    c = classify(ds, Bounds(), registry=registry)
    assert ds.attrs["stability"] == c.state and ds.attrs["stability_reason"] == c.reason


def test_a_relaxation_at_its_cap_is_capped_with_its_reason(registry, tmp_path):
    # |rel| < 1e-12 held for 0.02 s: a settling particle never meets it within the 0.06 s cap
    relaxation = dict(FAST_RELAXATION, sign="abs", delta=1e-12, max_time=0.06)
    result = execute(resolve(raw_config("no_motion_single", relaxation=relaxation), registry, tmp_path))
    a = read_run(result.path).attrs
    assert result.status == "capped" and a["unreached_phase"] == "relax"
    assert a["unreached_reason"].startswith("relax: not relaxed within the 0.06 s cap (relaxation.max_time)")
    assert "|rel| = " in a["unreached_reason"] and "needs |rel| < 1e-12" in a["unreached_reason"]


def test_partial_files_are_known_by_status_and_by_name(tmp_path):
    assert is_partial({"status": "partial"})
    assert not is_partial({"status": "incomplete"}, tmp_path / "run.nc")  # a finished run
    # a partial file of an earlier version was marked "incomplete": its name still tells
    assert is_partial({"status": "incomplete"}, tmp_path / "run.nc.partial")


def test_an_old_partial_file_is_not_recomputed(registry, tmp_path):
    from sphbench.store import SCHEMA_VERSION

    path = tmp_path / "run.nc.partial"
    xr.Dataset(
        attrs={
            "schema_version": SCHEMA_VERSION,
            "experiment": "no_motion_single",
            "variant": "generic",
            "solver": "dfsph",
            "boundary": "pm",
            "status": "incomplete",
            "config": "{}",
            "config_hash": "h",
            "versions": "{}",
            "device_name": "cpu",
        }
    ).to_netcdf(path, engine="netcdf4")
    assert recompute(path, registry, write=False).skipped.startswith("status incomplete: a partial run file")
    shown = CliRunner().invoke(app, ["show", str(path), "--json"])
    assert shown.exit_code == 0 and json.loads(shown.stdout)["status"] == "partial"


@pytest.mark.parametrize(
    "experiment,table,values,field",
    [
        ("corner_single", "corner_single", {"speed_tolerance": 1.0}, "corner_single.speed_tolerance = 1.0 m/s"),
        ("tangential_single", "tangential_single", {"speed_tolerance": 1.5}, "tangential_single.speed_tolerance"),
        ("corner_sheet", "corner_sheet", {"speed_tolerance": 1.0}, "corner_sheet.speed_tolerance"),
        ("normal_single", "dfsph", {"density_min_iterations": 101}, "dfsph.density_min_iterations = 101"),
        (
            "normal_single",
            "dfsph",
            {"divergence_min_iterations": 7, "divergence_max_iterations": 6},
            "dfsph.divergence_min_iterations = 7",
        ),
    ],
)
def test_a_setting_that_makes_a_trigger_impossible_is_a_config_error(
    experiment, table, values, field, registry, tmp_path
):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")) as err:
        resolve(raw_config(experiment, **{table: values}), registry, tmp_path)
    assert "allowed" in str(err.value) or "less than" in str(err.value)
    assert not any(tmp_path.iterdir())  # nothing written


def test_iisph_min_sweeps_above_max_is_a_config_error_with_exit_2(tmp_path):
    res = CliRunner().invoke(
        app,
        [
            "run",
            "--solver",
            "iisph",
            "--boundary",
            "pm",
            "--exp",
            "normal_single",
            "--device",
            "cpu",
            "--out",
            str(tmp_path),
            "--set",
            "iisph.min_iterations=20",
            "--set",
            "iisph.max_iterations=10",
        ],
    )
    assert res.exit_code == 2
    assert "iisph.min_iterations = 20 is above max_iterations = 10" in res.output
    assert "allowed: min_iterations <= max_iterations" in res.output


@pytest.mark.parametrize(
    "setting",
    ["iisph.min_iterations=1000000", "dfsph.density_min_iterations=5000", "dfsph.divergence_min_iterations=1001"],
)
def test_a_minimum_of_sweeps_too_large_to_capture_is_refused_before_any_work(tmp_path, setting):
    """The sweeps before the minimum are issued one by one into the captured step: a huge minimum would build
    a graph of that many launches (minutes, gigabytes) instead of failing."""
    solver = setting.split(".")[0]
    res = CliRunner().invoke(
        app,
        [
            "run",
            "--solver",
            solver,
            "--boundary",
            "pm",
            "--exp",
            "normal_single",
            "--device",
            "cpu",
            "--out",
            str(tmp_path),
            "--set",
            setting,
        ],
    )
    assert res.exit_code == 2 and "less than or equal to 1000" in res.output
    assert not any(tmp_path.iterdir())


def test_the_reason_names_every_unreached_phase_and_how_many_worlds_missed_it():
    from sphbench.config import PhysicsConfig, RunConfig
    from sphbench.run.outcome import unreached
    from sphbench.run.state import WorldState
    from sphbench_experiments.corner import CornerSingle, CornerSingleConfig

    protocol = CornerSingle(CornerSingleConfig()).protocol(PhysicsConfig(), "")
    cfg = RunConfig(solver="dfsph", boundary="pm", experiment="corner_single")
    names, units, long_names = ["v_mean_x", "wall_contact"], ["m/s", "1"], ["mean x velocity", "wall contact"]

    def rec(name, capped=False, ended=True):
        return {"name": name, "capped": capped, **({"end_step": 1} if ended else {})}

    done = [rec("relax"), rec("push"), rec("coast"), rec("impact")]
    stuck = [rec("relax"), rec("push", capped=True), rec("coast", capped=True), rec("impact")]
    never = [rec("relax"), rec("push", ended=False)]  # the run ended in the push: coast never began
    w = WorldState(capped_probe={1: 2e-4, 2: 0.0})
    status, phase, reason = unreached(
        protocol,
        [done, stuck, never],
        [WorldState(), w, WorldState()],
        [0, 3, 4],
        5,
        cfg,
        False,
        names,
        units,
        long_names,
    )
    assert status == "incomplete" and phase == "push"
    push, coast = reason.split("; coast: ")
    assert push == (
        "push: v_mean_x = 0.0002 m/s after the 2 s cap, needs v_mean_x >= 0.99 m/s (mean x velocity) "
        "(2 of 5 worlds; shown: world 3)"
    )
    assert coast.startswith("wall_contact = 0 after the 4 s cap, needs wall_contact >= 0.5 (wall contact)")
    assert coast.endswith("(2 of 5 worlds; shown: world 3)")
    assert unreached(protocol, [done], [WorldState()], [0], 1, cfg, False, names, units, long_names) == ("", "", "")
    relax_capped = [rec("relax", capped=True), *done[1:]]
    status, phase, reason = unreached(
        protocol, [relax_capped], [WorldState()], [0], 1, cfg, False, names, units, long_names
    )
    assert (status, phase) == ("capped", "relax") and reason.startswith("relax: not relaxed within the 300 s cap")
    assert "needs rel < 0.05 held for 5 s" in reason  # the paper's signed form, the default
