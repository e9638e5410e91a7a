"""Device-side scene data: the static :class:`Model` and the time-varying :class:`State`.

Pattern from NVIDIA Newton: a host builder (here :class:`sphbench.scene.Scene`) turns into a
device Model (boundary samples and their volumes are static); the State holds what changes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from sphbench.core.kernels_sph import cubic_w
from sphbench.scene import Scene


@wp.kernel
def boundary_volumes_kernel(
    grid_b: wp.uint64,
    x_b: wp.array(dtype=wp.vec3),
    b_active: wp.array(dtype=wp.int32),
    h: float,
    gamma: float,
    volume: wp.array(dtype=float),
):
    """Akinci et al. 2012, eq. (4): V_b = gamma / sum_{b'} W_bb' over active boundary samples,
    the sample itself included [m^3]. gamma = 1 is Akinci's form; Band et al. 2018 scale by gamma."""
    b = wp.tid()
    if b_active[b] == 0:
        volume[b] = 0.0
        return
    xb = x_b[b]
    q = wp.hash_grid_query(grid_b, xb, h)
    s = float(0.0)
    j = int(0)
    while wp.hash_grid_query_next(q, j):
        if b_active[j] != 0:
            r = wp.length(xb - x_b[j])
            if r < h:
                s += cubic_w(r, h)
    volume[b] = gamma / s


@dataclass
class Model:
    """Static scene data on one Warp device.

    Attributes:
        x_b: boundary sample positions [m]; a one-element dummy when there is no boundary.
        b_active: 1 for active boundary samples, 0 for removed ones.
        volume_b: Akinci boundary volumes V_b [m^3].
        psi_b: boundary pseudo-masses Psi_b = rho0 V_b [kg].
        domain_lo, domain_hi: domain box [m].
    """

    device: wp.context.Device
    n_fluid: int
    n_boundary: int
    x_b: wp.array
    b_active: wp.array
    volume_b: wp.array
    psi_b: wp.array
    boundary_groups: dict[str, np.ndarray]
    domain_lo: np.ndarray
    domain_hi: np.ndarray
    fluid_pairs: bool


@dataclass
class State:
    """Time-varying particle data.

    Attributes:
        x: fluid positions [m] (float32, what kernels read); x64: the same positions in float64, which the
        integrator accumulates; v: velocities [m/s]; v_star: predicted velocity of the current step
        [m/s]; rho: density at the start of the step [kg/m^3]; pressure: pressure of the density
        (pressure) solve of the last step [Pa].
    """

    x: wp.array
    x64: wp.array
    v: wp.array
    v_star: wp.array
    rho: wp.array
    pressure: wp.array


def make_model(scene: Scene, device: wp.context.Device) -> Model:
    """Upload the static part of ``scene`` (volumes are computed later, with the neighbour grid)."""
    n_b = scene.n_boundary
    if n_b > 0:
        x_b = wp.array(scene.boundary_x.astype(np.float32), dtype=wp.vec3, device=device)
        b_active = wp.ones(n_b, dtype=wp.int32, device=device)
        volume_b = wp.zeros(n_b, dtype=float, device=device)
    else:
        x_b = wp.zeros(1, dtype=wp.vec3, device=device)
        b_active = wp.zeros(1, dtype=wp.int32, device=device)
        volume_b = wp.zeros(1, dtype=float, device=device)
    return Model(
        device=device,
        n_fluid=scene.n_fluid,
        n_boundary=n_b,
        x_b=x_b,
        b_active=b_active,
        volume_b=volume_b,
        psi_b=wp.zeros_like(volume_b),
        boundary_groups=dict(scene.boundary_groups),
        domain_lo=np.asarray(scene.domain_lo, dtype=np.float64),
        domain_hi=np.asarray(scene.domain_hi, dtype=np.float64),
        fluid_pairs=scene.fluid_pairs,
    )


def make_state(scene: Scene, device: wp.context.Device) -> State:
    n = scene.n_fluid
    return State(
        x=wp.array(scene.fluid_x.astype(np.float32), dtype=wp.vec3, device=device),
        x64=wp.array(scene.fluid_x.astype(np.float64), dtype=wp.vec3d, device=device),
        v=wp.array(scene.fluid_v.astype(np.float32), dtype=wp.vec3, device=device),
        v_star=wp.zeros(n, dtype=wp.vec3, device=device),
        rho=wp.zeros(n, dtype=float, device=device),
        pressure=wp.zeros(n, dtype=float, device=device),
    )


def compute_boundary_volumes(model: Model, grid_b: wp.HashGrid, h: float, gamma: float) -> None:
    if model.n_boundary > 0:
        wp.launch(
            boundary_volumes_kernel,
            dim=model.n_boundary,
            inputs=[grid_b.id, model.x_b, model.b_active, h, gamma],
            outputs=[model.volume_b],
            device=model.device,
        )
