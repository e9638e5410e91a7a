"""One rule for shrinking a bulk scene (the ``scale`` parameter of no_motion_bulk, tangential_bulk and
normal_bulk; corner_bulk's DamBreakConfig has the same rule with its own ``time_scaling`` switch).

Froude similarity at a fixed particle size: at ``scale`` k < 1 every length of the scene (container,
block, cylinder, ball, plane, start height) is multiplied by k, the paper's particle count by k^3 (the
fluid keeps its volume fraction of the scene), and every prescribed time and speed by sqrt(k) (a flow
driven by gravity, g unchanged, runs the same course in sqrt(k) the time: t ~ sqrt(L / g), v ~ sqrt(g L);
the normal scenes have no gravity, and the same factors keep their kinematics similar: the flight time
L / v scales by sqrt(k) too). What does not scale is the resolution: the particle radius, the support
radius and the boundary spacing stay the paper's, so a shrunk scene has fewer particles across it, and
metrics that measure the fluid's resolution (near-boundary fractions, lattice effects) change with k.

Metrics then scale as their units do: lengths by k, times and speeds by sqrt(k), pressures
(rho0 g L) by k, dimensionless ratios not at all; each experiment's docstring lists its metrics'
exponents. A rating compares the methods of one preset with each other, at one k, so a factor that is
common to every method does not change a score; comparing a shrunk run with a full-size number needs
the factor (the run file's scene_info records ``scale`` and ``time_factor``).

At k = 1 ``scale`` is left out of the parameters a run's identity is hashed from, so full-size runs
stored before it existed stay valid.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import Field, SerializerFunctionWrapHandler, model_serializer

from sphbench.api import JitteredConfig


class FroudeScaledConfig(JitteredConfig):
    """An experiment's parameters with the ``scale`` of the module docstring."""

    scale: float = Field(
        1.0,
        gt=0,
        le=1.0,
        description="shrink the scene by Froude similarity (sphbench_experiments"
        ".scaling): lengths x scale, the particle count x scale^3, prescribed times and speeds x "
        "sqrt(scale); the particle size stays (the quick preset uses it)",
    )

    @property
    def time_factor(self) -> float:
        """What the full-size times and speeds are multiplied by at this scale, sqrt(scale) [-]."""
        return float(np.sqrt(self.scale))

    def length(self, value: float) -> float:
        """A full-size length at this scale [m]."""
        return float(value) * self.scale

    def count(self, value: int) -> int:
        """A full-size particle count at this scale (at least one particle)."""
        return max(1, int(round(value * self.scale**3)))

    @model_serializer(mode="wrap")
    def _without_full_scale(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # full size changes nothing: leave it out of the dump the run's identity is hashed from
        data = handler(self)
        if self.scale == 1.0:
            data.pop("scale", None)
        return data
