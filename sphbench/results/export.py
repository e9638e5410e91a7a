"""``sphbench export``: a run file's stored particles for ParaView, through meshio.

Each stored frame becomes a point cloud: the positions and every per-particle field the frame holds
(``velocity`` as a vector, ``pressure``, ``speed``, ``density``, ``boundary_distance``, ...) plus
``particle_world``; ``snapshot`` entries become a second series the same way. A time series opens in
ParaView as one item: a ``.pvd`` collection of ``.vtu`` files (``--format vtu``), or one XDMF file
holding a temporal collection whose arrays live in one HDF5 file beside it (``--format xdmf``; meshio's
``xdmf.TimeSeriesReader`` reads it back, positions included as a point attribute). Boundary samples are
exported as a second block (a static point cloud: in every ``.pvd`` step, or as ``<run>-boundary.xdmf``) when
the run file holds them as ``boundary_position (boundary, component)``; run files do
not store them yet, and the export then says so.

Everything is written into a temporary folder beside the output and moved into place file by file, the
collection files last, so an interrupted export never leaves a collection pointing at missing frames.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr

from sphbench.errors import ConfigError, RunFileError

FORMATS = ("vtu", "xdmf")
#: the run-file variable that would hold the boundary samples (not written by the recorder yet)
BOUNDARY_POSITION = "boundary_position"
NO_BOUNDARY = (
    "the run file holds no boundary samples (no 'boundary_position' variable; run files do not store "
    "them yet), so only the fluid particles are exported"
)


@dataclass
class Series:
    """One time series of point clouds: the frames or the snapshots of a run."""

    name: str  # "frames" or "snapshots"
    dim: str  # "frame_time" or "snapshot"
    times: np.ndarray
    fields: list[str]  # per-particle variables besides position


@dataclass
class ExportResult:
    folder: Path
    collections: list[Path]
    files: int
    series: list[Series]
    boundary: bool
    notes: list[str] = field(default_factory=list)


def _open(path: Path) -> xr.Dataset:
    from sphbench.store import check_run_schema

    path = Path(path)
    if path.is_dir():
        raise RunFileError(f"{path} is a folder, not a run file; give one .nc file of the run store")
    if not path.is_file():
        raise RunFileError(f"run file {path} does not exist")
    try:
        ds = xr.open_dataset(path, engine="netcdf4")
    except Exception as exc:
        raise RunFileError(f"cannot read run file {path}: {type(exc).__name__}: {exc}") from None
    try:
        check_run_schema(ds, path)
    except RunFileError:
        ds.close()
        raise
    return ds


def plan(ds: xr.Dataset) -> tuple[list[Series], list[str]]:
    """The series a run file holds (with positions), and notes on what cannot be exported."""
    series, notes = [], []
    for name, dim in (("frames", "frame_time"), ("snapshots", "snapshot")):
        per_particle = [
            str(v)
            for v, var in ds.data_vars.items()
            if var.ndim >= 2 and var.dims[0] == dim and var.dims[1] == "particle"
        ]
        n = ds.sizes.get(dim, 0)
        if not per_particle or n == 0:
            continue
        if "position" not in per_particle:
            notes.append(
                f"the {name} hold {', '.join(per_particle)} but no particle positions, so they cannot be "
                "placed in space and are not exported"
            )
            continue
        coord = "frame_time" if dim == "frame_time" else "snapshot_time"
        times = np.asarray(ds[coord].values if coord in ds.variables else np.arange(n), dtype=np.float64)
        series.append(Series(name, dim, times, [f for f in per_particle if f != "position"]))
    if not series:
        stats = sorted({str(v)[: -len("_histogram")] for v in ds.data_vars if str(v).endswith("_histogram")})
        extra = f" (it keeps only frame statistics: {', '.join(stats)})" if stats else ""
        raise ConfigError(
            f"nothing to export: the run file holds no frames or snapshots with particle positions{extra}"
        )
    return series, notes


def _point_data(ds: xr.Dataset, s: Series, k: int) -> dict[str, np.ndarray]:
    data = {}
    for name in s.fields:
        values = np.asarray(ds[name].isel({s.dim: k}).values)
        data[name] = values.astype(np.float64 if values.dtype == np.float64 else np.float32)
    if "particle_world" in ds:
        data["particle_world"] = np.asarray(ds["particle_world"].values, dtype=np.int32)
    return data


def _boundary(ds: xr.Dataset) -> tuple[np.ndarray, dict[str, np.ndarray]] | None:
    if BOUNDARY_POSITION not in ds:
        return None
    var = ds[BOUNDARY_POSITION]
    points = np.asarray(var.values, dtype=np.float64)
    dim = var.dims[0]
    data = {
        str(n): np.asarray(v.values)
        for n, v in ds.data_vars.items()
        if n != BOUNDARY_POSITION and v.ndim >= 1 and v.dims[0] == dim
    }
    return points, data


def _mesh(points: np.ndarray, point_data: dict[str, np.ndarray]):
    import meshio

    cells = [("vertex", np.arange(points.shape[0], dtype=np.int64).reshape(-1, 1))]
    return meshio.Mesh(np.ascontiguousarray(points, dtype=np.float64), cells, point_data=point_data)


def default_folder(ds: xr.Dataset, run_file: Path, fmt: str) -> Path:
    exp = ds.attrs.get("experiment", "run")
    variant = ds.attrs.get("variant", "")
    return Path("exports") / (f"{exp}-{variant}" if variant else exp) / f"{Path(run_file).stem}-{fmt}"


def export_run(
    run_file: Path, fmt: str, out: Path | None = None, on_file: Callable[[int, int], None] | None = None
) -> ExportResult:
    """Write the run's frames and snapshots (and boundary samples, where stored) for ParaView."""
    from sphbench.run.preflight import check_output_dir

    if fmt not in FORMATS:
        raise ConfigError(f"--format {fmt!r} is not a format; allowed: {', '.join(FORMATS)}")
    ds = _open(run_file)
    try:
        series, notes = plan(ds)
        folder = Path(out) if out is not None else default_folder(ds, run_file, fmt)
        check_output_dir(folder, "export folder")
        boundary = _boundary(ds)
        if boundary is None:
            notes.append(NO_BOUNDARY)
        stem = Path(run_file).stem
        total = sum(len(s.times) for s in series) + (boundary is not None)
        folder.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".sphbench-export-", dir=folder))
        try:
            writer = _write_vtu if fmt == "vtu" else _write_xdmf
            collections = writer(ds, series, boundary, staging, stem, on_file, total)
            files = _publish(staging, folder, collections)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
    finally:
        ds.close()
    return ExportResult(folder, [folder / c for c in collections], files, series, boundary is not None, notes)


def _publish(staging: Path, folder: Path, collections: list[str]) -> int:
    """Move the staged files into ``folder`` (collections last); remove frame files of an earlier export
    of the same run that this one no longer has."""
    moved = 0
    names = sorted(str(p.relative_to(staging)) for p in staging.rglob("*") if p.is_file())
    for rel in [n for n in names if n not in collections] + collections:
        target = folder / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        os.chmod(staging / rel, 0o644)
        os.replace(staging / rel, target)
        moved += 1
    for sub in {Path(n).parts[0] for n in names if len(Path(n).parts) > 1}:
        keep = {n for n in names if n.startswith(sub + "/")}
        for old in (folder / sub).rglob("*"):
            if old.is_file() and str(old.relative_to(folder)) not in keep:
                old.unlink()
    return moved


def _progress(on_file, k: int, total: int) -> int:
    if on_file is not None:
        on_file(k, total)
    return k + 1


def _write_vtu(ds, series: list[Series], boundary, staging: Path, stem: str, on_file, total: int) -> list[str]:
    import meshio

    done = 0
    data_dir = f"{stem}_vtu"
    (staging / data_dir).mkdir()
    boundary_file = None
    if boundary is not None:
        boundary_file = f"{data_dir}/boundary.vtu"
        meshio.write(staging / boundary_file, _mesh(*boundary), file_format="vtu")
        done = _progress(on_file, done, total)
    collections = []
    for s in series:
        root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
        coll = ET.SubElement(root, "Collection")
        for k, t in enumerate(s.times):
            rel = f"{data_dir}/{s.name}_{k:05d}.vtu"
            points = np.asarray(ds["position"].isel({s.dim: k}).values, dtype=np.float64)
            meshio.write(staging / rel, _mesh(points, _point_data(ds, s, k)), file_format="vtu")
            ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=rel, name="fluid")
            if boundary_file:
                ET.SubElement(
                    coll, "DataSet", timestep=repr(float(t)), group="", part="1", file=boundary_file, name="boundary"
                )
            done = _progress(on_file, done, total)
        name = f"{stem}.pvd" if s.name == "frames" else f"{stem}-{s.name}.pvd"
        ET.indent(root)
        ET.ElementTree(root).write(staging / name, encoding="utf-8", xml_declaration=True)
        collections.append(name)
    return collections


_XDMF_TYPES = {
    np.dtype(np.float32): ("Float", "4"),
    np.dtype(np.float64): ("Float", "8"),
    np.dtype(np.int32): ("Int", "4"),
    np.dtype(np.int64): ("Int", "8"),
}


def _data_item(parent: ET.Element, h5name: str, path: str, array: np.ndarray) -> None:
    kind, precision = _XDMF_TYPES[array.dtype]
    item = ET.SubElement(
        parent,
        "DataItem",
        DataType=kind,
        Precision=precision,
        Format="HDF",
        Dimensions=" ".join(str(n) for n in array.shape),
    )
    item.text = f"{h5name}:/{path.lstrip('/')}"


def _uniform_grid(
    h5,
    h5name: str,
    group: str,
    name: str,
    points: np.ndarray,
    point_data: dict[str, np.ndarray],
    topology: str,
    time: float | None,
) -> ET.Element:
    """One uniform point-cloud grid whose arrays live in the HDF5 file ``h5`` under ``group``. The positions
    are also an attribute, so that meshio's time-series reader (which takes the geometry of the first step
    only) sees them moving."""
    grid = ET.Element("Grid", Name=name, GridType="Uniform")
    if time is not None:
        ET.SubElement(grid, "Time", Value=repr(float(time)))
    n = points.shape[0]
    topo = ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n), NodesPerElement="1")
    _data_item(topo, h5name, topology, h5[topology][()])
    h5[f"{group}/position"] = points
    geometry = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
    _data_item(geometry, h5name, f"{group}/position", points)
    for field_name, values in {"position": points, **point_data}.items():
        if field_name != "position":
            h5[f"{group}/{field_name}"] = values
        kind = "Vector" if values.ndim == 2 and values.shape[1] == 3 else "Scalar"
        attribute = ET.SubElement(grid, "Attribute", Name=field_name, AttributeType=kind, Center="Node")
        _data_item(attribute, h5name, f"{group}/{field_name}", values)
    return grid


def _write_xdmf(ds, series: list[Series], boundary, staging: Path, stem: str, on_file, total: int) -> list[str]:
    """One XDMF file and one HDF5 file per series (a temporal collection of point clouds), and the boundary
    samples, where stored, as a static XDMF file of their own: what ParaView opens as a time series and
    meshio's ``xdmf.TimeSeriesReader`` reads back."""
    import h5py

    done = 0
    collections = []
    if boundary is not None:
        points, data = boundary
        name = f"{stem}-boundary"
        with h5py.File(staging / f"{name}.h5", "w") as h5:
            h5["topology"] = np.arange(points.shape[0], dtype=np.int64).reshape(-1, 1)
            grid = _uniform_grid(h5, f"{name}.h5", "boundary", "boundary", points, data, "topology", None)
        root = ET.Element("Xdmf", Version="3.0")
        ET.SubElement(root, "Domain").append(grid)
        ET.indent(root)
        ET.ElementTree(root).write(staging / f"{name}.xdmf", encoding="utf-8", xml_declaration=True)
        collections.append(f"{name}.xdmf")
        done = _progress(on_file, done, total)
    for s in series:
        name = stem if s.name == "frames" else f"{stem}-{s.name}"
        h5name = f"{name}.h5"
        root = ET.Element("Xdmf", Version="3.0")
        temporal = ET.SubElement(
            ET.SubElement(root, "Domain"), "Grid", Name=s.name, GridType="Collection", CollectionType="Temporal"
        )
        with h5py.File(staging / h5name, "w") as h5:
            n = ds["position"].shape[-2]
            h5["topology"] = np.arange(n, dtype=np.int64).reshape(-1, 1)
            for k, t in enumerate(s.times):
                points = np.asarray(ds["position"].isel({s.dim: k}).values, dtype=np.float64)
                temporal.append(
                    _uniform_grid(
                        h5, h5name, f"{s.name}/{k:05d}", "fluid", points, _point_data(ds, s, k), "topology", float(t)
                    )
                )
                done = _progress(on_file, done, total)
        ET.indent(root)
        ET.ElementTree(root).write(staging / f"{name}.xdmf", encoding="utf-8", xml_declaration=True)
        collections.append(f"{name}.xdmf")
    return collections
