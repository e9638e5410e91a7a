"""Bad input, as a new user gives it: every case exits with the documented code and one literal message
that names the field, the value or the file, prints no traceback, and writes nothing.

No case starts a simulation: everything here must fail (or, for the isolation cases, resolve) before
any work. Fake plugins come from ``Registry(source=...)`` through ``sphbench.cli.common.registry_source``.
"""

from __future__ import annotations

import json
import re
import sys
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import sphbench.cli.common as cli_common
from conftest import FAST_RELAXATION
from sphbench.cli import app
from sphbench.errors import ConfigError
from sphbench.registry import Registry
from sphbench.shipped import CONFIGS_DIR, RATINGS, WEIGHTS_DIR
from sphbench.store import SCHEMA_VERSION

runner = CliRunner()
SINGLE = ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_single", "--device", "cpu"]
SHEET = ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_sheet", "--device", "cpu"]
BULK = ["--solver", "dfsph", "--boundary", "pm", "--exp", "no_motion_bulk", "--device", "cpu"]
FAST = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]


@pytest.fixture(autouse=True)
def no_simulation(monkeypatch):
    """No case here may start a simulation: bad input must fail before any work."""
    from sphbench.core.simulation import Simulation

    def refuse(*args, **kwargs):
        raise AssertionError("a bad-input case started a simulation")

    monkeypatch.setattr(Simulation, "__init__", refuse)


def files_under(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


def flat(text: str) -> str:
    return " ".join(text.split())


def expect(result, code: int, *messages: str) -> str:
    """The exit code, every message verbatim (whitespace-normalised) and no traceback."""
    text = flat(result.output)
    assert result.exit_code == code, result.output
    for message in messages:
        assert message in text, f"{message!r} not in {text!r}"
    assert "Traceback" not in result.output
    return text


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


# ---------------------------------------------------------------------------------------- run ---

RUN_CASES_RAW = [
    # finite numbers
    (SINGLE + ["--set", "physics.time_step=inf"], "physics.time_step: Input should be a finite number (got inf)"),
    (SINGLE + ["--set", "physics.time_step=nan"], "physics.time_step: Input should be a finite number (got nan)"),
    (SINGLE + ["--set", "physics.particle_radius=inf"], "physics.particle_radius: Input should be a finite number"),
    (SINGLE + ["--set", "physics.rest_density=inf"], "physics.rest_density: Input should be a finite number"),
    (SINGLE + ["--set", "physics.gravity=[0.0, nan, -9.8]"], "physics.gravity.1: Input should be a finite number"),
    (SINGLE + ["--set", "physics.gravity=[0.0, 0.0, -inf]"], "physics.gravity.2: Input should be a finite number"),
    (SINGLE + ["--set", "numerics.max_speed=inf"], "numerics.max_speed: Input should be a finite number"),
    (SINGLE + ["--set", "dfsph.density_tolerance=nan"], "dfsph.density_tolerance: Input should be a finite number"),
    (SINGLE + ["--set", "relaxation.delta=inf"], "relaxation.delta: Input should be a finite number"),
    (SINGLE + ["--boundary", "pb", "--set", "pb.omega=inf"], "pb.omega"),
    # physics that cannot work
    (
        SINGLE + ["--set", "physics.support_radius=0.08"],
        "physics.support_radius = 0.08 m must exceed the fluid spacing 2 particle_radius = 0.1 m",
    ),
    (
        SINGLE + ["--set", "physics.boundary_spacing=0.3"],
        "physics.boundary_spacing = 0.3 m must be smaller than support_radius = 0.2 m",
    ),
    (SINGLE + ["--set", "physics.time_step=-1"], "physics.time_step: Input should be greater than 0"),
    # geometry that does not fit
    (
        SINGLE + ["--set", "no_motion_single.start_height=-0.1"],
        "no_motion_single.start_height = -0.1 m is not above the plane; allowed: a height > 0 m, or 'rest'",
    ),
    (SINGLE + ["--set", "no_motion_single.start_height=0.0"], "no_motion_single.start_height = 0.0 m is not above"),
    (
        SINGLE + ["--set", "no_motion_single.start_height=5.0"],
        "no_motion_single.start_height = 5.0 m is above the domain, whose top is at plane_size = 3.0 m",
    ),
    (
        SINGLE + ["--set", "no_motion_single.plane_size=1e-6"],
        "no_motion_single.plane_size = 1e-06 m is too small",
        "allowed: >= 0.56 m",
    ),
    (
        SHEET + ["--variant", "ring2", "--set", "no_motion_sheet.plane_size=0.7"],
        "no_motion_sheet.plane_size = 0.7 m is too small",
        "allowed: >= 0.96 m",
    ),
    (
        BULK + ["--set", "no_motion_bulk.container=[1.0, -1.0, 20.0]"],
        "no_motion_bulk.container = [1.0, -1.0, 20.0] m: every side must be > 0 m",
    ),
    (BULK + ["--set", "no_motion_bulk.container=[1.0, 1.0, 0.0]"], "every side must be > 0 m"),
    (
        BULK + ["--set", "no_motion_bulk.paper_count=100000"],
        "no_motion_bulk.paper_count = 100000 particles make 2041 layers of 49",
        "allowed with this container and gap: paper_count <= 9653",
    ),
    (
        BULK + ["--set", "no_motion_bulk.block_side=2.0"],
        "no_motion_bulk.block_side = 2.0 m holds 20 x 20 particles",
        "allowed: block_side <= 1 m",
    ),
    (BULK + ["--set", "no_motion_bulk.block_side=0.05"], "no_motion_bulk.block_side = 0.05 m holds no particle"),
    (
        BULK + ["--set", "no_motion_bulk.container=[1e5, 1e5, 1e5]"],
        "no_motion_bulk.container = [100000.0, 100000.0, 100000.0] m",
        "GiB of host memory just to build",
    ),
    (
        BULK + ["--set", "no_motion_bulk.container=[1.0, 1.0, inf]"],
        "no_motion_bulk.container.2: Input should be a finite number",
    ),
    (
        BULK + ["--set", "physics.particle_radius=1e-6"],
        "no_motion_bulk.block_side = 0.75 m at particle_radius = 1e-06 m (375000 x 375000 x 1 lattice)",
        "just to build",
    ),
    (
        BULK + ["--set", "no_motion_bulk.histogram_bins=100000000"],
        "no_motion_bulk.histogram_bins: Input should be less than or equal to 4096",
    ),
    # memory against the host (the CPU device)
    (BULK + ["--set", "numerics.log_interval=1000000000000"], "GiB of host memory", "log_interval"),
    (BULK + ["--set", "physics.time_step=1e-9"], "10200000000 steps", "GiB of disk"),
    (
        SHEET + ["--set", "numerics.max_fluid_neighbors=100000000000"],
        "GiB of host memory",
        "neighbour lists of 100000000000 + 96",
    ),
    # the time step against the protocol
    (
        SINGLE + ["--set", "physics.time_step=1000.0"],
        "recording.snapshot_interval (0.01 s) is shorter than physics.time_step (1000 s)",
    ),
    (SINGLE + ["--set", "recording.snapshot_interval=0.0001"], "allowed: snapshot_interval >= time_step"),
    (
        BULK + ["--set", "no_motion_bulk.measure_time=0.0005", "--set", "recording.snapshot_interval=0.001"],
        "physics.time_step (0.001 s) is longer than the 'measure' phase of no_motion_bulk (duration 0.0005 s)",
    ),
    (
        BULK + ["--set", "recording.snapshot_interval=20.0"],
        "recording.snapshot_interval (20 s) is longer than the recorded 'measure' phase",
    ),
    (
        SINGLE + ["--set", "relaxation.max_time=0.03"],
        "relaxation.max_time (0.03 s) is shorter than window + lag + hold (0.05 s)",
        "allowed: max_time >= 0.05 s",
    ),
    (SINGLE + ["--set", "relaxation.window=0.0001"], "relaxation.window (0.0001 s) is shorter than physics.time_step"),
    # typos, here and in tables of plugins this run does not use
    (
        SINGLE + ["--set", "iisph.omegaa=0.5"],
        "iisph.omegaa: unknown key (got 0.5); did you mean 'omega'?",
        "even though this run does not use iisph",
    ),
    (
        SINGLE + ["--set", "physics.viscositty=0.1"],
        "physics.viscositty: unknown key (got 0.1); did you mean 'viscosity'? allowed here: time_step,",
    ),
    # a boolean is not a number, nor a number a boolean
    (SINGLE + ["--set", "physics.viscosity=true"], "physics.viscosity = true is a boolean, not a number"),
    (SINGLE + ["--set", "physics.gravity=[0, true, 0]"], "physics.gravity = [0, true, 0] holds a boolean"),
    (SINGLE + ["--set", "dfsph.omega=false"], "dfsph.omega = false is a boolean, not a number"),
    (SINGLE + ["--set", "no_motion_single.jitter=true"], "no_motion_single.jitter = true is a boolean"),
    (SINGLE + ["--set", "dfsph.warm_start=1"], "dfsph.warm_start = 1 is a number, not a boolean"),
    (SINGLE + ["--set", "pb.diagonal=nope"], "pb.diagonal: Input should be 'collective' or 'exact'"),
    (SINGLE + ["--set", "no_motion_bulk.paper_count=-3"], "no_motion_bulk.paper_count"),
    (SINGLE + ["--set", "iisph=3"], "[iisph] must be a table of plugin iisph's parameters, got 3"),
    (SINGLE + ["--set", "dfsph=3"], "[dfsph] must be a table of dfsph's parameters, got 3"),
    (SINGLE + ["--set", "pm=3"], "[pm] must be a table of pm's parameters"),
    (SINGLE + ["--set", "physcs.time_step=0.1"], "unknown config key 'physcs'; did you mean 'physics'?"),
    (SINGLE + ["--set", "physics.timestep=0.1"], "physics.timestep: unknown key (got 0.1); did you mean 'time_step'?"),
    (SINGLE + ["--set", "noequals"], "override 'noequals' must look like section.key=value"),
    (SINGLE + ["--set", "=3"], "override '=3' has an empty key"),
    # names
    (["--solver", "[/x]", "--boundary", "pm", "--exp", "no_motion_single"], "unknown solver '[/x]'"),
    (["--solver", "dfsph", "--boundary", "[pm]", "--exp", "no_motion_single"], "unknown boundary '[pm]'"),
    (SHEET + ["--variant", "ring9"], "unknown variant 'ring9' of no_motion_sheet; allowed: ring1, ring2"),
    (
        SINGLE + ["--variant", "ring1"],
        "unknown variant 'ring1' of no_motion_single; allowed: generic, cell_centre, on_sample",
    ),
    (SINGLE + ["--device", "cuda:7"], "unknown device 'cuda:7'"),
    (["--config", "run[v2].toml"], "config file 'run[v2].toml' does not exist"),
]
#: (arguments, messages that must all appear)
RUN_CASES = [(case[0], case[1:]) for case in RUN_CASES_RAW]


@pytest.mark.parametrize("args, messages", RUN_CASES, ids=[f"run{i}" for i in range(len(RUN_CASES))])
def test_run_rejects_bad_input_before_any_work(tmp_path, args, messages):
    out = tmp_path / "runs"
    expect(invoke("run", *FAST, *args, "--out", out), 2, *messages)  # the case's own --set comes last and wins
    assert not out.exists()


def write(tmp_path: Path, name: str, data: str | bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return p


@pytest.mark.parametrize(
    "content, message",
    [
        (
            'solvr = "dfsph"\nboundary = "pm"\nexperiment = "no_motion_single"\n',
            "unknown config key 'solvr'; did you mean 'solver'?",
        ),
        ('solver = ["dfsph"]\nboundary = "pm"\nexperiment = "no_motion_single"\n', "solver must be a name (a string)"),
        (
            'solver = "dfsph"\nboundary = "pm"\nexperiment = "no_motion_single"\n[physics]\ntime_step = inf\n',
            "physics.time_step: Input should be a finite number",
        ),
        (b'solver = "dfsph"\n# caf\xe9\n', "is not UTF-8 text (byte 22"),
        (b"\x00\x01\x02\x03binary", "is not valid TOML"),
        ("solver = [unclosed", "is not valid TOML"),
    ],
)
def test_run_config_files(tmp_path, content, message):
    cfg = write(tmp_path, "run[v2].toml", content)
    out = tmp_path / "runs"
    text = expect(invoke("run", "--config", cfg, "--device", "cpu", "--out", out), 2, message)
    if "TOML" in message or "UTF-8" in message:
        assert "run[v2].toml" in text  # the file name survives the printer verbatim
    assert not out.exists()


def test_run_config_folder(tmp_path):
    expect(invoke("run", "--config", tmp_path, "--out", tmp_path / "runs"), 2, "is a folder, not a TOML file")
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    "make_out, message, detail",
    [
        (lambda tmp: write(tmp, "a_file", "x"), "cannot be created:", "a_file is a file, not a folder"),
        (lambda tmp: write(tmp, "a_file", "x") / "runs", "cannot be created:", "a_file is a file, not a folder"),
        (lambda tmp: Path("/proc/sphbench-runs"), "is not writable", "/proc"),
    ],
)
def test_run_output_folder_is_checked_before_work(tmp_path, make_out, message, detail):
    if not Path("/proc").is_dir():
        pytest.skip("needs /proc")
    out = make_out(tmp_path)
    before = files_under(tmp_path)
    expect(invoke("run", *SINGLE, "--out", out, *FAST), 2, "run folder", message, detail, str(out))
    assert files_under(tmp_path) == before


def test_debug_flag_shows_the_traceback_and_only_then(tmp_path):
    args = ["run", *SINGLE, "--set", "physics.time_step=inf", "--out", tmp_path / "runs"]
    plain = invoke(*args)
    assert plain.exit_code == 2 and "Traceback" not in plain.output
    debug = invoke("--debug", *args)
    assert debug.exit_code == 2 and "Traceback" in debug.output and "ConfigError" in debug.output
    assert "physics.time_step" in debug.output


# ------------------------------------------------------------------------------------- plugins ---


def fake_plugins(monkeypatch, tmp_path, modules: dict[str, str], eps: dict[str, list[tuple[str, str]]]):
    """Write plugin modules, register entry points beside the installed ones, for the CLI and for tests."""
    for name, code in modules.items():
        (tmp_path / f"{name}.py").write_text(code)
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in modules:
        sys.modules.pop(name, None)
    real = Registry()

    def source(group: str):
        extra = [EntryPoint(name=n, value=v, group=f"sphbench.{group}") for n, v in eps.get(group, [])]
        return list(real._source(group)) + extra

    monkeypatch.setattr(cli_common, "registry_source", source)
    return Registry(source=source)


NO_CITATION = (
    "from sphbench_boundaries.pm import PressureMirroring\n"
    "class NoCite(PressureMirroring):\n    name = 'nocite'\n    citation = ''\n"
)
BROKEN = "import a_module_that_does_not_exist\n"
SCENE_BUG = (
    "from sphbench_experiments.no_motion import NoMotionSingle\n"
    "class Buggy(NoMotionSingle):\n    name = 'buggy'\n"
    "    def build_scene(self, physics, variant):\n        raise RuntimeError('scene bug')\n"
)


def test_plugin_without_citation_is_rejected_at_resolve(tmp_path, monkeypatch):
    fake_plugins(monkeypatch, tmp_path, {"sb_nocite": NO_CITATION}, {"boundaries": [("nocite", "sb_nocite:NoCite")]})
    out = tmp_path / "runs"
    expect(
        invoke("run", "--solver", "dfsph", "--boundary", "nocite", "--exp", "no_motion_single", "--out", out),
        2,
        "boundary plugin 'nocite'",
        "declares no citation",
    )
    assert not out.exists()


def test_broken_plugin_named_by_a_run(tmp_path, monkeypatch):
    fake_plugins(monkeypatch, tmp_path, {"sb_broken": BROKEN}, {"solvers": [("broken", "sb_broken:Solver")]})
    out = tmp_path / "runs"
    expect(
        invoke("run", "--solver", "broken", "--boundary", "pm", "--exp", "no_motion_single", "--out", out),
        2,
        "solver plugin 'broken'",
        "failed to import",
        "ModuleNotFoundError",
    )
    assert not out.exists()


def test_duplicate_plugin_named_by_a_run(tmp_path, monkeypatch):
    fake_plugins(monkeypatch, tmp_path, {}, {"boundaries": [("pm", "somebody_else:PM")]})
    out = tmp_path / "runs"
    expect(
        invoke("run", *SINGLE, "--out", out),
        2,
        "boundary name 'pm' is registered twice",
        "sphbench_boundaries.pm:PressureMirroring",
        "somebody_else:PM",
    )
    assert not out.exists()


def test_duplicate_or_broken_plugins_do_not_affect_runs_that_do_not_use_them(tmp_path, monkeypatch):
    from sphbench.run.resolve import resolve

    reg = fake_plugins(
        monkeypatch,
        tmp_path,
        {"sb_broken": BROKEN},
        {"solvers": [("iisph", "somebody_else:IISPH"), ("broken", "sb_broken:Solver")]},
    )
    run = resolve(
        {"solver": "dfsph", "boundary": "pm", "experiment": "no_motion_single", "device": "cpu", "broken": {"x": 1}},
        reg,
        tmp_path / "runs",
    )
    assert run.config.solver == "dfsph"
    # the table of a plugin that cannot be imported is not checked, and the run says so
    assert any("[broken] table was not checked" in w for w in run.warnings)
    assert not (tmp_path / "runs").exists()


def test_internal_error_of_a_plugin_is_a_message_not_a_traceback(tmp_path, monkeypatch):
    fake_plugins(monkeypatch, tmp_path, {"sb_buggy": SCENE_BUG}, {"experiments": [("buggy", "sb_buggy:Buggy")]})
    out = tmp_path / "runs"
    expect(
        invoke("run", "--solver", "dfsph", "--boundary", "pm", "--exp", "buggy", "--device", "cpu", "--out", out),
        4,
        "internal error: RuntimeError: scene bug",
        "--debug",
    )
    assert not out.exists()


def test_doctor_reports_each_plugin_and_fails_on_broken_ones(tmp_path, monkeypatch):
    fake_plugins(
        monkeypatch,
        tmp_path,
        {"sb_broken": BROKEN, "sb_nocite": NO_CITATION},
        {
            "solvers": [("broken", "sb_broken:Solver"), ("iisph", "somebody_else:IISPH")],
            "boundaries": [("nocite", "sb_nocite:NoCite")],
        },
    )
    text = expect(
        invoke("doctor"),
        1,
        "solvers broken (broken): solver plugin 'broken'",
        "ModuleNotFoundError",
        "boundaries nocite (broken): boundary plugin 'nocite'",
        "declares no citation",
        "solvers iisph (duplicate): registered by sphbench (sphbench_iisph:IISPHSolver)",
        "somebody_else:IISPH",
    )
    assert re.search(r"\b3 of \d+ checks failed", text), text  # the three broken entries, however many checks
    assert "dfsph" in text and "no_motion_bulk" in text


def test_doctor_passes_on_a_healthy_install():
    expect(invoke("doctor"), 0, "checks passed")


def test_list_survives_a_broken_experiment(tmp_path, monkeypatch):
    fake_plugins(monkeypatch, tmp_path, {"sb_broken": BROKEN}, {"experiments": [("broken", "sb_broken:Exp")]})
    expect(invoke("list"), 0, "cannot load", "ring1, ring2", "shallow", "no_motion_bulk")


# -------------------------------------------------------------------------------------- matrix ---

MATRIX_CASES_RAW = [
    (["--exp", ","], "--exp ',' names nothing"),
    (["--solvers", " , "], "--solvers ' , ' names nothing"),
    (["--boundaries", ","], "--boundaries ',' names nothing"),
    (["--exp", "no_motion_sheet", "--variants", "ring9"], "--variants: unknown variant(s) ring9"),
    (["--exp", "no_motion_bulk", "--variants", "ring1"], "unknown variant(s) ring1"),
    (
        ["--exp", "no_motion_single", "--set", "physics.time_step=inf"],
        "the matrix was not started",
        "physics.time_step: Input should be a finite number",
    ),
    (
        ["--exp", "no_motion_sheet", "--set", "no_motion_sheet.plane_size=0.75"],
        "no_motion_sheet.plane_size = 0.75 m is too small",
        "no_motion_sheet/ring2",
    ),
    (["--exp", "no_motion_single", "--set", "iisph.omegaa=1"], "iisph.omegaa: unknown key (got 1)"),
    (["--exp", "no_motion_single", "--config", "nothing_shipped"], "config file 'nothing_shipped' does not exist"),
]
MATRIX_CASES = [(case[0], case[1:]) for case in MATRIX_CASES_RAW]


@pytest.mark.parametrize("args, messages", MATRIX_CASES)
def test_matrix_rejects_bad_input_before_any_run(tmp_path, args, messages):
    out = tmp_path / "runs"
    expect(invoke("matrix", *FAST, *args, "--device", "cpu", "--out", out), 2, *messages)
    assert not out.exists()


def test_matrix_output_is_checked_before_any_run(tmp_path):
    out = write(tmp_path, "runs", "not a folder")
    expect(
        invoke("matrix", "--exp", "no_motion_single", "--device", "cpu", "--out", out, *FAST),
        2,
        "is a file, not a folder",
    )
    assert out.read_text() == "not a folder"


def test_one_broken_experiment_does_not_abort_a_matrix(tmp_path, monkeypatch):
    from sphbench.sweeps.matrix import plan, prepare

    reg = fake_plugins(monkeypatch, tmp_path, {"sb_broken": BROKEN}, {"experiments": [("broken", "sb_broken:Exp")]})
    entries = plan(
        reg,
        {"device": "cpu", "relaxation": dict(FAST_RELAXATION)},
        ["broken", "no_motion_single"],
        ["dfsph"],
        ["pm", "mls"],
        controls=True,
    )
    assert [e.status for e in entries] == ["error", "error"] + ["pending"] * 6  # 3 variants x 2 boundaries
    assert "failed to import" in entries[0].message
    prepare(entries, reg, tmp_path / "runs")
    assert all(e.resolved is not None for e in entries[2:])
    assert not (tmp_path / "runs").exists()


def test_variants_that_fit_no_selected_experiment_are_errors(registry):
    from sphbench.sweeps.matrix import plan

    with pytest.raises(ConfigError, match="names none of no_motion_sheet's variants"):
        plan(_with_variants(registry), {}, ["no_motion_sheet", "fake_variants"], ["dfsph"], ["pm"], ["a"])
    entries = plan(registry, {}, ["no_motion_sheet", "no_motion_single"], ["dfsph"], ["pm"], ["ring1", "generic"])
    assert [(e.experiment, e.variant) for e in entries] == [
        ("no_motion_sheet", "ring1"),
        ("no_motion_single", "generic"),
    ]


def _with_variants(registry):
    class R:
        def names(self, group):
            return registry.names(group)

        def load(self, group, name):
            if name == "fake_variants":
                return type("E", (), {"variants": ("a", "b")})
            return registry.load(group, name)

    return R()


# ------------------------------------------------------------------------------- score, ratings ---


def fake_run(
    root: Path,
    experiment: str,
    solver: str,
    boundary: str,
    metrics: dict[str, float],
    physics: dict | None = None,
    variant: str = "",
    status: str = "ok",
    created: str = "2026-01-01",
    solver_table: dict | None = None,
    **attrs,
) -> Path:
    """A minimal run file of the current schema (what the ratings read), written without simulating."""
    config = {
        "solver": solver,
        "boundary": boundary,
        "experiment": experiment,
        "variant": variant,
        "device": "cpu",
        "physics": physics or {"time_step": 0.001},
        solver: solver_table or {},
        boundary: {},
        experiment: {},
    }
    digest = json.dumps(config, sort_keys=True)
    import hashlib

    h = hashlib.sha256(digest.encode()).hexdigest()
    data = {
        k: xr.DataArray(np.float64(v), attrs={"role": "metric", "units": "1", "long_name": k})
        for k, v in metrics.items()
    }
    a = {
        "schema_version": SCHEMA_VERSION,
        "experiment": experiment,
        "variant": variant,
        "solver": solver,
        "boundary": boundary,
        "status": status,
        "config": json.dumps(config),
        "config_hash": h,
        "versions": "{}",
        "created": created,
    }
    a.update(attrs)
    path = root / (f"{experiment}-{variant}" if variant else experiment) / f"{solver}-{boundary}-{h[:12]}.nc"
    path.parent.mkdir(parents=True, exist_ok=True)
    xr.Dataset(data, attrs=a).to_netcdf(path, engine="netcdf4")
    return path


SINGLE_METRICS = {"D_rel_mean": 1.0, "D_rel_std": 1.0, "H_rel_std": 1.0, "E_avg_mean": 1.0, "E_avg_std": 1.0}


def single_row_weights(tmp_path: Path) -> Path:
    """A use case that weights only the row the fake stores hold (no_motion.single): `score` refuses one
    whose rows have no run at all."""
    return write(tmp_path, "single.toml", 'name = "resting drop"\n[weights]\n"no_motion.single" = 1\n')


def _mixed(store: Path, variant: str = "") -> Path:
    fake_run(store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant=variant)
    fake_run(store, "no_motion_single", "iisph", "pm", SINGLE_METRICS, variant=variant)
    fake_run(store, "no_motion_single", "dfsph", "mls", SINGLE_METRICS, physics={"time_step": 0.1}, variant=variant)
    return store


@pytest.fixture
def mixed_store(tmp_path) -> Path:
    return _mixed(tmp_path / "store")


@pytest.fixture
def rated_mixed_store(tmp_path) -> Path:
    """The mixed store in the variant the ratings read (no_motion_single's generic site): its runs feed the
    no_motion.single row, so a use case weighting that row has something to score."""
    return _mixed(tmp_path / "rated_store", "generic")


def test_ratings_refuse_a_store_that_mixes_setups(mixed_store, tmp_path):
    out = tmp_path / "reports"
    text = expect(
        invoke("ratings", "--runs", mixed_store, "--out", out),
        2,
        "no_motion_single: the run store holds 2 setups",
        "physics.time_step = ",
        "0.001 (",
        "0.1 (",
        "MLS+DFSPH",
        "PM+DFSPH, PM+IISPH",
        "--select HASH",
    )
    assert not out.exists()
    setup = re.search(r"setup ([0-9a-f]{12}): PM\+DFSPH, PM\+IISPH", text).group(1)
    picked = invoke("ratings", "--runs", mixed_store, "--out", out, "--select", setup[:6])
    assert picked.exit_code == 0, picked.output
    written = (out / "ratings.toml").read_text()
    assert f'"setup" = "{setup}"' in written and '"PM+IISPH"' in written and "MLS+DFSPH" not in written


def test_score_refuses_a_store_that_mixes_setups(mixed_store):
    before = files_under(mixed_store)
    expect(invoke("score", "--weights", "pouring", "--runs", mixed_store), 2, "holds 2 setups")
    assert files_under(mixed_store) == before


def test_one_method_with_two_configs_is_an_error(tmp_path):
    store = tmp_path / "store"
    fake_run(
        store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, solver_table={"warm_start": True}, variant="generic"
    )
    fake_run(
        store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, solver_table={"warm_start": False}, variant="generic"
    )
    text = expect(
        invoke("score", "--weights", "shallow", "--runs", store),
        2,
        "PM+DFSPH has 2 configs",
        "dfsph.warm_start = ",
        "true (",
        "false (",
        "--select CONFIG_HASH",
    )
    first = re.search(r"run config hashes ([0-9a-f]{12})", text).group(1)
    picked = invoke("score", "--weights", single_row_weights(tmp_path), "--runs", store, "--select", first, "--json")
    assert picked.exit_code == 0, picked.output
    assert json.loads(picked.stdout)["runs"]["no_motion_single-generic"]["PM+DFSPH"].startswith(first)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--select", "ffffffff"], "--select ffffffff: no stored run has a setup or config hash starting so"),
        (["--select", "xyz!"], "--select 'xyz!': give at least 4 hex digits"),
        (["--ratings", "reference", "--select", "abcd"], "cannot be used with --ratings FILE"),
        (["--config", "does_not_exist.toml"], "config file 'does_not_exist.toml' does not exist"),
    ],
)
def test_score_selection_errors(mixed_store, args, message):
    expect(invoke("score", "--weights", "shallow", "--runs", mixed_store, *args), 2, message)


def test_score_config_that_matches_nothing_or_has_a_typo(mixed_store, rated_mixed_store, tmp_path):
    nothing = write(tmp_path, "m.toml", "[physics]\ntime_step = 0.5\n")
    expect(
        invoke("score", "--weights", "shallow", "--runs", mixed_store, "--config", nothing), 2, "no stored run agrees"
    )
    typo = write(tmp_path, "t.toml", "[physcs]\ntime_step = 0.1\n")
    expect(
        invoke("score", "--weights", "shallow", "--runs", mixed_store, "--config", typo),
        2,
        "unknown config key 'physcs'; did you mean 'physics'?",
    )
    good = write(tmp_path, "g.toml", "[physics]\ntime_step = 0.1\n")
    ok = invoke(
        "score", "--weights", single_row_weights(tmp_path), "--runs", rated_mixed_store, "--config", good, "--json"
    )
    assert ok.exit_code == 0, ok.output
    assert list(json.loads(ok.stdout)["runs"]["no_motion_single-generic"]) == ["setup", "MLS+DFSPH"]


@pytest.mark.parametrize(
    "text, message",
    [
        ('[weights]\n"corner.sheet" = nan\n', "weight of 'corner.sheet' is nan; weights must be finite"),
        ('[weights]\n"corner.sheet" = inf\n', "weight of 'corner.sheet' is inf"),
        ('[weights]\n"corner.sheet" = -inf\n', "is -inf"),
        ('name = 3\n[weights]\n"corner.sheet" = 1\n', "name must be a string, got 3"),
        ('[weights]\n"corner.sheet" = true\n', "must be a number, got True"),
        ('[weights]\n"[/x]" = 1\n', "unknown row '[/x]'"),
        ("[weights]\n", "has no [weights] table"),
        (b'[weights]\n"corner.sheet" = 1 # \xff\n', "is not UTF-8 text"),
    ],
)
def test_bad_weights(tmp_path, text, message):
    w = write(tmp_path, "w[1].toml", text)
    out = expect(invoke("score", "--weights", w, "--ratings", "reference"), 2, message)
    assert "w[1].toml" in out


@pytest.mark.parametrize(
    "value, message",
    [
        (
            "shalow",
            "weights file 'shalow' does not exist and is not a shipped name; shipped: pouring-measured, "
            "pouring, shallow-measured, shallow",
        ),
        ("configs/weights/shallow.toml", "weights file 'configs/weights/shallow.toml' does not exist"),
    ],
)
def test_unknown_weights_name(value, message, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    expect(invoke("score", "--weights", value, "--ratings", "reference"), 2, message)


def test_weights_folder(tmp_path):
    expect(invoke("score", "--weights", tmp_path, "--ratings", "reference"), 2, "is a folder, not a TOML file")


RATINGS_HEAD = 'methods = ["A", "B"]\n[ratings]\n'


@pytest.mark.parametrize(
    "text, message",
    [
        ('methods = ["A", "A"]\n[ratings]\n"no_motion.single" = [1, 2]\n', "method name(s) A appear more than once"),
        (
            RATINGS_HEAD + '"no_motion.single" = [1, "a lot"]\n',
            "row 'no_motion.single', method B: 'a lot' is not a rating",
        ),
        (RATINGS_HEAD + '"no_motion.single" = [1, true]\n', "method B: True is not a rating"),
        (RATINGS_HEAD + '"no_motion.single" = [1, inf]\n', "method B: inf is not a rating"),
        (RATINGS_HEAD + '"no_motion.single" = [1]\n', "row 'no_motion.single' needs 2 values"),
        (RATINGS_HEAD + '"no_motion.singel" = [1, 2]\n', "unknown row 'no_motion.singel'"),
        ('methods = ["A", 3]\n[ratings]\n', "methods must be non-empty names"),
        ("colour = 1\n" + RATINGS_HEAD, "unknown key(s) 'colour'"),
        ("methods = []\n[ratings]\n", "needs a non-empty 'methods' list"),
        (b'methods = ["\xc3\x28"]\n', "is not UTF-8 text"),
        (RATINGS_HEAD + '"no_motion.single" = [1, 2]\n[runs]\nx = 3\n', "[runs] must hold one table of hashes"),
    ],
)
def test_bad_ratings_files(tmp_path, text, message):
    r = write(tmp_path, "r.toml", text)
    expect(invoke("score", "--weights", "shallow", "--ratings", r), 2, message)
    expect(invoke("score", "--weights", "shallow", "--ratings", "reference", "--compare", r), 2, message)


@pytest.mark.parametrize(
    "text, message",
    [
        ('rule = "bogus"\n', "rule: Input should be 'linear', 'dense' or 'mean_rank'"),
        ("tie_tolerance = nan\n", "tie_tolerance: Input should be a finite number"),
        ("tie_tolerance = 2.0\n", "tie_tolerance: Input should be less than 1"),
        (
            '[[measure]]\nexperiment = "x"\nmetrics = ["m"]\ndirection = "min"\nrows = ["nowhere"]\n',
            "unknown row(s) ['nowhere']",
        ),
    ],
)
def test_bad_measures_files(tmp_path, mixed_store, text, message):
    m = write(tmp_path, "m.toml", text)
    out = tmp_path / "reports"
    expect(invoke("ratings", "--runs", mixed_store, "--measures", m, "--out", out), 2, message)
    assert not out.exists()


@pytest.mark.parametrize(
    "make_runs, message",
    [
        (lambda tmp: tmp / "nothing", "does not exist"),
        (lambda tmp: write(tmp, "runs.nc", "x"), "is a file, not a folder"),
        (lambda tmp: (tmp / "empty").mkdir() or tmp / "empty", "no run files in"),
    ],
)
def test_ratings_of_a_missing_or_empty_store(tmp_path, make_runs, message):
    runs = make_runs(tmp_path)
    out = tmp_path / "reports"
    expect(invoke("ratings", "--runs", runs, "--out", out), 2, message)
    assert not out.exists()


def test_ratings_output_is_checked_before_rating(mixed_store, tmp_path):
    out = write(tmp_path, "reports", "a file")
    expect(invoke("ratings", "--runs", mixed_store, "--out", out), 2, "output folder", "is a file, not a folder")
    assert out.read_text() == "a file"


def test_unreadable_files_in_a_store_are_reported_not_rated(tmp_path):
    store = tmp_path / "store"
    fake_run(store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic")
    write(store, "junk.nc", b"\x89HDF garbage")
    fake_run(store, "no_motion_single", "iisph", "pm", SINGLE_METRICS, schema_version=99, variant="generic")
    result = invoke("score", "--weights", single_row_weights(tmp_path), "--runs", store, "--json")
    assert result.exit_code == 0, result.output
    assert "left out" in result.output and "junk.nc" in result.output and "schema version 99" in result.output


def test_score_of_a_store_without_any_weighted_row_is_an_error(tmp_path):
    # the store holds no_motion_single only: shallow water weights tangential.sheet and corner.sheet
    store = tmp_path / "store"
    fake_run(store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic")
    fake_run(store, "no_motion_single", "iisph", "pm", SINGLE_METRICS, variant="generic")
    before = files_under(tmp_path)
    for extra in ([], ["--json"]):
        result = invoke("score", "--weights", "shallow", "--runs", store, *extra)
        expect(
            result,
            2,
            "nothing to score: none of use case 'shallow water''s rows (tangential.sheet, corner.sheet) has a run in",
            "the store has runs for no_motion.single",
            "sphbench matrix --exp tangential_sheet,corner_sheet",
        )
        assert not result.stdout.strip()  # no JSON document with every total missing
    assert files_under(tmp_path) == before
    # a ratings file without those rows is refused the same way
    empty = write(tmp_path, "r.toml", 'name = "empty"\nmethods = ["PM+DFSPH"]\n[ratings]\n')
    expect(invoke("score", "--weights", "shallow", "--ratings", empty), 2, "nothing to score")
    # a row that was run, even if not rated (a lone method), is scored with a warning, not refused
    lone = tmp_path / "lone"
    fake_run(lone, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic")
    result = invoke("score", "--weights", single_row_weights(tmp_path), "--runs", lone, "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["winner"] is None


# ---------------------------------------------------------------------------------------- show ---


def other_netcdf(path: Path, **attrs) -> Path:
    xr.Dataset({"t": ("x", np.arange(3.0))}, attrs=attrs).to_netcdf(path, engine="netcdf4")
    return path


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda tmp: tmp, "is a folder, not a run file"),
        (lambda tmp: write(tmp, "a.nc", "not netcdf"), "cannot read run file"),
        (lambda tmp: write(tmp, "b.nc", b"\x89HDF\r\n\x1a\n\x00\x00"), "cannot read run file"),
        (lambda tmp: other_netcdf(tmp / "c.nc", title="climate"), "is not an sphbench run file (no schema_version"),
        (
            lambda tmp: other_netcdf(tmp / "d.nc", schema_version=99),
            f"has run-file schema version 99; this sphbench reads version {SCHEMA_VERSION}",
        ),
        (lambda tmp: other_netcdf(tmp / "e.nc", schema_version="one"), "schema version 'one'"),
        (
            lambda tmp: other_netcdf(tmp / "f.nc", schema_version=SCHEMA_VERSION),
            "attribute(s) experiment, variant, solver",
        ),
        (
            lambda tmp: other_netcdf(tmp / "g.nc", sphbench_kind="ratings", schema_version=SCHEMA_VERSION),
            "is an sphbench ratings table",
        ),
        (
            lambda tmp: fake_run(tmp / "s", "no_motion_single", "dfsph", "pm", {}, phases="{not json"),
            "attribute 'phases' is not valid JSON",
        ),
        (lambda tmp: tmp / "missing[1].nc", "missing[1].nc does not exist"),
    ],
)
def test_show_rejects_what_is_not_a_run_file(tmp_path, make, message):
    path = make(tmp_path)
    before = files_under(tmp_path)
    expect(invoke("show", path), 2, message)
    expect(invoke("show", path, "--json"), 2, message)
    assert files_under(tmp_path) == before


def test_show_of_a_store_folder_lists_run_files(tmp_path):
    p = fake_run(tmp_path, "no_motion_single", "dfsph", "pm", SINGLE_METRICS)
    expect(invoke("show", tmp_path), 2, "is a folder, not a run file; run files in it:", p.name)


# ------------------------------------------------------------------------- shipped files, list ---


def test_shipped_names_work_outside_a_checkout(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = invoke("score", "--weights", "shallow", "--ratings", "reference", "--json")
    assert result.exit_code == 0 and json.loads(result.stdout)["winner"] == "PB+IISPH"
    same = invoke("score", "--weights", "shallow.toml", "--ratings", "akhunov2023", "--json")
    assert json.loads(same.stdout)["totals"] == json.loads(result.stdout)["totals"]
    by_path = invoke("score", "--weights", WEIGHTS_DIR / "pouring.toml", "--ratings", RATINGS["reference"], "--json")
    assert json.loads(by_path.stdout)["winner"] == "MLS+DFSPH"
    assert {p.stem for p in CONFIGS_DIR.glob("*.toml")} >= {"no_motion_single", "no_motion_sheet", "no_motion_bulk"}


def test_shipped_config_by_name_is_validated_like_a_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    expect(
        invoke("run", "--config", "no_motion_single", "--set", "physics.time_step=nan", "--out", "runs"),
        2,
        "physics.time_step: Input should be a finite number",
    )
    assert not (tmp_path / "runs").exists()
