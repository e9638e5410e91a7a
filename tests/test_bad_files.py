"""Bad input in files and targets (issue 25): run files whose attributes have the wrong type, stored configs
that no longer validate, commands of several files that check all of them before touching any, output
targets checked before any work, locks that a failed write or a silent host left, weights whose sum
overflows, and two sweep axes that set one field. Each: exit 2, one clear line naming the file, field or
value, nothing written."""

from __future__ import annotations

import json
import os
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from test_bad_input import SINGLE_METRICS, fake_run
from typer.testing import CliRunner

from conftest import FAST_RELAXATION
from sphbench.cli import app
from sphbench.store import claim_run, describe_holder, lock_holder, lock_path, release_run

runner = CliRunner()
FAST = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def flat(result) -> str:
    return " ".join(result.output.split())


def files_under(root: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


def edited(path: Path, **attrs) -> Path:
    """Rewrite a run file with some attributes replaced."""
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds.attrs.update(attrs)
    path.unlink()
    ds.to_netcdf(path, engine="netcdf4")
    return path


@pytest.fixture
def no_simulation(monkeypatch):
    from sphbench.core.simulation import Simulation

    def refuse(*args, **kwargs):
        raise AssertionError("a bad-input case started a simulation")

    monkeypatch.setattr(Simulation, "__init__", refuse)


# -- run files with attributes of the wrong type ----------------------------------------------------------
@pytest.mark.parametrize(
    "attrs, message",
    [
        ({"experiment": np.int64(3)}, "attribute 'experiment' is 3 (int64), not text"),
        ({"status": np.int64(7)}, "attribute 'status' is 7 (int64), not text"),
        ({"steps": "many"}, "attribute 'steps' is 'many' (str), not a number"),
        ({"steps": np.array([1, 2])}, "attribute 'steps' is [1, 2] (ndarray), not a number"),
        ({"config": json.dumps([1, 2])}, "attribute 'config' holds JSON list, not an object"),
        ({"phases": json.dumps({"relax": 1})}, "attribute 'phases' holds JSON dict, not a list"),
    ],
)
def test_a_run_file_attribute_of_the_wrong_type_is_named_with_its_file(tmp_path, attrs, message):
    store = tmp_path / "store"
    bad = edited(fake_run(store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic"), **attrs)
    fake_run(store, "no_motion_single", "iisph", "pm", SINGLE_METRICS, variant="generic")
    before = files_under(tmp_path)
    for cmd in (["show", bad], ["metrics", bad], ["metrics", "--check", bad]):
        result = invoke(*cmd)
        assert result.exit_code == 2, result.output
        assert f"{bad}: {message}" in flat(result) and "internal error" not in result.output
    # a store that holds it: the file is left out with that reason, the others rated
    weights = tmp_path / "w.toml"
    weights.write_text('[weights]\n"no_motion.single" = 1\n')
    rated = invoke("score", "--weights", weights, "--runs", store, "--json")
    assert rated.exit_code == 0, rated.output
    assert "left out" in rated.output and message in flat(rated)
    assert files_under(tmp_path) == {**before, weights: weights.read_bytes()}


# -- stored configs that no longer validate ---------------------------------------------------------------
@pytest.mark.parametrize(
    "section, table, field",
    [
        ("physics", {"time_step": "fast"}, "physics.time_step"),
        ("no_motion_single", {"start_heigth": 0.1}, "no_motion_single.start_heigth: unknown key"),
    ],
)
def test_a_stored_config_that_no_longer_validates_is_one_line_naming_the_field(tmp_path, section, table, field):
    path = fake_run(tmp_path / "store", "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic")
    with xr.open_dataset(path) as ds:
        config = json.loads(ds.attrs["config"])
    config[section] = table
    edited(path, config=json.dumps(config))
    before = path.read_bytes()
    result = invoke("metrics", path)
    text = flat(result)
    assert result.exit_code == 2, result.output
    assert f"run file {path}: its stored [{section}] config no longer validates" in text and field in text
    assert "validation error" not in text and "errors.pydantic.dev" not in text and "internal error" not in text
    assert len(result.output.strip().splitlines()) <= 3  # one message (wrapped at most by the terminal width)
    assert path.read_bytes() == before


# -- several files: every one checked before any is rewritten --------------------------------------------------
def test_metrics_of_several_files_rewrites_none_when_one_is_bad(tmp_path):
    out = tmp_path / "runs"
    made = invoke(
        "run",
        "--exp",
        "no_motion_single",
        "--solver",
        "dfsph",
        "--boundary",
        "pm",
        "--device",
        "cpu",
        "--out",
        out,
        "--json",
        *FAST,
    )
    assert made.exit_code == 0, made.output
    good = Path(json.loads(made.stdout)["path"])
    with xr.open_dataset(good) as ds:
        true_value = float(ds["D_rel_mean"])
    edited_copy = good.with_name("stale.nc")
    shutil.copy(good, edited_copy)
    with xr.open_dataset(edited_copy) as ds:
        ds = ds.load()
    ds["D_rel_mean"] = ds["D_rel_mean"] + 1.0  # a stale value, which `metrics` would rewrite
    edited_copy.unlink()
    ds.to_netcdf(edited_copy, engine="netcdf4")
    stale_bytes = edited_copy.read_bytes()
    bad = edited(fake_run(tmp_path / "other", "no_motion_single", "dfsph", "pm", SINGLE_METRICS), steps="many")
    result = invoke("metrics", edited_copy, bad)
    assert result.exit_code == 2 and "attribute 'steps'" in flat(result), result.output
    assert edited_copy.read_bytes() == stale_bytes  # the good file was not rewritten before the bad one failed
    fixed = invoke("metrics", edited_copy)  # alone, it is rewritten: the check above could fail
    assert fixed.exit_code == 0, fixed.output
    with xr.open_dataset(edited_copy) as ds:
        assert float(ds["D_rel_mean"]) == pytest.approx(true_value)


# -- output targets checked before any work ---------------------------------------------------------------
def test_a_folder_where_the_run_file_must_go_is_refused_before_simulating(tmp_path, no_simulation, registry):
    from sphbench.cli.common import _raw_config
    from sphbench.run.resolve import resolve

    out = tmp_path / "runs"
    raw = _raw_config(None, "dfsph", "pm", "no_motion_single", None, "cpu", [s.removeprefix("--set=") for s in FAST])
    for target in ("run", "partial"):
        path = resolve(raw, registry, out).path
        blocker = path if target == "run" else path.with_name(path.name + ".partial")
        blocker.mkdir(parents=True)
        before = {p for p in tmp_path.rglob("*")}
        result = invoke(
            "run",
            "--exp",
            "no_motion_single",
            "--solver",
            "dfsph",
            "--boundary",
            "pm",
            "--device",
            "cpu",
            "--out",
            out,
            *FAST,
        )
        assert result.exit_code == 2, result.output
        assert f"run file {blocker} is a folder; the file cannot be written there" in flat(result)
        assert {p for p in tmp_path.rglob("*")} == before
        blocker.rmdir()


def test_ratings_and_classify_targets_are_checked_before_any_work(tmp_path):
    store = tmp_path / "store"
    fake_run(store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic")
    out = tmp_path / "reports"
    (out / "ratings.toml").mkdir(parents=True)
    result = invoke("ratings", "--runs", store, "--out", out)
    assert result.exit_code == 2 and f"ratings file {out / 'ratings.toml'} is a folder" in flat(result)
    assert not (out / "ratings.nc").exists()
    # classify: the target is refused before the inputs are read (this input does not even exist)
    folder = tmp_path / "weights.toml"
    folder.mkdir()
    result = invoke("classify", tmp_path / "missing.nc", "--out", folder)
    assert result.exit_code == 2 and f"weights file {folder} is a folder" in flat(result), result.output
    pipe = tmp_path / "figure.png"
    os.mkfifo(pipe)
    result = invoke("classify", tmp_path / "missing.nc", "--out", tmp_path / "w.toml", "--figure", pipe)
    assert result.exit_code == 2 and "is not a regular file (a named pipe or device)" in flat(result)
    assert not (tmp_path / "w.toml").exists()


# -- locks ----------------------------------------------------------------------------------------------------
def _age(path: Path, seconds: float) -> None:
    then = time.time() - seconds
    os.utime(path, (then, then))


def test_an_empty_lock_is_held_while_it_may_be_written_and_taken_over_after(tmp_path):
    target = tmp_path / "a" / "run.nc"
    lock = lock_path(target)
    lock.parent.mkdir(parents=True)
    lock.write_bytes(b"")  # what a failed write of the lock leaves
    assert claim_run(target) is None and lock_holder(target) == {}
    assert "empty or unreadable" in describe_holder(lock_holder(target))
    _age(lock, 60)
    assert lock_holder(target) is None
    mine = claim_run(target)
    assert mine == lock and json.loads(lock.read_text())["pid"] == os.getpid()
    release_run(mine)


def test_another_hosts_lock_is_stale_after_its_run_shows_no_sign_of_life(tmp_path, monkeypatch):
    target = tmp_path / "a" / "run.nc"
    lock = lock_path(target)
    lock.parent.mkdir(parents=True)
    holder = {"host": socket.gethostname() + "-elsewhere", "pid": 4242, "time": time.time() - 3000}
    lock.write_text(json.dumps(holder))
    _age(lock, 3000)
    partial = Path(str(target) + ".partial")
    partial.write_bytes(b"x")  # its run synced a moment ago: alive
    assert lock_holder(target) == holder and claim_run(target) is None
    assert "another host: taken over after 600 s" in describe_holder(holder)
    _age(partial, 3000)  # silent for 50 minutes, more than the default 10
    assert lock_holder(target) is None
    monkeypatch.setenv("SPHBENCH_LOCK_STALE_S", "7200")  # a site whose runs may be silent longer
    assert lock_holder(target) == holder
    monkeypatch.delenv("SPHBENCH_LOCK_STALE_S")
    assert claim_run(target) == lock and json.loads(lock.read_text())["host"] == socket.gethostname()
    release_run(lock)


def test_a_lock_of_a_live_process_on_this_host_is_never_taken_over_by_age(tmp_path):
    target = tmp_path / "a" / "run.nc"
    lock = lock_path(target)
    lock.parent.mkdir(parents=True)
    lock.write_text(json.dumps({"host": socket.gethostname(), "pid": os.getppid(), "time": 0}))
    _age(lock, 10**6)
    assert claim_run(target) is None and lock_holder(target) is not None


# -- numbers -------------------------------------------------------------------------------------------------
def test_weights_whose_sum_overflows_are_refused(tmp_path):
    w = tmp_path / "w.toml"
    w.write_text('[weights]\n"corner.sheet" = 1e308\n"normal.bulk" = 1e308\n')
    result = invoke("score", "--weights", w, "--ratings", "reference")
    assert result.exit_code == 2 and "the weights sum to more than the largest float" in flat(result)
    assert "1e+308 is the largest" in flat(result) and not result.stdout.strip()


# -- sweep axes compared by the field they set -------------------------------------------------------------
SWEEP = [
    "--exp",
    "no_motion_single",
    "--variants",
    "generic",
    "--solvers",
    "dfsph",
    "--boundaries",
    "pm",
    "--device",
    "cpu",
]


@pytest.mark.parametrize(
    "command, axes, message",
    [
        (
            "stress",
            ["dt=0.001,0.002", "physics.time_step=0.001,0.003"],
            "axes dt and physics.time_step both set physics.time_step",
        ),
        (
            "stress",
            ["radius=0.04,0.05", "physics.support_radius=0.2,0.3"],
            "axes radius and physics.support_radius both set physics.support_radius",
        ),
        (
            "bench",
            ["tolerance=0.001,0.01", "dfsph.density_tolerance=0.001,0.003"],
            "axes tolerance and dfsph.density_tolerance both set dfsph.density_tolerance",
        ),
    ],
)
def test_two_axes_that_set_one_field_are_one_axis(tmp_path, no_simulation, command, axes, message):
    out = tmp_path / "runs"
    result = invoke(command, *SWEEP, *[a for axis in axes for a in ("--axis", axis)], "--out", out)
    assert result.exit_code == 2 and message in flat(result), result.output
    assert not out.exists()


@pytest.mark.parametrize("command, folder", [("stress", "_stress"), ("bench", "_bench")])
def test_a_sweeps_result_folder_is_checked_before_any_run(tmp_path, no_simulation, command, folder):
    out = tmp_path / "runs"
    out.mkdir()
    (out / folder).write_text("a file where the results go")
    axis = "dt=0.001,0.002" if command == "stress" else "tolerance=0.001,0.01"
    result = invoke(command, *SWEEP, "--axis", axis, "--out", out, *FAST)
    assert result.exit_code == 2, result.output
    assert f"result folder {out / folder} is a file, not a folder" in flat(result)
    assert [p.name for p in out.iterdir()] == [folder]  # no run file, lock or partial


def test_named_pipes_are_refused_or_left_out_instead_of_blocking(tmp_path):
    config = tmp_path / "config.toml"
    os.mkfifo(config)
    result = invoke("run", "--config", config, "--out", tmp_path / "runs")
    assert result.exit_code == 2 and f"config file {config} is not a regular file (a named pipe" in flat(result)
    weights = tmp_path / "w.toml"
    os.mkfifo(weights)
    result = invoke("score", "--weights", weights, "--ratings", "reference")
    assert result.exit_code == 2 and "is not a regular file" in flat(result)
    store = tmp_path / "store"
    fake_run(store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic")
    fake_run(store, "no_motion_single", "iisph", "pm", SINGLE_METRICS, variant="generic")
    pipe = store / "no_motion_single-generic" / "pipe.nc"
    os.mkfifo(pipe)
    w = tmp_path / "single.toml"
    w.write_text('[weights]\n"no_motion.single" = 1\n')
    result = invoke("score", "--weights", w, "--runs", store, "--json")
    assert result.exit_code == 0, result.output
    assert f"{pipe} is not a regular file (a folder, named pipe or device); left out" in flat(result)
    shown = invoke("show", pipe)
    assert shown.exit_code == 2 and "is not a regular file (a named pipe or device)" in flat(shown)
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "axes, message",
    [
        (
            ["dt=0.001:0.002:1000000000"],
            "range '0.001:0.002:1000000000' asks for 1000000000 values; an axis has at most 1000",
        ),
        (["dt=" + ",".join(f"{k * 1e-5:g}" for k in range(1, 1202))], "1201 values given; an axis has at most 1000"),
        (
            ["dt=0.0001:0.002:200", "radius=0.03:0.05:100"],
            "the sweep has 20000 points (200 values x 100 values x 1 combination(s)); a sweep has at most 10000",
        ),
    ],
)
def test_axes_are_bounded_before_their_values_are_made(tmp_path, no_simulation, axes, message):
    import time as clock

    out = tmp_path / "runs"
    started = clock.perf_counter()
    result = invoke("stress", *SWEEP, *[a for axis in axes for a in ("--axis", axis)], "--out", out)
    assert result.exit_code == 2 and message in flat(result), result.output
    assert clock.perf_counter() - started < 30 and not out.exists()
