"""Output that is not a terminal stays clean (no progress view, no escape codes, paths whole) and
`--quiet` leaves only warnings and errors."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from conftest import FAST_RELAXATION
from sphbench.cli import app

runner = CliRunner()
FAST = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]
SINGLE = ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_single", "--device", "cpu", *FAST]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_run_output_off_a_terminal_is_plain_and_whole(tmp_path):
    out = tmp_path / "a-rather-long-folder-name-so-that-the-path-is-longer-than-eighty-columns" / "runs"
    result = invoke("run", *SINGLE, "--out", out)
    assert result.exit_code == 0, result.output
    assert "\x1b" not in result.output and "\r" not in result.output
    (path,) = out.glob("no_motion_single*/*.nc")
    assert f"wrote {path}\n" in result.output  # one line, not broken at 80 columns


def test_run_quiet_prints_nothing_and_still_writes(tmp_path):
    result = invoke("run", *SINGLE, "--out", tmp_path, "--quiet")
    assert result.exit_code == 0, result.output
    assert result.output == ""
    assert len(list(Path(tmp_path).glob("no_motion_single*/*.nc"))) == 1
    again = invoke("run", *SINGLE, "--out", tmp_path, "--quiet", "--json")
    assert again.exit_code == 0 and '"skipped": true' in again.stdout  # --json is asked for, so it prints


def test_run_quiet_still_reports_an_unstable_run(tmp_path):
    result = invoke(
        "run",
        "--solver",
        "iisph",
        "--boundary",
        "pm",
        "--exp",
        "no_motion_sheet",
        "--variant",
        "ring1",
        "--device",
        "cpu",
        "--out",
        tmp_path,
        "--quiet",
        *FAST,
        "--set",
        "no_motion_sheet.start_height=0.01",
        "--set",
        "numerics.max_speed=2.0",
    )
    assert result.exit_code == 3
    assert result.stdout == "" and result.output.startswith("unstable: ")


def test_matrix_quiet_prints_nothing_and_the_table_keeps_paths(tmp_path):
    args = [
        "matrix",
        "--exp",
        "no_motion_single",
        "--variants",
        "generic",
        "--solvers",
        "dfsph",
        "--boundaries",
        "pm,pb",
        "--device",
        "cpu",
        "--out",
        tmp_path,
        *FAST,
    ]
    quiet = invoke(*args, "--quiet")
    assert quiet.exit_code == 0, quiet.output
    assert quiet.output == ""
    table = invoke(*args)
    assert table.exit_code == 0 and "\x1b" not in table.output
    assert "…" not in table.output  # folded where too wide, never cut


def test_stress_quiet_prints_nothing_and_still_maps(tmp_path):
    args = [
        "stress",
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
        "--axis",
        "dt=0.001",
        "--out",
        tmp_path,
        "--yes",
        *FAST,
    ]
    quiet = invoke(*args, "--quiet")
    assert quiet.exit_code == 0, quiet.output
    assert quiet.output == ""
    assert list((tmp_path / "_stress").glob("*.nc"))
    loud = invoke(*args)  # the same point, reused: the map's table and path are printed
    assert loud.exit_code == 0 and "stress map:" in loud.output


def test_bench_has_a_quiet_flag():
    result = invoke("bench", "-h")
    assert result.exit_code == 0 and "--quiet" in result.output
