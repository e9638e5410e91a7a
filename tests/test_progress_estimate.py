"""Time estimates of long commands come from measured rates and say what is not known: a relaxation's
least time left (window and lag not yet seen, the hold still missing), its hold progress and its cap;
a fixed phase's simulated time left over the measured steps per second. Off a terminal a plain line goes
to stderr at the first report and then every interval."""

from __future__ import annotations

import numpy as np
from rich.console import Console
from typer.testing import CliRunner

from conftest import FAST_RELAXATION
from sphbench.cli import app
from sphbench.cli.progress import PlainLines, SweepView, estimate, line
from sphbench.config import RelaxationConfig, RunConfig
from sphbench.protocol import Phase, Protocol, RelaxationMonitor
from sphbench.run.progress import Progress, Rate, remaining

PROTOCOL = Protocol(phases=(Phase(name="relax", until_relaxed=True), Phase(name="measure", duration=10.0)))


def config(**relaxation) -> RunConfig:
    return RunConfig(
        solver="dfsph", boundary="mls", experiment="no_motion_bulk", relaxation=RelaxationConfig(**relaxation)
    )


def held_monitor(cfg: RelaxationConfig, dt: float, held_s: float) -> RelaxationMonitor:
    """A monitor fed a still fluid long enough that the criterion held ``held_s`` seconds."""
    m = RelaxationMonitor(cfg, dt)
    steps = m.window + m.lag - 1 + int(round(held_s / dt))
    m.update(np.ones(steps))
    return m


def test_a_relaxation_says_the_least_left_and_its_cap():
    cfg = config()  # window 5 s, lag 1 s, hold 5 s, cap 300 s
    dt = 0.01
    fresh = RelaxationMonitor(cfg.relaxation, dt)
    lo, hi = remaining(PROTOCOL, 0, 2.0, cfg, fresh, dt)
    assert np.isclose(lo, (5 + 1 - 2.0) + 5 + 10) and np.isclose(hi, 298 + 10)
    m = held_monitor(cfg.relaxation, dt, 1.2)
    assert np.isclose(m.held * dt, 1.2)
    lo, hi = remaining(PROTOCOL, 0, 25.3, cfg, m, dt)  # the run: 25.3 s in, the hold under way
    assert np.isclose(lo, 3.8 + 0.0 + 10, atol=0.11) and np.isclose(hi, 300 - 25.3 + 10)
    lo, hi = remaining(PROTOCOL, 1, 4.0, cfg, None, dt)  # the fixed phase: known exactly
    assert np.isclose(lo, 6.0) and np.isclose(hi, 6.0)


def test_the_estimate_text_uses_the_measured_rate():
    fixed = Progress(
        "measure", 30.0, 4.0, 10.0, 3000, steps_per_second=100.0, dt=0.01, remaining_min=6.0, remaining_max=6.0
    )
    assert estimate(fixed) == "6 s left (6 s simulated at 100 steps/s)"
    relax = Progress(
        "relax",
        25.3,
        25.3,
        300.0,
        2530,
        relaxation=0.0129,
        relaxation_threshold=0.05,
        steps_per_second=10.0,
        dt=0.01,
        remaining_min=13.8,
        remaining_max=284.7,
        hold=1.2,
        hold_needed=5.0,
        relaxation_cap=300.0,
    )
    text = line("run no_motion_bulk dfsph+mls", relax)
    assert "|rel| 0.0129 (needs < 0.05), held 1.20 of 5 s, cap 300 s" in text
    assert "at least 2 min 18 s left (13.8 s simulated at 10 steps/s), at most 47 min 27 s" in text
    assert "measuring the rate" in estimate(Progress("relax", 0.0, 0.0, 300.0, 1, remaining_min=1.0, remaining_max=2.0))


def test_the_rate_is_the_recent_one():
    r = Rate(span=10.0)
    assert r.steps_per_second() is None
    r.add(0.0, 0)
    r.add(5.0, 100)  # 20 steps/s at first
    r.add(20.0, 400)
    r.add(30.0, 1400)  # 100 steps/s lately
    assert r.steps_per_second() == (1400 - 400) / 10.0


def test_plain_lines_come_at_the_first_report_and_then_every_interval():
    now = [0.0]
    lines = PlainLines(True, interval=30.0, clock=lambda: now[0])
    assert lines.due()
    now[0] = 29.0
    assert not lines.due()
    assert lines.due(force=True)  # a new phase
    now[0] = 60.0
    assert lines.due()
    assert not PlainLines(False, interval=0.0).due()


def test_a_sweep_estimates_from_the_runs_it_timed(capsys):
    now = [0.0]
    view = SweepView(Console(stderr=True), "matrix", 6, disable=True, plain=True, clock=lambda: now[0])
    view.start("a", "A", "w1")
    view.start("b", "B", "w2")
    assert "no run finished yet" in view.estimate()
    now[0] = 120.0
    view.done("a", "A", "ok")
    view.done("b", "B", "ok")
    assert view.estimate().startswith("about 4 min 00 s left (4 to start at 2 min 00 s per run, 2 at a time")
    assert capsys.readouterr().err.startswith("matrix: 1/6 answered; about 4 min 00 s left")  # then 30 s quiet


def test_a_run_off_a_terminal_prints_plain_progress_lines(tmp_path, monkeypatch):
    monkeypatch.setenv("SPHBENCH_PROGRESS_INTERVAL", "0")
    fast = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]
    args = [
        "run",
        "--solver",
        "dfsph",
        "--boundary",
        "pm",
        "--exp",
        "no_motion_single",
        "--device",
        "cpu",
        "--out",
        str(tmp_path),
        *fast,
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    progress = [ln for ln in res.stderr.splitlines() if ln.startswith("run no_motion_single generic dfsph+pm: ")]
    assert progress and all("elapsed]" in ln for ln in progress), res.stderr
    assert any("relaxing: rel" in ln and "held" in ln and "cap 0.2 s" in ln for ln in progress), res.stderr
    quiet = CliRunner().invoke(app, [*args, "--redo", "--quiet"])
    assert quiet.exit_code == 0 and quiet.output == ""
