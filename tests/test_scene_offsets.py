"""Where on the boundary lattice the normal-impact scenes start: normal_sheet's and normal_bulk's fluid centre
(``lattice_offset``, boundary spacings from a sample) and normal_single's grid (``grid_offset``, grid steps
from a sample), so that a metric's dependence on the site can be checked (benchmarks/convergence_checks.py)."""

from __future__ import annotations

import numpy as np
import pytest

from sphbench.config import PhysicsConfig, validate_plugin_table
from sphbench.errors import ConfigError
from sphbench_experiments.normal import NormalBulk, NormalSheet, NormalSingle

PHYSICS = PhysicsConfig()
S = PHYSICS.boundary_spacing


@pytest.mark.parametrize("cls", [NormalSheet, NormalBulk])
def test_the_fluid_centre_sits_at_the_configured_site_and_the_default_is_the_generic_one(cls):
    default = cls().build_scene(PHYSICS, "")
    moved = cls(cls.Config(lattice_offset=(0.62, 0.41))).build_scene(PHYSICS, "")
    # the sheet and the ball are symmetric about their centre, so their mean is the site
    np.testing.assert_allclose(default.fluid_x[:, :2].mean(axis=0), [0.31 * S, 0.17 * S], atol=1e-9)
    np.testing.assert_allclose(moved.fluid_x[:, :2].mean(axis=0), [0.62 * S, 0.41 * S], atol=1e-9)
    # the same fluid, moved rigidly in the plane only: same count, height and velocities
    np.testing.assert_allclose(
        moved.fluid_x - default.fluid_x, np.tile([0.31 * S, 0.24 * S, 0.0], (default.fluid_x.shape[0], 1)), atol=1e-9
    )
    np.testing.assert_array_equal(moved.fluid_v, default.fluid_v)
    np.testing.assert_array_equal(moved.boundary_x, default.boundary_x)
    assert moved.info["lattice_offset"] == [0.62, 0.41]


def test_normal_single_grid_offset_moves_every_impact_by_the_same_fraction_of_a_step():
    n = 5
    step = S / n
    default = NormalSingle(NormalSingle.Config(grid=n)).build_scene(PHYSICS, "")
    moved = NormalSingle(NormalSingle.Config(grid=n, grid_offset=(0.31, 0.17))).build_scene(PHYSICS, "")
    assert moved.fluid_x.shape == default.fluid_x.shape == (n * n, 3)
    # coordinates stay world-local: impact (i, j) starts at ((i + gx) step, (j + gy) step) from the sample at 0
    np.testing.assert_allclose(
        moved.fluid_x[:, :2] - default.fluid_x[:, :2], np.tile([0.31 * step, 0.17 * step], (n * n, 1)), atol=1e-12
    )
    np.testing.assert_allclose(moved.fluid_x[:, 2], default.fluid_x[:, 2])
    # still one period of the lattice: the moved grid stays inside one cell
    assert moved.fluid_x[:, :2].min() > 0.0 and moved.fluid_x[:, :2].max() < S
    assert moved.info["grid_offset"] == [0.31, 0.17]


@pytest.mark.parametrize(
    "cls, field, value",
    [
        (NormalSheet, "lattice_offset", (1.0, 0.2)),
        (NormalBulk, "lattice_offset", (0.2, -0.1)),
        (NormalSingle, "grid_offset", (0.5, 1.5)),
    ],
)
def test_an_offset_outside_one_cell_is_a_config_error_naming_the_field(cls, field, value):
    with pytest.raises(ConfigError, match=rf"{field} = \[.*\]: each component must be in \[0, 1\)"):
        validate_plugin_table(cls, {field: list(value)}, cls.name, PHYSICS)
