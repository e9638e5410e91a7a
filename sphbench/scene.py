"""Host-side scene description and samplers (numpy only; no Warp).

A :class:`Scene` is what an experiment builds: fluid positions and velocities, boundary samples
with named groups (e.g. a removable wall), and the domain box that a particle must stay in.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass
class Scene:
    """Initial particle configuration, SI units.

    A scene holds one or more independent *worlds* (many small scenes run side by side in one
    simulation): every fluid particle and boundary sample belongs to one world, neighbours never cross
    worlds, and each world has its own domain box. Coordinates are world-local; ``world_origin`` only
    places the worlds apart for the neighbour search.

    Attributes:
        fluid_x: fluid positions, shape (N, 3) [m].
        fluid_v: fluid velocities, shape (N, 3) [m/s].
        boundary_x: boundary sample positions, shape (M, 3) [m].
        domain_lo, domain_hi: a particle outside its world's box has left the domain (unstable), shape
            (3,) for one world or (W, 3) [m].
        boundary_groups: name -> indices into ``boundary_x`` (walls that a protocol may remove).
        fluid_pairs: False when no two fluid particles can ever interact (a lone particle): the
            step then skips the fluid-fluid passes (XSPH, surface tension), with identical results.
        info: counts and geometry facts recorded in the run file (e.g. the paper's particle count).
        fluid_world, boundary_world: world index per particle and per sample, contiguous and ascending
            (None: everything in world 0).
        world_origin: where each world sits for the neighbour search, shape (W, 3) [m] (None: at 0).
        boundary_normals: unit normal of each sample pointing into the fluid side, shape (M, 3)
            (None where the scene does not say; used to detect particles behind a wall).
    """

    fluid_x: np.ndarray
    fluid_v: np.ndarray
    boundary_x: np.ndarray
    domain_lo: np.ndarray
    domain_hi: np.ndarray
    boundary_groups: dict[str, np.ndarray] = field(default_factory=dict)
    fluid_pairs: bool = True
    info: dict[str, float | int | str | list[float]] = field(default_factory=dict)  # JSON-able (run file)
    fluid_world: np.ndarray | None = None
    boundary_world: np.ndarray | None = None
    world_origin: np.ndarray | None = None
    boundary_normals: np.ndarray | None = None

    @property
    def n_fluid(self) -> int:
        return int(self.fluid_x.shape[0])

    @property
    def n_boundary(self) -> int:
        return int(self.boundary_x.shape[0])

    @property
    def n_worlds(self) -> int:
        return 1 if self.world_origin is None else int(self.world_origin.shape[0])

    def fluid_worlds(self) -> np.ndarray:
        return np.zeros(self.n_fluid, np.int32) if self.fluid_world is None else self.fluid_world.astype(np.int32)

    def boundary_worlds(self) -> np.ndarray:
        if self.boundary_world is None:
            return np.zeros(self.n_boundary, np.int32)
        return self.boundary_world.astype(np.int32)

    def origins(self) -> np.ndarray:
        return np.zeros((1, 3)) if self.world_origin is None else np.asarray(self.world_origin, dtype=np.float64)

    def domains(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-world domain boxes, each of shape (W, 3) [m]."""
        lo = np.asarray(self.domain_lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(self.domain_hi, dtype=np.float64).reshape(-1, 3)
        return np.broadcast_to(lo, (self.n_worlds, 3)).copy(), np.broadcast_to(hi, (self.n_worlds, 3)).copy()

    def fluid_ranges(self) -> np.ndarray:
        """(W, 2) start and end index of each world's fluid particles."""
        return _ranges(self.fluid_worlds(), self.n_worlds)

    def boundary_ranges(self) -> np.ndarray:
        return _ranges(self.boundary_worlds(), self.n_worlds)

    def validate_worlds(self) -> None:
        """World indices in range, contiguous and ascending, and no world without fluid (ValueError)."""
        w = self.n_worlds
        for name, idx in (("fluid", self.fluid_worlds()), ("boundary", self.boundary_worlds())):
            if idx.size and (idx.min() < 0 or idx.max() >= w):
                raise ValueError(f"{name} world index out of range 0..{w - 1} (got {idx.min()}..{idx.max()})")
            if idx.size > 1 and np.any(np.diff(idx) < 0):
                raise ValueError(f"{name} world indices must be ascending (each world's particles contiguous)")
        counts = np.bincount(self.fluid_worlds(), minlength=w)
        if np.any(counts == 0):
            raise ValueError(f"world(s) {np.nonzero(counts == 0)[0][:5].tolist()} have no fluid particle")

    @staticmethod
    def concat(scenes: list[Scene], gap: float) -> Scene:
        """The worlds of several scenes as the worlds of one, placed ``gap`` [m] apart (at least the
        support radius) on a near-square grid for the neighbour search; coordinates stay world-local."""
        if not scenes:
            raise ValueError("no scenes to join")
        pieces = []  # one entry per world: (scene, fluid slice, boundary slice, world index in scene)
        for s in scenes:
            fr, br = s.fluid_ranges(), s.boundary_ranges()
            for w in range(s.n_worlds):
                pieces.append((s, slice(*fr[w]), slice(*br[w]), w))
        los = np.array([s.domains()[0][w] for s, _, _, w in pieces])
        his = np.array([s.domains()[1][w] for s, _, _, w in pieces])
        pitch = (his - los).max(axis=0) + gap
        cols = int(np.ceil(np.sqrt(len(pieces))))
        origin = np.array([[(k % cols) * pitch[0], (k // cols) * pitch[1], 0.0] for k in range(len(pieces))])
        groups: dict[str, list[np.ndarray]] = {}
        offset = 0
        for s, _, bsl, _ in pieces:
            for name, idx in s.boundary_groups.items():
                idx = np.asarray(idx)
                local = idx[(idx >= bsl.start) & (idx < bsl.stop)] - bsl.start
                groups.setdefault(name, []).append(local + offset)
            offset += bsl.stop - bsl.start
        normals = None
        if all(s.boundary_normals is not None for s in scenes):
            # (the filter only narrows the type: every scene has normals here)
            normals = np.concatenate(
                [s.boundary_normals[bsl] for s, _, bsl, _ in pieces if s.boundary_normals is not None]
            )
        return Scene(
            fluid_x=np.concatenate([s.fluid_x[fsl] for s, fsl, _, _ in pieces]),
            fluid_v=np.concatenate([s.fluid_v[fsl] for s, fsl, _, _ in pieces]),
            boundary_x=np.concatenate([s.boundary_x[bsl] for s, _, bsl, _ in pieces]) if offset else np.zeros((0, 3)),
            domain_lo=los,
            domain_hi=his,
            boundary_groups={k: np.concatenate(v) for k, v in groups.items()},
            fluid_pairs=any(s.fluid_pairs for s in scenes),
            info=dict(scenes[0].info, joined_worlds=len(pieces)),
            fluid_world=np.concatenate(
                [np.full(fsl.stop - fsl.start, k, np.int32) for k, (_, fsl, _, _) in enumerate(pieces)]
            ),
            boundary_world=np.concatenate(
                [np.full(bsl.stop - bsl.start, k, np.int32) for k, (_, _, bsl, _) in enumerate(pieces)]
            ),
            world_origin=origin,
            boundary_normals=normals,
        )


def jittered(scene: Scene, amplitude: float, seed: int) -> Scene:
    """A copy of ``scene`` whose fluid positions are displaced by independent offsets drawn uniformly
    from [-amplitude, amplitude] on each axis [m] (numpy's PCG64 with ``seed``: the same draw on every
    machine); boundary samples, velocities and worlds are unchanged."""
    rng = np.random.default_rng(seed)
    offsets = rng.uniform(-amplitude, amplitude, size=scene.fluid_x.shape)
    info = dict(scene.info, jitter_m=float(amplitude), jitter_seed=int(seed))
    return replace(scene, fluid_x=scene.fluid_x + offsets, info=info)


def _ranges(world: np.ndarray, n_worlds: int) -> np.ndarray:
    counts = np.bincount(world, minlength=n_worlds) if world.size else np.zeros(n_worlds, np.int64)
    ends = np.cumsum(counts)
    return np.stack([ends - counts, ends], axis=1)


def grid_points(length: float, spacing: float) -> np.ndarray:
    """Points at exactly ``spacing`` covering [0, length], centred so that both edges get the same
    margin (length need not be a multiple of spacing) [m]."""
    n = int(np.floor(length / spacing + 1e-9)) + 1
    offset = 0.5 * (length - (n - 1) * spacing)
    return offset + spacing * np.arange(n)


def sample_rectangle(origin, u, v, length_u: float, length_v: float, spacing: float) -> np.ndarray:
    """One layer of boundary samples on the rectangle origin + s u + t v, s in [0, Lu], t in [0, Lv],
    on a regular grid of the given spacing (spec: 0.08 m, no sampling optimisation)."""
    origin, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
    s = grid_points(length_u, spacing)
    t = grid_points(length_v, spacing)
    ss, tt = np.meshgrid(s, t, indexing="ij")
    return origin + ss.reshape(-1, 1) * u + tt.reshape(-1, 1) * v


def sample_open_box(lo, hi, spacing: float, floor: bool = True) -> np.ndarray:
    """Floor and four side walls of an open-top box with interior [lo, hi]; one layer at the
    interior faces. Edge lines shared by two walls are sampled once."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    size = hi - lo
    parts = []
    if floor:
        parts.append(sample_rectangle(lo, (1, 0, 0), (0, 1, 0), size[0], size[1], spacing))
    for axis in (0, 1):
        other = 1 - axis
        eu = np.zeros(3)
        eu[other] = 1.0
        for side in (lo[axis], hi[axis]):
            origin = lo.copy()
            origin[axis] = side
            parts.append(sample_rectangle(origin, eu, (0, 0, 1), size[other], size[2], spacing))
    pts = np.concatenate(parts)
    return unique_points(pts, tol=1e-3 * spacing)


def box_inward_normals(points: np.ndarray, lo, hi, tol: float) -> np.ndarray:
    """Unit normals pointing into an axis-aligned box [lo, hi] for samples on its faces; a sample on an
    edge (two faces) gets the normalised sum of both faces' normals."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    n = np.zeros_like(points, dtype=np.float64)
    for axis in range(3):
        n[np.abs(points[:, axis] - lo[axis]) < tol, axis] += 1.0
        n[np.abs(points[:, axis] - hi[axis]) < tol, axis] -= 1.0
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(norm > 0, n / np.where(norm > 0, norm, 1.0), 0.0)


def centred_plane(half_extent: float, spacing: float, z: float = 0.0) -> np.ndarray:
    """Boundary samples on the square [-L, L]^2 at height z, on a regular grid with a sample at the
    origin (world-local coordinates stay small, so float32 keeps slow lateral motion) [m]."""
    n = int(np.floor(half_extent / spacing + 1e-9))
    k = spacing * np.arange(-n, n + 1)
    xx, yy = np.meshgrid(k, k, indexing="ij")
    return np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, z)])


def unique_points(points: np.ndarray, tol: float) -> np.ndarray:
    """Remove duplicates closer than ``tol`` (keeps the first), preserving order."""
    keys = np.round(points / tol).astype(np.int64)
    _, first = np.unique(keys, axis=0, return_index=True)
    return points[np.sort(first)]


def cubic_lattice(origin, counts: tuple[int, int, int], spacing: float) -> np.ndarray:
    """Cubic lattice of fluid particles, x fastest then y then z (layer by layer) [m]."""
    nx, ny, nz = counts
    zz, yy, xx = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    pts = np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1) * spacing
    return np.asarray(origin, dtype=np.float64) + pts


def hex_sheet(rings: int, spacing: float, center) -> np.ndarray:
    """Planar hexagonal sheet in the XY plane: the centre particle and ``rings`` hexagonal rings
    (ring k holds 6 k particles) at nearest-neighbour distance ``spacing`` [m]."""
    rows = []
    for q in range(-rings, rings + 1):
        for r in range(max(-rings, -q - rings), min(rings, -q + rings) + 1):
            x = spacing * (q + 0.5 * r)
            y = spacing * (np.sqrt(3.0) / 2.0) * r
            rows.append((x, y, 0.0))
    pts = np.array(rows, dtype=np.float64)
    # Centre first, then by ring distance, for readable particle ids.
    order = np.lexsort((np.arctan2(pts[:, 1], pts[:, 0]), np.round(np.hypot(pts[:, 0], pts[:, 1]), 9)))
    return pts[order] + np.asarray(center, dtype=np.float64)
