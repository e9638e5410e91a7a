"""Run files read as a CF-aware tool reads them (cf_xarray, with pint for the units): declared conventions,
a time axis, and every numeric variable with a long name and units that a unit library parses."""

from __future__ import annotations

import cf_xarray  # noqa: F401  (registers the .cf accessor)
import cf_xarray.units as cf_units

from sphbench.store import open_run


def run_files(store):
    return sorted(p for p in store.rglob("*.nc") if not p.relative_to(store).parts[0].startswith("_"))


def test_run_files_carry_cf_attributes_that_a_cf_tool_reads(small_store):
    files = run_files(small_store)
    assert len(files) >= 6
    for path in files:
        with open_run(path) as ds:
            assert ds.attrs["Conventions"].startswith("CF-"), path
            assert "time" in ds.cf.axes["T"] and "time" in ds.cf.standard_names["time"], path
            if "frame_time" in ds.coords:
                assert "frame_time" in ds.cf.axes["T"] and "frame_time" in ds.cf.standard_names["time"], path
            for name, var in ds.variables.items():
                if var.dtype.kind in "SUO":  # labels (vector components), not quantities
                    continue
                assert var.attrs.get("long_name"), f"{path.name}: {name} has no long_name"
                assert "units" in var.attrs, f"{path.name}: {name} has no units"
                cf_units.units.parse_units(var.attrs["units"])  # raises on a unit no library knows
