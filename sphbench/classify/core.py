"""Per-particle classification of fluid near a boundary into the 12 rows of the rating table.

The benchmark of Akhunov, Winchenbach and Kolb ("Evaluation of particle-based SPH boundary handling
approaches in computer animation", Computer Animation and Virtual Worlds 34(6), e2138, 2023, section 5)
groups its experiments by the motion of the fluid relative to the boundary (no motion, tangential,
normal, into a corner) and by the fluid configuration at the boundary (a single particle, a sheet one
particle layer thick, bulk). A use case is then a weighted sum over those 12 rows, with weights the
paper sets by hand. Here the weights are measured: every fluid particle within reach of a boundary in
every frame is given one row, and the shares of particle-time per row are the weights.

Motion class (from the particle's velocity v relative to the static boundary and the normals within reach):
    no_motion   |v| <= rest_speed
    corner      moving, and the boundary samples within reach have at least two distinct normals (their
                directions differ by more than corner_angle; |n1 . n2| < cos(corner_angle), so that the sign
                convention of a mesh's or a point cloud's normals does not matter)
    normal      moving, one wall, and |v . n| / |v| >= cos(normal_angle) (n: the nearest sample's normal)
    tangential  moving, one wall, otherwise

Configuration class (from the fluid neighbours within reach, the particle itself included):
    single      at most single_max neighbours (a droplet, a lone particle)
    sheet       the neighbours' offsets along n span less than sheet_spread fluid spacings (one or two
                layers on the wall)
    bulk        otherwise

Everything is numpy/scipy (scipy.spatial.cKDTree for the neighbour queries); nothing imports Warp.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from sphbench.errors import ConfigError

MOTIONS = ("no_motion", "tangential", "normal", "corner")
CONFIGS = ("single", "sheet", "bulk")
ROWS = tuple(f"{m}.{c}" for m in MOTIONS for c in CONFIGS)
#: code of a particle that is not within reach of any boundary sample (or not simulated: NaN position)
UNCLASSIFIED = -1


class ClassifyError(ConfigError):
    """Bad classification input (exit code 2 in the CLI)."""


@dataclass(frozen=True)
class Thresholds:
    """The classification thresholds, SI units (documented in docs/classify.md).

    Attributes:
        reach: distance from a boundary sample within which a particle is classified, and the radius of the
            fluid and wall neighbourhoods [m]; None: the support radius h of the input.
        rest_speed: at or below this speed a particle has no motion [m/s].
        normal_angle: a velocity within this angle of the wall normal is normal motion [deg].
        corner_angle: two boundary normals differing by more than this belong to distinct walls [deg].
        single_max: a particle with at most this many fluid neighbours within reach is single [-].
        sheet_spread: a neighbourhood whose offsets along the wall normal span less than this many fluid
            spacings is a sheet [-].
    """

    reach: float | None = None
    rest_speed: float = 0.1
    normal_angle: float = 45.0
    corner_angle: float = 30.0
    single_max: int = 2
    sheet_spread: float = 1.5

    def __post_init__(self) -> None:
        checks = (
            ("reach", self.reach is None or (math.isfinite(self.reach) and self.reach > 0), "a length > 0 m"),
            ("rest_speed", math.isfinite(self.rest_speed) and self.rest_speed >= 0, "a speed >= 0 m/s"),
            ("normal_angle", 0 < self.normal_angle < 90, "an angle in (0, 90) degrees"),
            ("corner_angle", 0 < self.corner_angle < 90, "an angle in (0, 90) degrees"),
            ("single_max", isinstance(self.single_max, int) and self.single_max >= 0, "an integer >= 0"),
            ("sheet_spread", math.isfinite(self.sheet_spread) and self.sheet_spread > 0, "a number > 0"),
        )
        for name, ok, allowed in checks:
            if not ok:
                raise ClassifyError(f"threshold {name} = {getattr(self, name)!r} is invalid; allowed: {allowed}")

    def resolved(self, support_radius: float) -> Thresholds:
        """These thresholds with ``reach`` set (the support radius where it was left open)."""
        return self if self.reach is not None else Thresholds(**{**asdict(self), "reach": float(support_radius)})

    @property
    def resolved_reach(self) -> float:
        """``reach`` of resolved thresholds (:meth:`resolved`) [m]; an error where it is still open."""
        if self.reach is None:
            raise ValueError("threshold reach is open: resolve it with the input's support radius first")
        return self.reach

    def as_dict(self) -> dict[str, float | int]:
        return {k: v for k, v in asdict(self).items() if v is not None}


@dataclass
class Wall:
    """Boundary samples of one frame: positions [m], unit normals (sign free) and world index per sample."""

    x: np.ndarray
    n: np.ndarray
    world: np.ndarray


def _placed(x: np.ndarray, world: np.ndarray, pitch: float) -> np.ndarray:
    """World-local coordinates moved apart by ``pitch`` [m] per world along x, so that one tree serves every
    world and no neighbourhood crosses worlds."""
    return x + np.outer(world.astype(np.float64) * pitch, [1.0, 0.0, 0.0])


def _ragged(lists: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(owner index, member index) of a cKDTree.query_ball_point result, flattened."""
    lengths = np.fromiter((len(a) for a in lists), dtype=np.int64, count=len(lists))
    members = np.fromiter((j for a in lists for j in a), dtype=np.int64, count=int(lengths.sum()))
    return np.repeat(np.arange(len(lists)), lengths), members


def classify_frame(
    x: np.ndarray, v: np.ndarray, world: np.ndarray, wall: Wall, spacing: float, th: Thresholds
) -> np.ndarray:
    """Row code per fluid particle: ``motion * 3 + config`` (indices into MOTIONS and CONFIGS), or UNCLASSIFIED.

    Args:
        x, v: fluid positions [m] and velocities [m/s], shape (N, 3); NaN rows are particles out of the
            simulation (never classified, never a neighbour).
        world: world index per particle, shape (N,).
        wall: the boundary samples active in this frame.
        spacing: the fluid rest spacing [m] (the unit of ``sheet_spread``).
        th: thresholds with ``reach`` resolved.
    """
    from scipy.spatial import cKDTree

    reach = float(th.resolved_reach)
    codes = np.full(x.shape[0], UNCLASSIFIED, dtype=np.int64)
    live = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(v), axis=1)
    if not live.any() or wall.x.shape[0] == 0:
        return codes
    span = float(np.max(np.abs(np.concatenate([x[live], wall.x]))))
    pitch = 4.0 * span + 4.0 * reach + 1.0
    fx = _placed(x[live], world[live], pitch)
    bx = _placed(wall.x, wall.world, pitch)
    btree = cKDTree(bx)
    dist, nearest = btree.query(fx, distance_upper_bound=reach)
    near = np.isfinite(dist) & (dist <= reach)
    if not near.any():
        return codes
    idx_live = np.nonzero(live)[0]
    p = fx[near]
    n0 = wall.n[nearest[near]]
    vel = v[live][near]
    # distinct walls: any sample within reach whose normal is off the nearest one's by more than corner_angle
    owner, member = _ragged(btree.query_ball_point(p, reach, return_sorted=False))
    off = np.abs(np.einsum("ij,ij->i", wall.n[member], n0[owner])) < math.cos(math.radians(th.corner_angle))
    walls2 = np.bincount(owner[off], minlength=p.shape[0]) > 0
    speed = np.linalg.norm(vel, axis=1)
    along = np.abs(np.einsum("ij,ij->i", vel, n0)) / np.maximum(speed, 1e-300)
    motion = np.where(
        speed <= th.rest_speed, 0, np.where(walls2, 3, np.where(along >= math.cos(math.radians(th.normal_angle)), 2, 1))
    )
    # fluid neighbourhood: neighbour count and the extent of the offsets along the nearest wall normal
    ftree = cKDTree(fx)
    owner, member = _ragged(ftree.query_ball_point(p, reach, return_sorted=False))
    count = np.bincount(owner, minlength=p.shape[0]) - 1  # the particle finds itself
    offset = np.einsum("ij,ij->i", fx[member] - p[owner], n0[owner])
    hi = np.zeros(p.shape[0])
    lo = np.zeros(p.shape[0])
    np.maximum.at(hi, owner, offset)
    np.minimum.at(lo, owner, offset)
    config = np.where(count <= th.single_max, 0, np.where(hi - lo < th.sheet_spread * spacing, 1, 2))
    codes[idx_live[near]] = motion * 3 + config
    return codes


def row_counts(codes: np.ndarray) -> np.ndarray:
    """Particles per row (length 12) of one frame's codes."""
    return np.bincount(codes[codes >= 0], minlength=len(ROWS))[: len(ROWS)]


def frame_weights(times: np.ndarray) -> np.ndarray:
    """Time each frame stands for [s]: half the interval to each neighbour, each half capped at half the
    median interval (so a gap between recorded phases does not inflate the frames beside it); 1 per frame
    where the times do not say (one frame, or no spread)."""
    t = np.asarray(times, dtype=np.float64)
    if t.size < 2:
        return np.ones(t.size)
    d = np.diff(t)
    med = float(np.median(d))
    if not med > 0:
        return np.ones(t.size)
    half = np.minimum(0.5 * d, 0.5 * med)
    w = np.zeros(t.size)
    w[:-1] += half
    w[1:] += half
    w[0] += 0.5 * med  # the end frames stand for half an interval beyond themselves
    w[-1] += 0.5 * med
    return w
