"""Pressure boundaries (Band, Gissler, Ihmsen, Cornelis, Peer, Teschner, "Pressure boundaries for implicit
incompressible SPH", ACM TOG 37(2), 2018): one pressure unknown per boundary sample, from the sample's
own continuity equation, relaxed alongside the fluid pressures.

Boundary row of sample b (its own acceleration is zero), written with the fluid velocity that the
pressures act on, v_f (+ dt a_f where the solver keeps the acceleration separate):
    rho_b^pred = rho_b + dt sum_f m (v_b - (v_f + dt a_f)).gradW_bf,     v_b = 0,
    a_bb       = -dt^2 Psi_b sum_f (m / rho_f^2) |gradW_bf|^2,
    total iterate (IISPH):    p_b <- max(0, p_b + omega_b (rho0 - rho_b^pred) / a_bb),
    increments (DFSPH's kappa form):  dp_b = max(0, omega_b (rho0 - rho_b^pred) / a_bb).
Samples without fluid neighbours keep p_b = 0. The fluid rows see p_b through the pair rule with
c_b = 1. PB with DFSPH is not in the literature: with DFSPH's default (total-pressure) formulation each
of its two solves has its own boundary rows, solved exactly as with IISPH (the divergence solve's rows
have no density part); with the kappa formulation the rows act on the per-iteration increments (our
construction).

These defaults are sphbench's own construction, not Band et al.'s exact scheme. The boundary density
rho_b (the delicate part) is a choice:
- ``divergence`` (default): no density part; the rows only stop fluid moving into the wall;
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

from sphbench.api import Boundary, PluginConfig, PressureSolveContext, SimulationContext
from sphbench.core.kernels_sph import PRESSURE_GRADIENTS, cubic_w, cubic_w_numpy, tiny_diagonal_scale
from sphbench.core.params import SphParams
from sphbench.core.sph_terms import Neighborhood

DENSITY_MODES = {"calibrated": 0, "sph": 1, "divergence": 2}


class PBConfig(PluginConfig):
    boundary_density: Literal["divergence", "calibrated", "sph"] = Field(
        "divergence",
        description="how the boundary row's density is formed. divergence is the "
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
        description="boundary-row diagonal: exact d(Ap)_b/dp_b, or the response to raising all samples near b "
        "together, -dt^2 sum_f (m/rho_f^2) G_f.gradW_fb with G_f = sum_b' Psi_b' gradW_fb', never below the "
        "exact one. Boundary samples are denser than fluid, so with the exact diagonal the Jacobi sweep "
        "over-corrects by the number of samples a fluid particle sees and diverges on a resting column",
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
        exact = float(0.0)
        for k in range(n):
            f = nb.bf_idx[k, b]
            xbf = xb - x_f[f]
            fluid_w += cubic_w(wp.length(xbf), prm.h)
            g = grad(xbf, prm.h)  # gradW_bf = -gradW_fb
            exact += nb.psi_b[b] * prm.fluid_mass / (rho[f] * rho[f]) * wp.dot(g, g)
            if collective != 0:
                diag += prm.fluid_mass / (rho[f] * rho[f]) * wp.dot(g_f[f], -g)
        # The collective response is larger than the exact diagonal on a flat wetted wall (where the exact one
        # over-corrects), but at an edge or a thin sheet it can shrink toward 0 or change sign, which the
        # relaxed Jacobi sweep cannot take: never below the exact diagonal.
        if collective == 0 or diag < exact:
            diag = exact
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
                    active: wp.array(dtype=wp.int32), p_b: wp.array(dtype=float)):
        b = wp.tid()
        if active[nb.b_world[b]] == 0:  # the sample's world has converged: keep its pressure
            return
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


@wp.kernel
def boundary_self_density(grid_b: wp.uint64, x_b: wp.array(dtype=wp.vec3), b_active: wp.array(dtype=wp.int32),
                          psi_b: wp.array(dtype=float), h: float, out: wp.array(dtype=float)):
    """sum_b' Psi_b' W_bb' over active samples, the sample itself included [kg/m^3] (the boundary part of the
    literal SPH density of a sample)."""
    b = wp.tid()
    if b_active[b] == 0:
        out[b] = 0.0
        return
    xb = x_b[b]
    q = wp.hash_grid_query(grid_b, xb, h)
    acc = float(0.0)
    j = int(0)
    while wp.hash_grid_query_next(q, j):
        if b_active[j] != 0:
            r = wp.length(xb - x_b[j])
            if r < h:
                acc += psi_b[j] * cubic_w(r, h)
    out[b] = acc


@wp.kernel
def volume_ratio_kernel(volume_b: wp.array(dtype=float), fluid_volume: float, out: wp.array(dtype=float)):
    b = wp.tid()
    out[b] = volume_b[b] / fluid_volume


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

    def bind(self, ctx: SimulationContext, solves: tuple[str, ...] = ("density",)) -> None:
        super().bind(ctx, solves)
        cfg: PBConfig = self.config
        ph = ctx.physics
        dev = ctx.device
        nbnd = max(1, ctx.n_boundary)
        # One boundary-pressure iterate per solve: each is warm-started from its own last value.
        self.pressures = {kind: wp.zeros(nbnd, dtype=float, device=dev) for kind in solves}
        self.rho_b = wp.zeros(nbnd, dtype=float, device=dev)
        self.a_bb = wp.zeros(nbnd, dtype=float, device=dev)
        self.omega_scale = wp.ones(nbnd, dtype=float, device=dev)
        self.static_part = wp.zeros(nbnd, dtype=float, device=dev)
        rest = cfg.rest_distance_radii * ph.particle_radius
        self.wall_constant = 1.0 - wetted_wall_sum(ph, rest)
        self.boundary_gradient, self.begin_rows, self.update_rows = make_pb_kernels(ph.pressure_gradient)
        self.g_f = wp.zeros(ctx.n_fluid, dtype=wp.vec3, device=dev)
        self.eps = 1.0e-9 * ph.time_step**2 / ph.rest_density**2 * tiny_diagonal_scale(ph)
        self.boundary_changed()

    def boundary_changed(self) -> None:
        """Refresh what derives from the active samples and their volumes: the per-sample relaxation
        factor V_b / V_f^0 and, for the literal SPH density, the samples' own density sum."""
        ctx = self.ctx
        cfg: PBConfig = self.config
        if ctx.n_boundary == 0:
            return
        if cfg.omega == "volume_scaled":
            wp.launch(volume_ratio_kernel, ctx.n_boundary, inputs=[ctx.model.volume_b, ctx.physics.fluid_volume],
                      outputs=[self.omega_scale], device=ctx.device)
        if cfg.boundary_density == "sph":
            wp.launch(boundary_self_density, ctx.n_boundary,
                      inputs=[ctx.neighbors.grid_b.id, ctx.model.x_b, ctx.model.b_active, ctx.nb.psi_b,
                              ctx.physics.support_radius],
                      outputs=[self.static_part], device=ctx.device)

    def persistent_arrays(self) -> dict[str, tuple[str, wp.array]]:
        return {f"pressure_{kind}": ("boundary", arr) for kind, arr in self.pressures.items()}

    def pressure_array(self, kind: str) -> wp.array:
        return self.pressures.get(kind, self.pressure)

    def _base_omega(self, pctx: PressureSolveContext) -> float:
        mode = self.config.omega
        return float(mode) if not isinstance(mode, str) else pctx.omega

    def begin_solve(self, pctx: PressureSolveContext) -> None:
        ctx = self.ctx
        if ctx.n_boundary == 0:
            return
        cfg: PBConfig = self.config
        collective = cfg.diagonal == "collective"
        if collective:
            wp.launch(self.boundary_gradient, ctx.n_fluid, inputs=[ctx.state.x, ctx.nb, ctx.params],
                      outputs=[self.g_f], device=ctx.device)
        wp.launch(self.begin_rows, ctx.n_boundary,
                  inputs=[ctx.state.x, ctx.state.rho, self.g_f, int(collective), ctx.nb, ctx.params,
                          DENSITY_MODES[cfg.boundary_density],
                          int(pctx.kind == "divergence" or cfg.boundary_density == "divergence"), self.wall_constant,
                          self.static_part, cfg.initial_pressure_factor, int(pctx.increments)],
                  outputs=[self.rho_b, self.a_bb, self.pressure_array(pctx.kind)], device=ctx.device)

    def update_pressure(self, pctx: PressureSolveContext) -> None:
        ctx = self.ctx
        if ctx.n_boundary == 0:
            return
        wp.launch(self.update_rows, ctx.n_boundary,
                  inputs=[ctx.state.x, pctx.velocity, pctx.acceleration, ctx.nb, ctx.params, self.rho_b, self.a_bb,
                          self._base_omega(pctx), self.omega_scale, int(pctx.increments), self.eps,
                          pctx.world_active],
                  outputs=[self.pressure_array(pctx.kind)], device=ctx.device)
