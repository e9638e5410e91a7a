"""Shipped configs validate and step; scenes have the documented particle counts."""

import numpy as np
import pytest

from sphbench.config import PhysicsConfig, read_toml
from sphbench.core.simulation import Simulation
from sphbench.run.resolve import resolve
from sphbench.shipped import CONFIGS_DIR
from sphbench_experiments.no_motion import NoMotionBulk, NoMotionSheet, NoMotionSingle

CONFIGS = sorted(CONFIGS_DIR.glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_shipped_config_validates_and_steps(path, tmp_path, registry):
    raw = read_toml(path)
    raw["device"] = "cpu"
    run = resolve(raw, registry, tmp_path)
    cfg = run.config
    exp = run.experiment_cls(run.experiment_cls.Config(**cfg.experiment_params))
    scene = exp.build_scene(cfg.physics, cfg.variant)
    sim = Simulation(
        scene,
        cfg.physics,
        cfg.numerics,
        run.solver_cls(run.solver_cls.Config(**cfg.solver_params)),
        run.boundary_cls(run.boundary_cls.Config(**cfg.boundary_params)),
        "cpu",
    )
    sim.reset_log()
    sim.step(5)
    assert np.isfinite(sim.read_log(5)).all()


def test_planar_scene_counts_and_spacing():
    physics = PhysicsConfig()
    assert NoMotionSingle().build_scene(physics, "").n_fluid == 1
    for variant, count in (("ring1", 7), ("ring2", 19)):
        scene = NoMotionSheet().build_scene(physics, variant)
        assert scene.n_fluid == count
        d = np.linalg.norm(scene.fluid_x[:, None] - scene.fluid_x[None], axis=2)
        np.fill_diagonal(d, np.inf)
        np.testing.assert_allclose(d.min(axis=1), physics.fluid_spacing, rtol=1e-9)
        assert np.ptp(scene.fluid_x[:, 2]) == 0 and scene.fluid_x[0, 2] > 0


def test_bulk_scene_counts_and_placement():
    physics = PhysicsConfig()
    paper = NoMotionBulk().build_scene(physics, "")
    assert paper.n_fluid == 1478 and paper.info["paper_count"] == 1478
    geometry = NoMotionBulk(NoMotionBulk.Config(count_mode="geometry")).build_scene(physics, "")
    assert geometry.n_fluid == 1470
    x = paper.fluid_x
    # 5 radii between floor and block; horizontally centred, out of the walls' support
    assert x[:, 2].min() == pytest.approx(6 * physics.particle_radius)
    assert x[:, 0].min() == pytest.approx(1.0 - x[:, 0].max())
    assert x[:, 0].min() >= physics.support_radius - 1e-9
    assert NoMotionBulk().reference_pressure(paper.n_fluid, physics) == pytest.approx(14484.4)
