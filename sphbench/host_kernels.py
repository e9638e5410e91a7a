"""The SPH kernel on the host (numpy, float64): scene set-up, the experiments' geometry and the tests'
references use it where Warp is not needed (or cannot be imported: a report machine). The device twin is
``sphbench.core.kernels_sph.cubic_w``; both are the cubic spline of Monaghan, "Smoothed particle
hydrodynamics", Annu. Rev. Astron. Astrophys. 30 (1992), written with support radius h (W = 0 for r >= h)."""

from __future__ import annotations

import math

import numpy as np

PI = math.pi


def cubic_w_numpy(r, h: float):
    """Host cubic spline, vectorised, the same formula as ``sphbench.core.kernels_sph.cubic_w`` (float64; used for scene
    set-up and as the tests' reference) [1/m^3]."""
    q = np.asarray(r, dtype=np.float64) / h
    sigma = 8.0 / (PI * h**3)
    return np.where(q <= 0.5, sigma * (6.0 * (q**3 - q**2) + 1.0), np.where(q < 1.0, sigma * 2.0 * (1.0 - q) ** 3, 0.0))
