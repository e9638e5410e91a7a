"""The command line: bad input gets a one-paragraph error, exit code 2 and writes nothing."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import FAST_RELAXATION
from sphbench.cli import app
from sphbench.shipped import CONFIGS_DIR as CONFIGS

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def fast_flags():
    return [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--solver", "sph9", "--boundary", "pm", "--exp", "no_motion_single"], "unknown solver 'sph9'"),
        (["--solver", "dfsph", "--boundary", "wall", "--exp", "no_motion_single"], "installed boundaries: mls, pb, pm"),
        (["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion"], "installed experiments:"),
        (
            ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_sheet", "--variant", "ring9"],
            "allowed: ring1, ring2",
        ),
        (
            [
                "--solver",
                "dfsph",
                "--boundary",
                "pm",
                "--exp",
                "no_motion_single",
                "--set",
                "physics.pressure_gradient=wendland",
            ],
            "physics.pressure_gradient",
        ),
        (
            ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_single", "--set", "physics.time_step=-1"],
            "physics.time_step",
        ),
        (
            ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_single", "--set", "pm.pm_factor=3"],
            "pm.pm_factor",
        ),
        (
            ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_single", "--set", "dfsph.tolerance=1"],
            "dfsph.tolerance",
        ),
        (
            ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_single", "--set", "bogus.x=1"],
            "unknown config key 'bogus'",
        ),
        (["--boundary", "pm", "--exp", "no_motion_single"], "no solver given"),
        (
            ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_single", "--device", "tpu"],
            "unknown device 'tpu'",
        ),
        (["--config", "does/not/exist.toml"], "config file 'does/not/exist.toml' does not exist"),
    ],
)
def test_bad_input_is_a_clear_error_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "runs"
    result = invoke("run", *args, "--out", out)
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.split())
    assert message in text
    assert "Traceback" not in result.output
    assert not out.exists()


def test_invalid_toml_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("solver = [unclosed")
    result = invoke("run", "--config", bad, "--out", tmp_path / "runs")
    assert result.exit_code == 2 and "not valid TOML" in result.output


def test_list_shows_plugins_with_packages():
    result = invoke("list")
    assert result.exit_code == 0
    for name in ("dfsph", "pm", "no_motion_bulk", "sphbench"):
        assert name in result.output


def test_run_json_then_show_then_skip(tmp_path):
    out = tmp_path / "runs"
    args = ["run", "--config", CONFIGS / "no_motion_single.toml", "--device", "cpu", "--out", out, *fast_flags()]
    first = invoke(*args, "--json")
    assert first.exit_code == 0, first.output
    summary = json.loads(first.stdout)
    assert summary["status"] == "ok" and not summary["skipped"]
    assert summary["metrics"]["D_rel_mean"]["units"] == "m"
    second = json.loads(invoke(*args, "--json").stdout)
    assert second["skipped"] and second["path"] == summary["path"]
    assert second["metrics"] == summary["metrics"]  # the reused file's summary is the run's own
    shown = invoke("show", summary["path"])
    assert shown.exit_code == 0 and "config_hash" in shown.output and "E_avg_mean" in shown.output
    table = invoke(*args)
    assert table.exit_code == 0 and "reused" in table.output


def test_flags_override_the_config_file(tmp_path):
    out = tmp_path / "runs"
    result = invoke(
        "run",
        "--config",
        CONFIGS / "no_motion_sheet.toml",
        "--variant",
        "ring1",
        "--device",
        "cpu",
        "--out",
        out,
        "--json",
        *fast_flags(),
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["variant"] == "ring1" and "no_motion_sheet-ring1" in summary["path"]


def test_show_of_a_missing_file_is_an_error(tmp_path):
    result = invoke("show", tmp_path / "nope.nc")
    assert result.exit_code == 2 and "does not exist" in result.output


def test_matrix_goes_on_past_unstable_runs_and_bad_names(tmp_path):
    out = tmp_path / "runs"
    result = invoke(
        "matrix",
        "--exp",
        "no_motion_sheet",
        "--variants",
        "ring1",
        "--solvers",
        "iisph,nosuch",
        "--boundaries",
        "pm",
        "--device",
        "cpu",
        "--out",
        out,
        "--json",
        *fast_flags(),
        "--set",
        "no_motion_sheet.start_height=0.01",
        "--set",
        "numerics.max_speed=2.0",
    )
    assert result.exit_code == 1  # one combination could not be started
    rows = json.loads(result.stdout)
    status = {r["solver"]: r for r in rows}
    assert status["iisph"]["status"] == "unstable" and "exceeds" in status["iisph"]["message"]
    assert status["nosuch"]["status"] == "error" and "unknown solver 'nosuch'" in status["nosuch"]["message"]
    assert Path(status["iisph"]["path"]).is_file()
    again = invoke(
        "matrix",
        "--exp",
        "no_motion_sheet",
        "--variants",
        "ring1",
        "--solvers",
        "iisph",
        "--boundaries",
        "pm",
        "--device",
        "cpu",
        "--out",
        out,
        "--json",
        *fast_flags(),
        "--set",
        "no_motion_sheet.start_height=0.01",
        "--set",
        "numerics.max_speed=2.0",
    )
    assert again.exit_code == 3 and json.loads(again.stdout)[0]["status"] == "skipped-unstable"  # 3: unstable
