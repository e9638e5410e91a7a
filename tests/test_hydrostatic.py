"""A resting column is hydrostatic: the pressure balances gravity, dp/dz kappa_zz = rho0 |g|, where
kappa_zz is the discrete normalisation of the pressure-gradient kernel over the particles' actual
neighbourhoods (sphbench.metrics.hydrostatic), surface tension off. benchmarks/hydrostatic.py prints
every combination (the values in benchmarks/RESULTS.md).

Not asserted here, and why: PM with c_b = 2 (the default) keeps a resting column in motion (mean speed
about 3 cm/s, against 0.5 cm/s with c_b = 1), and its time-averaged gradient comes out about 5 % steep
with either solver; DFSPH's divergence solve with PM walls leaves 3-5 % with the spiky gradient at its
default 5 sweeps (1 % at 10). PB is reported, not asserted (its defaults are sphbench's construction)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import filled_column, make_sim
from sphbench.config import PhysicsConfig
from sphbench.metrics.hydrostatic import gradient_normalization, hydrostatic_slope
from sphbench.registry import Registry

REGISTRY = Registry()


def settled_column(
    solver: str,
    boundary: str,
    physics: PhysicsConfig,
    boundary_config: dict | None = None,
    settle_steps: int = 2000,
    samples: int = 30,
    every: int = 100,
):
    """Time-averaged (3 s) pressure, height and kappa_zz of an 8 x 8 x 12 column that fills its box."""
    scene, side = filled_column(8, 12, physics)
    b_cls = REGISTRY.load("boundaries", boundary)
    sim = make_sim(scene, REGISTRY.load("solvers", solver)(), b_cls(b_cls.Config(**(boundary_config or {}))), physics)
    sim.prepare()
    sim.step(settle_steps)
    p, z, kappa = (np.zeros(scene.n_fluid) for _ in range(3))
    for k in range(samples):
        sim.step(every)
        x = sim.state.x64.numpy()
        p += sim.state.pressure.numpy()
        z += x[:, 2]
        if k % 3 == 0:  # the neighbourhoods change slowly; every third sample suffices
            kappa += gradient_normalization(
                x, sim.state.rho.numpy(), physics.fluid_mass, physics.support_radius, physics.pressure_gradient
            )
    x = sim.state.x64.numpy()
    z /= samples
    # away from the side walls (one support radius and more) and from the floor and the free surface
    inner = (x[:, 0] > 0.3) & (x[:, 0] < side - 0.3) & (x[:, 1] > 0.3) & (x[:, 1] < side - 0.3)
    inner &= (z > z.min() + 0.25) & (z < z.max() - 0.25)
    kappa /= len(range(0, samples, 3))
    return hydrostatic_slope(z, p / samples, inner), float(kappa[inner].mean()), sim


@pytest.mark.parametrize(
    "solver,boundary,boundary_config,tolerance",
    [("iisph", "mls", {}, 0.03), ("dfsph", "mls", {}, 0.03), ("iisph", "pm", {"pm_factor": 1}, 0.05)],
)
def test_resting_column_balances_gravity(solver, boundary, boundary_config, tolerance):
    # PM's column keeps moving a little (about 1 cm/s with c_b = 1): its 3 s averages scatter by +-4 %
    physics = PhysicsConfig(surface_tension=0.0)
    slope, kappa, sim = settled_column(solver, boundary, physics, boundary_config)
    expected = -physics.rest_density * 9.8
    assert abs(slope * kappa / expected - 1) < tolerance, f"dp/dz = {slope:.0f} Pa/m, kappa_zz = {kappa:.4f}"
    # the spiky gradient under-reads on these neighbourhoods, so the raw slope is steeper than rho0 g
    assert 0.9 < kappa < 1.0
    x = sim.state.x64.numpy()
    assert x[:, 2].min() > 0.0 and np.isfinite(x).all()


def test_with_the_cubic_gradient_the_slope_itself_is_hydrostatic():
    physics = PhysicsConfig(surface_tension=0.0, pressure_gradient="cubic")
    slope, kappa, _ = settled_column("dfsph", "pm", physics, {"pm_factor": 1})
    assert abs(slope / (-physics.rest_density * 9.8) - 1) < 0.03, f"dp/dz = {slope:.0f} Pa/m"
    assert abs(kappa - 1) < 0.03


def test_gradient_normalization_on_a_cubic_lattice():
    # interior particle of a cubic lattice at h = 2 dx: the values the module docstring quotes
    dx, h = 0.1, 0.2
    k = np.arange(-3, 4) * dx
    x = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    centre = np.argmin(np.linalg.norm(x, axis=1))
    rho = np.full(x.shape[0], 1000.0)
    spiky = gradient_normalization(x, rho, 1.0, h, "spiky")[centre]
    cubic = gradient_normalization(x, rho, 1.0, h, "cubic")[centre]
    assert spiky == pytest.approx(0.95629, abs=1e-4) and cubic == pytest.approx(1.02004, abs=1e-4)
