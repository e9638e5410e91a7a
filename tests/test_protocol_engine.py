"""The protocol engine's pieces that experiments rely on: removing a boundary group is the same as never
having had it (for every boundary method), the order of the boundary hooks per solver, and independent
worlds in one simulation behaving exactly as separate simulations."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_sim
from sphbench.api import PressureSolveContext
from sphbench.config import NumericsConfig, PhysicsConfig
from sphbench.core.simulation import Simulation
from sphbench.registry import Registry
from sphbench.run.plan import step_plan
from sphbench.scene import Scene, centred_plane, hex_sheet
from sphbench_boundaries.mls import MLSPressure
from sphbench_experiments.normal import NormalSingle, NormalSingleConfig
from sphbench_experiments.tangential import CylinderConfig, TangentialBulk

REGISTRY = Registry()
SOLVERS = ("iisph", "dfsph")
BOUNDARIES = ("pm", "pb", "mls")


def without(scene: Scene, group: str) -> Scene:
    """The same scene built without a boundary group's samples."""
    keep = np.setdiff1d(np.arange(scene.n_boundary), scene.boundary_groups[group])
    groups = {k: np.searchsorted(keep, v[np.isin(v, keep)]) for k, v in scene.boundary_groups.items() if k != group}
    return Scene(
        scene.fluid_x.copy(),
        scene.fluid_v.copy(),
        scene.boundary_x[keep],
        scene.domain_lo,
        scene.domain_hi,
        boundary_groups=groups,
        fluid_pairs=scene.fluid_pairs,
        boundary_normals=None if scene.boundary_normals is None else scene.boundary_normals[keep],
    )


def walled_sheet() -> Scene:
    """A sheet on a plane next to a wall within the support radius (the wall is group 'wall')."""
    plane = centred_plane(0.6, 0.08)
    wall = np.array([[0.24, y, z] for y in np.arange(-0.4, 0.41, 0.08) for z in np.arange(0.08, 0.5, 0.08)])
    sheet = hex_sheet(1, 0.1, (0.0, 0.0, 0.0))
    sheet[:, 2] = 0.095
    boundary = np.concatenate([plane, wall])
    return Scene(
        sheet,
        np.zeros_like(sheet),
        boundary,
        np.array([-1.0, -1.0, -0.5]),
        np.array([1.0, 1.0, 2.0]),
        boundary_groups={"wall": np.arange(plane.shape[0], boundary.shape[0])},
    )


def small_cylinder() -> Scene:
    return TangentialBulk(CylinderConfig(radius=0.25, paper_count=40, plane_size=1.4)).build_scene(PhysicsConfig(), "")


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("boundary", BOUNDARIES)
@pytest.mark.parametrize("scene_fn,group", [(walled_sheet, "wall"), (small_cylinder, "barrel")])
def test_removing_a_boundary_group_equals_a_scene_built_without_it(solver, boundary, scene_fn, group):
    physics = PhysicsConfig()
    scene = scene_fn()
    runs = []
    for removed in (True, False):
        sc = scene if removed else without(scene, group)
        sim = make_sim(
            sc, REGISTRY.load("solvers", solver)(), REGISTRY.load("boundaries", boundary)(), physics, graph="off"
        )
        if removed:
            assert sim.remove_boundary_group(group) == len(scene.boundary_groups[group])
        sim.step(150)
        runs.append(sim.state.x64.numpy())
    # the same computation up to the order of terms in sums
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-5)
    assert np.ptp(runs[0][:, 2]) > 0 or np.abs(runs[0] - scene.fluid_x).max() > 1e-4  # something happened


class Recording(MLSPressure):
    """MLS that logs every hook call (kind of solve, and whether it is a total iterate)."""

    name = "mls"

    def bind(self, ctx, solves=("density",)) -> None:
        super().bind(ctx, solves)
        self.calls: list[str] = []

    def after_density(self) -> None:
        self.calls.append("after_density")
        super().after_density()

    def begin_solve(self, pctx: PressureSolveContext) -> None:
        self.calls.append(f"begin:{pctx.kind}:{'increments' if pctx.increments else 'total'}")
        super().begin_solve(pctx)

    def update_pressure(self, pctx: PressureSolveContext) -> None:
        self.calls.append(f"update:{pctx.kind}")
        super().update_pressure(pctx)


@pytest.mark.parametrize("solver,formulation", [("iisph", None), ("dfsph", "total"), ("dfsph", "kappa")])
def test_boundary_hooks_come_in_the_solvers_order(solver, formulation):
    physics = PhysicsConfig()
    s_cls = REGISTRY.load("solvers", solver)
    s = s_cls(s_cls.Config(formulation=formulation)) if formulation else s_cls()
    b = Recording()
    sim = make_sim(walled_sheet(), s, b, physics, graph="off", log_interval=1)
    sim.reset_log()
    sim.step(1)
    row = dict(zip(sim.log_names, sim.read_log(1)[0, 0], strict=True))
    calls = b.calls
    kinds = ["divergence", "density"] if solver == "dfsph" else ["density"]
    assert calls[0] == "after_density"  # once per step, before any solve
    assert calls.count("after_density") == 1
    begins = [c for c in calls if c.startswith("begin:")]
    assert [c.split(":")[1] for c in begins] == kinds  # each solve once, in the solver's order
    mode = "increments" if formulation == "kappa" else "total"
    assert all(c.endswith(mode) for c in begins)
    for kind in kinds:
        start = calls.index(next(c for c in begins if c.split(":")[1] == kind))
        later = [c for c in calls[start + 1 :] if not c.startswith("update:") or c == f"update:{kind}"]
        end = next((i for i, c in enumerate(later) if c.startswith("begin:")), len(later))
        updates = sum(1 for c in later[:end] if c == f"update:{kind}")
        iterations = int(row[f"{kind}_iterations"])
        # total iterates: one update between sweeps and one before the final acceleration; increments: one
        # per correction (plus one for the warm start's correction)
        expected = iterations if mode == "total" else iterations + int(s.config.warm_start)
        assert updates == expected, (kind, updates, iterations, calls)


def impacts_scene(n: int) -> list[Scene]:
    """The worlds of normal_single's grid, each as its own scene."""
    scene = NormalSingle(NormalSingleConfig(grid=n)).build_scene(PhysicsConfig(gravity=(0, 0, 0)), "")
    fr, br = scene.fluid_ranges(), scene.boundary_ranges()
    lo, hi = scene.domains()
    return [
        Scene(
            scene.fluid_x[slice(*fr[w])],
            scene.fluid_v[slice(*fr[w])],
            scene.boundary_x[slice(*br[w])],
            lo[w],
            hi[w],
            fluid_pairs=False,
        )
        for w in range(scene.n_worlds)
    ]


@pytest.mark.parametrize("solver,boundary", [("iisph", "pb"), ("dfsph", "mls")])
def test_a_batch_of_worlds_equals_separate_runs(solver, boundary):
    physics = PhysicsConfig(gravity=(0.0, 0.0, 0.0))
    protocol = NormalSingle(NormalSingleConfig(grid=3)).protocol(physics, "")
    plan = step_plan(protocol, physics, physics.time_step, 1.0)
    singles = impacts_scene(3)
    batch = Scene.concat(singles, gap=3 * physics.support_radius)

    def simulate(scene: Scene):
        sim = Simulation(
            scene,
            physics,
            NumericsConfig(graph="on", log_interval=80),
            REGISTRY.load("solvers", solver)(),
            REGISTRY.load("boundaries", boundary)(),
            "cpu",
            plan,
        )
        sim.prepare()
        sim.reset_log()
        sim.step(80)
        return sim, sim.read_log(80)

    bsim, blog = simulate(batch)
    names = bsim.log_names
    it_cols = [names.index(n) for n in names if n.endswith("_iterations")]
    for w, single in enumerate(singles):
        ssim, slog = simulate(single)
        np.testing.assert_allclose(bsim.state.x64.numpy()[w], ssim.state.x64.numpy()[0], rtol=0, atol=1e-6)
        np.testing.assert_allclose(bsim.state.v.numpy()[w], ssim.state.v.numpy()[0], rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(blog[:, w, it_cols], slog[:, 0, it_cols])  # identical iteration counts
        np.testing.assert_array_equal(blog[:, w, names.index("phase")], slog[:, 0, names.index("phase")])
    # the impacts really happened, and ended at different steps: worlds finish on their own
    assert np.all(bsim.phases.phase.numpy() >= 1)


def test_bad_worlds_are_refused():
    one = impacts_scene(1)[0]
    bad = Scene.concat([one, one], gap=1.0)
    bad.fluid_world = np.array([0, 2], np.int32)
    with pytest.raises(ValueError, match="out of range"):
        bad.validate_worlds()
    bad.fluid_world = np.array([1, 0], np.int32)
    with pytest.raises(ValueError, match="ascending"):
        bad.validate_worlds()
    bad.fluid_world = np.array([0, 0], np.int32)
    with pytest.raises(ValueError, match="no fluid particle"):
        bad.validate_worlds()
