"""A run killed with SIGKILL continues, on its next run, from the checkpoint its partial file left (the
simulation, protocol, relaxation monitor and recorder at the last sync) and ends with the file an
uninterrupted run writes: on the CPU a bit-identical step log, frames and metrics. A checkpoint that is
damaged, or of another config or version, is not resumed: the run starts over and says so in one line."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr

from sphbench.run import resume

#: a relaxation long enough (about 0.9 s simulated, a few seconds on the CPU) to be killed mid-way
#: a long enough hold that on an idle fast machine the run is still stepping well after step KILL_AFTER (it
#: ends after about 2 400 steps): with a 0.5 s hold it could publish between the checkpoint and the kill
SLOW_RELAXATION = {"window": 0.3, "lag": 0.1, "hold": 2.0, "max_time": 4.0, "check_interval": 0.01, "delta": 10.0}
#: the run is killed after its first checkpoint at or past this step: past the window and lag (400 steps)
KILL_AFTER = 600


def command(out: Path) -> list[str]:
    sets = [f"--set=relaxation.{k}={v}" for k, v in SLOW_RELAXATION.items()]
    return [
        sys.executable,
        "-m",
        "sphbench",
        "run",
        "--exp",
        "no_motion_single",
        "--solver",
        "dfsph",
        "--boundary",
        "mls",
        "--device",
        "cpu",
        "--out",
        str(out),
        *sets,
    ]


def env() -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "SPHBENCH_PROGRESS_INTERVAL": "1", "SPHBENCH_SYNC_INTERVAL": "0.2"}


@pytest.fixture(scope="module")
def killed(tmp_path_factory) -> Path:
    """A store holding a run SIGKILLed after a checkpoint past the relaxation's window and lag (step 600 of
    about 2 400: the monitor's saved tail is then what later window means read), and a little more stepping
    (steps past the checkpoint, some of them synced to the partial file: dropped on resume)."""
    out = tmp_path_factory.mktemp("killed") / "runs"
    proc = subprocess.Popen(command(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env())
    deadline = time.monotonic() + 240
    step = 0
    while step < KILL_AFTER:
        assert proc.poll() is None, "the run ended before it could be killed: " + proc.communicate()[1]
        assert time.monotonic() < deadline, "no checkpoint written"
        found = list(out.rglob("*.partial.resume"))
        step = resume.load_checkpoint(found[0]).step if found else 0  # replaced atomically: always whole
        time.sleep(0.05)
    time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert list(out.rglob("*.nc.partial")) and not list(out.rglob("*.nc"))
    return out


@pytest.fixture
def store(killed, tmp_path) -> Path:
    out = tmp_path / "runs"
    shutil.copytree(killed, out)
    return out


def finish(out: Path) -> tuple[xr.Dataset, str]:
    res = subprocess.run(command(out), capture_output=True, text=True, env=env(), timeout=300)
    assert res.returncode == 0, res.stderr
    (path,) = out.glob("no_motion_single*/*.nc")
    assert not list(out.rglob("*.partial*")), "a published run leaves no partial file or checkpoint"
    return xr.open_dataset(path).load(), res.stderr + res.stdout


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> xr.Dataset:
    ds, _ = finish(tmp_path_factory.mktemp("uninterrupted") / "runs")
    return ds


def assert_same_run(a: xr.Dataset, b: xr.Dataset) -> None:
    assert a.attrs["config_hash"] == b.attrs["config_hash"]
    assert a.sizes == b.sizes
    assert set(a.data_vars) == set(b.data_vars)
    for name, var in a.data_vars.items():
        np.testing.assert_array_equal(var.values, b[name].values, err_msg=name)  # bit-identical on the CPU
    for key in ("status", "steps", "phases", "relaxation_capped", "frames"):
        assert a.attrs[key] == b.attrs[key], key


def test_a_killed_run_resumes_and_ends_as_an_uninterrupted_one(store, reference):
    ck = resume.load_checkpoint(next(store.rglob("*.partial.resume")))
    assert KILL_AFTER <= ck.step < reference.attrs["steps"]
    assert ck.meta["worlds"][0]["monitor"]["base"] > 0  # only the tail of the window sums was kept
    ds, text = finish(store)
    assert f"resuming dfsph-mls-{reference.attrs['config_hash'][:12]}.nc from its checkpoint at t = " in text, text
    assert json.loads(ds.attrs["resumed_at_steps"]) == [ck.step]
    assert_same_run(ds, reference)


def test_a_damaged_checkpoint_starts_over_and_says_so(store, reference):
    next(store.rglob("*.partial.resume")).write_bytes(b"not a checkpoint")
    ds, text = finish(store)
    lines = [ln for ln in text.splitlines() if "starting over" in ln]
    assert len(lines) == 1 and "unreadable" in lines[0], text
    assert "resumed_at_steps" not in ds.attrs
    assert_same_run(ds, reference)


def fake_runs(store: Path, ck: resume.Checkpoint, **change) -> list[SimpleNamespace]:
    (partial,) = store.rglob("*.nc.partial")
    info = dict(ck.meta["runs"][0], **change)
    return [SimpleNamespace(path=partial.with_suffix(""), config_hash=info["config_hash"], versions=info["versions"])]


@pytest.mark.parametrize(
    "change,why",
    [
        ({"config_hash": "0" * 64}, "its config hash differs"),
        ({"versions": {"sphbench": "0.0"}}, "it was written by other versions"),
    ],
)
def test_a_checkpoint_of_another_config_or_version_is_not_resumed(store, change, why):
    path = next(store.rglob("*.partial.resume"))
    ck = resume.load_checkpoint(path)
    assert resume.find(fake_runs(store, ck), {})[0] is not None  # as written: resumable
    found, text = resume.find(fake_runs(store, ck, **change), {})
    assert found is None and text.startswith("starting over: cannot resume") and why in text


def test_a_damaged_partial_file_is_not_resumed(store):
    (partial,) = store.rglob("*.nc.partial")
    ck = resume.load_checkpoint(next(store.rglob("*.partial.resume")))
    data = partial.read_bytes()
    partial.write_bytes(data[: len(data) // 3])  # cut short, as a full disk or a kill mid-write may leave it
    found, text = resume.find(fake_runs(store, ck), {})
    assert found is None and "damaged" in text, text


def test_a_partial_file_without_a_checkpoint_starts_over_and_says_so(store):
    ck = resume.load_checkpoint(next(store.rglob("*.partial.resume")))
    runs = fake_runs(store, ck)
    resume.checkpoint_path(runs[0].path).unlink()
    found, text = resume.find(runs, {})
    assert found is None and "has no resume checkpoint" in text


def test_an_interrupted_run_resumes_after_a_wall_removal_and_a_trigger(tmp_path, monkeypatch, registry):
    """corner_sheet: relax, push (removes the divider, pushes to a speed trigger), coast (until the far wall's
    contact), evaluate. Interrupted at a checkpoint in or after the coast, in process: the resumed run
    applies the removal again and ends with the uninterrupted run's file."""
    from conftest import FAST_RELAXATION
    from sphbench.run.resolve import resolve
    from sphbench.run.session import execute

    monkeypatch.setenv("SPHBENCH_SYNC_INTERVAL", "0.02")  # checkpoints often enough under any load
    raw = {
        "solver": "dfsph",
        "boundary": "pm",
        "experiment": "corner_sheet",
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        "corner_sheet": {"evaluate_time": 0.2, "target_speed": 2.0},
    }
    ref = execute(resolve(raw, registry, tmp_path / "a"))
    real = resume.save_checkpoint
    seen: list[int] = []

    def interrupt(path, meta, arrays):
        real(path, meta, arrays)
        seen.append(meta["step"])
        if meta["world_phase"][0] >= 2:  # the divider is gone and the push has triggered
            raise KeyboardInterrupt

    monkeypatch.setattr(resume, "save_checkpoint", interrupt)
    run = resolve(raw, registry, tmp_path / "b")
    with pytest.raises(KeyboardInterrupt):
        execute(run)
    monkeypatch.setattr(resume, "save_checkpoint", real)
    notes: list[str] = []
    res = execute(run, on_note=notes.append)
    assert len(notes) == 1 and notes[0].startswith("resuming ") and f"(step {seen[-1]})" in notes[0], notes
    with xr.open_dataset(res.path) as got, xr.open_dataset(ref.path) as want:
        assert_same_run(got.load(), want.load())


@pytest.mark.parametrize("cut", [3, 40, 170, 260])
def test_a_restored_relaxation_monitor_goes_on_as_the_original(cut):
    """Fed in two parts with a JSON round trip of its state between them (only the tail of its window sums
    kept), the monitor finds the step the uninterrupted one finds, with the same last measure, bit for bit."""
    from sphbench.config import RelaxationConfig
    from sphbench.protocol import RelaxationMonitor

    cfg = RelaxationConfig(window=0.5, lag=0.2, hold=0.3, delta=0.05, sign="abs")
    dt = 0.01
    rng = np.random.default_rng(3)
    v = np.exp(-np.arange(400) * dt) + 0.3 + 0.002 * rng.standard_normal(400)
    whole = RelaxationMonitor(cfg, dt)  # fed in the same parts: the running sums depend on them (as in a run,
    whole.update(v[:cut])  # whose chunks are the same, interrupted or not)
    expected = whole.update(v[cut:])
    assert expected is not None and expected > 200  # the cuts fall before, inside and after the window and lag
    first = RelaxationMonitor(cfg, dt)
    first.update(v[:cut])
    state = json.loads(json.dumps(first.state()))
    again = RelaxationMonitor.restore(cfg, dt, state)
    assert again.n == cut and again._cum.size <= again.window + again.lag + 1
    assert again.update(v[cut:]) == expected
    assert again.last_rel == whole.last_rel


def test_show_says_where_a_partial_file_resumes(store):
    from typer.testing import CliRunner

    from sphbench.cli import app

    (partial,) = store.rglob("*.nc.partial")
    ck = resume.load_checkpoint(next(store.rglob("*.partial.resume")))
    res = CliRunner().invoke(app, ["show", str(partial), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["status"] == "partial" and doc["resumable_from_step"] == ck.step
    assert doc["steps"] >= ck.step  # synced on the way, not 0 until the end
