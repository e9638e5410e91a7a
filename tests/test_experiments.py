"""Every experiment runs end to end at a reduced scale on the CPU, records what its metrics need, and its
stored metrics are what recomputing them from the file gives."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import FAST_RELAXATION
from sphbench.registry import Registry
from sphbench.results.recompute import recompute
from sphbench.run.resolve import resolve
from sphbench.run.session import execute
from sphbench.store import read_run, scalar_metrics

REGISTRY = Registry()

#: reduced scales: (experiment, variant, its parameters, solver, boundary) - every solver and boundary occurs
CASES = [
    ("no_motion_single", "generic", {}, "iisph", "pb"),
    ("no_motion_sheet", "ring1", {}, "dfsph", "mls"),
    ("no_motion_bulk", "", {"paper_count": 98, "measure_time": 0.05}, "iisph", "mls"),
    ("tangential_single", "generic", {"measure_time": 0.2}, "dfsph", "pm"),
    ("tangential_sheet", "ring1", {"measure_time": 0.2}, "iisph", "pm"),
    ("tangential_bulk", "", {"radius": 0.3, "paper_count": 60, "plane_size": 1.6, "release_time": 0.05}, "dfsph", "pb"),
    ("corner_single", "", {"approach": 0.3}, "dfsph", "mls"),
    # PB of this version cannot push the sheet to its speed (the run is incomplete: push at its 2 s cap, see
    # tests/test_catalogue_smoke.py); MLS here until it can, PB runs corner_sheet in the catalogue smoke test
    ("corner_sheet", "", {"section": 0.4, "evaluate_time": 0.05}, "iisph", "mls"),
    (
        "corner_bulk",
        "",
        {"scale": 0.1, "flow_time": 0.1, "impacts": [0.02, 0.04, 0.08], "picture_time": 0.05, "time_scaling": "none"},
        "dfsph",
        "pm",
    ),
    ("normal_single", "", {"grid": 2}, "iisph", "mls"),
    ("normal_sheet", "", {"after_time": 0.05}, "dfsph", "pb"),
    ("normal_bulk", "", {"radius": 0.2, "height": 0.3, "after_time": 0.05}, "iisph", "pm"),
    (
        "usecase_sloshing",
        "",
        {"tank": (0.6, 0.3, 0.4), "half_period": 0.02, "half_waves": 1, "slosh_time": 0.02},
        "dfsph",
        "pb",
    ),
    (
        "usecase_pouring",
        "",
        {"column": (2, 3), "drop_height": 0.1, "glass_radius": 0.3, "glass_height": 0.4, "pour_time": 0.05},
        "iisph",
        "mls",
    ),
]


def run_case(tmp_path, exp, variant, params, solver, boundary):
    raw = {
        "solver": solver,
        "boundary": boundary,
        "experiment": exp,
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        exp: params,
    }
    if variant:
        raw["variant"] = variant
    return execute(resolve(raw, REGISTRY, tmp_path))


@pytest.mark.parametrize("exp,variant,params,solver,boundary", CASES, ids=[c[0] for c in CASES])
def test_every_experiment_runs_and_its_metrics_are_recomputable(tmp_path, exp, variant, params, solver, boundary):
    result = run_case(tmp_path, exp, variant, params, solver, boundary)
    assert result.status in ("ok", "capped"), result.summary.get("unstable_reason")
    ds = read_run(result.path)
    scalars = scalar_metrics(ds)
    assert scalars, "no scalar metrics"
    rated = {m for spec in _measures(exp) for m in spec}
    assert rated <= set(scalars), f"rated metrics missing: {rated - set(scalars)}"
    for name in rated:
        assert np.isfinite(scalars[name][0]), f"{name} is not finite"
    again = recompute(result.path, REGISTRY, write=False)
    assert not again.stale, (again.changed, again.added, again.removed)
    phases = json.loads(ds.attrs["phases"])
    protocol = json.loads(ds.attrs["protocol"])
    assert [p["name"] for p in phases] == [p["name"] for p in protocol["phases"]]


def _measures(exp: str) -> list[list[str]]:
    from sphbench.results.ratings import MEASURES_FILE, load_measures

    return [m.metrics for m in load_measures(MEASURES_FILE).measure if m.experiment == exp]


def test_every_registered_experiment_has_a_reduced_case():
    assert {c[0] for c in CASES} == set(REGISTRY.names("experiments"))


def test_the_push_stops_on_the_exact_step_its_trigger_fires(tmp_path):
    # tangential_single accelerates at 10 m/s^2 (0.01 m/s per step) until the mean x velocity is >= 0.99
    result = run_case(tmp_path, "tangential_single", "generic", {"measure_time": 0.05}, "dfsph", "pm")
    ds = read_run(result.path)
    phase = ds["phase"].values[:, 0]
    vx = ds["v_mean_x"].values[:, 0]
    fired = int(np.nonzero(phase == 2)[0][0])  # the trigger step is the first logged with the next phase
    assert vx[fired] >= 0.99 and vx[fired - 1] < 0.99
    assert vx[fired] - vx[fired - 1] == pytest.approx(0.01, abs=2e-3)  # it was still accelerating
    assert abs(vx[fired + 1] - vx[fired]) < 1e-3  # and the next step is not
    push = json.loads(ds.attrs["phases"])[1]
    assert push["name"] == "push" and push["end_step"] == int(ds["step"].values[fired]) and not push["capped"]


def test_tangential_runs_start_from_the_stored_relaxed_state_of_no_motion(tmp_path):
    first = run_case(tmp_path, "no_motion_single", "generic", {}, "dfsph", "pm")
    states = list((tmp_path / "_states").glob("*.nc"))
    assert len(states) == 1
    tang = run_case(tmp_path, "tangential_single", "generic", {"measure_time": 0.05}, "dfsph", "pm")
    ds = read_run(tang.path)
    assert ds.attrs["relaxed_state"] and json.loads(ds.attrs["phases"])[0]["reused"]
    relax_end = json.loads(read_run(first.path).attrs["phases"])[0]["end_step"]
    assert int(ds["step"].values[0]) == relax_end + 1  # continues where the relaxation ended


def test_a_shrunk_dam_break_runs_its_times_and_windows_at_froude_scale(tmp_path):
    # at scale 0.1 every full-size time is multiplied by sqrt(0.1): the flow lasts 0.3 sqrt(0.1) s, the
    # picture is taken at 0.1 sqrt(0.1) s and v_x decay compares the windows t < 0.02 sqrt(0.1) and
    # [0.06, 0.25] sqrt(0.1) s, not the full-size ones
    params = {"scale": 0.1, "flow_time": 0.3, "impacts": [0.02, 0.06, 0.25], "picture_time": 0.1}
    raw = {
        "solver": "dfsph",
        "boundary": "pm",
        "experiment": "corner_bulk",
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        "recording": {"snapshot_interval": 0.002},
        "corner_bulk": params,
    }
    result = execute(resolve(raw, REGISTRY, tmp_path))
    assert result.status == "ok", result.summary.get("unstable_reason")
    ds = read_run(result.path)
    k = np.sqrt(0.1)
    flow = next(p for p in json.loads(ds.attrs["phases"]) if p["name"] == "flow")
    assert flow["end_time"] - flow["start_time"] == pytest.approx(0.3 * k, abs=1.5e-3)
    assert float(ds["snapshot_time"].values[0]) - flow["start_time"] == pytest.approx(0.1 * k, abs=1.5e-3)
    t = ds["eval_frame_time"].values
    p95 = ds["vx_frame_quantile"].values[:, 0, 2][-t.size :]
    scaled = p95[t < 0.02 * k].max() / p95[(t >= 0.06 * k) & (t <= 0.25 * k)].max()
    unscaled = p95[t < 0.02].max() / p95[(t >= 0.06) & (t <= 0.25)].max()
    assert float(ds["vx_decay"]) == pytest.approx(scaled, rel=1e-9)
    assert abs(scaled - unscaled) > 1e-3 * scaled
    # a file from before time_scaling records no factor: its windows are the full-size ones it ran with
    info = json.loads(ds.attrs["scene_info"])
    del info["time_factor"]
    old = ds.assign_attrs(scene_info=json.dumps(info))
    experiment = REGISTRY.load("experiments", "corner_bulk")
    metrics = experiment(experiment.Config(**params)).metrics(old)
    assert float(metrics["vx_decay"]) == pytest.approx(unscaled, rel=1e-9)


def test_time_scaling_is_part_of_a_dam_break_s_identity_only_where_it_changes_the_run(tmp_path):
    def config_hash(params: dict) -> str:
        raw = {"solver": "dfsph", "boundary": "pm", "experiment": "corner_bulk", "device": "cpu", "corner_bulk": params}
        return resolve(raw, REGISTRY, tmp_path).config_hash

    assert config_hash({}) == config_hash({"time_scaling": "none"})  # full size: nothing to scale
    assert config_hash({"scale": 0.3}) != config_hash({"scale": 0.3, "time_scaling": "none"})
