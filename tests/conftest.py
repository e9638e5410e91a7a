"""Shared fixtures: everything runs on Warp's CPU device with tiny scenes."""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

import sphbench.core  # noqa: F401  (sets Warp's log level)
from sphbench.config import PhysicsConfig
from sphbench.contract.scenes import column_scene, make_sim  # noqa: F401  (the tests' scene helpers)
from sphbench.registry import Registry
from sphbench.scene import Scene, cubic_lattice, sample_open_box

wp.init()

#: relaxation settings that end within a fraction of a second: short windows and a loose threshold (the
#: criterion's logic is unchanged; tests/test_relaxation.py tests it with the real settings)
FAST_RELAXATION = {"window": 0.02, "lag": 0.01, "hold": 0.02, "max_time": 0.2, "check_interval": 0.01, "delta": 10.0}


@pytest.fixture(scope="session")
def registry() -> Registry:
    return Registry()


def filled_column(n_side: int, layers: int, physics: PhysicsConfig, gap: float = 0.125) -> tuple[Scene, float]:
    """A column that fills an open box: the lattice starts ``gap`` from floor and walls (2.5 r: closer, the
    walls make the edge particles overdense and the first step launches them) and settles by about a
    quarter of a particle radius. Returns the scene and the box's inner side [m]."""
    dx = physics.fluid_spacing
    side = 2 * gap + (n_side - 1) * dx
    height = layers * dx + 1.0
    box = sample_open_box((0, 0, 0), (side, side, height), physics.boundary_spacing)
    fluid = cubic_lattice((gap, gap, gap), (n_side, n_side, layers), dx)
    lo, hi = np.full(3, -0.5), np.array([side + 0.5, side + 0.5, height + 0.5])
    return Scene(fluid, np.zeros_like(fluid), box, lo, hi), side


@pytest.fixture(scope="session")
def small_store(tmp_path_factory):
    """A run store made once per test session on the CPU at tiny scales: the planar no-motion scenes
    (single, one sheet) and the settling column, each with DFSPH and PM or PB (what the report and
    export tests read)."""
    from typer.testing import CliRunner

    from sphbench.cli import app

    store = tmp_path_factory.mktemp("small_store") / "runs"
    fast = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]
    runner = CliRunner()
    common = ["--solvers", "dfsph", "--boundaries", "pm,pb", "--device", "cpu", "--out", str(store), "--quiet", *fast]
    for exp, variants, extra in (
        ("no_motion_single,no_motion_sheet", "generic,ring1", []),
        ("no_motion_bulk", None, ["--set", "no_motion_bulk.measure_time=0.06"]),
    ):
        args = ["matrix", "--exp", exp, *(["--variants", variants] if variants else []), *common, *extra]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    return store


def assert_refused_before_work(args: list[str], out, message: str) -> None:
    """``sphbench ARGS`` is bad input: exit code 2, ``message`` in the output, no traceback, nothing written
    under ``out``."""
    from typer.testing import CliRunner

    from sphbench.cli import app

    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.split())
    assert "Traceback" not in res.output and not out.exists()
