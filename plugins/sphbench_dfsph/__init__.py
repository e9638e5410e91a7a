"""DFSPH: divergence-free SPH (Bender & Koschier, IEEE TVCG 23(3), 2017), kappa formulation.

Per step (physics.md 8.5, SPlisHSPlasH order): densities and alpha (eq. 11) in one pass; divergence
solve (Alg. 2) on the current velocities; non-pressure accelerations -> v*; density solve (Alg. 3) on
v*. Both solves are Jacobi iterations: all pressures first, then all velocities (pitfall 7).

The solver works with pressures p_i = kappa_i rho_i [Pa] so that its velocity update is the shared
pressure acceleration (6.1): kappa_i / rho_i = p_i / rho_i^2. The pressure it reports per step
(``state.pressure``) is the sum of what both solves applied: in a resting column the divergence
solve carries a share of the weight, so the density solve alone under-reads hydrostatic pressure.
Boundary handling enters only through
the boundary method's pair factor c_b (in alpha and the update) and its per-sample pressure p_b.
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


class DFSPHConfig(PluginConfig):
    density_tolerance: float = Field(1.0e-4, gt=0, description="mean density error eta [-] (0.01 %)")
    divergence_tolerance: float = Field(1.0e-3, gt=0, description="mean divergence error eta_v [-] (0.1 %)")
    density_min_iterations: int = Field(2, ge=0)
    density_max_iterations: int = Field(100, ge=1)
    divergence_min_iterations: int = Field(1, ge=0)
    divergence_max_iterations: int = Field(100, ge=1)
    divergence_solve: bool = Field(True, description="switch off only for an ablation (reported)")
    warm_start: bool = Field(
        False,
        description="start each solve from the last step's pressures (physics.md 8.4). Off by default: "
        "with it the per-step pressure of a resting column alternates between steps (0.2x to 2x "
        "hydrostatic), which the per-frame pressure metrics would read as noise",
    )
    warm_start_density_factor: float = Field(1.0, ge=0, le=1, description="SPlisHSPlasH 2018: 1.0")
    warm_start_divergence_factor: float = Field(0.5, ge=0, le=1, description="SPlisHSPlasH 2018: 0.5")
    min_neighbors_divergence: int = Field(
        20, ge=0, description="particles with fewer neighbours get no divergence source (deficiency)"
    )


@functools.cache
def dfsph_kernels(gradient: str) -> SimpleNamespace:
    """DFSPH kernels compiled against one pressure-gradient kernel."""
    t = pressure_terms(gradient)

    @wp.kernel(module="unique")
    def density_alpha(x: wp.array(dtype=wp.vec3), nb: Neighborhood, prm: SphParams, eps: float,
                      rho: wp.array(dtype=float), alpha: wp.array(dtype=float),
                      n_neighbors: wp.array(dtype=wp.int32)):
        """rho_i and alpha_i = rho_i / (G_c.G + sum |m gradW|^2) (eq. 11; physics.md 8.1)."""
        i = wp.tid()
        r = density_sum(i, x, nb, prm)
        rho[i] = r
        den = t.diagonal_denominator(i, x, nb, prm)
        a = float(0.0)
        if den > eps:  # isolated particle: no pressure (pitfall 4)
            a = r / den
        alpha[i] = a
        n_neighbors[i] = nb.ff_cnt[i] + nb.fb_cnt[i]

    @wp.kernel(module="unique")
    def predict_density(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float),
                        alpha: wp.array(dtype=float), nb: Neighborhood, prm: SphParams,
                        err: wp.array(dtype=float), p: wp.array(dtype=float)):
        """rho*_i = rho_i + dt Drho/Dt (clamped >= rho0), error (rho* - rho0)/rho0, and
        p_i = kappa_i rho_i with kappa_i = (rho*_i - rho0)/dt^2 alpha_i (Alg. 3)."""
        i = wp.tid()
        excess = wp.max(rho[i] + prm.dt * t.density_rate(i, x, v, nb, prm) - prm.rho0, 0.0)
        err[i] = excess / prm.rho0
        p[i] = excess / (prm.dt * prm.dt) * alpha[i] * rho[i]

    @wp.kernel(module="unique")
    def predict_divergence(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float),
                           alpha: wp.array(dtype=float), n_neighbors: wp.array(dtype=wp.int32),
                           min_neighbors: int, nb: Neighborhood, prm: SphParams,
                           err: wp.array(dtype=float), p: wp.array(dtype=float)):
        """D_i = max(Drho/Dt, 0) (0 for deficient particles), error D dt/rho0, and
        p_i = kappa^v_i rho_i with kappa^v_i = D_i/dt alpha_i (Alg. 2)."""
        i = wp.tid()
        d = wp.max(t.density_rate(i, x, v, nb, prm), 0.0)
        if n_neighbors[i] < min_neighbors:
            d = 0.0
        err[i] = d * prm.dt / prm.rho0
        p[i] = d / prm.dt * alpha[i] * rho[i]

    @wp.kernel(module="unique")
    def apply_pressure(x: wp.array(dtype=wp.vec3), rho: wp.array(dtype=float), p: wp.array(dtype=float),
                       p_b: wp.array(dtype=float), nb: Neighborhood, prm: SphParams,
                       v: wp.array(dtype=wp.vec3), p_total: wp.array(dtype=float)):
        """v_i += dt a^p_i(p) (eq. 6.1) and accumulate the applied pressure."""
        i = wp.tid()
        v[i] = v[i] + prm.dt * t.pressure_acceleration(i, x, rho, p, p_b, nb, prm)
        p_total[i] = p_total[i] + p[i]

    return SimpleNamespace(density_alpha=density_alpha, predict_density=predict_density,
                           predict_divergence=predict_divergence, apply_pressure=apply_pressure)


@wp.kernel
def warm_start_kernel(err: wp.array(dtype=float), stored: wp.array(dtype=float), factor: float, scale: float,
                      p: wp.array(dtype=float)):
    """Warm start (physics.md 8.4): reuse the stored pressure only where the solve's source is active."""
    i = wp.tid()
    w = float(0.0)
    if err[i] > 0.0:
        w = factor * stored[i] * scale
    p[i] = w


@wp.kernel
def add_kernel(src: wp.array(dtype=float), dst: wp.array(dtype=float)):
    i = wp.tid()
    dst[i] = dst[i] + src[i]


@wp.kernel
def scale_copy_kernel(src: wp.array(dtype=float), scale: float, dst: wp.array(dtype=float)):
    i = wp.tid()
    dst[i] = src[i] * scale


class DFSPHSolver(Solver):
    name = "dfsph"
    citation = (
        "J. Bender, D. Koschier. Divergence-Free SPH for Incompressible and Viscous Fluids. "
        "IEEE TVCG 23(3):1193-1206, 2017"
    )
    description = "Divergence-free SPH: density and divergence solves (kappa form)"
    Config = DFSPHConfig
    stats_names: ClassVar[tuple[str, ...]] = (
        "density_iterations", "density_error", "divergence_iterations", "divergence_error")
    stats_units: ClassVar[tuple[str, ...]] = ("1", "1", "1", "1")

    def bind(self, sim, boundary: Boundary) -> None:
        cfg: DFSPHConfig = self.config
        self.sim = sim
        self.boundary = boundary
        dev = sim.device
        n = sim.n_fluid
        self.k = dfsph_kernels(sim.physics.pressure_gradient)
        self.alpha = wp.zeros(n, dtype=float, device=dev)
        self.n_neighbors = wp.zeros(n, dtype=wp.int32, device=dev)
        self.p_incr = wp.zeros(n, dtype=float, device=dev)
        self.p_div_total = wp.zeros(n, dtype=float, device=dev)
        self.stored_density = wp.zeros(n, dtype=float, device=dev)  # p dt^2: dt-independent
        self.stored_divergence = wp.zeros(n, dtype=float, device=dev)  # p dt
        self.stats = wp.zeros(len(self.stats_names), dtype=wp.float64, device=dev)
        self.no_acceleration = wp.zeros(n, dtype=wp.vec3, device=dev)
        # DFSPH folds each iteration's pressure acceleration into the velocity and iterates on increments.
        self.contexts = {
            kind: PressureSolveContext(kind=kind, increments=True, pressure=self.p_incr, velocity=velocity,
                                       acceleration=self.no_acceleration, omega=1.0)
            for kind, velocity in (("divergence", sim.state.v), ("density", sim.state.v_star))
        }
        self.density_loop = ConvergenceLoop(n, cfg.density_tolerance, cfg.density_min_iterations,
                                            cfg.density_max_iterations, dev)
        self.divergence_loop = ConvergenceLoop(n, cfg.divergence_tolerance, cfg.divergence_min_iterations,
                                               cfg.divergence_max_iterations, dev)
        self.eps = 1.0e-9 * tiny_diagonal_scale(sim.physics)

    def convergence_limits(self) -> dict[str, tuple[float, int]]:
        cfg: DFSPHConfig = self.config
        limits = {"density": (cfg.density_tolerance, cfg.density_max_iterations)}
        if cfg.divergence_solve:
            limits["divergence"] = (cfg.divergence_tolerance, cfg.divergence_max_iterations)
        return limits

    def _solve(self, kind: str, velocity, total, stored, predict_inputs, predict_kernel, warm_factor: float,
               stored_scale: float, loop: ConvergenceLoop) -> None:
        sim = self.sim
        dev = sim.device
        n = sim.n_fluid
        ctx = self.contexts[kind]
        total.zero_()
        self.boundary.begin_solve(ctx)

        def predict() -> None:
            wp.launch(predict_kernel, n, inputs=predict_inputs(velocity), outputs=[loop.error, self.p_incr],
                      device=dev)

        def correct() -> None:
            self.boundary.update_pressure(ctx)
            wp.launch(self.k.apply_pressure, n,
                      inputs=[sim.state.x, sim.state.rho, self.p_incr, self.boundary.pressure, sim.nb, sim.params],
                      outputs=[velocity, total], device=dev)

        if self.config.warm_start and warm_factor > 0:
            predict()
            wp.launch(warm_start_kernel, n, inputs=[loop.error, stored, warm_factor, 1.0 / stored_scale],
                      outputs=[self.p_incr], device=dev)
            correct()
        loop.run(predict, correct)
        wp.launch(scale_copy_kernel, n, inputs=[total, stored_scale], outputs=[stored], device=dev)

    def step(self) -> None:
        sim = self.sim
        cfg: DFSPHConfig = self.config
        st, nb, prm, dev, n = sim.state, sim.nb, sim.params, sim.device, sim.n_fluid
        dt = sim.physics.time_step
        wp.launch(self.k.density_alpha, n, inputs=[st.x, nb, prm, self.eps],
                  outputs=[st.rho, self.alpha, self.n_neighbors], device=dev)
        if cfg.divergence_solve:
            self._solve(
                "divergence", st.v, self.p_div_total, self.stored_divergence,
                lambda vel: [st.x, vel, st.rho, self.alpha, self.n_neighbors, cfg.min_neighbors_divergence, nb, prm],
                self.k.predict_divergence, cfg.warm_start_divergence_factor, dt, self.divergence_loop)
            record_solve(self.divergence_loop, self.stats, 2)
        sim.forces.apply(st.x, st.v, st.rho, nb, prm, st.v_star)
        self._solve(
            "density", st.v_star, st.pressure, self.stored_density,
            lambda vel: [st.x, vel, st.rho, self.alpha, nb, prm],
            self.k.predict_density, cfg.warm_start_density_factor, dt * dt, self.density_loop)
        record_solve(self.density_loop, self.stats, 0)
        if cfg.divergence_solve:
            # Both solves apply dt a^p(p); the step's pressure field is their sum [Pa].
            wp.launch(add_kernel, n, inputs=[self.p_div_total], outputs=[st.pressure], device=dev)
