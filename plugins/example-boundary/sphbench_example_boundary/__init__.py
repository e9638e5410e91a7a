"""Shepard-averaged boundary pressure, written against sphbench's bare plugin interface.

Every boundary sample b takes the kernel-weighted average of the pressures of the fluid particles within
the support radius h (Shepard 1968):

    p_b = sum_f w_bf p_f / sum_f w_bf,      w_bf = V_f W(|x_b - x_f|),  V_f = m_f / rho_f,

and the fluid feels it through sphbench's pair rule with c_b = 1 (the pressure acceleration term
-Psi_b (p_i + p_b) / rho_i^2 gradW_ib). The average is the constant member of the moving-least-squares
family (Band, Gissler, Peer, Teschner 2018 fit a plane), with no hydrostatic correction: on a resting
column it under-reads the wall pressure by about rho0 |g| times the distance between the wall and the
fluid's weighted centre. It is a teaching example of what a third-party method needs, not a recommendation.

What the package shows:
- the entry point (pyproject.toml, group ``sphbench.boundaries``) is all the registration there is;
- a pydantic ``Config`` derived from ``PluginConfig`` (unknown keys and non-finite numbers are errors);
- its own Warp kernel, launched from the hooks the solvers call (``begin_solve``, ``update_pressure``), one
  thread per boundary sample, gathering over the boundary -> fluid lists it asks for with
  ``needs_boundary_lists``;
- the solver's diagonal: the exact derivative of the average with respect to p_i is 1 + w_ib / S_b, between
  1 (many fluid neighbours) and 2 (one); the example takes the upper bound 2, the pressure-mirroring
  diagonal, which over-estimates |a_ii| and so can only damp the Jacobi sweep (``diagonal_factor``).
"""

from __future__ import annotations

from typing import ClassVar, Literal

import warp as wp
from pydantic import Field

from sphbench.api import Boundary, PluginConfig, PressureSolveContext, SimulationContext
from sphbench.core.kernels_sph import cubic_w
from sphbench.core.params import SphParams
from sphbench.core.sph_terms import Neighborhood

__version__ = "0.2.0"


class ShepardConfig(PluginConfig):
    diagonal_factor: Literal[1, 2] = Field(
        2,
        description="c_b in the solver's diagonal: 2 bounds the exact 1 + w_ib/S_b from above (default); 1 "
        "ignores that p_b follows p_i",
    )


@wp.kernel
def shepard_average(
    x_f: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    p_f: wp.array(dtype=float),
    nb: Neighborhood,
    prm: SphParams,
    world_active: wp.array(dtype=wp.int32),
    p_b: wp.array(dtype=float),
):
    """p_b = sum_f V_f W_bf p_f / sum_f V_f W_bf [Pa] (0 without fluid neighbours)."""
    b = wp.tid()
    if world_active[nb.b_world[b]] == 0:  # that world's solve has converged: its pressures stay
        return
    xb = nb.x_b[b]
    weighted = float(0.0)
    total = float(0.0)
    for k in range(nb.bf_cnt[b]):
        f = nb.bf_idx[k, b]
        w = prm.fluid_mass / rho[f] * cubic_w(wp.length(xb - x_f[f]), prm.h)
        weighted += w * p_f[f]
        total += w
    p_b[b] = wp.where(total > 0.0, weighted / wp.max(total, 1.0e-30), 0.0)


class ShepardPressure(Boundary):
    name = "shepard"
    citation = "D. Shepard. A two-dimensional interpolation function for irregularly-spaced data. ACM 1968"
    description = "Shepard (kernel-weighted) average of the fluid pressures at every boundary sample"
    Config = ShepardConfig
    #: the validated parameters, an instance of ``Config`` (made by the plugin base), typed as this method's model
    config: ShepardConfig
    needs_boundary_lists: ClassVar[bool] = True

    @property
    def pair_factor(self) -> float:
        return 1.0

    @property
    def diagonal_factor(self) -> float:
        return float(self.config.diagonal_factor)

    def bind(self, ctx: SimulationContext, solves: tuple[str, ...] = ("density",)) -> None:
        super().bind(ctx, solves)  # allocates self.pressure, one p_b per sample, shared by the solves

    def _average(self, pctx: PressureSolveContext) -> None:
        ctx = self.ctx
        if ctx.n_boundary == 0:
            return
        wp.launch(
            shepard_average,
            ctx.n_boundary,
            inputs=[ctx.state.x, ctx.state.rho, pctx.pressure, ctx.nb, ctx.params, pctx.world_active],
            outputs=[self.pressure_array(pctx.kind)],
            device=ctx.device,
        )

    def begin_solve(self, pctx: PressureSolveContext) -> None:
        self._average(pctx)  # from the solver's initial guess (its warm start)

    def update_pressure(self, pctx: PressureSolveContext) -> None:
        self._average(pctx)  # every sweep, from the iterate the solver is about to apply

    def versions(self) -> dict[str, str]:
        return {"sphbench-example-boundary": __version__}
