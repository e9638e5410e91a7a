"""Run files: round trip, skipping an identical rerun, atomic writes."""

import json
import os

import numpy as np
import pytest
import xarray as xr

from conftest import FAST_RELAXATION
from sphbench.runner import execute, resolve
from sphbench.store import read_run, scalar_metrics, write_run


def tiny(exp="no_motion_single", **extra):
    raw = {"solver": "dfsph", "boundary": "pm", "experiment": exp, "device": "cpu",
           "relaxation": dict(FAST_RELAXATION)}
    raw.update(extra)
    return raw


def test_run_file_round_trip_and_skip(tmp_path, registry):
    run = resolve(tiny(), registry, tmp_path)
    first = execute(run)
    assert not first.skipped and first.status == "ok"
    ds = read_run(first.path)
    a = ds.attrs
    assert a["schema_version"] == 1 and a["config_hash"] == run.config_hash
    assert json.loads(a["versions"])["warp"]
    assert json.loads(a["config"])["physics"]["time_step"] == 0.001
    assert a["steps"] > 0 and a["steps_per_second"] > 0 and a["wall_time_s"] > 0
    assert json.loads(a["phases"])[0]["relaxed"] in (True, False)
    for name, var in ds.data_vars.items():
        assert "units" in var.attrs, f"{name} has no units"
    metrics = scalar_metrics(ds)
    assert {"D_rel_mean", "H_rel_std", "E_avg_mean"} <= set(metrics)
    assert metrics["D_rel_mean"][1] == "m" and metrics["E_avg_mean"][1] == "J"
    mtime = os.stat(first.path).st_mtime_ns
    second = execute(resolve(tiny(), registry, tmp_path))
    assert second.skipped and second.path == first.path and os.stat(first.path).st_mtime_ns == mtime
    again = execute(resolve(tiny(), registry, tmp_path), redo=True)
    assert not again.skipped
    other = resolve(tiny(physics={"viscosity": 0.1}), registry, tmp_path)
    assert other.path != first.path


def test_atomic_write_leaves_no_half_file(tmp_path):
    target = tmp_path / "run.nc"

    class Boom(xr.Dataset):
        __slots__ = ()

        def to_netcdf(self, *args, **kwargs):
            with open(args[0], "wb") as f:
                f.write(b"partial")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_run(Boom({"a": ("x", np.arange(3))}), target)
    assert list(tmp_path.iterdir()) == []


def test_unreadable_run_file_is_a_clear_error(tmp_path):
    from sphbench.errors import RunFileError

    bad = tmp_path / "bad.nc"
    bad.write_text("not netcdf")
    with pytest.raises(RunFileError, match="cannot read run file"):
        read_run(bad)
    with pytest.raises(RunFileError, match="does not exist"):
        read_run(tmp_path / "missing.nc")


def test_blown_up_run_is_stored_as_unstable(tmp_path, registry):
    # a sheet started deep inside the plane is launched; past the speed bound the run is unstable,
    # recorded with its reason, not raised
    raw = tiny("no_motion_sheet", variant="ring1", no_motion_sheet={"start_height": 0.01},
               numerics={"max_speed": 2.0})
    result = execute(resolve(raw, registry, tmp_path))
    assert result.status == "unstable"
    ds = read_run(result.path)
    assert ds.attrs["unstable_reason"] and ds.attrs["unstable_step"] > 0
