"""The step driver: builds the device model from a scene, binds a solver and a boundary method,
captures one time step as a graph, and keeps a per-step log on the device.

One step: rebuild the fluid neighbour lists -> ``solver.step()`` (densities, non-pressure forces,
pressure solves; leaves the end-of-step velocity in ``state.v_star``) -> symplectic Euler position
update -> per-step reductions into the log. The host reads the log every ``log_interval`` steps, not
every step.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from sphbench.api import Boundary, SimulationContext, Solver
from sphbench.config import NumericsConfig, PhysicsConfig
from sphbench.core.forces import NonPressureForces
from sphbench.core.iteration import REDUCE_THREADS
from sphbench.core.kernels_sph import cubic_w_numpy
from sphbench.core.model import compute_boundary_volumes, make_model, make_state
from sphbench.core.neighbors import NeighborLists
from sphbench.core.params import SphParams
from sphbench.core.sph_terms import Neighborhood
from sphbench.scene import Scene

#: per-step values the driver logs before the solver's own stats
LOG_FIELDS = (
    ("v_avg", "m/s", "mean particle speed"),
    ("v_max", "m/s", "maximum particle speed"),
    ("e_kin", "J", "mean kinetic energy per particle"),
    ("density_error_mean", "1", "mean of max(rho - rho0, 0)/rho0 by summation at the step's start"),
    ("density_error_max", "1", "maximum of max(rho - rho0, 0)/rho0 by summation at the step's start"),
    ("n_outside", "1", "fluid particles outside the domain box"),
    ("v_mean_x", "m/s", "mean x velocity"),
    ("v_mean_y", "m/s", "mean y velocity"),
    ("v_mean_z", "m/s", "mean z velocity"),
)
_N_ACC = 9


@wp.kernel
def integrate_kernel(x: wp.array(dtype=wp.vec3), x64: wp.array(dtype=wp.vec3d), v: wp.array(dtype=wp.vec3),
                     v_new: wp.array(dtype=wp.vec3), dt: wp.float64):
    """Symplectic Euler: v <- v_new, x <- x + dt v_new. Positions accumulate in float64 and the kernels
    read a float32 copy: a slow drift (1e-6 m/s moves a particle 1e-9 m per step, under the float32
    spacing of coordinates of a few centimetres) is integrated instead of rounded away."""
    i = wp.tid()
    vn = v_new[i]
    v[i] = vn
    xn = x64[i] + dt * wp.vec3d(wp.float64(vn[0]), wp.float64(vn[1]), wp.float64(vn[2]))
    x64[i] = xn
    x[i] = wp.vec3(float(xn[0]), float(xn[1]), float(xn[2]))


@wp.kernel
def psi_kernel(volume: wp.array(dtype=float), rho0: float, psi: wp.array(dtype=float)):
    b = wp.tid()
    psi[b] = rho0 * volume[b]


@wp.kernel
def particle_stats_kernel(
    x: wp.array(dtype=wp.vec3),
    v: wp.array(dtype=wp.vec3),
    rho: wp.array(dtype=float),
    n: int,
    stride: int,
    rho0: float,
    mass: float,
    lo: wp.vec3,
    hi: wp.vec3,
    acc: wp.array(dtype=wp.float64),
):
    t = wp.tid()
    s_speed = wp.float64(0.0)
    s_ekin = wp.float64(0.0)
    s_err = wp.float64(0.0)
    s_out = wp.float64(0.0)
    s_vx = wp.float64(0.0)
    s_vy = wp.float64(0.0)
    s_vz = wp.float64(0.0)
    m_speed = float(0.0)
    m_err = float(0.0)
    i = t
    while i < n:
        vi = v[i]
        sp = wp.length(vi)
        # A NaN speed would vanish from max(); it stays in the sum, which the host checks.
        s_speed += wp.float64(sp)
        s_ekin += wp.float64(0.5 * mass * sp * sp)
        e = wp.max(rho[i] - rho0, 0.0) / rho0
        s_err += wp.float64(e)
        m_speed = wp.max(m_speed, sp)
        m_err = wp.max(m_err, e)
        xi = x[i]
        if xi[0] < lo[0] or xi[1] < lo[1] or xi[2] < lo[2] or xi[0] > hi[0] or xi[1] > hi[1] or xi[2] > hi[2]:
            s_out += wp.float64(1.0)
        s_vx += wp.float64(vi[0])
        s_vy += wp.float64(vi[1])
        s_vz += wp.float64(vi[2])
        i += stride
    wp.atomic_add(acc, 0, s_speed)
    wp.atomic_max(acc, 1, wp.float64(m_speed))
    wp.atomic_add(acc, 2, s_ekin)
    wp.atomic_add(acc, 3, s_err)
    wp.atomic_max(acc, 4, wp.float64(m_err))
    wp.atomic_add(acc, 5, s_out)
    wp.atomic_add(acc, 6, s_vx)
    wp.atomic_add(acc, 7, s_vy)
    wp.atomic_add(acc, 8, s_vz)


@wp.kernel
def write_log_kernel(
    acc: wp.array(dtype=wp.float64),
    solver_stats: wp.array(dtype=wp.float64),
    n_solver: int,
    inv_n: wp.float64,
    counter: wp.array(dtype=wp.int32),
    log: wp.array2d(dtype=wp.float64),
):
    slot = counter[0] % log.shape[0]
    log[slot, 0] = acc[0] * inv_n
    log[slot, 1] = acc[1]
    log[slot, 2] = acc[2] * inv_n
    log[slot, 3] = acc[3] * inv_n
    log[slot, 4] = acc[4]
    log[slot, 5] = acc[5]
    log[slot, 6] = acc[6] * inv_n
    log[slot, 7] = acc[7] * inv_n
    log[slot, 8] = acc[8] * inv_n
    for k in range(n_solver):
        log[slot, 9 + k] = solver_stats[k]
    counter[0] = counter[0] + 1


def resolve_device(name: str) -> str:
    """'auto' -> the first CUDA device if there is one, else 'cpu'. Raises ValueError if unknown."""
    if name == "auto":
        return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"
    if name == "cuda":
        name = "cuda:0"
    try:
        wp.get_device(name)
    except Exception:
        cuda = [f"cuda:{i}" for i in range(wp.get_cuda_device_count())]
        raise ValueError(
            f"unknown device {name!r}; available: auto, cpu{', ' if cuda else ''}{', '.join(cuda)}") from None
    return name


def make_params(physics: PhysicsConfig, pair_factor: float, diagonal_factor: float, n_fluid: int,
                n_boundary: int) -> SphParams:
    prm = SphParams()
    prm.h = physics.support_radius
    prm.rho0 = physics.rest_density
    prm.dt = physics.time_step
    prm.fluid_mass = physics.fluid_mass
    prm.w0 = float(cubic_w_numpy(0.0, physics.support_radius))
    prm.pair_factor = float(pair_factor)
    prm.diagonal_factor = float(diagonal_factor)
    prm.xsph_alpha = physics.viscosity
    prm.st_gamma = physics.surface_tension
    prm.gravity = wp.vec3(*physics.gravity)
    prm.n_fluid = n_fluid
    prm.n_boundary = n_boundary
    return prm


class Simulation:
    """One scene on one device with one solver and one boundary method."""

    def __init__(self, scene: Scene, physics: PhysicsConfig, numerics: NumericsConfig, solver: Solver,
                 boundary: Boundary, device: str = "cpu") -> None:
        self.device = wp.get_device(device)
        self.physics = physics
        self.numerics = numerics
        self.scene = scene
        self.model = make_model(scene, self.device)
        self.state = make_state(scene, self.device)
        self.solver = solver
        self.boundary = boundary
        self.n_fluid = scene.n_fluid
        h = physics.support_radius
        extent = np.maximum(scene.domain_hi - scene.domain_lo, h)
        self.neighbors = NeighborLists(
            n_fluid=scene.n_fluid,
            x_b=self.model.x_b if self.model.n_boundary > 0 else None,
            b_active=self.model.b_active,
            h=h,
            extent=extent,
            fluid_capacity=numerics.max_fluid_neighbors,
            boundary_capacity=numerics.max_boundary_neighbors,
            fluid_pairs=scene.fluid_pairs,
            boundary_lists=boundary.needs_boundary_lists,
            device=self.device,
        )
        self.psi_b = self.model.psi_b
        self._update_boundary_volumes()
        self.params = make_params(physics, boundary.pair_factor, boundary.diagonal_factor, scene.n_fluid,
                                  self.model.n_boundary)
        nb = Neighborhood()
        nb.ff_idx, nb.ff_cnt = self.neighbors.ff_idx, self.neighbors.ff_cnt
        nb.fb_idx, nb.fb_cnt = self.neighbors.fb_idx, self.neighbors.fb_cnt
        nb.bf_idx, nb.bf_cnt = self.neighbors.bf_idx, self.neighbors.bf_cnt
        nb.x_b, nb.psi_b = self.model.x_b, self.psi_b
        self.nb = nb
        self.forces = NonPressureForces(
            scene.n_fluid,
            xsph=scene.fluid_pairs and physics.viscosity > 0,
            surface_tension=scene.fluid_pairs and physics.surface_tension > 0,
            device=self.device,
        )
        self.context = SimulationContext(device=self.device, physics=physics, params=self.params, model=self.model,
                                         state=self.state, nb=nb, neighbors=self.neighbors, forces=self.forces)
        boundary.bind(self.context, solver.solves)
        solver.bind(self.context, boundary)
        self.log_names = [f[0] for f in LOG_FIELDS] + list(solver.stats_names)
        self.log_units = [f[1] for f in LOG_FIELDS] + list(solver.stats_units)
        self.log_capacity = numerics.log_interval
        self._acc = wp.zeros(_N_ACC, dtype=wp.float64, device=self.device)
        self._counter = wp.zeros(1, dtype=wp.int32, device=self.device)
        self._log = wp.zeros((self.log_capacity, len(self.log_names)), dtype=wp.float64, device=self.device)
        self._solver_stats = solver.stats if len(solver.stats_names) else wp.zeros(1, dtype=wp.float64,
                                                                                    device=self.device)
        self.graph = None
        self.graph_error: str | None = None
        self.steps_done = 0

    # -- static boundary data -------------------------------------------------------------------
    def _update_boundary_volumes(self) -> None:
        if self.model.n_boundary == 0:
            return
        compute_boundary_volumes(self.model, self.neighbors.grid_b, self.physics.support_radius,
                                 self.physics.boundary_volume_gamma)
        wp.launch(psi_kernel, self.model.n_boundary, inputs=[self.model.volume_b, self.physics.rest_density],
                  outputs=[self.psi_b], device=self.device)

    def deactivate_boundary_group(self, group: str) -> None:
        """Remove a wall: deactivate its samples, rebuild the boundary grid and volumes once.
        Array identities do not change, so a captured step stays valid."""
        idx = self.model.boundary_groups[group]
        active = self.model.b_active.numpy()
        active[idx] = 0
        self.model.b_active.assign(active)
        self.neighbors.rebuild_boundary_grid()
        self._update_boundary_volumes()
        self.boundary.boundary_changed()

    def set_external_acceleration(self, a: tuple[float, float, float]) -> None:
        self.forces.set_external_acceleration(a)

    # -- stepping -------------------------------------------------------------------------------
    def _step_launches(self) -> None:
        self.neighbors.build(self.state.x)
        self.solver.step()
        wp.launch(integrate_kernel, self.n_fluid,
                  inputs=[self.state.x, self.state.x64, self.state.v, self.state.v_star,
                          wp.float64(self.physics.time_step)], device=self.device)
        self._acc.zero_()
        threads = max(1, min(self.n_fluid, REDUCE_THREADS))
        lo = wp.vec3(*self.model.domain_lo)
        hi = wp.vec3(*self.model.domain_hi)
        wp.launch(particle_stats_kernel, threads,
                  inputs=[self.state.x, self.state.v, self.state.rho, self.n_fluid, threads,
                          self.physics.rest_density, self.physics.fluid_mass, lo, hi],
                  outputs=[self._acc], device=self.device)
        wp.launch(write_log_kernel, 1,
                  inputs=[self._acc, self._solver_stats, len(self.solver.stats_names),
                          wp.float64(1.0 / self.n_fluid), self._counter],
                  outputs=[self._log], device=self.device)

    def prepare(self) -> None:
        """Compile every kernel and capture the step as a graph (numerics.graph), before any timing."""
        mode = self.numerics.graph
        if mode == "off" or self.graph is not None:
            return
        try:
            with wp.ScopedCapture(device=self.device, force_module_load=True) as capture:
                self._step_launches()
            self.graph = capture.graph
        except Exception as exc:  # capture is an optimisation: fall back to eager launches
            if mode == "on":
                raise
            self.graph = None
            self.graph_error = f"{type(exc).__name__}: {exc}"
            wp.synchronize_device(self.device)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps. Steps are asynchronous; read the log to synchronise."""
        for _ in range(n):
            if self.graph is not None:
                wp.capture_launch(self.graph)
            else:
                self._step_launches()
        self.steps_done += n

    def reset_log(self) -> None:
        self._counter.zero_()

    def read_log(self, n: int) -> np.ndarray:
        """The last ``n`` (<= log capacity) step rows since :meth:`reset_log`, shape (n, fields)."""
        if n > self.log_capacity:
            raise ValueError(f"cannot read {n} log rows; capacity is {self.log_capacity}")
        return self._log.numpy()[:n].copy()

    def neighbor_overflow(self) -> int:
        return int(self.neighbors.overflow.numpy()[0])

    def device_name(self) -> str:
        return self.device.name if self.device.is_cpu else f"{self.device.alias} ({self.device.name})"
