"""Particles in cell order: a scene's fluid particles and boundary samples renumbered along a Morton
(Z-order) curve of neighbour-search cells, world by world.

Neighbours in space then sit near each other in memory, so a thread's neighbour reads and a warp's
reads share cache lines (the usual ordering of GPU particle codes, e.g. Green, "Particle simulation
using CUDA", NVIDIA 2010; Ihmsen et al., "A parallel SPH implementation on multi-core CPUs", Computer
Graphics Forum 30(1), 2011, sort by Z-index). The physics does not change: only the numbering, and with
it the order in which neighbour sums add up (float rounding).

The order is made once, from the scene's positions; it decays as the flow mixes the particles (codes
that re-sort every few steps, as SPlisHSPlasH does, keep it). The step benchmarks time the first 300
steps of a dam break, which leave it little time to decay; a long run would need re-sorting.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sphbench.scene import Scene

#: bits per axis of the Morton code (21 x 3 = 63 bits): 2 million cells per axis
MORTON_BITS = 21


def _spread_bits(v: np.ndarray) -> np.ndarray:
    """The bits of ``v`` (< 2^21) moved to every third position (bit k to bit 3k)."""
    x = v.astype(np.uint64) & np.uint64(0x1FFFFF)
    for shift, mask in (
        (32, 0x1F00000000FFFF),
        (16, 0x1F0000FF0000FF),
        (8, 0x100F00F00F00F00F),
        (4, 0x10C30C30C30C30C3),
        (2, 0x1249249249249249),
    ):
        x = (x | (x << np.uint64(shift))) & np.uint64(mask)
    return x


def morton_codes(points: np.ndarray, cell: float) -> np.ndarray:
    """The Morton code of the cell of edge ``cell`` [m] that holds each point (cells counted from the
    points' lower corner), shape (N,), uint64."""
    if not cell > 0:
        raise ValueError(f"cell size must be positive, got {cell}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if pts.shape[0] == 0:
        return np.zeros(0, np.uint64)
    idx = np.floor((pts - pts.min(axis=0)) / cell).astype(np.int64)
    if idx.max() >= 1 << MORTON_BITS:
        raise ValueError(f"{idx.max() + 1} cells along an axis: more than a Morton code of {MORTON_BITS} bits holds")
    x, y, z = (_spread_bits(idx[:, k]) for k in range(3))
    return x | (y << np.uint64(1)) | (z << np.uint64(2))


def cell_order(points: np.ndarray, world: np.ndarray, cell: float) -> np.ndarray:
    """The permutation that sorts points by world, then by Morton code (stable: ties keep their order)."""
    return np.lexsort((morton_codes(points, cell), np.asarray(world)))


def cell_ordered(scene: Scene, cell: float) -> tuple[Scene, np.ndarray, np.ndarray]:
    """``scene`` with its fluid particles and boundary samples in cell order (cells of edge ``cell`` [m],
    e.g. the support radius); worlds stay contiguous and ascending, boundary groups and normals follow
    their samples. Returns the new scene and the permutations: new particle k is old particle
    ``fluid_perm[k]`` (``boundary_perm`` likewise)."""
    fw, bw = scene.fluid_worlds(), scene.boundary_worlds()
    origins = scene.origins()
    fp = cell_order(scene.fluid_x + origins[fw], fw, cell)
    bp = cell_order(scene.boundary_x + origins[bw], bw, cell) if scene.n_boundary else np.zeros(0, np.int64)
    new_index = np.empty_like(bp)
    new_index[bp] = np.arange(bp.size)
    ordered = replace(
        scene,
        fluid_x=scene.fluid_x[fp],
        fluid_v=scene.fluid_v[fp],
        boundary_x=scene.boundary_x[bp],
        boundary_groups={
            k: np.sort(new_index[np.asarray(v, dtype=np.int64)]) for k, v in scene.boundary_groups.items()
        },
        fluid_world=None if scene.fluid_world is None else scene.fluid_world[fp],
        boundary_world=None if scene.boundary_world is None else scene.boundary_world[bp],
        boundary_normals=None if scene.boundary_normals is None else scene.boundary_normals[bp],
        info={**scene.info, "particle_order": "cells"},
    )
    return ordered, fp, bp
