"""Particles that leave an open container: with the protocol's escape = "remove" such a particle is taken
out of the simulation (parked, left out of solves, probes and frame statistics, counted), the rest of the
fluid moves exactly as if it had never been there, and a world fails only past the escape limit."""

from __future__ import annotations

from dataclasses import replace
from importlib.metadata import EntryPoint

import numpy as np
import pytest

from conftest import FAST_RELAXATION, column_scene
from sphbench.config import NumericsConfig, PhysicsConfig
from sphbench.core.framestats import FrameStats
from sphbench.core.simulation import Simulation, StepPlan
from sphbench.protocol import FrameStat
from sphbench.registry import Registry
from sphbench.run.resolve import resolve
from sphbench.run.session import execute
from sphbench.scene import Scene
from sphbench.store import read_run, scalar_metrics
from sphbench_experiments.corner import CornerBulk

REGISTRY = Registry()


def with_escapee(scene: Scene) -> Scene:
    """The scene plus one particle just under the domain's top, far above the fluid, flying up at 50 m/s:
    it leaves the domain box in its first step."""
    x = np.concatenate([scene.fluid_x, [[0.3, 0.3, scene.domain_hi[2] - 0.01]]])
    v = np.concatenate([scene.fluid_v, [[0.0, 0.0, 50.0]]])
    return Scene(x, v, scene.boundary_x, scene.domain_lo, scene.domain_hi)


def simulate(scene: Scene, solver: str, remove: bool, steps: int = 60) -> Simulation:
    sim = Simulation(
        scene,
        PhysicsConfig(),
        NumericsConfig(graph="off", log_interval=steps),
        REGISTRY.load("solvers", solver)(),
        REGISTRY.load("boundaries", "pm")(),
        "cpu",
        StepPlan(remove_escaped=remove),
    )
    sim.reset_log()
    sim.step(steps)
    return sim


@pytest.mark.parametrize("solver", ["dfsph", "iisph"])
def test_a_removed_particle_leaves_the_rest_of_the_fluid_as_if_it_had_never_been_there(solver):
    base = column_scene(n_side=3, layers=3)
    alone = simulate(base, solver, remove=False)
    sim = simulate(with_escapee(base), solver, remove=True)
    n = base.n_fluid
    np.testing.assert_allclose(sim.state.x64.numpy()[:n], alone.state.x64.numpy(), rtol=0, atol=1e-6)
    assert np.ptp(alone.state.x64.numpy()[:, 2]) > 0  # the column moved (it settles)
    removed = sim.removed.numpy()
    assert removed[:n].max() == 0 and removed[n] == 1  # out at its first step
    parked = sim.state.x64.numpy()[n]
    assert parked[0] > base.domain_hi[0] and np.all(sim.state.v.numpy()[n] == 0)
    assert sim.model.world_counts.numpy()[0] == n
    log, ref = sim.read_log(60), alone.read_log(60)
    names = sim.log_names
    assert log[-1, 0, names.index("n_removed")] == 1 and log[-1, 0, names.index("n_outside")] == 0
    # the energy it carried away stays in the log: its mechanical energy after the step that took it out
    # (free flight: one step of gravity), every row from then on; the run without it logs none
    ph = PhysicsConfig()
    g = np.asarray(ph.gravity)
    v1 = np.array([0.0, 0.0, 50.0]) + ph.time_step * g
    x1 = with_escapee(base).fluid_x[n] + ph.time_step * v1
    carried = ph.fluid_mass * (0.5 * v1 @ v1 - g @ x1)
    np.testing.assert_allclose(log[:, 0, names.index("e_removed")], carried, rtol=1e-5)
    assert not ref[:, 0, names.index("e_removed")].any()
    # means are over the particles still in: the parked one (at rest) does not dilute them
    for name in ("v_avg", "density_error_mean"):
        np.testing.assert_allclose(log[:, 0, names.index(name)], ref[:, 0, names.index(name)], rtol=1e-4, atol=1e-9)
    # iteration counts equal from the second step on (the first solve still had the escapee)
    its = [names.index(c) for c in names if c.endswith("_iterations")]
    np.testing.assert_array_equal(log[1:, 0, its], ref[1:, 0, its])


def test_without_removal_an_escaped_particle_is_integrated_and_reported_outside():
    sim = simulate(with_escapee(column_scene(n_side=3, layers=3)), "dfsph", remove=False, steps=5)
    log = sim.read_log(5)
    assert log[-1, 0, sim.log_names.index("n_outside")] == 1
    assert sim.removed.numpy().max() == 0


def test_frame_statistics_leave_removed_particles_out():
    base = column_scene(n_side=3, layers=3)
    sim = simulate(with_escapee(base), "dfsph", remove=True, steps=3)
    spec = FrameStat(name="vz", quantity="velocity_z", quantiles=(0.0, 0.5, 1.0), bins=(-1.0, 1.0, 4))
    stats = FrameStats((spec,), sim._probe_inputs, sim.model.fluid_ranges, sim.device).compute(0)["vz"]
    vz = sim.state.v.numpy()[: base.n_fluid, 2].astype(np.float64)
    np.testing.assert_allclose(stats[:3], np.quantile(vz, [0.0, 0.5, 1.0]), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(stats[3], vz.mean(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(stats[7:].sum(), 1.0)  # the histogram is over the particles still in


class Fountain(CornerBulk):
    """A tiny dam break (walls 1.2 m high) plus three particles above the tank thrown sideways out of it
    at the start."""

    name = "fountain"
    extra = np.array([[0.6, 0.2, 1.6], [0.8, 0.2, 1.6], [1.0, 0.2, 1.6]])  # above the walls

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        scene = super().build_scene(physics, variant)
        x = np.concatenate([scene.fluid_x, self.extra])
        v = np.concatenate([scene.fluid_v, np.tile([0.0, -10.0, 0.0], (len(self.extra), 1))])
        return replace(scene, fluid_x=x, fluid_v=v)


class Leak(Fountain):
    """The same, but one particle leaves low, under the rim: it went through a wall."""

    name = "leak"
    extra = np.array([[0.6, -0.1, 0.5]])


def fountain(tmp_path, limit: float, name: str = "fountain"):
    def source(group: str):
        extra = [EntryPoint(name=name, value=f"{__name__}:{name.title()}", group="sphbench.experiments")]
        return list(REGISTRY._source(group)) + (extra if group == "experiments" else [])

    raw = {
        "solver": "dfsph",
        "boundary": "pm",
        "experiment": name,
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        name: {
            "scale": 0.1,
            "flow_time": 0.05,
            "spill_limit": limit,
            "impacts": [0.01, 0.02, 0.04],
            "picture_time": 0.02,
            "time_scaling": "none",
        },
    }
    return execute(resolve(raw, Registry(source=source), tmp_path))


def test_an_open_tank_that_spills_reports_the_spill_and_fails_past_its_limit(tmp_path):
    tolerant = fountain(tmp_path / "a", 1.0)
    assert tolerant.status in ("ok", "capped"), tolerant.summary["unstable_reason"]
    ds = read_run(tolerant.path)
    np.testing.assert_allclose(scalar_metrics(ds)["spilled_fraction"][0], 3 / ds.sizes["particle"])
    assert tolerant.summary["removed_particles"] == 3
    assert ds["position"].dims[0] == "snapshot"
    picture = ds["position"].values[-1]  # the picture after the release: the removed particles are not in it
    assert np.isnan(picture[-3:]).all() and np.isfinite(picture[:-3]).all()
    strict = fountain(tmp_path / "b", 0.01)
    assert strict.status == "unstable"
    assert "escape_limit" in strict.summary["unstable_reason"]


def test_a_particle_leaving_under_the_rim_is_a_leak_and_fails_the_run(tmp_path):
    leak = fountain(tmp_path, 1.0, name="leak")
    assert leak.status == "unstable"
    reason = leak.summary["unstable_reason"]
    assert "left the domain" in reason and "escape_limit" not in reason
    assert leak.summary["removed_particles"] == 0


def test_over_the_rim_or_out_of_the_top_is_a_spill_through_a_wall_is_not():
    """A container (footprint [0, 1] x [0, 1], rim at 1 m) with no walls at all: what counts is where a
    particle crosses the footprint's edge. Gravity off; each particle alone in its world."""
    starts = {
        "over the rim": ([0.5, 0.9, 1.5], [0.0, 5.0, 0.0]),  # leaves the footprint at z 1.5
        "through a wall": ([0.5, 0.9, 0.5], [0.0, 5.0, 0.0]),  # at z 0.5
        "out of the top": ([0.5, 0.5, 2.9], [0.0, 0.0, 5.0]),  # above the box, inside the footprint
        "falls steeply after the rim": ([0.5, 0.99, 1.15], [0.0, 2.0, -20.0]),
        "falls steeply before the rim": ([0.5, 0.95, 1.2], [0.0, 2.0, -20.0]),
    }
    worlds = [
        Scene(
            np.array([x]),
            np.array([v]),
            np.zeros((0, 3)),
            np.array([-0.2, -0.2, -0.2]),
            np.array([1.2, 1.2, 3.0]),
            fluid_pairs=False,
        )
        for x, v in starts.values()
    ]
    scene = Scene.concat(worlds, gap=1.0)
    plan = StepPlan(remove_escaped=True, spill_container=(0.0, 0.0, 1.0, 1.0, 1.0))
    sim = Simulation(
        scene,
        PhysicsConfig(gravity=(0.0, 0.0, 0.0)),
        NumericsConfig(graph="off", log_interval=200),
        REGISTRY.load("solvers", "dfsph")(),
        REGISTRY.load("boundaries", "pm")(),
        "cpu",
        plan,
    )
    sim.step(200)
    removed = dict(zip(starts, sim.removed.numpy() > 0, strict=True))
    # falling at 20 m/s, 2 m/s outward: from y = 0.99 it crosses y = 1 at z = 1.15 - 0.1 = 1.05, over the rim,
    # and leaves the box through its bottom outside the container; from y = 0.95 it crosses at z = 0.7,
    # through a wall
    assert removed == {
        "over the rim": True,
        "through a wall": False,
        "out of the top": True,
        "falls steeply after the rim": True,
        "falls steeply before the rim": False,
    }
