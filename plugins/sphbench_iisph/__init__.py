"""IISPH: implicit incompressible SPH (Ihmsen, Cornelis, Solenthaler, Horvath, Teschner, IEEE TVCG 20(3),
2014), relaxed Jacobi on the pressure Poisson equation in matrix-free ("Ap") form (physics.md 7.2-7.3).

Per step: densities and the diagonal a_ii (closed form 7.7, one pass); non-pressure accelerations ->
v_adv; source s_i = rho0 - rho_adv (eq. 7.2); initial guess p = 0.5 p(t - dt); then repeat
    a^p from the current p and p_b (6.1);  (Ap)_i = dt^2 [sum_f m (a_i - a_f).gradW + sum_b Psi_b a_i.gradW];
    p_i <- max(0, p_i + omega (s_i - (Ap)_i) / a_ii)                                                 (7.8)
until the mean predicted compression max((Ap)_i - s_i, 0)/rho0 <= eta (after l_min iterations) or
l_max. Boundary handling enters only through the boundary method's c_b and p_b: the boundary updates
p_b at the start of every iteration from the iterate (MLS) or from the previous sweep's pressure
accelerations (PB), which is the same Jacobi sweep as the fluid rows.
"""

from __future__ import annotations

import functools
from types import SimpleNamespace
from typing import ClassVar

import warp as wp
from pydantic import Field

from sphbench.api import Boundary, PluginConfig, PressureSolveContext, Solver
from sphbench.core.iteration import ConvergenceLoop, record_solve
from sphbench.core.kernels_sph import tiny_diagonal_scale
from sphbench.core.params import SphParams
from sphbench.core.sph_terms import Neighborhood, density_sum, pressure_terms

__version__ = "0.1.0"


class IISPHConfig(PluginConfig):
    omega: float = Field(0.5, gt=0, le=1, description="relaxation factor of the Jacobi iteration")
    tolerance: float = Field(1.0e-4, gt=0, description="mean predicted density error eta [-] (0.01 %)")
    min_iterations: int = Field(2, ge=0)
    max_iterations: int = Field(100, ge=1)
    initial_pressure_factor: float = Field(0.5, ge=0, le=1, description="p^0 = factor * p(t - dt)")


@functools.cache
def iisph_kernels(gradient: str) -> SimpleNamespace:
    t = pressure_terms(gradient)

    @wp.kernel(module="unique")
    def density_diagonal(x: wp.array(dtype=wp.vec3), nb: Neighborhood, prm: SphParams,
                         rho: wp.array(dtype=float), aii: wp.array(dtype=float)):
        """rho_i and a_ii = -(dt^2 / rho_i^2) (G_c.G + sum |m gradW|^2) (physics.md 7.7)."""
        i = wp.tid()
        r = density_sum(i, x, nb, prm)
        rho[i] = r
        aii[i] = -prm.dt * prm.dt / (r * r) * t.diagonal_denominator(i, x, nb, prm)

    @wp.kernel(module="unique")
    def advection_source(x: wp.array(dtype=wp.vec3), v_adv: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float),
                         nb: Neighborhood, prm: SphParams, factor: float,
                         source: wp.array(dtype=float), p: wp.array(dtype=float)):
        """s_i = rho0 - rho_adv_i (eq. 7.2) and the initial guess p_i = factor p_i(t - dt)."""
        i = wp.tid()
        source[i] = prm.rho0 - (rho[i] + prm.dt * t.density_rate(i, x, v_adv, nb, prm))
        p[i] = factor * p[i]

    @wp.kernel(module="unique")
    def pressure_acceleration(x: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float), p: wp.array(dtype=float),
                              p_b: wp.array(dtype=float), nb: Neighborhood, prm: SphParams,
                              acc: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        acc[i] = t.pressure_acceleration(i, x, rho, p, p_b, nb, prm)

    @wp.kernel(module="unique")
    def jacobi_update(x: wp.array(dtype=wp.vec3), acc: wp.array(dtype=wp.vec3), aii: wp.array(dtype=float),
                      source: wp.array(dtype=float), nb: Neighborhood, prm: SphParams, omega: float, eps: float,
                      err: wp.array(dtype=float), p: wp.array(dtype=float)):
        """(Ap)_i, the predicted compression of the current iterate, and the relaxed update (7.8).
        Reads only neighbours' accelerations (written by the previous kernel), so p is updated in place."""
        i = wp.tid()
        xi = x[i]
        ai = acc[i]
        s = float(0.0)
        for k in range(nb.ff_cnt[i]):
            j = nb.ff_idx[k, i]
            s += prm.fluid_mass * wp.dot(ai - acc[j], t.grad(xi - x[j], prm.h))
        for k in range(nb.fb_cnt[i]):
            b = nb.fb_idx[k, i]
            s += nb.psi_b[b] * wp.dot(ai, t.grad(xi - nb.x_b[b], prm.h))
        ap = prm.dt * prm.dt * s
        err[i] = wp.max(ap - source[i], 0.0) / prm.rho0
        d = aii[i]
        new_p = float(0.0)
        if d < -eps:  # tiny diagonal: isolated particle, no pressure (pitfall 4)
            new_p = wp.max(p[i] + omega * (source[i] - ap) / d, 0.0)
        p[i] = new_p

    @wp.kernel(module="unique")
    def final_velocity(v_adv: wp.array(dtype=wp.vec3), acc: wp.array(dtype=wp.vec3), dt: float,
                       v_star: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        v_star[i] = v_adv[i] + dt * acc[i]

    return SimpleNamespace(density_diagonal=density_diagonal, advection_source=advection_source,
                           pressure_acceleration=pressure_acceleration, jacobi_update=jacobi_update,
                           final_velocity=final_velocity)


class IISPHSolver(Solver):
    name = "iisph"
    citation = (
        "M. Ihmsen, J. Cornelis, B. Solenthaler, C. Horvath, M. Teschner. Implicit Incompressible SPH. "
        "IEEE TVCG 20(3):426-435, 2014"
    )
    description = "Implicit incompressible SPH: relaxed Jacobi on the pressure Poisson equation"
    Config = IISPHConfig
    stats_names: ClassVar[tuple[str, ...]] = ("density_iterations", "density_error")
    stats_units: ClassVar[tuple[str, ...]] = ("1", "1")

    def bind(self, sim, boundary: Boundary) -> None:
        cfg: IISPHConfig = self.config
        self.sim = sim
        self.boundary = boundary
        dev = sim.device
        n = sim.n_fluid
        self.k = iisph_kernels(sim.physics.pressure_gradient)
        self.aii = wp.zeros(n, dtype=float, device=dev)
        self.source = wp.zeros(n, dtype=float, device=dev)
        self.acc = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.stats = wp.zeros(len(self.stats_names), dtype=wp.float64, device=dev)
        self.loop = ConvergenceLoop(n, cfg.tolerance, cfg.min_iterations, cfg.max_iterations, dev)
        ph = sim.physics
        self.eps = 1.0e-9 * ph.time_step**2 / ph.rest_density**2 * tiny_diagonal_scale(ph)
        self.ctx = PressureSolveContext(kind="density", increments=False, pressure=sim.state.pressure,
                                        velocity=sim.state.v_star, acceleration=self.acc, omega=cfg.omega)

    def convergence_limits(self) -> dict[str, tuple[float, int]]:
        return {"density": (self.config.tolerance, self.config.max_iterations)}

    def step(self) -> None:
        sim = self.sim
        cfg: IISPHConfig = self.config
        st, nb, prm, dev, n = sim.state, sim.nb, sim.params, sim.device, sim.n_fluid
        k = self.k
        wp.launch(k.density_diagonal, n, inputs=[st.x, nb, prm], outputs=[st.rho, self.aii], device=dev)
        sim.forces.apply(st.x, st.v, st.rho, nb, prm, st.v_star)  # v_star holds v_adv during the solve
        wp.launch(k.advection_source, n, inputs=[st.x, st.v_star, st.rho, nb, prm, cfg.initial_pressure_factor],
                  outputs=[self.source, st.pressure], device=dev)
        self.boundary.begin_solve(self.ctx)

        def accelerations() -> None:
            wp.launch(k.pressure_acceleration, n, inputs=[st.x, st.rho, st.pressure, self.boundary.pressure, nb, prm],
                      outputs=[self.acc], device=dev)

        def sweep() -> None:
            accelerations()
            wp.launch(k.jacobi_update, n,
                      inputs=[st.x, self.acc, self.aii, self.source, nb, prm, cfg.omega, self.eps],
                      outputs=[self.loop.error, st.pressure], device=dev)

        self.loop.run(sweep, lambda: self.boundary.update_pressure(self.ctx))
        self.boundary.update_pressure(self.ctx)
        accelerations()
        wp.launch(k.final_velocity, n, inputs=[st.v_star, self.acc, sim.physics.time_step], outputs=[st.v_star],
                  device=dev)
        record_solve(self.loop, self.stats, 0)
