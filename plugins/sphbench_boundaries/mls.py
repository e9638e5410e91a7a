"""MLS pressure extrapolation (Band, Gissler, Peer, Teschner, "MLS pressure boundaries for divergence-free
and viscous SPH fluids", Computers & Graphics 76, 2018): every boundary sample gets the value at its
own position of a weighted least-squares linear fit of its fluid neighbours' pressures (physics.md 10).

Centred closed form (10.1): with w_f = V_f W(|x_b - x_f|), S = sum w, x_bar and p_bar the Shepard
averages, M = sum w (x_f - x_bar)(x_f - x_bar)^T and r = sum w (x_f - x_bar) p_f:
    beta = M^+ r,    p_b = p_bar + beta.(x_b - x_bar),    p_b = max(p_b, 0)  (10.3).

Fallbacks (10.2): no fluid neighbour -> p_b = 0 (affects nobody); fewer than ``min_fit_neighbors``
(default d + 1 = 4) -> the constant fit p_b = p_bar, which for one neighbour is that neighbour's
pressure, i.e. pressure mirroring with c_b = 2; otherwise the pseudo-inverse drops eigenvalues of M
below ``singular_threshold * S * dx^2`` (coplanar, collinear or nearly so). The fit is recomputed in
every pressure iteration from the solver's current pressures (or increments: the fit is linear).
"""

from __future__ import annotations

from typing import ClassVar, Literal

import warp as wp
from pydantic import Field

from sphbench.api import Boundary, PluginConfig, PressureSolveContext
from sphbench.core.kernels_sph import cubic_w
from sphbench.core.params import SphParams
from sphbench.core.sph_terms import Neighborhood


class MLSConfig(PluginConfig):
    min_fit_neighbors: int = Field(4, ge=2, description="below this many fluid neighbours use the constant fit")
    singular_threshold: float = Field(
        1.0e-2, gt=0, description="relative eigenvalue cut of the pseudo-inverse, times S dx^2 (physics.md suggests "
        "1e-3; on a resting column that let thin wall-normal spreads through and p_b overshot 7x)")
    weight_volume: Literal["current", "rest"] = Field(
        "current", description="V_f in the weights: m/rho_f (current) or m/rho0 (rest) [OPEN in physics.md]"
    )
    clamp_negative: bool = Field(True, description="p_b = max(p_b, 0) (10.3)")
    diagonal_factor: Literal[1, 2] = Field(
        1, description="c_b in the solver diagonal: 1 ignores dp_b/dp_i; 2 is the PM diagonal (safe fallback)"
    )


@wp.func
def mls_weight(xb: wp.vec3, f: int, x_f: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float), prm: SphParams,
               rest_volume: int) -> float:
    """w_bf = V_f W(|x_b - x_f|), V_f = m / rho_f (current) or m / rho0 (rest) [-]."""
    vol = prm.fluid_mass / prm.rho0
    if rest_volume == 0:
        vol = prm.fluid_mass / rho[f]
    return vol * cubic_w(wp.length(xb - x_f[f]), prm.h)


@wp.kernel
def mls_extrapolate_kernel(
    x_f: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    p: wp.array(dtype=float),
    nb: Neighborhood,
    prm: SphParams,
    min_fit: int,
    threshold: float,
    spacing: float,
    rest_volume: int,
    clamp: int,
    p_b: wp.array(dtype=float),
):
    b = wp.tid()
    n = nb.bf_cnt[b]
    out = float(0.0)
    if n > 0:
        xb = nb.x_b[b]
        s = float(0.0)
        xs = wp.vec3(0.0, 0.0, 0.0)
        ps = float(0.0)
        for k in range(n):
            f = nb.bf_idx[k, b]
            w = mls_weight(xb, f, x_f, rho, prm, rest_volume)
            s += w
            xs += w * x_f[f]
            ps += w * p[f]
        if s > 0.0:
            xbar = xs / s
            pbar = ps / s
            out = pbar
            if n >= min_fit:
                m = wp.mat33(0.0)
                r = wp.vec3(0.0, 0.0, 0.0)
                for k in range(n):
                    f = nb.bf_idx[k, b]
                    w = mls_weight(xb, f, x_f, rho, prm, rest_volume)
                    d = x_f[f] - xbar
                    m += w * wp.outer(d, d)
                    r += w * d * p[f]
                q, ev = wp.eig3(m)
                cut = threshold * s * spacing * spacing
                beta = wp.vec3(0.0, 0.0, 0.0)
                for c in range(3):
                    qc = wp.vec3(q[0, c], q[1, c], q[2, c])
                    if ev[c] > cut:
                        beta += (wp.dot(qc, r) / ev[c]) * qc
                out = pbar + wp.dot(beta, xb - xbar)
        if clamp != 0:
            out = wp.max(out, 0.0)
    p_b[b] = out


class MLSPressure(Boundary):
    name = "mls"
    citation = (
        "S. Band, C. Gissler, A. Peer, M. Teschner. MLS Pressure Boundaries for Divergence-Free and Viscous "
        "SPH Fluids. Computers & Graphics 76:37-46, 2018"
    )
    description = "Moving-least-squares extrapolation of fluid pressures to every boundary sample"
    Config = MLSConfig
    needs_boundary_lists: ClassVar[bool] = True

    @property
    def pair_factor(self) -> float:
        return 1.0

    @property
    def diagonal_factor(self) -> float:
        return float(self.config.diagonal_factor)

    def _extrapolate(self, ctx: PressureSolveContext) -> None:
        sim = self.sim
        if sim.model.n_boundary == 0:
            return
        cfg: MLSConfig = self.config
        wp.launch(
            mls_extrapolate_kernel,
            sim.model.n_boundary,
            inputs=[sim.state.x, sim.state.rho, ctx.pressure, sim.nb, sim.params, cfg.min_fit_neighbors,
                    cfg.singular_threshold, sim.physics.fluid_spacing, int(cfg.weight_volume == "rest"),
                    int(cfg.clamp_negative)],
            outputs=[self.pressure],
            device=sim.device,
        )

    def begin_solve(self, ctx: PressureSolveContext) -> None:
        self._extrapolate(ctx)

    def update_pressure(self, ctx: PressureSolveContext) -> None:
        self._extrapolate(ctx)
