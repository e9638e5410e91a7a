"""A small resting column: the time-averaged pressure grows with depth at rho0 |g|."""

import numpy as np
import pytest

from conftest import column_scene, make_sim
from sphbench.config import PhysicsConfig
from sphbench_boundaries.pm import PMConfig, PressureMirroring
from sphbench_dfsph import DFSPHSolver


def settled_pressure_profile(sim, settle_steps: int, samples: int, every: int):
    sim.prepare()
    sim.step(settle_steps)
    p = np.zeros(sim.n_fluid)
    z = np.zeros(sim.n_fluid)
    for _ in range(samples):
        sim.step(every)
        p += sim.state.pressure.numpy()
        z += sim.state.x.numpy()[:, 2]
    return p / samples, z / samples


def hydrostatic_slope(scene, p, z, x) -> float:
    """Least-squares dp/dz over particles away from the side walls and below the top layer [Pa/m]."""
    side = scene.boundary_x[:, 0].max()
    inner = (x[:, 0] > 0.2) & (x[:, 0] < side - 0.2) & (x[:, 1] > 0.2) & (x[:, 1] < side - 0.2)
    inner &= z < z.max() - 0.1
    return float(np.polyfit(z[inner], p[inner], 1)[0])


@pytest.mark.parametrize("pm_factor", [2])
def test_dfsph_pm_column_is_hydrostatic(pm_factor):
    physics = PhysicsConfig()
    scene = column_scene(n_side=6, layers=8, gap=0.15, physics=physics)
    sim = make_sim(scene, DFSPHSolver(), PressureMirroring(PMConfig(pm_factor=pm_factor)), physics)
    p, z = settled_pressure_profile(sim, settle_steps=5000, samples=100, every=10)
    slope = hydrostatic_slope(scene, p, z, sim.state.x.numpy())
    expected = -physics.rest_density * 9.8
    assert abs(slope / expected - 1.0) < 0.10, f"dp/dz = {slope:.0f} Pa/m, expected {expected:.0f}"
    assert np.all(np.isfinite(p)) and p.min() >= 0.0
