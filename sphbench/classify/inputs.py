"""What the classifier reads: sphbench run files, or particle frames of other codes (VTU/VTK/PLY through meshio,
as SPlisHSPlasH and DualSPHysics write them) with the boundary as a particle file or a triangle mesh.

Run files store no boundary samples (docs/run-files.md), so the boundary of a sphbench run is rebuilt from
the run's stored config through the experiment's own ``build_scene`` (the same samples and normals the run
had), and walls that the protocol removes (a barrel, a dam's divider) are left out from the phase that
removes them on.
"""

from __future__ import annotations

import contextlib
import io
import json
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sphbench.classify.core import Wall
from sphbench.errors import ConfigError

VELOCITY_NAMES = ("velocity", "Velocity", "velocities", "vel", "Vel", "v", "V", "VELOCITY")
NORMAL_NAMES = ("normal", "normals", "Normal", "Normals", "NORMAL", "n")
MESH_SUFFIXES = (".vtu", ".vtk", ".ply", ".obj", ".stl", ".off", ".vtp")


@dataclass
class Frame:
    time: float
    x: np.ndarray  # (N, 3) [m]
    v: np.ndarray  # (N, 3) [m/s]
    world: np.ndarray  # (N,)
    wall: Wall


@dataclass
class Sequence:
    """Frames of one simulation, with what the thresholds need: the fluid spacing and the support radius [m]."""

    label: str
    spacing: float
    support_radius: float
    time_unit: str  # "s", or "frame" where the input gives no time step
    frames: list[Frame] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    source: str = ""  # what the frames came from, for the weights file (default: the label)


# -- sphbench run files ---------------------------------------------------------------------------------
def _scene_of(ds, path: Path):
    from sphbench.config import PhysicsConfig, stored_table
    from sphbench.registry import Registry

    cfg = json.loads(ds.attrs["config"])
    name, variant = ds.attrs["experiment"], ds.attrs.get("variant", "")
    exp_cls = Registry().load("experiments", name)
    physics = stored_table(PhysicsConfig, cfg.get("physics", {}), path, "physics")
    params = stored_table(exp_cls.Config, cfg.get(name, {}), path, name, {"physics": physics, "variant": variant})
    return exp_cls(params).build_scene(physics, variant), physics


def estimate_normals(points: np.ndarray, k: int = 12) -> np.ndarray:
    """Unit normals of a boundary point cloud (sign free): the direction of least spread of each sample's k
    nearest samples (principal component analysis; Hoppe et al., "Surface reconstruction from unorganized
    points", SIGGRAPH 1992, section 3.2)."""
    from scipy.spatial import cKDTree

    k = int(min(k, points.shape[0]))
    if k < 3:
        raise ConfigError(
            f"the boundary has {points.shape[0]} sample(s); normals need at least 3 (or give them "
            "as point data 'normal')"
        )
    _, nb = cKDTree(points).query(points, k=k)
    d = points[nb] - points[nb].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", d, d)
    _, vec = np.linalg.eigh(cov)
    return vec[:, :, 0]


def _removed_by_phase(protocol: dict) -> list[set[str]]:
    """Boundary groups removed once each phase has started (actions apply at a phase's start)."""
    out, gone = [], set()
    for ph in protocol.get("phases", []):
        for act in ph.get("actions", []):
            if act.get("kind") == "remove_boundary":
                gone.add(act["group"])
        out.append(set(gone))
    return out


def read_run_file(path: Path) -> Sequence:
    """The frames (or, where frames lack positions or velocities, the snapshots) of a sphbench run file that
    hold both ``position`` and ``velocity``, with the run's boundary rebuilt from its config."""
    from sphbench.store import is_partial, read_run

    ds = read_run(path)
    if is_partial(ds.attrs, path):
        raise ConfigError(f"run file {path} is partial (an interrupted or running run); classify a complete one")
    dims = {n: ds[n].dims[0] for n in ("position", "velocity") if n in ds}
    if len(dims) < 2 or dims["position"] != dims["velocity"]:
        stored = ", ".join(f"{n} ({d})" for n, d in dims.items()) or "neither"
        raise ConfigError(
            f"run file {path} ({ds.attrs.get('experiment')}) has no frames with both positions and "
            f"velocities (it stores {stored}); the classifier needs both in the same frames"
        )
    dim = dims["position"]
    times = ds["frame_time"].values if dim == "frame_time" else ds["snapshot_time"].values
    if len(times) == 0:
        raise ConfigError(f"run file {path} holds no {'frames' if dim == 'frame_time' else 'snapshots'}")
    scene, physics = _scene_of(ds, path)
    n_worlds = int(ds.attrs.get("n_worlds", 1))
    if scene.n_worlds != n_worlds:
        raise ConfigError(
            f"run file {path}: the rebuilt scene has {scene.n_worlds} worlds, the run file "
            f"{n_worlds}; it was written by another version of its experiment"
        )
    normals = scene.boundary_normals
    notes = []
    if normals is None:
        normals = estimate_normals(scene.boundary_x)
        notes.append("the scene gives no boundary normals; estimated from the samples")
    bworld = scene.boundary_worlds()
    removed = _removed_by_phase(json.loads(ds.attrs.get("protocol", "{}")))
    sample_group = np.full(scene.n_boundary, "", dtype=object)
    for g, idx in scene.boundary_groups.items():
        sample_group[np.asarray(idx, dtype=np.int64)] = g
    world = ds["particle_world"].values.astype(np.int64)
    phase = ds["frame_phase"].values if dim == "frame_time" and "frame_phase" in ds else None
    seq = Sequence(
        f"{ds.attrs['experiment']}" + (f"-{ds.attrs['variant']}" if ds.attrs.get("variant") else ""),
        physics.fluid_spacing,
        float(ds.attrs.get("support_radius", physics.support_radius)),
        "s",
        notes=notes,
        source=f"{Path(path).name} ({ds.attrs.get('experiment')}"
        + (f"/{ds.attrs['variant']}" if ds.attrs.get("variant") else "")
        + f", {ds.attrs.get('solver')}+{ds.attrs.get('boundary')}, status {ds.attrs.get('status')})",
    )
    pos, vel = ds["position"].values, ds["velocity"].values
    # per phase, which samples are still there (a row per phase; all there where nothing is removed)
    present = np.array(
        [[g not in gone for g in sample_group] for gone in removed] or [[True] * scene.n_boundary], dtype=bool
    ).reshape(-1, scene.n_boundary)
    samples = np.arange(scene.n_boundary)
    for k, t in enumerate(times):
        # the phase each sample's world is in at this frame (the last phase where the file does not say)
        ph = phase[k][bworld] if phase is not None else np.full(scene.n_boundary, present.shape[0] - 1)
        active = present[np.clip(ph, 0, present.shape[0] - 1), samples]
        wall = Wall(scene.boundary_x[active], normals[active], bworld[active])
        seq.frames.append(Frame(float(t), pos[k].astype(np.float64), vel[k].astype(np.float64), world, wall))
    return seq


# -- frames of other codes --------------------------------------------------------------------------------
def _natural_key(p: Path) -> list:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def _read_mesh(path: Path, what: str):
    import meshio

    if not path.is_file():
        raise ConfigError(f"{what} {path} does not exist")
    # meshio prints its own messages (and on a file no reader takes, exits): keep them for our one-line error
    said = io.StringIO()
    try:
        with contextlib.redirect_stdout(said), contextlib.redirect_stderr(said):
            return meshio.read(path)
    except (Exception, SystemExit) as exc:  # meshio raises many kinds (ReadError, KeyError, ValueError)
        detail = " ".join(said.getvalue().split()) or f"{type(exc).__name__}: {exc}"
        raise ConfigError(f"cannot read {what} {path}: {detail}") from None


def _vector_field(point_data: dict, names: tuple[str, ...], n: int) -> np.ndarray | None:
    """A 3-vector point field by one of ``names``, or from three scalar fields <name>x/y/z (PLY style)."""
    for name in names:
        if name in point_data:
            a = np.asarray(point_data[name], dtype=np.float64)
            if a.ndim == 2 and a.shape[0] == n and a.shape[1] in (2, 3):
                return np.pad(a, ((0, 0), (0, 3 - a.shape[1])))
        parts = [f"{name}{c}" for c in "xyz"], [f"{name}_{c}" for c in "xyz"], [f"{name}[{k}]" for k in range(3)]
        for triple in parts:
            if all(t in point_data for t in triple):
                return np.column_stack([np.asarray(point_data[t], dtype=np.float64).reshape(n) for t in triple])
    return None


def _points(mesh) -> np.ndarray:
    pts = np.asarray(mesh.points, dtype=np.float64)
    return np.pad(pts, ((0, 0), (0, 3 - pts.shape[1]))) if pts.shape[1] < 3 else pts


def read_boundary_particles(path: Path) -> Wall:
    mesh = _read_mesh(path, "boundary particle file")
    x = _points(mesh)
    if x.shape[0] == 0:
        raise ConfigError(f"boundary particle file {path} holds no points")
    n = _vector_field(mesh.point_data, NORMAL_NAMES, x.shape[0])
    n = estimate_normals(x) if n is None else n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return Wall(x, n, np.zeros(x.shape[0], np.int64))


def sample_triangles(vertices: np.ndarray, triangles: np.ndarray, spacing: float) -> Wall:
    """Points on every triangle on a barycentric grid no coarser than ``spacing`` [m], with the triangle's unit
    normal; degenerate triangles (zero area) are skipped."""
    xs, ns = [], []
    for tri in triangles:
        a, b, c = vertices[tri]
        cross = np.cross(b - a, c - a)
        area2 = float(np.linalg.norm(cross))
        if area2 <= 0:
            continue
        m = max(1, int(np.ceil(max(np.linalg.norm(b - a), np.linalg.norm(c - a), np.linalg.norm(c - b)) / spacing)))
        i, j = np.meshgrid(np.arange(m + 1), np.arange(m + 1), indexing="ij")
        keep = (i + j) <= m
        u, w = i[keep] / m, j[keep] / m
        xs.append(a + np.outer(u, b - a) + np.outer(w, c - a))
        ns.append(np.tile(cross / area2, (u.size, 1)))
    if not xs:
        raise ConfigError("the boundary mesh's triangles all have zero area; nothing to sample")
    x = np.concatenate(xs)
    return Wall(x, np.concatenate(ns), np.zeros(x.shape[0], np.int64))


def read_boundary_mesh(path: Path, spacing: float) -> Wall:
    mesh = _read_mesh(path, "boundary mesh")
    tris = []
    for block in mesh.cells:
        data = np.asarray(block.data, dtype=np.int64)
        if block.type == "triangle":
            tris.append(data)
        elif block.type == "quad":  # two triangles each
            tris.append(data[:, [0, 1, 2]])
            tris.append(data[:, [0, 2, 3]])
    if not tris or sum(t.shape[0] for t in tris) == 0:
        kinds = ", ".join(sorted({b.type for b in mesh.cells})) or "no cells"
        raise ConfigError(
            f"boundary mesh {path} has no triangles (it holds {kinds}); give a triangle mesh, or "
            "the boundary samples with --boundary-particles"
        )
    return sample_triangles(_points(mesh), np.concatenate(tris), spacing)


def read_particle_frames(
    paths: list[Path],
    wall: Wall,
    particle_radius: float,
    support_radius: float | None,
    time_step: float | None,
    velocity_field: str | None,
) -> Sequence:
    """Frames of another code, one file per frame (natural order of the names: frame_2 before frame_10)."""
    if not (particle_radius > 0):
        raise ConfigError(f"--particle-radius = {particle_radius!r} m; allowed: > 0")
    if support_radius is not None and not support_radius > 2.0 * particle_radius:
        raise ConfigError(
            f"--support-radius = {support_radius!r} m must exceed 2 x particle radius = {2 * particle_radius:g} m"
        )
    if time_step is not None and not time_step > 0:
        raise ConfigError(f"--time-step = {time_step!r} s; allowed: > 0")
    ordered = sorted(paths, key=_natural_key)
    names = (velocity_field,) if velocity_field else VELOCITY_NAMES
    seq = Sequence(
        ordered[0].parent.name or ordered[0].stem,
        2.0 * particle_radius,
        support_radius if support_radius is not None else 4.0 * particle_radius,
        "s" if time_step is not None else "frame",
        source=f"{len(ordered)} frames {ordered[0].name} .. {ordered[-1].name}",
    )
    for k, p in enumerate(ordered):
        mesh = _read_mesh(p, "particle frame")
        x = _points(mesh)
        v = _vector_field(mesh.point_data, names, x.shape[0])
        if v is None:
            have = ", ".join(sorted(mesh.point_data)) or "none"
            raise ConfigError(
                f"particle frame {p} has no velocity point data (looked for "
                f"{', '.join(names)}; its fields: {have}); name it with --velocity-field"
            )
        t = k * time_step if time_step is not None else float(k)
        seq.frames.append(Frame(t, x, v, np.zeros(x.shape[0], np.int64), wall))
    return seq


def iter_sources(paths: list[Path]) -> Iterator[Path]:
    for p in paths:
        if not p.exists():
            raise ConfigError(f"input {p} does not exist")
        yield p
