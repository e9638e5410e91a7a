"""Shared fixtures: everything runs on Warp's CPU device with tiny scenes."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import sphbench.core  # noqa: F401  (sets Warp's log level)
from sphbench.config import NumericsConfig, PhysicsConfig
from sphbench.core.simulation import Simulation
from sphbench.registry import Registry
from sphbench.scene import Scene, cubic_lattice, sample_open_box

wp.init()

#: relaxation settings that end within a fraction of a second: short windows and a loose threshold (the
#: criterion's logic is unchanged; tests/test_relaxation.py tests it with the real settings)
FAST_RELAXATION = {"window": 0.02, "lag": 0.01, "hold": 0.02, "max_time": 0.2, "check_interval": 0.01,
                   "delta": 10.0}


@pytest.fixture(scope="session")
def registry() -> Registry:
    return Registry()


def column_scene(n_side: int = 4, layers: int = 8, gap: float = 0.15, physics: PhysicsConfig | None = None) -> Scene:
    """A fluid column on a cubic lattice in an open box, ``gap`` from floor and walls [m]."""
    physics = physics or PhysicsConfig()
    dx = physics.fluid_spacing
    side = 2 * gap + (n_side - 1) * dx
    box = sample_open_box((0, 0, 0), (side, side, 3.0), physics.boundary_spacing)
    fluid = cubic_lattice((gap, gap, gap), (n_side, n_side, layers), dx)
    return Scene(fluid, np.zeros_like(fluid), box, np.array([-0.5, -0.5, -0.5]), np.array([side + 0.5] * 2 + [3.5]))


def make_sim(scene: Scene, solver, boundary, physics: PhysicsConfig | None = None, **numerics) -> Simulation:
    return Simulation(scene, physics or PhysicsConfig(), NumericsConfig(**numerics), solver, boundary, "cpu")


def filled_column(n_side: int, layers: int, physics: PhysicsConfig, gap: float = 0.125) -> tuple[Scene, float]:
    """A column that fills an open box: the lattice starts ``gap`` from floor and walls (2.5 r: closer, the
    walls make the edge particles overdense and the first step launches them) and settles by about a
    quarter of a particle radius. Returns the scene and the box's inner side [m]."""
    dx = physics.fluid_spacing
    side = 2 * gap + (n_side - 1) * dx
    height = layers * dx + 1.0
    box = sample_open_box((0, 0, 0), (side, side, height), physics.boundary_spacing)
    fluid = cubic_lattice((gap, gap, gap), (n_side, n_side, layers), dx)
    lo, hi = np.full(3, -0.5), np.array([side + 0.5, side + 0.5, height + 0.5])
    return Scene(fluid, np.zeros_like(fluid), box, lo, hi), side
