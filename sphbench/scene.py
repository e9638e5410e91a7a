"""Host-side scene description and samplers (numpy only; no Warp).

A :class:`Scene` is what an experiment builds: fluid positions and velocities, boundary samples
with named groups (e.g. a removable wall), and the domain box that a particle must stay in.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Scene:
    """Initial particle configuration, SI units.

    Attributes:
        fluid_x: fluid positions, shape (N, 3) [m].
        fluid_v: fluid velocities, shape (N, 3) [m/s].
        boundary_x: boundary sample positions, shape (M, 3) [m].
        boundary_groups: name -> indices into ``boundary_x`` (walls that a protocol may remove).
        domain_lo, domain_hi: a particle outside this box has left the domain (unstable run) [m].
        fluid_pairs: False when no two fluid particles can ever interact (a lone particle): the
            step then skips the fluid-fluid passes (XSPH, surface tension), with identical results.
        info: counts and geometry facts recorded in the run file (e.g. the paper's particle count).
    """

    fluid_x: np.ndarray
    fluid_v: np.ndarray
    boundary_x: np.ndarray
    domain_lo: np.ndarray
    domain_hi: np.ndarray
    boundary_groups: dict[str, np.ndarray] = field(default_factory=dict)
    fluid_pairs: bool = True
    info: dict[str, float | int | str] = field(default_factory=dict)

    @property
    def n_fluid(self) -> int:
        return int(self.fluid_x.shape[0])

    @property
    def n_boundary(self) -> int:
        return int(self.boundary_x.shape[0])


def grid_points(length: float, spacing: float) -> np.ndarray:
    """Points at exactly ``spacing`` covering [0, length], centred so that both edges get the same
    margin (length need not be a multiple of spacing) [m]."""
    n = int(np.floor(length / spacing + 1e-9)) + 1
    offset = 0.5 * (length - (n - 1) * spacing)
    return offset + spacing * np.arange(n)


def sample_rectangle(origin, u, v, length_u: float, length_v: float, spacing: float) -> np.ndarray:
    """One layer of boundary samples on the rectangle origin + s u + t v, s in [0, Lu], t in [0, Lv],
    on a regular grid of the given spacing (spec: 0.08 m, no sampling optimisation)."""
    origin, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
    s = grid_points(length_u, spacing)
    t = grid_points(length_v, spacing)
    ss, tt = np.meshgrid(s, t, indexing="ij")
    return origin + ss.reshape(-1, 1) * u + tt.reshape(-1, 1) * v


def sample_open_box(lo, hi, spacing: float, floor: bool = True) -> np.ndarray:
    """Floor and four side walls of an open-top box with interior [lo, hi]; one layer at the
    interior faces. Edge lines shared by two walls are sampled once."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    size = hi - lo
    parts = []
    if floor:
        parts.append(sample_rectangle(lo, (1, 0, 0), (0, 1, 0), size[0], size[1], spacing))
    for axis in (0, 1):
        other = 1 - axis
        eu = np.zeros(3)
        eu[other] = 1.0
        for side in (lo[axis], hi[axis]):
            origin = lo.copy()
            origin[axis] = side
            parts.append(sample_rectangle(origin, eu, (0, 0, 1), size[other], size[2], spacing))
    pts = np.concatenate(parts)
    return unique_points(pts, tol=1e-3 * spacing)


def unique_points(points: np.ndarray, tol: float) -> np.ndarray:
    """Remove duplicates closer than ``tol`` (keeps the first), preserving order."""
    keys = np.round(points / tol).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def cubic_lattice(origin, counts: tuple[int, int, int], spacing: float) -> np.ndarray:
    """Cubic lattice of fluid particles, x fastest then y then z (layer by layer) [m]."""
    nx, ny, nz = counts
    zz, yy, xx = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1) * spacing
    return np.asarray(origin, dtype=np.float64) + pts


def hex_sheet(rings: int, spacing: float, center) -> np.ndarray:
    """Planar hexagonal sheet in the XY plane: the centre particle and ``rings`` hexagonal rings
    (ring k holds 6 k particles) at nearest-neighbour distance ``spacing`` [m]."""
    pts = []
    for q in range(-rings, rings + 1):
        for r in range(max(-rings, -q - rings), min(rings, -q + rings) + 1):
            x = spacing * (q + 0.5 * r)
            y = spacing * (np.sqrt(3.0) / 2.0) * r
            pts.append((x, y, 0.0))
    pts = np.array(pts, dtype=np.float64)
    # Centre first, then by ring distance, for readable particle ids.
    order = np.lexsort((np.arctan2(pts[:, 1], pts[:, 0]), np.round(np.hypot(pts[:, 0], pts[:, 1]), 9)))
    return pts[order] + np.asarray(center, dtype=np.float64)
