"""Hydrostatic checks of a resting column (pure numpy/scipy).

At rest the SPH momentum equation balances the discrete pressure gradient against gravity. For a
linear pressure field p = p0 + (dp/dz) z the symmetric SPH gradient returns kappa_zz dp/dz, where

    kappa_zz,i = sum_j V_j (-W'(r_ij) / r_ij) z_ij^2

is the discrete normalisation of the gradient kernel over particle i's actual neighbourhood (1 for the
continuous kernel; on a cubic lattice at h = 2 dx about 0.956 for the spiky and 1.020 for the cubic
spline gradient). A resting column therefore settles at dp/dz = rho0 |g| / kappa_zz: the fitted slope
times kappa_zz is what says whether the pressure balances gravity, and the slope alone carries the
kernel's discretisation bias.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

PI = np.pi


def kernel_derivative(r: np.ndarray, h: float, kernel: str) -> np.ndarray:
    """dW/dr of the pressure-gradient kernel (``spiky``, Mueller et al. 2003, or ``cubic``, Monaghan 1992,
    written with support h) [1/m^4]."""
    r = np.asarray(r, dtype=np.float64)
    if kernel == "spiky":
        return np.where(r < h, -45.0 / (PI * h**6) * (h - r) ** 2, 0.0)
    if kernel == "cubic":
        q = r / h
        sigma = 8.0 / (PI * h**3)
        return np.where(
            q <= 0.5,
            6.0 * sigma / h * (3.0 * q * q - 2.0 * q),
            np.where(q < 1.0, -6.0 * sigma / h * (1.0 - q) ** 2, 0.0),
        )
    raise ValueError(f"unknown gradient kernel {kernel!r}; allowed: spiky, cubic")


def gradient_normalization(
    x: np.ndarray, rho: np.ndarray, mass: float, h: float, kernel: str, axis: int = 2
) -> np.ndarray:
    """kappa_aa per particle over its fluid neighbours, V_j = m / rho_j [-]; x (N, 3) [m], rho (N,) [kg/m^3]."""
    x = np.asarray(x, dtype=np.float64)
    pairs = cKDTree(x).query_pairs(h, output_type="ndarray")
    out = np.zeros(x.shape[0])
    if pairs.size == 0:
        return out
    d = x[pairs[:, 0]] - x[pairs[:, 1]]
    r = np.linalg.norm(d, axis=1)
    w = -kernel_derivative(r, h, kernel) / np.maximum(r, 1e-12 * h) * d[:, axis] ** 2
    np.add.at(out, pairs[:, 0], mass / rho[pairs[:, 1]] * w)
    np.add.at(out, pairs[:, 1], mass / rho[pairs[:, 0]] * w)
    return out


def hydrostatic_slope(z: np.ndarray, p: np.ndarray, select: np.ndarray) -> float:
    """Least-squares dp/dz over the selected particles [Pa/m]."""
    return float(np.polyfit(np.asarray(z)[select], np.asarray(p)[select], 1)[0])
