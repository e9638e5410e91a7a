"""Scene helpers shared by the experiments: rest height above a plane (host-side, numpy)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from sphbench.config import PhysicsConfig
from sphbench.host_kernels import cubic_w_numpy


def boundary_volumes(boundary_x: np.ndarray, h: float, gamma: float = 1.0) -> np.ndarray:
    """Akinci 2012 volumes V_b = gamma / sum_b' W_bb' on the host [m^3]."""
    tree = cKDTree(boundary_x)
    out = np.empty(boundary_x.shape[0])
    for b, nbrs in enumerate(tree.query_ball_point(boundary_x, h)):
        out[b] = gamma / cubic_w_numpy(np.linalg.norm(boundary_x[nbrs] - boundary_x[b], axis=1), h).sum()
    return out


def rest_height(sheet_xy: np.ndarray, plane_x: np.ndarray, physics: PhysicsConfig, plane_z: float = 0.0) -> float:
    """Height above the plane at which the largest summed density of a planar fluid configuration equals
    rho0 (bisection; density decreases with height): the lowest start at which no particle is
    compressed, so the first pressure solve does not launch the fluid. Used as the "rest height" of
    Akhunov et al. 2023 (section 5.1) for the planar scenes [m]."""
    h = physics.support_radius
    m = physics.fluid_mass
    rho0 = physics.rest_density
    lo_xy = sheet_xy.min(axis=0) - 2 * h
    hi_xy = sheet_xy.max(axis=0) + 2 * h
    near = np.all((plane_x[:, :2] >= lo_xy) & (plane_x[:, :2] <= hi_xy), axis=1)
    pts = plane_x[near]
    vol = boundary_volumes(pts, h, physics.boundary_volume_gamma)
    d_ff = np.linalg.norm(sheet_xy[:, None, :] - sheet_xy[None, :, :], axis=2)
    fluid_part = m * cubic_w_numpy(d_ff, h).sum(axis=1)

    def max_density(z: float) -> float:
        x = np.column_stack([sheet_xy, np.full(sheet_xy.shape[0], plane_z + z)])
        d = np.linalg.norm(x[:, None, :] - pts[None, :, :], axis=2)
        return float((fluid_part + rho0 * (cubic_w_numpy(d, h) * vol[None, :]).sum(axis=1)).max())

    lo, hi = 1e-4 * h, h
    if max_density(hi) >= rho0:
        return hi
    if max_density(lo) <= rho0:
        return lo
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if max_density(mid) > rho0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
