"""Pressure boundaries (Band, Gissler, Ihmsen, Cornelis, Peer, Teschner, "Pressure boundaries for implicit
incompressible SPH", ACM TOG 37(2), 2018): one pressure unknown per boundary sample, from the sample's
own continuity equation, relaxed alongside the fluid pressures (physics.md 9).

Boundary row of sample b (its own acceleration is zero; 9.1-9.4), written with the fluid velocity that
the pressures act on, v_f (+ dt a_f where the solver keeps the acceleration separate):
    rho_b^pred = rho_b + dt sum_f m (v_b - (v_f + dt a_f)).gradW_bf,     v_b = 0,
    a_bb       = -dt^2 Psi_b sum_f (m / rho_f^2) |gradW_bf|^2,
    total iterate (IISPH):    p_b <- max(0, p_b + omega_b (rho0 - rho_b^pred) / a_bb),
    increments (DFSPH):       dp_b = max(0, omega_b (rho0 - rho_b^pred) / a_bb)   (physics.md 8.6 [R]).
Samples without fluid neighbours keep p_b = 0. The fluid rows see p_b through the pair rule (6.1) with
c_b = 1. DFSPH + PB is not in the literature; this is the construction physics.md 8.6 proposes.

The boundary density rho_b (9.3, the delicate part) is a choice:
- ``divergence`` (default): no density part; the rows only stop fluid moving into the wall (option 3);
- ``calibrated``: rho_b / rho0 = sum_f V_f^0 W_bf + c, with c chosen so that a flat wall
  sample wetted by a resting cubic lattice whose first layer is ``rest_distance_radii`` r away is at rest;
- ``sph``: the literal sum over fluid and boundary samples (biased high on single-layer walls).
The error that stops the solve is the fluid rows' (comparable with PM and MLS).
"""

from __future__ import annotations

import functools
from typing import ClassVar, Literal

import numpy as np
import warp as wp
from pydantic import Field

from sphbench.api import Boundary, PluginConfig, PressureSolveContext
from sphbench.core.kernels_sph import PRESSURE_GRADIENTS, cubic_w, cubic_w_numpy, tiny_diagonal_scale
from sphbench.core.params import SphParams
from sphbench.core.sph_terms import Neighborhood

DENSITY_MODES = {"calibrated": 0, "sph": 1, "divergence": 2}


class PBConfig(PluginConfig):
    boundary_density: Literal["divergence", "calibrated", "sph"] = Field(
        "divergence",
        description="how the boundary row's density is formed (physics.md 9.3 options 3, 2, 1). divergence is the "
        "default: with calibrated, a lone particle at its rest height makes its wall samples look compressed "
        "(the constant assumes a wetted wall) and is launched; sph blows up a resting column",
    )
    rest_distance_radii: float = Field(
        2.4, gt=0,
        description="calibration: the first fluid layer's distance from the wall, in particle radii. 2.4 r puts "
        "the floor's p_b of a resting column within 10 % of hydrostatic; at 2 r the rows hardly engage and "
        "the bottom fluid layer carries the weight alone",
    )
    omega: float | Literal["solver", "volume_scaled"] = Field(
        "solver", description="boundary-row relaxation: the solver's omega, omega * V_b / V_f^0, or a number"
    )
    initial_pressure_factor: float = Field(0.5, ge=0, le=1, description="p_b^0 = factor * p_b(t - dt)")
    diagonal: Literal["collective", "exact"] = Field(
        "collective",
        description="boundary-row diagonal: exact d(Ap)_b/dp_b (9.3), or the response to raising all samples "
        "near b together, -dt^2 sum_f (m/rho_f^2) G_f.gradW_fb with G_f = sum_b' Psi_b' gradW_fb'. Boundary "
        "samples are denser than fluid, so with the exact diagonal the Jacobi sweep over-corrects by the "
        "number of samples a fluid particle sees and diverges on a resting column",
    )


def wetted_wall_sum(physics, rest_distance: float) -> float:
    """sum_f V_f^0 W_bf for a wall sample under a half-space cubic fluid lattice whose first layer is
    ``rest_distance`` above it [-]."""
    h = physics.support_radius
    dx = physics.fluid_spacing
    k = np.arange(-int(np.ceil(h / dx)) - 1, int(np.ceil(h / dx)) + 2)
    layers = rest_distance + dx * np.arange(0, int(np.ceil(h / dx)) + 1)
    xx, yy, zz = np.meshgrid(k * dx, k * dx, layers, indexing="ij")
    return float(dx**3 * cubic_w_numpy(np.sqrt(xx**2 + yy**2 + zz**2), h).sum())


@functools.cache
def make_pb_kernels(gradient: str):
    grad = PRESSURE_GRADIENTS[gradient]

    @wp.kernel(module="unique")
    def boundary_gradient(x_f: wp.array(dtype=wp.vec3), nb: Neighborhood, prm: SphParams,
                          g_out: wp.array(dtype=wp.vec3)):
        """G_f = sum_b Psi_b gradW_fb: how fluid particle f responds to a uniform boundary pressure."""
        i = wp.tid()
        g = wp.vec3(0.0, 0.0, 0.0)
        for k in range(nb.fb_cnt[i]):
            b = nb.fb_idx[k, i]
            g += nb.psi_b[b] * grad(x_f[i] - nb.x_b[b], prm.h)
        g_out[i] = g

    @wp.kernel(module="unique")
    def begin_rows(x_f: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float), g_f: wp.array(dtype=wp.vec3),
                   collective: int, nb: Neighborhood, prm: SphParams,
                   mode: int, divergence: int, wall_constant: float, static_part: wp.array(dtype=float),
                   warm: float, increments: int, rho_b: wp.array(dtype=float), a_bb: wp.array(dtype=float),
                   p_b: wp.array(dtype=float)):
        b = wp.tid()
        n = nb.bf_cnt[b]
        xb = nb.x_b[b]
        fluid_w = float(0.0)
        diag = float(0.0)
        for k in range(n):
            f = nb.bf_idx[k, b]
            xbf = xb - x_f[f]
            fluid_w += cubic_w(wp.length(xbf), prm.h)
            g = grad(xbf, prm.h)  # gradW_bf = -gradW_fb
            if collective != 0:
                diag += prm.fluid_mass / (rho[f] * rho[f]) * wp.dot(g_f[f], -g)
            else:
                diag += nb.psi_b[b] * prm.fluid_mass / (rho[f] * rho[f]) * wp.dot(g, g)
        dens = prm.rho0
        if divergence == 0:
            if mode == 0:
                dens = prm.rho0 * (prm.fluid_mass / prm.rho0 * fluid_w + wall_constant)
            elif mode == 1:
                dens = prm.fluid_mass * fluid_w + static_part[b]
        rho_b[b] = dens
        a_bb[b] = -prm.dt * prm.dt * diag
        if increments != 0 or n == 0:
            p_b[b] = 0.0
        else:
            p_b[b] = warm * p_b[b]

    @wp.kernel(module="unique")
    def update_rows(x_f: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), acc: wp.array(dtype=wp.vec3),
                    nb: Neighborhood, prm: SphParams, rho_b: wp.array(dtype=float), a_bb: wp.array(dtype=float),
                    omega: float, omega_scale: wp.array(dtype=float), increments: int, eps: float,
                    p_b: wp.array(dtype=float)):
        b = wp.tid()
        n = nb.bf_cnt[b]
        d = a_bb[b]
        if n == 0 or d > -eps:
            p_b[b] = 0.0
            return
        xb = nb.x_b[b]
        rate = float(0.0)
        for k in range(n):
            f = nb.bf_idx[k, b]
            vf = v[f] + prm.dt * acc[f]
            rate += prm.fluid_mass * wp.dot(-vf, grad(xb - x_f[f], prm.h))
        residual = prm.rho0 - (rho_b[b] + prm.dt * rate)
        step = omega * omega_scale[b] * residual / d
        if increments != 0:
            p_b[b] = wp.max(step, 0.0)
        else:
            p_b[b] = wp.max(p_b[b] + step, 0.0)

    return boundary_gradient, begin_rows, update_rows


class PressureBoundaries(Boundary):
    name = "pb"
    citation = (
        "S. Band, C. Gissler, M. Ihmsen, J. Cornelis, A. Peer, M. Teschner. Pressure Boundaries for Implicit "
        "Incompressible SPH. ACM TOG 37(2), Article 14, 2018"
    )
    description = "Pressure boundaries: one pressure unknown per boundary sample, solved with the fluid"
    Config = PBConfig
    needs_boundary_lists: ClassVar[bool] = True

    @property
    def pair_factor(self) -> float:
        return 1.0

    def bind(self, sim) -> None:
        super().bind(sim)
        cfg: PBConfig = self.config
        ph = sim.physics
        dev = sim.device
        nbnd = max(1, sim.model.n_boundary)
        self.rho_b = wp.zeros(nbnd, dtype=float, device=dev)
        self.a_bb = wp.zeros(nbnd, dtype=float, device=dev)
        # per-sample factor on the relaxation: 1, or V_b / V_f^0 for "volume_scaled" (static)
        if cfg.omega == "volume_scaled" and sim.model.n_boundary:
            scale = sim.model.volume_b.numpy() / ph.fluid_spacing**3  # V_b / V_f^0
        else:
            scale = np.ones(nbnd)
        self.omega_scale = wp.array(scale.astype(np.float32), dtype=float, device=dev)
        self.static_part = wp.zeros(nbnd, dtype=float, device=dev)
        rest = cfg.rest_distance_radii * ph.particle_radius
        self.wall_constant = 1.0 - wetted_wall_sum(ph, rest)
        if sim.model.n_boundary and cfg.boundary_density == "sph":
            from scipy.spatial import cKDTree

            xb = sim.scene.boundary_x
            psi = sim.psi_b.numpy()[: sim.model.n_boundary]
            tree = cKDTree(xb)
            part = np.array([(psi[nn] * cubic_w_numpy(np.linalg.norm(xb[nn] - xb[b], axis=1), ph.support_radius)).sum()
                             for b, nn in enumerate(tree.query_ball_point(xb, ph.support_radius))])
            self.static_part.assign(part.astype(np.float32))
        self.boundary_gradient, self.begin_rows, self.update_rows = make_pb_kernels(ph.pressure_gradient)
        self.g_f = wp.zeros(sim.n_fluid, dtype=wp.vec3, device=dev)
        self.eps = 1.0e-9 * ph.time_step**2 / ph.rest_density**2 * tiny_diagonal_scale(ph)

    def _base_omega(self, ctx: PressureSolveContext) -> float:
        mode = self.config.omega
        return float(mode) if not isinstance(mode, str) else ctx.omega

    def begin_solve(self, ctx: PressureSolveContext) -> None:
        sim = self.sim
        if sim.model.n_boundary == 0:
            return
        cfg: PBConfig = self.config
        collective = cfg.diagonal == "collective"
        if collective:
            wp.launch(self.boundary_gradient, sim.n_fluid, inputs=[sim.state.x, sim.nb, sim.params],
                      outputs=[self.g_f], device=sim.device)
        wp.launch(self.begin_rows, sim.model.n_boundary,
                  inputs=[sim.state.x, sim.state.rho, self.g_f, int(collective), sim.nb, sim.params,
                          DENSITY_MODES[cfg.boundary_density],
                          int(ctx.kind == "divergence" or cfg.boundary_density == "divergence"), self.wall_constant,
                          self.static_part, cfg.initial_pressure_factor, int(ctx.increments)],
                  outputs=[self.rho_b, self.a_bb, self.pressure], device=sim.device)

    def update_pressure(self, ctx: PressureSolveContext) -> None:
        sim = self.sim
        if sim.model.n_boundary == 0:
            return
        wp.launch(self.update_rows, sim.model.n_boundary,
                  inputs=[sim.state.x, ctx.velocity, ctx.acceleration, sim.nb, sim.params, self.rho_b, self.a_bb,
                          self._base_omega(ctx), self.omega_scale, int(ctx.increments), self.eps],
                  outputs=[self.pressure], device=sim.device)
