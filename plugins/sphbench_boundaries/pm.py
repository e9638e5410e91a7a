"""Pressure mirroring (Akinci et al. 2012): a boundary sample takes the pressure (and density) of the
fluid particle that looks at it, so no boundary pressure is stored.

In the pair rule (sphbench.api) this is p_b = 0 with pair factor c_b = ``pm_factor``: 2 is the
symmetric mirror (p_b := p_i substituted into p_i/rho_i^2 + p_b/rho_b^2, as in TrixiParticles and the
Freiburg SPH course code; the form to which MLS reduces for a single fluid neighbour), 1 is the
single-term form of Akinci et al. 2012 (eq. 10), IISPH and SPlisHSPlasH. The solver's diagonal uses the
same factor unless ``diagonal_factor`` says otherwise: the evaluated paper's framework (openMaelstrom)
applies the doubled force with the single-term diagonal (``pm_factor = 2, diagonal_factor = 1``).
"""

from __future__ import annotations

from typing import ClassVar, Literal

from pydantic import Field

from sphbench.api import Boundary, PluginConfig


class PMConfig(PluginConfig):
    pm_factor: Literal[1, 2] = Field(2, description="c_b: 2 = symmetric mirror (default), 1 = Akinci form")
    diagonal_factor: Literal[1, 2] | None = Field(
        None, description="c_b in the solver's diagonal; default: pm_factor (openMaelstrom: 1 with pm_factor 2)"
    )


class PressureMirroring(Boundary):
    name = "pm"
    citation = (
        "N. Akinci, M. Ihmsen, G. Akinci, B. Solenthaler, M. Teschner. Versatile Rigid-Fluid Coupling for "
        "Incompressible SPH. ACM TOG 31(4), Article 62, 2012"
    )
    description = "Pressure mirroring: boundary samples mirror the fluid particle's pressure"
    Config = PMConfig
    #: the validated parameters, an instance of ``Config`` (set by :class:`~sphbench.api.Plugin`); declared here
    #: for the type checker only (a bare annotation: no class attribute is created)
    config: PMConfig
    folds_check: ClassVar[bool] = True  # no boundary pressure at all

    @property
    def pair_factor(self) -> float:
        return float(self.config.pm_factor)

    @property
    def diagonal_factor(self) -> float:
        cfg = self.config
        return float(cfg.pm_factor if cfg.diagonal_factor is None else cfg.diagonal_factor)
