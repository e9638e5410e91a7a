"""Neighbour search: Warp hash grids for the fluid and boundary sets, and fixed-capacity neighbour
lists rebuilt once per step.

The lists exist so that the pressure iterations walk a flat array instead of re-walking the hash
grid in every kernel of every iteration. They are stored slot-major, ``idx[k, i]``, so that
neighbouring threads read neighbouring addresses (coalesced on the GPU). The lists exclude the
particle itself; density sums add the self term ``m W(0)`` explicitly.

A list that would exceed its capacity is truncated and the overflow is reported through
``overflow`` (per world, the largest count seen), which the driver treats as an unstable world: it only
happens under extreme compression.
"""

from __future__ import annotations

import numpy as np
import warp as wp


@wp.kernel
def _build_fluid_lists(
    grid_f: wp.uint64,
    grid_b: wp.uint64,
    x_grid: wp.array(dtype=wp.vec3),
    x_f: wp.array(dtype=wp.vec3),
    x_b: wp.array(dtype=wp.vec3),
    f_world: wp.array(dtype=wp.int32),
    b_world: wp.array(dtype=wp.int32),
    b_active: wp.array(dtype=wp.int32),
    h: float,
    with_fluid: int,
    with_boundary: int,
    ff_idx: wp.array2d(dtype=wp.int32),
    ff_cnt: wp.array(dtype=wp.int32),
    fb_idx: wp.array2d(dtype=wp.int32),
    fb_cnt: wp.array(dtype=wp.int32),
    overflow: wp.array(dtype=wp.int32),
):
    # Spatially coherent thread order: consecutive threads handle particles of the same cell.
    i = wp.hash_grid_point_id(grid_f, wp.tid())
    xi = x_f[i]
    xg = x_grid[i]
    wi = f_world[i]
    h2 = h * h
    cap_f = ff_idx.shape[0]
    cap_b = fb_idx.shape[0]
    c = int(0)
    if with_fluid != 0:
        q = wp.hash_grid_query(grid_f, xg, h)
        j = int(0)
        while wp.hash_grid_query_next(q, j):
            # The query returns candidates, not neighbours: the distance test is mandatory; neighbours
            # never cross worlds, and distances are taken in world-local coordinates.
            if j != i and f_world[j] == wi and wp.length_sq(xi - x_f[j]) < h2:
                if c < cap_f:
                    ff_idx[c, i] = j
                c += 1
    if c > cap_f:
        wp.atomic_max(overflow, wi, c)
    ff_cnt[i] = wp.min(c, cap_f)
    cb = int(0)
    if with_boundary != 0:
        qb = wp.hash_grid_query(grid_b, xg, h)
        b = int(0)
        while wp.hash_grid_query_next(qb, b):
            if b_active[b] != 0 and b_world[b] == wi and wp.length_sq(xi - x_b[b]) < h2:
                if cb < cap_b:
                    fb_idx[cb, i] = b
                cb += 1
    if cb > cap_b:
        wp.atomic_max(overflow, wi, cb)
    fb_cnt[i] = wp.min(cb, cap_b)


@wp.kernel
def _invert_boundary_lists(
    fb_idx: wp.array2d(dtype=wp.int32),
    fb_cnt: wp.array(dtype=wp.int32),
    bf_idx: wp.array2d(dtype=wp.int32),
    bf_cnt: wp.array(dtype=wp.int32),
):
    """Boundary -> fluid lists from the fluid -> boundary lists: work per fluid-boundary pair instead of a
    grid query per boundary sample (most samples of a large container see no fluid)."""
    i = wp.tid()
    cap = bf_idx.shape[0]
    for k in range(fb_cnt[i]):
        b = fb_idx[k, i]
        slot = wp.atomic_add(bf_cnt, b, 1)
        if slot < cap:
            bf_idx[slot, b] = i


@wp.kernel
def _sort_boundary_lists(
    bf_idx: wp.array2d(dtype=wp.int32),
    bf_cnt: wp.array(dtype=wp.int32),
    b_world: wp.array(dtype=wp.int32),
    overflow: wp.array(dtype=wp.int32),
):
    """Clamp to capacity and sort each list, so that sums over it are deterministic (the inversion's
    atomics fill slots in any order)."""
    b = wp.tid()
    cap = bf_idx.shape[0]
    n = bf_cnt[b]
    if n > cap:
        wp.atomic_max(overflow, b_world[b], n)
        n = cap
        bf_cnt[b] = cap
    for k in range(1, n):
        v = bf_idx[k, b]
        m = k - 1
        while m >= 0 and bf_idx[m, b] > v:
            bf_idx[m + 1, b] = bf_idx[m, b]
            m -= 1
        bf_idx[m + 1, b] = v


#: hash-table limits per device kind: (cells per axis, cells in all). The table's cells are cleared at
#: every build (Warp's hash grid), which a GPU does in microseconds for millions of cells and a CPU core
#: does not; the GPU's larger table keeps many worlds laid side by side (normal_single: 961 worlds over
#: 56 m) from sharing cells, where each query would walk the candidates of the worlds that alias with it.
GRID_LIMITS = {"cpu": (128, 1 << 21), "cuda": (1024, 1 << 23)}


def grid_dims_for(extent: np.ndarray, h: float, device_kind: str = "cpu") -> tuple[int, int, int]:
    """Hash-table size per axis: the next power of two of extent / h (cells of side h), within the
    device's limits on cells per axis and in all; past them the table wraps (cells far apart share a
    slot, which costs candidates, never neighbours: the distance test decides)."""
    max_dim, max_cells = GRID_LIMITS["cpu" if device_kind == "cpu" else "cuda"]
    dims = []
    for e in extent:
        n = max(1, int(np.ceil(float(e) / h)) + 2)
        dims.append(int(min(max_dim, 1 << (n - 1).bit_length())))
    while int(np.prod(dims)) > max_cells:
        dims[int(np.argmax(dims))] //= 2
    nx, ny, nz = dims
    return nx, ny, nz


class NeighborLists:
    """Fluid-fluid, fluid-boundary and (on request) boundary-fluid neighbour lists.

    Allocated once; :meth:`build` launches only (no allocation, no host sync), so it can be
    captured into a CUDA graph.
    """

    def __init__(
        self,
        model,
        h: float,
        extent: np.ndarray,
        fluid_capacity: int,
        boundary_capacity: int,
        fluid_pairs: bool,
        boundary_lists: bool,
    ) -> None:
        device = model.device
        self.device = device
        self.model = model
        self.h = float(h)
        n_fluid = model.n_fluid
        self.n_fluid = n_fluid
        self.n_boundary = model.n_boundary
        self.fluid_pairs = fluid_pairs
        dims = grid_dims_for(extent, h, "cpu" if device.is_cpu else "cuda")
        self.grid_f = wp.HashGrid(*dims, device=device)
        self.grid_f.reserve(n_fluid)
        cap_f = fluid_capacity if fluid_pairs else 1
        self.ff_idx = wp.zeros((cap_f, n_fluid), dtype=wp.int32, device=device)
        self.ff_cnt = wp.zeros(n_fluid, dtype=wp.int32, device=device)
        nb_cols = n_fluid if self.n_boundary > 0 else 1
        self.fb_idx = wp.zeros((boundary_capacity, nb_cols), dtype=wp.int32, device=device)
        self.fb_cnt = wp.zeros(n_fluid, dtype=wp.int32, device=device)
        self.overflow = wp.zeros(model.n_worlds, dtype=wp.int32, device=device)
        self.grid_b = wp.HashGrid(*dims, device=device)
        if self.n_boundary > 0:
            self.grid_b.reserve(self.n_boundary)
            self.rebuild_boundary_grid()
        self.boundary_lists = boundary_lists and self.n_boundary > 0
        if self.boundary_lists:
            self.bf_idx = wp.zeros((fluid_capacity, self.n_boundary), dtype=wp.int32, device=device)
            self.bf_cnt = wp.zeros(self.n_boundary, dtype=wp.int32, device=device)
        else:
            self.bf_idx = wp.zeros((1, 1), dtype=wp.int32, device=device)
            self.bf_cnt = wp.zeros(1, dtype=wp.int32, device=device)

    def rebuild_boundary_grid(self) -> None:
        """Rebuild the static boundary grid (once; removing samples needs no rebuild: inactive samples
        are skipped where the lists are built)."""
        if self.n_boundary > 0:
            self.grid_b.build(self.model.x_grid_b, self.h)

    def build(self, x_f: wp.array, x_grid: wp.array) -> None:
        """Rebuild the fluid grid and all lists for the current fluid positions: ``x_f`` world-local,
        ``x_grid`` at the world origins (the same array for one world) [m]."""
        m = self.model
        self.grid_f.build(x_grid, self.h)
        x_b = m.x_b if self.n_boundary > 0 else x_f
        wp.launch(
            _build_fluid_lists,
            dim=self.n_fluid,
            inputs=[
                self.grid_f.id,
                self.grid_b.id,
                x_grid,
                x_f,
                x_b,
                m.f_world,
                m.b_world,
                m.b_active,
                self.h,
                int(self.fluid_pairs),
                int(self.n_boundary > 0),
            ],
            outputs=[self.ff_idx, self.ff_cnt, self.fb_idx, self.fb_cnt, self.overflow],
            device=self.device,
        )
        if self.boundary_lists:
            self.bf_cnt.zero_()
            wp.launch(
                _invert_boundary_lists,
                dim=self.n_fluid,
                inputs=[self.fb_idx, self.fb_cnt],
                outputs=[self.bf_idx, self.bf_cnt],
                device=self.device,
            )
            wp.launch(
                _sort_boundary_lists,
                dim=self.n_boundary,
                inputs=[self.bf_idx, self.bf_cnt, m.b_world],
                outputs=[self.overflow],
                device=self.device,
            )
