"""Shepard-averaged boundary pressure: p_b = sum_f w_bf p_f / sum_f w_bf, w_bf = V_f W(|x_b - x_f|).

The constant member of the MLS family (Band et al. 2018 fit a plane; this fits a constant), with no
hydrostatic correction, so it under-reads wall pressure by about rho0 |g| times the distance from the
fluid's weighted centre to the wall. It is here to show what a third-party method needs, not as a
recommendation.
"""

from __future__ import annotations

from pydantic import Field

from sphbench_boundaries.mls import MLSConfig, MLSPressure

__version__ = "0.1.0"


class ShepardConfig(MLSConfig):
    min_fit_neighbors: int = Field(10**6, ge=2, description="always the constant fit")


class ShepardPressure(MLSPressure):
    name = "shepard"
    citation = "D. Shepard. A two-dimensional interpolation function for irregularly-spaced data. ACM 1968"
    description = "Shepard (kernel-weighted) average of the fluid pressures at every boundary sample"
    Config = ShepardConfig
