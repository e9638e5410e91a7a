"""Physics checks for every solver x boundary pair of the paper (physics.md 6-10), on CPU-sized scenes."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from test_hydrostatic import hydrostatic_slope, settled_pressure_profile

from conftest import column_scene, make_sim
from sphbench.config import PhysicsConfig
from sphbench.registry import Registry
from sphbench_experiments.no_motion import NoMotionSingle

REGISTRY = Registry()
PAIRS = [(s, b) for s in ("iisph", "dfsph") for b in ("pm", "pb", "mls")]
# Measured slope errors on this column (see the closing notes): PM and MLS within 6 %, PB 7-18 %:
# PB's rows here only stop motion into the wall (boundary_density = "divergence"), so the bottom fluid
# layer carries more of the weight than hydrostatics says.
SLOPE_TOLERANCE = {"pm": 0.10, "mls": 0.10, "pb": 0.25}


@pytest.fixture(scope="module")
def settled():
    cache = {}

    def get(solver: str, boundary: str):
        if (solver, boundary) not in cache:
            physics = PhysicsConfig()
            scene = column_scene(n_side=5, layers=8, gap=0.15, physics=physics)
            sim = make_sim(scene, REGISTRY.load("solvers", solver)(), REGISTRY.load("boundaries", boundary)(), physics)
            p, z = settled_pressure_profile(sim, settle_steps=4000, samples=50, every=10)
            cache[(solver, boundary)] = (scene, sim, p, z)
        return cache[(solver, boundary)]

    return get


@pytest.mark.parametrize("solver,boundary", PAIRS)
def test_resting_column_is_hydrostatic(settled, solver, boundary):
    scene, sim, p, z = settled(solver, boundary)
    slope = hydrostatic_slope(scene, p, z, sim.state.x.numpy())
    expected = -1000.0 * 9.8
    assert abs(slope / expected - 1) < SLOPE_TOLERANCE[boundary], f"dp/dz = {slope:.0f}, expected {expected:.0f}"


@pytest.mark.parametrize("solver,boundary", PAIRS)
def test_no_fluid_particle_ends_up_behind_a_boundary(settled, solver, boundary):
    scene, sim, _, _ = settled(solver, boundary)
    x = sim.state.x.numpy()
    side = scene.boundary_x[:, 0].max()
    assert x[:, 2].min() > 0.0
    assert x[:, 0].min() > 0.0 and x[:, 1].min() > 0.0
    assert x[:, 0].max() < side and x[:, 1].max() < side


def lone_particle_step(solver: str, boundary: str, boundary_config=None):
    physics = PhysicsConfig()
    scene = NoMotionSingle().build_scene(physics, "")
    scene.fluid_x[0, 2] -= 0.01  # slightly compressed, so that it needs pressure
    b_cls = REGISTRY.load("boundaries", boundary)
    sim = make_sim(scene, REGISTRY.load("solvers", solver)(), b_cls(b_cls.Config(**(boundary_config or {}))),
                   physics, graph="off")
    sim.step(1)
    return sim


@pytest.mark.parametrize("solver", ["iisph", "dfsph"])
def test_mls_with_one_fluid_neighbour_is_pressure_mirroring(solver):
    # MLS with the PM diagonal: the same linear system, so the same iterates to rounding
    pm = lone_particle_step(solver, "pm", {"pm_factor": 2})
    mls = lone_particle_step(solver, "mls", {"diagonal_factor": 2})
    np.testing.assert_allclose(mls.state.v.numpy(), pm.state.v.numpy(), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(mls.state.pressure.numpy(), pm.state.pressure.numpy(), rtol=1e-5)
    assert pm.state.pressure.numpy()[0] > 0
    # every boundary sample that sees the particle carries its pressure (p_b = p_f: the constant fit)
    seen = mls.neighbors.bf_cnt.numpy() > 0
    assert seen.any() and np.all(mls.boundary.pressure.numpy()[seen] > 0)
    if solver == "iisph":  # total pressures (DFSPH's p_b holds the last increment)
        np.testing.assert_allclose(mls.boundary.pressure.numpy()[seen], mls.state.pressure.numpy()[0], rtol=1e-6)
    assert np.all(mls.boundary.pressure.numpy()[~seen] == 0)


def test_pb_pressures_are_one_value_per_boundary_sample():
    physics = PhysicsConfig()
    results = []
    for order in (None, "reversed"):
        scene = column_scene(3, 3, physics=physics)
        if order:
            scene.fluid_x = scene.fluid_x[::-1].copy()
        sim = make_sim(scene, REGISTRY.load("solvers", "iisph")(), REGISTRY.load("boundaries", "pb")(), physics,
                       graph="off")
        sim.step(50)
        results.append(sim.boundary.pressure.numpy())
        assert results[-1].shape == (scene.n_boundary,)
        untouched = sim.neighbors.bf_cnt.numpy() == 0
        assert np.all(results[-1][untouched] == 0) and np.all(results[-1] >= 0)
    # a sample's pressure does not depend on which fluid particle (or in which order) looks at it
    np.testing.assert_allclose(results[0], results[1], rtol=1e-3, atol=1e-3 * results[0].max())
    assert results[0].max() > 0
    wp.synchronize()


def resting_particle_speed(solver: str, boundary: str) -> float:
    physics = PhysicsConfig()
    scene = NoMotionSingle().build_scene(physics, "")
    sim = make_sim(scene, REGISTRY.load("solvers", solver)(), REGISTRY.load("boundaries", boundary)(), physics,
                   log_interval=1000)
    sim.prepare()
    speeds = []
    for _ in range(3):
        sim.reset_log()
        sim.step(1000)
        speeds.append(sim.read_log(1000)[:, 0])
    return float(np.concatenate(speeds)[1000:].mean())


def test_pb_lets_a_resting_particle_move_less_than_pm():
    # The qualitative finding that motivates PB (Band et al. 2018), with the solver PB was made for.
    assert resting_particle_speed("iisph", "pb") < resting_particle_speed("iisph", "pm")
