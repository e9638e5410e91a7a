"""`sphbench export`: the stored frames round-trip through meshio (positions and every per-particle field
equal the run file's, at the run's frame times), the collection files point at every frame, boundary
samples become a second block where a run file holds them, and what cannot be exported is an error."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import meshio
import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from sphbench.cli import app

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def run_file(store: Path, experiment: str, boundary: str = "pm") -> Path:
    return next((store / experiment).glob(f"dfsph-{boundary}-*.nc"))


def frame_fields(ds: xr.Dataset) -> list[str]:
    return [str(n) for n, v in ds.data_vars.items() if v.dims[:2] == ("frame_time", "particle") and n != "position"]


def pvd_entries(pvd: Path) -> list[dict[str, str]]:
    return [dict(e.attrib) for e in ET.parse(pvd).getroot().iter("DataSet")]


@pytest.mark.parametrize("experiment", ["no_motion_bulk", "no_motion_sheet-ring1"])
def test_vtu_round_trip(small_store, tmp_path, experiment):
    source = run_file(small_store, experiment)
    result = invoke("export", source, "--format", "vtu", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "not in the run file" in result.output  # no boundary samples in today's run files
    with xr.open_dataset(source) as ds:
        ds = ds.load()
    entries = pvd_entries(tmp_path / "out" / f"{source.stem}.pvd")
    assert [e["part"] for e in entries] == ["0"] * ds.sizes["frame_time"]
    np.testing.assert_array_equal([float(e["timestep"]) for e in entries], ds["frame_time"].values)
    fields = frame_fields(ds)
    assert fields, "the run should hold per-particle fields beside the positions"
    for k, entry in enumerate(entries):
        mesh = meshio.read(tmp_path / "out" / entry["file"])
        np.testing.assert_array_equal(mesh.points, ds["position"].values[k])
        for name in fields:
            np.testing.assert_array_equal(mesh.point_data[name], ds[name].values[k])
        np.testing.assert_array_equal(mesh.point_data["particle_world"], ds["particle_world"].values)


def test_xdmf_is_one_temporal_collection_that_meshio_reads_back(small_store, tmp_path):
    source = run_file(small_store, "no_motion_bulk", "pb")
    result = invoke("export", source, "--format", "xdmf", "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    with xr.open_dataset(source) as ds:
        ds = ds.load()
    collection = tmp_path / "out" / f"{source.stem}.xdmf"
    # one collection and one HDF5 file for the whole series, not two files per frame
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [f"{source.stem}.h5", f"{source.stem}.xdmf"]
    (temporal,) = ET.parse(collection).getroot().findall("Domain/Grid")
    assert temporal.get("CollectionType") == "Temporal"
    steps = temporal.findall("Grid")
    assert [float(g.find("Time").get("Value")) for g in steps] == list(ds["frame_time"].values)
    for k, grid in enumerate(steps):  # ParaView reads each step's own geometry
        (geometry,) = grid.findall("Geometry/DataItem")
        h5name, dataset = geometry.text.strip().split(":")
        with h5py.File(collection.parent / h5name, "r") as f:
            np.testing.assert_array_equal(f[dataset][()], ds["position"].values[k])
    with meshio.xdmf.TimeSeriesReader(collection) as reader:
        points, _ = reader.read_points_cells()
        np.testing.assert_array_equal(points, ds["position"].values[0])
        assert reader.num_steps == ds.sizes["frame_time"]
        for k in range(reader.num_steps):
            t, point_data, _ = reader.read_data(k)
            assert t == ds["frame_time"].values[k]
            np.testing.assert_array_equal(point_data["position"], ds["position"].values[k])
            for name in frame_fields(ds):
                np.testing.assert_array_equal(point_data[name], ds[name].values[k])
            assert set(frame_fields(ds)) | {"particle_world", "position"} == set(point_data)


def with_boundary(source: Path, target: Path) -> tuple[np.ndarray, np.ndarray]:
    """A copy of a run file that also holds boundary samples (as the recorder may store them one day)."""
    with xr.open_dataset(source) as ds:
        ds = ds.load()
    rng = np.random.default_rng(1)
    points, normals = rng.random((40, 3)), rng.random((40, 3))
    ds["boundary_position"] = (("boundary", "component"), points)
    ds["boundary_normal"] = (("boundary", "component"), normals)
    ds.to_netcdf(target)
    return points, normals


@pytest.mark.parametrize("fmt", ["vtu", "xdmf"])
def test_boundary_samples_are_a_second_block(small_store, tmp_path, fmt):
    source = tmp_path / "with_boundary.nc"
    points, normals = with_boundary(run_file(small_store, "no_motion_sheet-ring1"), source)
    result = invoke("export", source, "--format", fmt, "--out", tmp_path / "out")
    assert result.exit_code == 0, result.output
    assert "a second block" in result.output
    if fmt == "vtu":
        entries = pvd_entries(tmp_path / "out" / "with_boundary.pvd")
        boundary = [e for e in entries if e["part"] == "1"]
        assert len(boundary) == len(entries) // 2 and {e["name"] for e in boundary} == {"boundary"}
        mesh = meshio.read(tmp_path / "out" / boundary[0]["file"])
    else:
        mesh = meshio.read(tmp_path / "out" / "with_boundary-boundary.xdmf")
    np.testing.assert_array_equal(mesh.points, points)
    np.testing.assert_array_equal(mesh.point_data["boundary_normal"], normals)


def test_a_second_export_replaces_the_first(small_store, tmp_path):
    source = run_file(small_store, "no_motion_bulk")
    for _ in range(2):
        assert invoke("export", source, "--format", "vtu", "--out", tmp_path / "out", "--quiet").exit_code == 0
    files = sorted(p.name for p in (tmp_path / "out").rglob("*") if p.is_file())
    with xr.open_dataset(source) as ds:
        assert len(files) == ds.sizes["frame_time"] + 1  # the frames and one collection, no leftovers


def test_nothing_to_export_and_bad_files_are_errors(tmp_path, small_store):
    source = run_file(small_store, "no_motion_bulk")
    with xr.open_dataset(source) as ds:
        ds = ds.load()
    ds.drop_vars([v for v in ds.data_vars if "particle" in ds[v].dims and ds[v].dims[0] == "frame_time"]).to_netcdf(
        tmp_path / "stats_only.nc"
    )
    cases = [
        (tmp_path / "stats_only.nc", "nothing to export"),
        (tmp_path / "nope.nc", "does not exist"),
        (tmp_path, "is a folder, not a run file"),
    ]
    for path, message in cases:
        result = invoke("export", path, "--format", "vtu", "--out", tmp_path / "out")
        assert result.exit_code == 2, result.output
        assert message in " ".join(result.output.split())
    assert not (tmp_path / "out").exists()
    bad_format = invoke("export", source, "--format", "vtk", "--out", tmp_path / "out")
    assert bad_format.exit_code == 2 and not (tmp_path / "out").exists()
