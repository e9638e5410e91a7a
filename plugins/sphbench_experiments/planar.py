"""The planar scenes shared by the no-motion and tangential groups: a lone particle or a hexagonal sheet
resting on a horizontal boundary plane (Akhunov et al. 2023, section 5.1).

Lateral position: a particle exactly above a boundary sample or above the centre of a cell feels no
lateral force by symmetry and cannot move, which hides what the experiment exists to show. The sheet's
centre therefore sits by default at a generic site, ``lattice_offset`` (in units of the boundary
spacing, from a sample); the symmetric sites remain as variants. The plane is centred on the origin
with a sample there, so that coordinates stay small (float32 resolves 1e-9 m near the origin).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from sphbench.api import JitteredConfig
from sphbench.config import PhysicsConfig
from sphbench.scene import Scene, centred_plane, hex_sheet
from sphbench_experiments.geometry import rest_height

#: the symmetric sites, in boundary-lattice units from a sample
SITES = {"cell_centre": (0.5, 0.5), "on_sample": (0.0, 0.0)}
PAPER_COUNTS = {0: 1, 1: 7, 2: 19}


class PlanarConfig(JitteredConfig):
    plane_size: float = Field(3.0, gt=0, description="side of the square boundary plane [m]")
    start_height: float | Literal["rest"] = Field(
        "rest", description="fluid height above the plane [m], or 'rest': where the summed density is rho0"
    )
    run_length: float = Field(
        6.0,
        ge=0,
        description="the plane reaches this far beyond plane_size / 2 in +x [m]: room for the tangential "
        "experiments, which coast 5 s at up to 1 m/s from the same relaxed scene",
    )
    lattice_offset: tuple[float, float] = Field(
        (0.31, 0.17),
        description="generic site of the sheet's centre, from a boundary sample, in units of the "
        "boundary spacing (each in [0, 1)); not on a symmetry line of the square lattice",
    )

    @field_validator("lattice_offset")
    @classmethod
    def _in_cell(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not all(0.0 <= c < 1.0 for c in v):
            raise ValueError(f"lattice_offset = {list(v)}: each component must be in [0, 1) (one cell)")
        return v

    @model_validator(mode="after")
    def _geometry_fits(self, info: ValidationInfo) -> PlanarConfig:
        """Start above the plane and below the domain top (the plane size); with the run's physics in the
        validation context: a plane reaching one support radius beyond the sheet on every side (a
        smaller one leaves the fluid without the boundary's support), and a buildable sample count."""
        if self.start_height != "rest":
            if not self.start_height > 0:
                raise ValueError(
                    f"start_height = {self.start_height!r} m is not above the plane; allowed: a height > 0 m, or 'rest'"
                )
            if self.start_height >= self.plane_size:
                raise ValueError(
                    f"start_height = {self.start_height!r} m is above the domain, whose top is at "
                    f"plane_size = {self.plane_size!r} m; allowed: 0 < start_height < plane_size"
                )
        context = info.context or {}
        physics = context.get("physics")
        if physics is not None:
            rings = rings_of(context.get("variant") or "")
            needed = 2.0 * (rings * physics.fluid_spacing + physics.support_radius + physics.boundary_spacing)
            if self.plane_size < needed:
                raise ValueError(
                    f"plane_size = {self.plane_size!r} m is too small: the plane must reach one "
                    f"support radius beyond the fluid on every side; allowed: >= {needed:.4g} m"
                )
            from sphbench.run.preflight import check_buildable

            check_buildable(
                (self.plane_size / physics.boundary_spacing + 1.0) ** 2,
                f"plane_size = {self.plane_size!r} m (sampled at {physics.boundary_spacing!r} m)",
            )
        return self


def rings_of(variant: str) -> int:
    """Hexagonal rings of a variant name: '' / generic / a site -> 0, 'ring1...' -> 1, 'ring2...' -> 2."""
    return 2 if variant.startswith("ring2") else 1 if variant.startswith("ring1") else 0


def site_of(variant: str, cfg: PlanarConfig) -> tuple[float, float]:
    """Lattice offset of a variant: a named symmetric site (suffix) or the configured generic one."""
    for name, offset in SITES.items():
        if variant.endswith(name):
            return offset
    x, y = cfg.lattice_offset
    return x, y


def planar_scene(physics: PhysicsConfig, cfg: PlanarConfig, variant: str) -> Scene:
    rings = rings_of(variant)
    site = site_of(variant, cfg)
    half = 0.5 * cfg.plane_size
    s = physics.boundary_spacing
    plane = centred_plane(half, s)
    if cfg.run_length > 0:  # the plane continues in +x, on the same lattice
        extra = centred_plane(half + cfg.run_length, s)
        keep = (extra[:, 0] > plane[:, 0].max() + 1e-9) & (np.abs(extra[:, 1]) <= half + 1e-9)
        plane = np.concatenate([plane, extra[keep]])
    centre = np.array([site[0] * s, site[1] * s, 0.0])
    sheet = hex_sheet(rings, physics.fluid_spacing, centre)
    z = rest_height(sheet[:, :2], plane, physics) if cfg.start_height == "rest" else float(cfg.start_height)
    sheet[:, 2] = z
    h = physics.support_radius
    return Scene(
        fluid_x=sheet,
        fluid_v=np.zeros_like(sheet),
        boundary_x=plane,
        domain_lo=np.array([-half - h, -half - h, -h]),
        domain_hi=np.array([half + cfg.run_length + h, half + h, cfg.plane_size]),
        fluid_pairs=sheet.shape[0] > 1,
        boundary_normals=np.tile([0.0, 0.0, 1.0], (plane.shape[0], 1)),
        info={
            "paper_count": PAPER_COUNTS[rings],
            "generated_count": int(sheet.shape[0]),
            "start_height_m": float(z),
            "lattice": "hexagonal in-plane at the rest spacing",
            "lattice_offset": list(site),
        },
    )


def planar_scene_key(cfg: PlanarConfig, variant: str) -> dict:
    """What defines a planar scene and its relaxation (shared by no_motion_* and tangential_*)."""
    return {
        "family": "planar",
        "rings": rings_of(variant),
        "site": list(site_of(variant, cfg)),
        "plane_size": cfg.plane_size,
        "run_length": cfg.run_length,
        "start_height": cfg.start_height,
    }
