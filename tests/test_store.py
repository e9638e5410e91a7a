"""Run files: round trip, skipping an identical rerun, atomic writes."""

import json
import os

import numpy as np
import pytest
import xarray as xr

from conftest import FAST_RELAXATION
from sphbench.run.recorder import partial_path
from sphbench.run.resolve import resolve
from sphbench.run.session import execute
from sphbench.store import SCHEMA_VERSION, claim_run, lock_path, read_run, release_run, scalar_metrics, write_run


def tiny(exp="no_motion_single", **extra):
    raw = {"solver": "dfsph", "boundary": "pm", "experiment": exp, "device": "cpu", "relaxation": dict(FAST_RELAXATION)}
    raw.update(extra)
    return raw


def test_run_file_round_trip_and_skip(tmp_path, registry):
    run = resolve(tiny(), registry, tmp_path)
    first = execute(run)
    assert not first.skipped and first.status == "ok"
    ds = read_run(first.path)
    a = ds.attrs
    assert a["schema_version"] == SCHEMA_VERSION and a["config_hash"] == run.config_hash
    assert json.loads(a["versions"])["warp"]
    assert json.loads(a["config"])["physics"]["time_step"] == 0.001
    assert a["steps"] > 0 and a["steps_per_second"] > 0 and a["wall_time_s"] > 0
    relax = json.loads(a["phases"])[0]
    assert relax["name"] == "relax" and relax["relaxation_time"] > 0 and relax["capped"] in (True, False)
    # time is the coordinate of the step log, so a logged quantity plots against simulated time
    assert ds["e_kin"].dims == ("time", "world") and ds["time"].attrs["units"] == "s"
    assert np.allclose(np.diff(ds["time"].values), 0.001)
    assert ds["density_iterations"].dtype.kind == "i"  # counts are integers
    assert os.stat(first.path).st_mode & 0o040  # readable by the group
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


def test_run_file_with_damaged_data_is_stale_not_a_crash(tmp_path):
    from sphbench.errors import RunFileError
    from sphbench.store import is_up_to_date

    path = tmp_path / "run.nc"
    attrs = dict(
        schema_version=SCHEMA_VERSION,
        experiment="e",
        variant="",
        solver="s",
        boundary="b",
        status="ok",
        config="{}",
        config_hash="h",
        versions="{}",
    )
    log = np.random.default_rng(0).random((20000, 18))  # compressed chunks, so the damage is in the data
    write_run(xr.Dataset({"log": (("step", "col"), log)}, attrs=attrs), path)
    data = bytearray(path.read_bytes())
    for k in range(len(data) // 3, len(data) // 3 + 4096):
        data[k] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(RunFileError, match="cannot read run file"):
        read_run(path)
    assert not is_up_to_date(path, "h", {})  # recomputed by the next sweep


def test_blown_up_run_is_stored_as_unstable(tmp_path, registry):
    # a sheet started deep inside the plane is launched; past the speed bound the run is unstable,
    # recorded with its reason, not raised
    raw = tiny("no_motion_sheet", variant="ring1", no_motion_sheet={"start_height": 0.01}, numerics={"max_speed": 2.0})
    result = execute(resolve(raw, registry, tmp_path))
    assert result.status == "unstable"
    ds = read_run(result.path)
    assert ds.attrs["unstable_reason"] and ds.attrs["unstable_step"] > 0


def test_interrupted_run_leaves_a_file_marked_partial_and_a_rerun_replaces_it(tmp_path, registry, monkeypatch):
    from sphbench.core.simulation import Simulation

    run = resolve(tiny(), registry, tmp_path)
    real_step = Simulation.step
    calls = {"n": 0}

    def interrupted(self, n=1):
        calls["n"] += 1
        if calls["n"] > 3:
            raise KeyboardInterrupt
        real_step(self, n)

    monkeypatch.setattr(Simulation, "step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        execute(run)
    assert not run.path.exists() and partial_path(run.path).exists()
    part = read_run(partial_path(run.path))
    assert part.attrs["status"] == "partial" and part.sizes["time"] > 0  # what was recorded stays
    assert not lock_path(run.path).exists()  # the claim is released
    monkeypatch.setattr(Simulation, "step", real_step)
    again = execute(resolve(tiny(), registry, tmp_path))
    assert not again.skipped and again.status == "ok" and run.path.exists()
    assert not partial_path(run.path).exists()


def test_a_claimed_run_is_not_claimed_twice_and_a_dead_claim_is_taken_over(tmp_path):
    target = tmp_path / "a" / "run.nc"
    lock = claim_run(target)
    assert lock is not None and claim_run(target) == lock  # the same process may hold it
    lock.write_text(json.dumps({"host": json.loads(lock.read_text())["host"], "pid": 1, "time": 0}))
    assert claim_run(target) is None  # pid 1 is alive: someone else's claim
    lock.write_text(json.dumps({"host": json.loads(lock.read_text())["host"], "pid": 2**22 + 12345, "time": 0}))
    assert claim_run(target) is not None  # that process is gone: taken over
    release_run(lock)
    assert not lock.exists()
