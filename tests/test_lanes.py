"""numerics.lanes and numerics.error_sum: the pressure sweeps' neighbour sums split over a block of
threads per particle, and the error summed by blocks, give the computation of one thread per particle
and of the strided sum, to float rounding (block reductions add in another order)."""

import json

import numpy as np
import pytest
import warp as wp
from sphbench_iisph import IISPHSolver

from conftest import column_scene, make_sim
from sphbench.config import NumericsConfig, RunConfig
from sphbench.results.selection import matches, select_runs
from sphbench.run.relaxed import state_key
from sphbench_boundaries.mls import MLSPressure
from sphbench_boundaries.pm import PressureMirroring
from sphbench_dfsph import DFSPHConfig, DFSPHSolver


@pytest.fixture
def cpu_blocks():
    """Warp's CPU device runs a block as one thread unless asked for real blocks (Warp >= 1.20): with them
    the lanes' loops, strides and the block reduction are exercised as on a GPU."""
    if not hasattr(wp.config, "enable_cpu_blocks"):
        pytest.skip("this Warp runs CPU blocks as one thread (no wp.config.enable_cpu_blocks)")
    before = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    yield
    wp.config.enable_cpu_blocks = before


def _run(solver, boundary, lanes: int, steps: int = 15, error_sum: str = "strided"):
    sim = make_sim(
        column_scene(4, 8), solver, boundary, graph="off", log_interval=steps, lanes=lanes, error_sum=error_sum
    )
    sim.step(steps)
    return sim.state.x.numpy().copy(), dict(zip(sim.log_names, sim.read_log(steps)[:, 0, :].T, strict=True))


@pytest.mark.parametrize("solver_cls,boundary_cls", [(DFSPHSolver, PressureMirroring), (IISPHSolver, MLSPressure)])
def test_lanes_give_the_single_thread_result(cpu_blocks, solver_cls, boundary_cls):
    x1, log1 = _run(solver_cls(), boundary_cls(), 1)
    x32, log32 = _run(solver_cls(), boundary_cls(), 32)
    assert np.abs(x1 - x32).max() < 1e-6  # [m], after 15 steps of a settling column
    np.testing.assert_allclose(log1["density_error"], log32["density_error"], rtol=1e-3, atol=1e-9)
    np.testing.assert_array_equal(log1["density_iterations"], log32["density_iterations"])
    assert np.any(log1["density_iterations"] > 1)  # the sweeps ran, not just the first


@pytest.mark.parametrize(
    "solver,lanes", [(lambda: DFSPHSolver(DFSPHConfig(formulation="kappa")), 1), (IISPHSolver, 32)]
)
def test_block_error_sum_gives_the_strided_result(cpu_blocks, solver, lanes):
    # where a separate reduction sums the errors: the kappa formulation, and the lane kernels (with one thread
    # per particle the Jacobi update sums its errors itself)
    x1, log1 = _run(solver(), PressureMirroring(), lanes)
    x2, log2 = _run(solver(), PressureMirroring(), lanes, error_sum="blocks")
    assert np.abs(x1 - x2).max() < 1e-6
    np.testing.assert_allclose(log1["density_error"], log2["density_error"], rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(log1["density_iterations"], log2["density_iterations"])


def test_lanes_are_validated_and_part_of_the_run_identity():
    with pytest.raises(ValueError, match="lanes"):
        NumericsConfig(lanes=16)
    with pytest.raises(ValueError, match="error_sum"):
        NumericsConfig(error_sum="tree")
    base = RunConfig(solver="dfsph", boundary="pm", experiment="no_motion_single")
    same = RunConfig(solver="dfsph", boundary="pm", experiment="no_motion_single", numerics={"lanes": 1})
    other = RunConfig(solver="dfsph", boundary="pm", experiment="no_motion_single", numerics={"lanes": 32})
    assert base.identity("cpu")["numerics"]["lanes"] == 1  # every setting identifies a run: no hash shim
    assert base.config_hash("cpu") == same.config_hash("cpu") != other.config_hash("cpu")
    versions = {"sphbench": "x", "warp": "y"}
    keys = {
        lanes: state_key(
            {"scene": 1},
            RunConfig(solver="dfsph", boundary="pm", experiment="no_motion_single", numerics={"lanes": lanes}),
            "cpu",
            versions,
        )
        for lanes in (1, 32)
    }
    assert keys[1] != keys[32]


def test_a_version_2_file_from_before_the_new_settings_is_migrated_and_compares_like_a_new_run(tmp_path):
    """A schema-2 file written before numerics.lanes and error_sum existed lacks them in its config; read
    through the store's migration it holds them at the defaults it ran with: one setup with a new run in a
    rating table, and --config with the defaults still selects it."""
    import xarray as xr

    from sphbench.results.ratings import collect_runs
    from sphbench.store import SCHEMA_VERSION

    def write(name: str, config: dict, solver: str, version: int) -> None:
        attrs = {
            "schema_version": version,
            "experiment": "no_motion_single",
            "variant": "",
            "solver": solver,
            "boundary": "pm",
            "status": "ok",
            "config": json.dumps(config),
            "config_hash": name * 16,
            "versions": "{}",
            "created": "t",
        }
        xr.Dataset(attrs=attrs).to_netcdf(tmp_path / f"{name}.nc", engine="netcdf4")

    new = RunConfig(solver="iisph", boundary="pm", experiment="no_motion_single").normalized()
    old = json.loads(json.dumps(new))
    del old["numerics"]["lanes"], old["numerics"]["error_sum"]
    old["dfsph"] = old.pop("iisph")
    old["solver"] = "dfsph"
    write("a", old, "dfsph", 2)
    write("b", new, "iisph", SCHEMA_VERSION)
    recs = sorted(collect_runs(tmp_path), key=lambda r: r.method)
    assert [r.method for r in recs] == ["PM+DFSPH", "PM+IISPH"]
    assert recs[0].config["numerics"] == new["numerics"]  # filled in by the migration
    assert len(select_runs(recs)) == 2  # one setup: "they differ in numerics.lanes" without the migration
    assert matches(recs[0], {"numerics": {"lanes": 1}}) and not matches(recs[0], {"numerics": {"lanes": 32}})
