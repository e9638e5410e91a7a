"""Failures that are the machine's or the input's are named as such, in one bounded line: 'internal error'
is kept for real bugs."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sphbench.cli import app
from sphbench.cli.common import EXIT_BAD_INPUT, EXIT_INTERNAL, MAX_MESSAGE, bounded, environment_error

runner = CliRunner()


@pytest.mark.parametrize(
    "exc,words,code",
    [
        (OSError(errno.ENOSPC, "No space left on device", "/x/run.nc"), "the disk is full (/x/run.nc)", EXIT_INTERNAL),
        (OSError(errno.EROFS, "Read-only file system"), "the file system is read-only", EXIT_INTERNAL),
        (OSError(errno.ENAMETOOLONG, "File name too long"), "longer than the file system allows", EXIT_BAD_INPUT),
        (RuntimeError("NetCDF: HDF error"), "usual causes are a full disk", EXIT_INTERNAL),
        (RecursionError("maximum recursion depth exceeded"), "nested too deeply", EXIT_BAD_INPUT),
        (OverflowError("int too large to convert to float"), "too large", EXIT_BAD_INPUT),
    ],
)
def test_environment_failures_are_named(exc, words, code):
    message, exit_code = environment_error(exc)
    assert words in message and exit_code == code


def test_a_wrapped_os_error_is_found_and_a_real_bug_is_not_disguised():
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as inner:
            raise ValueError("write failed") from inner
    except ValueError as outer:
        assert "disk is full" in environment_error(outer)[0]
    assert environment_error(KeyError("phase")) is None
    assert environment_error(ZeroDivisionError()) is None


def test_long_messages_are_cut_in_the_middle():
    text = "x" * 100_000
    cut = bounded(f"start {text} end")
    assert len(cut) < MAX_MESSAGE + 100 and cut.startswith("start") and cut.endswith("end")
    assert "characters left out" in cut
    assert bounded("short") == "short"


def test_a_deeply_nested_config_is_bad_input(tmp_path: Path):
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    result = runner.invoke(app, ["run", "--config", str(deep), "--device", "cpu", "--out", str(tmp_path / "out")])
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert "nested too deeply" in result.output and "internal error" not in result.output
    assert not (tmp_path / "out").exists()


def test_a_scheduler_address_without_a_port_is_bad_input(tmp_path: Path):
    result = runner.invoke(
        app,
        [
            "matrix",
            "--exp",
            "no_motion_single",
            "--scheduler",
            "tcp://localhost",
            "--device",
            "cpu",
            "--out",
            str(tmp_path / "out"),
        ],
    )
    assert result.exit_code == EXIT_BAD_INPUT, result.output
    assert "host and port" in result.output and not (tmp_path / "out").exists()


def test_a_terminal_that_cannot_show_unicode_gets_the_output_anyway():
    env = {**os.environ, "PYTHONIOENCODING": "ascii"}
    done = subprocess.run(
        [sys.executable, "-m", "sphbench", "score", "--ratings", "reference", "--weights", "shallow"],
        capture_output=True,
        env=env,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert b"winner" in done.stdout and b"Traceback" not in done.stderr
