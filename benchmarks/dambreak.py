"""The dam-break benchmark scene (issue 12), parameterised by the particle radius r.

A 1 x 1.4 x 1 m block of fluid collapses in an open 4 x 1.5 x 3 m tank. Axes (sphbench: z up):

- x: along the tank, 4 m; the block stands against the wall at x = 0 and runs towards x = 4 m;
- y: across the tank, 1.5 m; the block is 1.4 m across, centred (0.05 m from each side wall);
- z: up, 3 m of wall height; the block is 1 m tall and stands on the floor z = 0.

The tank's interior is [0, 4] x [0, 1.5] x [0, 3] m; its floor and four walls carry one layer of
boundary samples on a regular grid of spacing 1.6 r (sphbench's 0.08 m for r = 0.05 m), no lid.

The fluid is a cubic lattice at the rest spacing 2 r: floor(L / 2r) particles along an edge of length L
(each particle's 2r cube fits in the block). Across the tank the lattice is centred; its first layer is
2.5 r from the floor and from the back wall (x = 0), and no particle is closer than 2.5 r to a side
wall (which drops a row across only for r > 1/30 m). At r = 0.0115 m that is 43 x 60 x 43 = 110,940
particles.

Why 2.5 r: a fluid particle must not start compressed, or the first pressure solve (an incompressible
solver removes the density error down to its 0.01 % tolerance in one step) launches it: an excess
density delta at spacing 2 r becomes a velocity of about delta 2r / dt. With one layer of wall samples
carrying Akinci 2012 volumes (grid 1.6 r, h = 4 r), a first-layer particle at 2 r from the floor sums to
1.06 rho0, 1.09 rho0 on the block's bottom edge along the back wall (host-side cubic-spline sums; in
sphbench's DFSPH that edge left at up to 18 m/s within one step); at 2.5 r the sums are 0.93 and
0.86 rho0, a margin that also covers SPlisHSPlasH's own wall sampling (triangle based, 1.5 r). The block
then drops by about 0.25 r onto the floor (some 30 ms of free fall at r = 0.023 m) as it starts to
collapse; SPlisHSPlasH's own dam-break scenes start 4 r from the walls.

Physics: h = 4 r, dt = 1 ms, XSPH 0.05, surface tension off (SPlisHSPlasH's Akinci 2013 surface tension
turned resting columns into NaN in earlier trials, so both codes run without it); solver tolerances
0.01 % (mean density error) and 0.1 % (mean divergence error), sphbench's defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sphbench.config import PhysicsConfig
from sphbench.scene import Scene, sample_open_box

#: tank interior: length (x), width (y), height (z) [m]
TANK = (4.0, 1.5, 3.0)
#: fluid block: length (x), width (y), height (z) [m]
BLOCK = (1.0, 1.4, 1.0)
#: boundary sampling spacing over particle radius (sphbench's 0.08 m at r = 0.05 m)
BOUNDARY_SPACING_RATIO = 1.6
#: distance of the lattice's first layer from the floor and from the back wall, in particle radii
WALL_GAP_RADII = 2.5
#: support radius over particle radius
SUPPORT_RATIO = 4.0
TIME_STEP = 1.0e-3  # [s]
XSPH = 0.05  # [-]
#: mean density error tolerance of the density solves (IISPH, DFSPH) [-]: 0.01 %
DENSITY_TOLERANCE = 1.0e-4
#: mean divergence error tolerance of DFSPH's divergence solve [-]: 0.1 %
DIVERGENCE_TOLERANCE = 1.0e-3

#: the issue's resolution (about 110,000 particles)
COLLAPSE_RADIUS = 0.0115
#: the radii of the benchmark's named sizes [m]. 2 r = 0.046 m gives 13,230 particles: a 2r cubic
#: lattice on these extents cannot give 13,900 (the neighbouring counts are 13,230 and 14,520), and
#: doubling the collapse radius keeps the scaling 8x per step in resolution. 0.0053 m gives 1,166,352.
RADII = {"collapse_small": 0.023, "collapse": COLLAPSE_RADIUS, "collapse_large": 0.0053}


@dataclass(frozen=True)
class DamBreakLattice:
    """Where the fluid particles of the dam break go, in sphbench's axes [m]."""

    radius: float
    counts: tuple[int, int, int]  # particles along x, y, z
    first: tuple[float, float, float]  # centre of the lattice's lowest corner particle

    @property
    def spacing(self) -> float:
        return 2.0 * self.radius

    @property
    def n(self) -> int:
        nx, ny, nz = self.counts
        return nx * ny * nz

    def axis(self, k: int) -> np.ndarray:
        """The particle coordinates along axis ``k`` [m]."""
        return self.first[k] + self.spacing * np.arange(self.counts[k])

    def positions(self) -> np.ndarray:
        """All positions, x fastest, then y, then z (layer by layer), shape (n, 3) [m]."""
        zz, yy, xx = np.meshgrid(self.axis(2), self.axis(1), self.axis(0), indexing="ij")
        return np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)


def check_radius(radius: float) -> None:
    """Refuse radii the scene cannot be built with, before any work."""
    if not np.isfinite(radius) or radius <= 0:
        raise ValueError(f"particle radius must be a positive number of metres, got {radius!r}")
    if 2.0 * radius > min(BLOCK):
        raise ValueError(f"particle radius {radius} m leaves no particle in a {BLOCK} m block (2 r > {min(BLOCK)} m)")


def lattice(radius: float) -> DamBreakLattice:
    """The block's cubic lattice at spacing 2 r (see the module docstring)."""
    check_radius(radius)
    dx = 2.0 * radius
    gap = WALL_GAP_RADII * radius
    # the small epsilon keeps an exact multiple (L = k 2r) at k particles despite rounding
    nx, ny, nz = (int(np.floor(length / dx + 1e-9)) for length in BLOCK)
    # no closer than the gap to the side walls either (drops a row across only where r > 1/30 m)
    ny = min(ny, int(np.floor((TANK[1] - 2.0 * gap) / dx + 1e-9)) + 1)
    y0 = 0.5 * TANK[1] - 0.5 * (ny - 1) * dx
    return DamBreakLattice(radius, (nx, ny, nz), (gap, y0, gap))


def particle_count(radius: float) -> int:
    """Fluid particles of the dam break at this radius (cheap: no positions built)."""
    return lattice(radius).n


def physics(radius: float) -> PhysicsConfig:
    """sphbench's physics for the dam break at radius ``radius`` [m]: h = 4 r, boundary grid 1.6 r,
    dt = 1 ms, XSPH 0.05, surface tension off; everything else at sphbench's defaults."""
    check_radius(radius)
    return PhysicsConfig(
        particle_radius=radius,
        support_radius=SUPPORT_RATIO * radius,
        boundary_spacing=BOUNDARY_SPACING_RATIO * radius,
        time_step=TIME_STEP,
        viscosity=XSPH,
        surface_tension=0.0,
    )


def dambreak_scene(radius: float = COLLAPSE_RADIUS) -> tuple[Scene, PhysicsConfig]:
    """The dam-break scene at particle radius ``radius`` [m] and the physics to run it with."""
    ph = physics(radius)
    lat = lattice(radius)
    fluid = lat.positions()
    walls = sample_open_box((0.0, 0.0, 0.0), TANK, ph.boundary_spacing)
    h = ph.support_radius
    lo = np.full(3, -h)
    hi = np.array(TANK) + h
    info = {
        "scene": "dambreak_collapse",
        "particle_radius": radius,
        "lattice_x": lat.counts[0],
        "lattice_y": lat.counts[1],
        "lattice_z": lat.counts[2],
        "tank": "x 4 m, y 1.5 m, z 3 m (open top)",
        "block": "x 1 m, y 1.4 m, z 1 m at the x = 0 wall",
    }
    return Scene(fluid, np.zeros_like(fluid), walls, lo, hi, info=info), ph


def solver_config(solver_cls):
    """The solver's config with the benchmark's tolerances set on whichever tolerance fields the solver
    has (sphbench's IISPH: ``tolerance``; DFSPH: ``density_tolerance``, ``divergence_tolerance``)."""
    fields = getattr(solver_cls.Config, "model_fields", {})
    wanted = {
        "tolerance": DENSITY_TOLERANCE,
        "density_tolerance": DENSITY_TOLERANCE,
        "divergence_tolerance": DIVERGENCE_TOLERANCE,
    }
    values = {k: v for k, v in wanted.items() if k in fields}
    if not values:
        raise ValueError(
            f"solver {getattr(solver_cls, 'name', solver_cls)!r} has none of the tolerance fields "
            f"{sorted(wanted)}: the dam break cannot set its tolerances"
        )
    return solver_cls.Config(**values)
