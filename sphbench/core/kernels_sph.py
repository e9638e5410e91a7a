"""SPH kernel functions as ``@wp.func`` (3D).

All kernels take the *support radius* ``h`` [m] (W = 0 for r >= h), as in Koschier et al. 2019
(Eurographics tutorial on SPH).

- Cubic spline: Monaghan, "Smoothed particle hydrodynamics", Annu. Rev. Astron. Astrophys. 30 (1992),
  written with support h (Monaghan's smoothing length is h/2).
- Spiky gradient: Mueller, Charypar, Gross, "Particle-based fluid simulation for interactive
  applications", SCA 2003, eq. (21).
- Cohesion spline: Akinci, Akinci, Teschner, "Versatile surface tension and adhesion for SPH fluids",
  ACM TOG 32(6) 2013, eq. (2).

Gradients follow the convention grad W_ij = grad_{x_i} W(|x_i - x_j|) = W'(r) x_ij / r, which points
from i towards j because W' <= 0.
"""

import math

import warp as wp

from sphbench.host_kernels import cubic_w_numpy  # noqa: F401  (the host twin of cubic_w, re-exported)

PI = math.pi

# Gradients are set to zero below this fraction of h: the direction of x_ij is undefined at r = 0
# and self pairs must contribute nothing to gradient sums (zero keeps every pair sum antisymmetric).
GRAD_EPS_FRACTION = 1.0e-6


@wp.func
def cubic_w(r: float, h: float) -> float:
    """Cubic spline W(r) [1/m^3]; sigma_3 = 8 / (pi h^3)."""
    q = r / h
    sigma = 8.0 / (wp.pi * h * h * h)
    w = float(0.0)
    if q <= 0.5:
        w = sigma * (6.0 * (q * q * q - q * q) + 1.0)
    elif q < 1.0:
        t = 1.0 - q
        w = sigma * 2.0 * t * t * t
    return w


@wp.func
def cubic_grad(xij: wp.vec3, h: float) -> wp.vec3:
    """Gradient of the cubic spline with respect to x_i [1/m^4]."""
    r = wp.length(xij)
    g = wp.vec3(0.0, 0.0, 0.0)
    if r > 1.0e-6 * h and r < h:
        q = r / h
        sigma = 8.0 / (wp.pi * h * h * h)
        dwdr = float(0.0)
        if q <= 0.5:
            dwdr = 6.0 * sigma / h * (3.0 * q * q - 2.0 * q)
        else:
            t = 1.0 - q
            dwdr = -6.0 * sigma / h * t * t
        g = xij * (dwdr / r)
    return g


@wp.func
def spiky_grad(xij: wp.vec3, h: float) -> wp.vec3:
    """Gradient of the spiky kernel, -45 / (pi h^6) (h - r)^2 x_ij / r [1/m^4]."""
    r = wp.length(xij)
    g = wp.vec3(0.0, 0.0, 0.0)
    if r > 1.0e-6 * h and r < h:
        t = h - r
        g = xij * (-45.0 / (wp.pi * h * h * h * h * h * h) * t * t / r)
    return g


@wp.func
def cohesion_c(r: float, h: float) -> float:
    """Akinci 2013 cohesion spline C(r) [1/m^3]: repulsive (< 0) below h/2, attractive above."""
    c = float(0.0)
    if r > 0.0 and r < h:
        sigma = 32.0 / (wp.pi * wp.pow(h, 9.0))
        t = (h - r) * r
        t3 = t * t * t
        if r > 0.5 * h:
            c = sigma * t3
        else:
            c = sigma * (2.0 * t3 - wp.pow(h, 6.0) / 64.0)
    return c


def tiny_diagonal_scale(physics) -> float:
    """m^2 / h^8 [kg^2/m^8]: the scale of sum |m gradW|^2, against which a solver decides that a
    diagonal (DFSPH alpha denominator, IISPH a_ii, PB a_bb, the latter two times dt^2/rho0^2) is too
    small to divide by (the threshold is relative to h, not absolute, so it holds at every resolution)."""
    return physics.fluid_mass**2 / physics.support_radius**8


#: name -> gradient function used by every term of a pressure solve (one gradient for every term keeps
#: the solve's diagonal consistent with its forces; Koschier et al. 2019)
PRESSURE_GRADIENTS = {"spiky": spiky_grad, "cubic": cubic_grad}
