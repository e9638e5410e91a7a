"""``sphbench bench``: the Pareto front and deviations (no simulation), bad input before any run, and one
real two-point tolerance sweep on the CPU with its reference, rerun without recomputing anything."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from conftest import FAST_RELAXATION, assert_refused_before_work
from sphbench.cli import app
from sphbench.sweeps.bench import pareto_front, relative_deviation

runner = CliRunner()
FAST = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]
BASE = [
    "bench",
    "--exp",
    "no_motion_single",
    "--variants",
    "generic",
    "--solvers",
    "dfsph",
    "--boundaries",
    "pm",
    "--device",
    "cpu",
    *FAST,
]


def test_the_pareto_front_keeps_exactly_the_undominated_points():
    cost = np.array([1.0, 2.0, 3.0, 2.5, 1.0, np.nan])
    error = np.array([0.5, 0.1, 0.01, 0.2, 0.5, 0.0])
    # 3 (2.5 s, 0.2) is beaten by 1 (2 s, 0.1); 0 and 4 tie and are both on it; NaN never is
    assert pareto_front(cost, error).tolist() == [True, True, True, False, True, False]


def test_relative_deviation_falls_back_to_the_absolute_difference_at_a_zero_reference():
    assert relative_deviation(1.1, 1.0) == pytest.approx(0.1)
    assert relative_deviation(0.25, 0.0) == 0.25
    assert np.isnan(relative_deviation(float("nan"), 1.0))


@pytest.mark.parametrize(
    "args, message",
    [
        (["--axis", "tolerance=-0.001,0.001"], "tolerance"),
        (
            ["--axis", "tolerance=0.001,0.0001", "--reference-tolerance", "0.0001"],
            "--reference-tolerance 0.0001 is not tighter than the swept tolerance 0.0001",
        ),
        (["--error", "speed"], "--error 'speed': allowed: metrics, density"),
        (["--reference-tolerance", "0"], "--reference-tolerance 0.0: must be a number > 0"),
        (["--axis", "physics.viscosty=0,0.1"], "did you mean physics.viscosity?"),
    ],
)
def test_bad_input_is_an_error_before_any_run(tmp_path, args, message):
    out = tmp_path / "runs"
    assert_refused_before_work([*BASE, "--out", str(out), *args], out, message)


def test_a_two_point_tolerance_sweep_with_its_reference_on_the_cpu(tmp_path):
    out = tmp_path / "runs"
    args = [*BASE, "--out", str(out), "--axis", "tolerance=0.01,0.0001", "--workers", "1", "--json"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    points = doc["points"]
    assert [p["axes"]["tolerance"] for p in points] == [0.0001, 0.01]
    ref = points[0]["reference_file"]
    assert ref and ref == points[1]["reference_file"] and Path(ref).is_file()  # one reference for the scene
    assert all(Path(p["run_file"]).is_file() and p["run_file"] != ref and p["status"] == "ok" for p in points)
    assert all(p["wall_time_s"] > 0 and p["density_iterations"] >= 1 and p["density_error"] > 0 for p in points)
    # launches are counted for every run of the sweep: per step, and per checked sweep (PM: 2 kernels)
    assert all(
        p["launches_per_step"] > 0 and p["density_launches_per_sweep"] == 2 and p["divergence_launches_per_sweep"] == 2
        for p in points
    )
    # a tighter tolerance runs more sweeps (or as many), each of them 2 launches
    loose, tight = points[1], points[0]
    extra = (
        tight["density_iterations"]
        - loose["density_iterations"]
        + tight["divergence_iterations"]
        - loose["divergence_iterations"]
    )
    assert tight["launches_per_step"] - loose["launches_per_step"] == pytest.approx(2 * extra)
    with xr.open_dataset(ref) as r:
        cfg = json.loads(r.attrs["config"])["dfsph"]
    assert cfg["density_tolerance"] == 1e-6 and cfg["divergence_tolerance"] == pytest.approx(1e-5)
    assert cfg["density_max_iterations"] == 1000
    assert all(np.isfinite(p["metric_error"]) for p in points)
    assert any(p["pareto"] for p in points)
    nc = Path(doc["result"])
    assert nc.parent == out / "_bench" and Path(doc["png"]).stat().st_size > 1000
    with xr.open_dataset(nc) as ds:
        assert ds.attrs["sphbench_kind"] == "bench" and ds.sizes["point"] == 2 and ds.sizes["metric"] >= 1
    stamps = {p: p.stat().st_mtime_ns for p in out.rglob("*.nc") if "_bench" not in p.parts}
    again = runner.invoke(app, args)
    assert again.exit_code == 0 and json.loads(again.stdout)["result"] == doc["result"]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.nc") if "_bench" not in p.parts} == stamps  # nothing rerun


def test_points_that_differ_only_in_solver_settings_share_one_reference(tmp_path, registry):
    from sphbench.sweeps.bench import BenchSpec, plan

    spec = BenchSpec(
        experiments=["no_motion_single"],
        variants=["generic"],
        solvers=["dfsph"],
        boundaries=["pm"],
        axes=["dfsph.density_min_iterations=2,5", "radius=0.04,0.05"],
        base={"device": "cpu", "relaxation": dict(FAST_RELAXATION)},
    )
    sweep = plan(spec, registry, tmp_path)
    assert len(sweep.points) == 4 and len(sweep.references) == 2  # one per radius: a radius is another scene
    for ref in sweep.references:
        cfg = ref.run.config.solver_params
        assert cfg["density_tolerance"] == 1e-6 and cfg.get("density_min_iterations", 10) == 10
    assert {round(r.run.config.physics.particle_radius, 6) for r in sweep.references} == {0.04, 0.05}
    assert not tmp_path.joinpath("_bench").exists()  # planning writes nothing


def test_an_axis_whose_values_change_nothing_is_reported():
    from sphbench.sweeps.bench_result import inert_axes

    def ds(iterations):
        n = len(iterations)
        return xr.Dataset(
            {
                "axis_0": (("point",), np.array([1e-2, 1e-3, 1e-4][:n]), {"long_name": "tolerance"}),
                "experiment": (("point",), np.array(["normal_sheet"] * n, dtype=object)),
                "variant": (("point",), np.array([""] * n, dtype=object)),
                "method": (("point",), np.array(["PM+DFSPH"] * n, dtype=object)),
                "status": (("point",), np.array(["ok"] * n, dtype=object)),
                "density_iterations": (("point",), np.asarray(iterations, dtype=float)),
                "metric_value": (("point", "metric"), np.ones((n, 1))),
            }
        )

    (note,) = inert_axes(ds([10.0, 10.0, 10.0]))
    assert note.startswith("tolerance: its values gave identical runs for normal_sheet PM+DFSPH")
    assert inert_axes(ds([10.0, 12.5, 19.0])) == []  # the tolerance acted
