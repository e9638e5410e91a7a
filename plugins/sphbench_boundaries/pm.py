"""Pressure mirroring (Akinci et al. 2012): a boundary sample takes the pressure (and density) of the
fluid particle that looks at it, so no boundary pressure is stored.

In the pair rule (6.1) this is p_b = 0 with pair factor c_b = ``pm_factor``: 2 is the symmetric
mirror (p_b := p_i substituted into p_i/rho_i^2 + p_b/rho_b^2; TrixiParticles, the Freiburg course
code; the form with which MLS reduces to PM for a single fluid neighbour), 1 is the single-term
Akinci/IISPH/SPlisHSPlasH form. physics.md section 6 [OPEN]; default 2.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from sphbench.api import Boundary, PluginConfig


class PMConfig(PluginConfig):
    pm_factor: Literal[1, 2] = Field(2, description="c_b: 2 = symmetric mirror (default), 1 = Akinci form")


class PressureMirroring(Boundary):
    name = "pm"
    citation = (
        "N. Akinci, M. Ihmsen, G. Akinci, B. Solenthaler, M. Teschner. Versatile Rigid-Fluid Coupling for "
        "Incompressible SPH. ACM TOG 31(4), Article 62, 2012"
    )
    description = "Pressure mirroring: boundary samples mirror the fluid particle's pressure"
    Config = PMConfig

    @property
    def pair_factor(self) -> float:
        return float(self.config.pm_factor)
