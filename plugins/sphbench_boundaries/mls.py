"""MLS pressure extrapolation (Band, Gissler, Peer, Teschner, "MLS pressure boundaries for divergence-free
and viscous SPH fluids", Computers & Graphics 76, 2018): every boundary sample gets the value at its
own position of a weighted least-squares linear fit of its fluid neighbours' pressures.

Centred closed form: with w_f = V_f W(|x_b - x_f|), S = sum w, x_bar and p_bar the Shepard averages,
M = sum w (x_f - x_bar)(x_f - x_bar)^T and r = sum w (x_f - x_bar) p_f,
    beta = M^+ r,    p_b = p_bar + beta.(x_b - x_bar),    p_b = max(p_b, 0).
Since M^+ is symmetric, beta.(x_b - x_bar) = sum_f w_f p_f (x_f - x_bar).g with g = M^+ (x_b - x_bar), so

    p_b = sum_f c_bf p_f,    c_bf = w_f (1/S + (x_f - x_bar).g).

The weights, and so the coefficients c_bf, depend only on positions and densities, which do not change
within a step: the fit (one 3 x 3 eigendecomposition per sample) is made once per step, after the
densities, and every pressure iteration only forms the weighted sum. The sum is linear in the data,
so it serves total pressures and per-iteration increments alike.

Fallbacks: no fluid neighbour -> p_b = 0 (affects nobody); fewer than ``min_fit_neighbors`` (default
d + 1 = 4) -> the constant fit p_b = p_bar (g = 0), which for one neighbour is that neighbour's
pressure, i.e. pressure mirroring with c_b = 2; otherwise the pseudo-inverse drops eigenvalues of M below
``singular_threshold * S * dx^2`` (coplanar, collinear or nearly so).

The solver's diagonal (``diagonal_factor``): ``consistent`` (default) is the derivative of the fluid
particle's own pressure term including its share in the fit of each boundary neighbour,
c_ib = 1 + dp_b/dp_i = 1 + c_bi, so that MLS with one fluid neighbour is pressure mirroring in force and
in diagonal (c_ib = 2). c_bi is clamped to [0, 1] (a linear fit extrapolates with weights outside that
range, and unclamped factors turned a particle's diagonal positive on a collapsing block, which blew
up), and the clamp of p_b is not differentiated. ``1`` ignores dp_b/dp_i (the form of the
evaluated paper's framework, openMaelstrom); ``2`` is the PM diagonal everywhere.
"""

from __future__ import annotations

import functools
from typing import ClassVar, Literal

import warp as wp
from pydantic import Field

from sphbench.api import Boundary, PluginConfig, PressureSolveContext, SimulationContext
from sphbench.core.kernels_sph import PRESSURE_GRADIENTS, cubic_w
from sphbench.core.params import SphParams
from sphbench.core.sph_terms import Neighborhood


class MLSConfig(PluginConfig):
    min_fit_neighbors: int = Field(4, ge=2, description="below this many fluid neighbours use the constant fit")
    singular_threshold: float = Field(
        1.0e-2,
        gt=0,
        description="relative eigenvalue cut of the pseudo-inverse, times S dx^2 (1e-3 let thin "
        "wall-normal spreads through on a resting column and p_b overshot 7x)",
    )
    weight_volume: Literal["current", "rest"] = Field(
        "current", description="V_f in the weights: m/rho_f (current) or m/rho0 (rest)"
    )
    clamp_negative: bool = Field(True, description="p_b = max(p_b, 0)")
    diagonal_factor: Literal["consistent", 1, 2] = Field(
        "consistent",
        description="c_b in the solver diagonal: consistent = 1 + dp_b/dp_i per pair (MLS = PM for one "
        "neighbour), 1 ignores dp_b/dp_i (openMaelstrom), 2 is the PM diagonal",
    )


@wp.func
def mls_weight(xb: wp.vec3, xf: wp.vec3, rho_f: float, prm: SphParams, rest_volume: int) -> float:
    """w_bf = V_f W(|x_b - x_f|), V_f = m / rho_f (current) or m / rho0 (rest) [-]."""
    vol = prm.fluid_mass / prm.rho0
    if rest_volume == 0:
        vol = prm.fluid_mass / rho_f
    return vol * cubic_w(wp.length(xb - xf), prm.h)


@wp.kernel
def mls_fit_kernel(
    x_f: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    nb: Neighborhood,
    prm: SphParams,
    min_fit: int,
    threshold: float,
    spacing: float,
    rest_volume: int,
    coeff: wp.array2d(dtype=float),
    inv_s: wp.array(dtype=float),
    xbar_out: wp.array(dtype=wp.vec3),
    g_out: wp.array(dtype=wp.vec3),
):
    """Per sample: S, x_bar, g = M^+ (x_b - x_bar) and the coefficients c_bf of p_b = sum_f c_bf p_f."""
    b = wp.tid()
    n = nb.bf_cnt[b]
    xb = nb.x_b[b]
    s = float(0.0)
    xs = wp.vec3(0.0, 0.0, 0.0)
    for k in range(n):
        f = nb.bf_idx[k, b]
        w = mls_weight(xb, x_f[f], rho[f], prm, rest_volume)
        s += w
        xs += w * x_f[f]
    isum = float(0.0)
    xbar = xb
    g = wp.vec3(0.0, 0.0, 0.0)
    if s > 0.0:
        isum = 1.0 / s
        xbar = xs / s
        if n >= min_fit:
            m = wp.mat33(0.0)
            for k in range(n):
                f = nb.bf_idx[k, b]
                w = mls_weight(xb, x_f[f], rho[f], prm, rest_volume)
                d = x_f[f] - xbar
                m += w * wp.outer(d, d)
            q, ev = wp.eig3(m)
            cut = threshold * s * spacing * spacing
            rel = xb - xbar
            for c in range(3):
                qc = wp.vec3(q[0, c], q[1, c], q[2, c])
                if ev[c] > cut:
                    g += (wp.dot(qc, rel) / ev[c]) * qc
    for k in range(n):
        f = nb.bf_idx[k, b]
        w = mls_weight(xb, x_f[f], rho[f], prm, rest_volume)
        coeff[k, b] = w * (isum + wp.dot(x_f[f] - xbar, g))
    inv_s[b] = isum
    xbar_out[b] = xbar
    g_out[b] = g


@wp.kernel
def mls_evaluate_kernel(
    p: wp.array(dtype=float), nb: Neighborhood, coeff: wp.array2d(dtype=float), clamp: int, p_b: wp.array(dtype=float)
):
    """p_b = sum_f c_bf p_f (clamped at 0): the fitted plane at the sample, for the current pressures."""
    b = wp.tid()
    out = float(0.0)
    for k in range(nb.bf_cnt[b]):
        out += coeff[k, b] * p[nb.bf_idx[k, b]]
    if clamp != 0:
        out = wp.max(out, 0.0)
    p_b[b] = out


@functools.cache
def mls_diagonal_kernel(gradient: str):
    grad = PRESSURE_GRADIENTS[gradient]

    @wp.kernel(module="unique")
    def diagonal_gradient(
        x_f: wp.array(dtype=wp.vec3),
        rho: wp.array(dtype=float),
        nb: Neighborhood,
        prm: SphParams,
        rest_volume: int,
        inv_s: wp.array(dtype=float),
        xbar: wp.array(dtype=wp.vec3),
        g: wp.array(dtype=wp.vec3),
        out: wp.array(dtype=wp.vec3),
    ):
        """sum_b (1 + c_bi) Psi_b gradW_ib: the boundary part of the diagonal's G_c, with c_bi the weight of
        particle i in sample b's fit (dp_b/dp_i)."""
        i = wp.tid()
        xi = x_f[i]
        acc = wp.vec3(0.0, 0.0, 0.0)
        for k in range(nb.fb_cnt[i]):
            b = nb.fb_idx[k, i]
            xb = nb.x_b[b]
            c = mls_weight(xb, xi, rho[i], prm, rest_volume) * (inv_s[b] + wp.dot(xi - xbar[b], g[b]))
            # A linear fit extrapolates with weights outside [0, 1]; clamped, c_ib stays in [1, 2], the range of
            # the two pressure-mirroring diagonals. Unclamped, a collapsing block got a positive a_ii and blew up.
            acc += (1.0 + wp.clamp(c, 0.0, 1.0)) * nb.psi_b[b] * grad(xi - xb, prm.h)
        out[i] = acc

    return diagonal_gradient


class MLSPressure(Boundary):
    name = "mls"
    citation = (
        "S. Band, C. Gissler, A. Peer, M. Teschner. MLS Pressure Boundaries for Divergence-Free and Viscous "
        "SPH Fluids. Computers & Graphics 76:37-46, 2018"
    )
    description = "Moving-least-squares extrapolation of fluid pressures to every boundary sample"
    Config = MLSConfig
    #: the validated parameters, an instance of ``Config`` (set by :class:`~sphbench.api.Plugin`); declared here
    #: for the type checker only (a bare annotation: no class attribute is created)
    config: MLSConfig
    folds_check: ClassVar[bool] = True  # p_b is a function of the fluid pressures alone
    needs_boundary_lists: ClassVar[bool] = True

    @property
    def pair_factor(self) -> float:
        return 1.0

    # a property of the configuration, as Boundary.per_pair_diagonal invites
    @property
    def per_pair_diagonal(self) -> bool:
        return self.config.diagonal_factor == "consistent"

    @property
    def diagonal_factor(self) -> float:
        factor = self.config.diagonal_factor
        return 1.0 if factor == "consistent" else float(factor)

    def bind(self, ctx: SimulationContext, solves: tuple[str, ...] = ("density",)) -> None:
        super().bind(ctx, solves)
        dev = ctx.device
        nbnd = max(1, ctx.n_boundary)
        cap = ctx.nb.bf_idx.shape[0]
        self.coeff = wp.zeros((cap, nbnd), dtype=float, device=dev)
        self.inv_s = wp.zeros(nbnd, dtype=float, device=dev)
        self.xbar = wp.zeros(nbnd, dtype=wp.vec3, device=dev)
        self.g = wp.zeros(nbnd, dtype=wp.vec3, device=dev)
        self._diagonal = mls_diagonal_kernel(ctx.physics.pressure_gradient)

    def after_density(self) -> None:
        ctx = self.ctx
        if ctx.n_boundary == 0:
            return
        cfg: MLSConfig = self.config
        rest = int(cfg.weight_volume == "rest")
        wp.launch(
            mls_fit_kernel,
            ctx.n_boundary,
            inputs=[
                ctx.state.x,
                ctx.state.rho,
                ctx.nb,
                ctx.params,
                cfg.min_fit_neighbors,
                cfg.singular_threshold,
                ctx.physics.fluid_spacing,
                rest,
            ],
            outputs=[self.coeff, self.inv_s, self.xbar, self.g],
            device=ctx.device,
        )
        if self.per_pair_diagonal:
            wp.launch(
                self._diagonal,
                ctx.n_fluid,
                inputs=[ctx.state.x, ctx.state.rho, ctx.nb, ctx.params, rest, self.inv_s, self.xbar, self.g],
                outputs=[self.diagonal_gradient],
                device=ctx.device,
            )

    def _extrapolate(self, pctx: PressureSolveContext) -> None:
        ctx = self.ctx
        if ctx.n_boundary == 0:
            return
        wp.launch(
            mls_evaluate_kernel,
            ctx.n_boundary,
            inputs=[pctx.pressure, ctx.nb, self.coeff, int(self.config.clamp_negative)],
            outputs=[self.pressure],
            device=ctx.device,
        )

    def begin_solve(self, pctx: PressureSolveContext) -> None:
        self._extrapolate(pctx)

    def update_pressure(self, pctx: PressureSolveContext) -> None:
        self._extrapolate(pctx)
