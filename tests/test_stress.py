"""Stress sweeps: classification of run files (synthetic, no simulation), the bisection, early stop and the
sweep's scheduling (with a stand-in executor), bad input before any run, the confirmation limit, and one
real two-point sweep on the CPU."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from conftest import FAST_RELAXATION, assert_refused_before_work
from sphbench.cli import app
from sphbench.run.stability import Bounds, classify, energy_growth, energy_with_spills, external_work_phases
from sphbench.store import SCHEMA_VERSION
from sphbench.sweeps.stress import Bisection, StressSpec, bisect, plan
from sphbench.sweeps.stress_map import map_dataset

runner = CliRunner()
FAST = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]
LIMITS = {"density": (1e-4, 100)}
MASS = 2.0


# -- synthetic run files ----------------------------------------------------------------------------------
def run_file(
    tmp_path: Path,
    name: str = "run",
    steps: int = 200,
    worlds: int = 1,
    status: str = "ok",
    phases: list[dict] | None = None,
    phase: np.ndarray | None = None,
    **columns,
) -> Path:
    """A minimal run file: the step-log columns the classifier reads (resting defaults) and the attributes."""
    shape = (steps, worlds)
    base = {
        "e_mech": np.full(shape, 10.0),
        "n_behind": np.zeros(shape),
        "density_error_mean": np.full(shape, 1e-4),
        "density_iterations": np.full(shape, 12.0),
        "density_error": np.full(shape, 5e-5),
        "phase": np.zeros(shape, dtype=np.int32) if phase is None else phase,
    }
    for k, v in columns.items():
        base[k] = np.broadcast_to(np.asarray(v, dtype=float).reshape(steps, -1), shape).copy()
    ds = xr.Dataset(
        {k: (("time", "world"), v) for k, v in base.items()},
        coords={"time": np.arange(steps) * 1e-3, "step": ("time", np.arange(1, steps + 1))},
    )
    protocol = {"phases": phases or [{"name": "relax", "actions": []}]}
    ds.attrs = {
        "status": status,
        "unstable_reason": "",
        "unstable_code": "",
        "unstable_worlds": 0,
        "unstable_step": -1,
        "n_worlds": worlds,
        "protocol": json.dumps(protocol),
        "particle_mass": MASS,
        "solver": "dfsph",
        "config": json.dumps({"dfsph": {"density_max_iterations": 100}}),
        # what makes it a run file the store opens (sphbench.store.REQUIRED_ATTRS)
        "schema_version": SCHEMA_VERSION,
        "experiment": "no_motion_single",
        "variant": "generic",
        "boundary": "pm",
        "config_hash": "h",
        "versions": "{}",
    }
    path = tmp_path / f"{name}.nc"
    ds.to_netcdf(path)
    return path


def rise(steps: int, at: int, speed: float, start: float = 10.0) -> np.ndarray:
    """e_mech level until ``at``, then rising by the energy of every particle gaining ``speed``."""
    e = np.full(steps, start)
    e[at:] = start + np.linspace(0.0, 0.5 * MASS * speed**2, steps - at)
    return e


def rebound(steps: int, at: int, speed: float, start: float = 10.0) -> np.ndarray:
    """e_mech dipping by the energy of ``speed`` (stored in a wall's compression) and coming back to its start."""
    e = np.full(steps, start)
    dip = 0.5 * MASS * speed**2 * np.sin(np.linspace(0.0, np.pi, steps - at))
    e[at:] = start - dip
    return e


def test_a_resting_run_is_stable(tmp_path):
    c = classify(run_file(tmp_path), Bounds(), LIMITS)
    assert c.state == "stable" and c.fired == [] and c.measures["penetration_fraction"] == 0.0


@pytest.mark.parametrize(
    "reason, detector",
    [
        ("particle speed 23 m/s exceeds numerics.max_speed = 10 m/s", "max_speed"),
        ("non-finite values (NaN or inf) in particle data", "non_finite"),
        ("3 particle(s) left the domain", "left_domain"),
        ("neighbour list overflow (97 neighbours; extreme compression)", "neighbour_overflow"),
        ("mean density error 1.3 exceeds numerics.unstable_density_error = 1", "density_blowup"),
    ],
)
def test_unstable_runs_name_the_run_sessions_detector(tmp_path, reason, detector):
    path = run_file(tmp_path, status="unstable")
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds.attrs.update(unstable_reason=reason, unstable_code=detector, unstable_worlds=1, unstable_step=42)
    c = classify(ds, Bounds(), LIMITS)
    assert (c.state, c.detector) == ("unstable", detector) and "at step 42" in c.reason
    # a file of schema 2 (no code, only the sentence) gets the same detector through its migration
    old = tmp_path / "v2.nc"
    ds.attrs.update(schema_version=2)
    del ds.attrs["unstable_code"]
    ds.to_netcdf(old)
    c = classify(old, Bounds(), LIMITS)
    assert (c.state, c.detector) == ("unstable", detector)


def test_one_unstable_world_of_several_makes_the_point_unstable(tmp_path):
    path = run_file(tmp_path, worlds=3)
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds.attrs.update(unstable_reason="3 particle(s) left the domain", unstable_worlds=1)  # status stays ok
    c = classify(ds, Bounds(), LIMITS)
    assert c.state == "unstable" and "1 of 3 worlds" in c.reason


def test_wall_penetration_counts_steps_against_the_bound(tmp_path):
    behind = np.zeros(200)
    behind[:10] = 2  # 5 % of the steps
    assert classify(run_file(tmp_path, "a", n_behind=behind), Bounds(), LIMITS).detector == "penetration"
    assert (
        classify(run_file(tmp_path, "b", n_behind=behind), Bounds(penetration_fraction=0.06), LIMITS).state == "stable"
    )
    few = np.zeros(200)
    few[0] = 1  # 0.5 %
    c = classify(run_file(tmp_path, "c", n_behind=few), Bounds(), LIMITS)
    assert c.state == "stable" and c.measures["penetration_fraction"] == pytest.approx(0.005)


def test_energy_growth_with_no_work_done(tmp_path):
    e = rise(200, 50, 0.3)  # created energy: every particle 0.3 m/s faster
    c = classify(run_file(tmp_path, "a", e_mech=e), Bounds(), LIMITS)
    assert c.detector == "energy_growth" and c.measures["energy_growth"] == pytest.approx(0.3, rel=1e-6)
    assert classify(run_file(tmp_path, "b", e_mech=rise(200, 50, 0.05)), Bounds(), LIMITS).state == "stable"
    # falling energy (viscosity, a settling fluid) is no growth at all
    c = classify(run_file(tmp_path, "c", e_mech=np.linspace(12.0, 10.0, 200)), Bounds(), LIMITS)
    assert c.state == "stable" and c.measures["energy_growth"] == 0.0


def test_energy_a_spill_carries_out_does_not_hide_energy_created_in_the_rest(tmp_path):
    # 10 particles at 10 J; at step 100 the two with 20 J fly out, the mean of the rest drops to 7.5 J,
    # and from then on the rest gains the energy of 0.3 m/s each: against the whole fluid that is growth
    count, steps = 10, 200
    gained = 0.5 * MASS * 0.3**2
    total = np.full(steps, 10.0 * count)
    total[100:] = 100.0 + np.linspace(0.0, 8 * gained, 100)  # the 8 left hold 60 J plus what they gain ...
    n_removed = np.r_[np.zeros(100), np.full(100, 2.0)]
    in_mean = np.where(n_removed > 0, (total - 40.0) / (count - n_removed), total / count)  # ... the 40 J left
    assert in_mean[150] < in_mean[0]  # the mean of the particles still in never rises above its start
    whole = energy_with_spills(in_mean, n_removed, count)
    assert whole[99] == pytest.approx(10.0) and whole[100] == pytest.approx(10.0, rel=1e-2)
    assert whole[-1] - whole[0] == pytest.approx(8 * gained / count, rel=2e-2)
    path = run_file(tmp_path, "a", steps=steps, e_mech=in_mean, n_removed=n_removed)
    with xr.open_dataset(path) as ds:
        ds = ds.load().assign(particle_world=("particle", np.zeros(count, dtype=np.int32)))
    c = classify(ds, Bounds(energy_growth=0.05), LIMITS)
    assert c.detector == "energy_growth"
    assert c.measures["energy_growth"] == pytest.approx(0.3 * np.sqrt(8 / count), rel=2e-2)


def test_the_logged_energy_of_spilled_particles_balances_a_sustained_spill_world_by_world(tmp_path):
    # world 0: 10 particles at 10 J; from step 100 one leaves every step (at 10 J) until 5 are left, and
    # the rest gains the energy of 0.3 m/s each over the last 100 steps; world 1 spills everything at
    # step 50 and nothing is created there
    count, steps = 10, 200
    gained = 0.5 * MASS * 0.3**2
    n_removed = np.zeros((steps, 2))
    n_removed[:, 0] = np.clip(np.arange(steps) - 99, 0, 5)
    n_removed[50:, 1] = count
    e_removed = np.stack([10.0 * n_removed[:, 0], 10.0 * n_removed[:, 1]], axis=1)
    rest = (count - n_removed[:, 0]) * 10.0 + np.r_[np.zeros(100), np.linspace(0.0, 5 * gained, 100)]
    e_mech = np.stack([rest / (count - n_removed[:, 0]), np.where(n_removed[:, 1] < count, 10.0, 0.0)], axis=1)
    whole = energy_with_spills(e_mech[:, 0], n_removed[:, 0], count, e_removed[:, 0])
    assert whole[-1] - whole[0] == pytest.approx(5 * gained / count, rel=1e-9)
    assert np.all(energy_with_spills(e_mech[:, 1], n_removed[:, 1], count, e_removed[:, 1]) == pytest.approx(10.0))
    path = run_file(tmp_path, "a", steps=steps, worlds=2)
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds = ds.assign(
        e_mech=(("time", "world"), e_mech),
        n_removed=(("time", "world"), n_removed),
        e_removed=(("time", "world"), e_removed),
        particle_world=("particle", np.repeat(np.arange(2, dtype=np.int32), count)),
    )
    c = classify(ds, Bounds(energy_growth=0.05), LIMITS)
    assert c.detector == "energy_growth"
    assert c.measures["energy_growth"] == pytest.approx(0.3 * np.sqrt(5 / count), rel=1e-6)


def test_an_elastic_rebound_is_growth_only_against_the_running_minimum(tmp_path):
    path = run_file(tmp_path, "a", e_mech=rebound(200, 50, 0.3))  # sinks into a wall, springs back to its start
    c = classify(path, Bounds(), LIMITS)
    assert c.state == "stable" and c.measures["energy_growth"] == 0.0
    c = classify(path, Bounds(energy_reference="minimum"), LIMITS)
    assert c.detector == "energy_growth" and c.measures["energy_growth"] == pytest.approx(0.3, rel=1e-3)
    assert "above its minimum value" in c.reason
    # energy above the start after a dip is growth against either reference
    e = rebound(200, 50, 0.3) + np.r_[np.zeros(100), np.linspace(0.0, 0.5 * MASS * 0.2**2, 100)]
    assert classify(run_file(tmp_path, "b", e_mech=e), Bounds(), LIMITS).measures["energy_growth"] == pytest.approx(
        0.2, rel=1e-3
    )


def test_energy_growth_ignores_phases_with_external_work_and_restarts_at_phase_changes(tmp_path):
    steps = 200
    phase = np.zeros((steps, 1), dtype=np.int32)
    phase[100:] = 1
    pushed = [
        {"name": "relax", "actions": []},
        {"name": "push", "actions": [{"kind": "set_acceleration", "vector": [5.0, 0.0, 0.0]}]},
    ]
    e = np.r_[np.full(100, 10.0), rise(100, 20, 1.0)]  # energy rises only while the fluid is pushed
    assert classify(run_file(tmp_path, "a", e_mech=e, phase=phase, phases=pushed), Bounds(), LIMITS).state == "stable"
    assert external_work_phases({"phases": pushed}) == [False, True]
    # a new phase (new gravity, a wall removed) starts a new balance: a higher level there is no growth ...
    free = [
        {"name": "relax", "actions": []},
        {"name": "drop", "actions": [{"kind": "remove_boundary", "group": "gate"}]},
    ]
    jump = np.r_[np.linspace(11.0, 10.0, 100), np.full(100, 30.0)]
    assert classify(run_file(tmp_path, "b", e_mech=jump, phase=phase, phases=free), Bounds(), LIMITS).state == "stable"
    # ... but a rise inside it is
    c = classify(
        run_file(tmp_path, "c", e_mech=np.r_[np.full(100, 10.0), rise(100, 20, 0.4, 30.0)], phase=phase, phases=free),
        Bounds(),
        LIMITS,
    )
    assert c.detector == "energy_growth" and c.measures["energy_growth"] == pytest.approx(0.4, rel=1e-6)
    u, row = energy_growth(np.r_[np.full(100, 10.0), rise(100, 20, 0.4, 30.0)], phase[:, 0], [False, False], MASS)
    assert row == 199 and u == pytest.approx(0.4, rel=1e-6)


def test_iteration_cap_counts_only_unconverged_solves(tmp_path):
    it = np.full(200, 12.0)
    it[:20] = 100  # 10 % of the steps at the cap
    err = np.full(200, 5e-5)
    err[:20] = 3e-4  # not converged there
    c = classify(run_file(tmp_path, "a", density_iterations=it, density_error=err), Bounds(), LIMITS)
    assert c.detector == "iteration_cap" and c.measures["cap_fraction"] == pytest.approx(0.1)
    # converged exactly at the cap: no hit
    assert classify(run_file(tmp_path, "b", density_iterations=it), Bounds(), LIMITS).state == "stable"
    # the cap comes from the solver's own convergence_limits() for the run's config
    from sphbench.registry import Registry

    assert (
        classify(
            run_file(tmp_path, "c", density_iterations=it, density_error=err), Bounds(), registry=Registry()
        ).detector
        == "iteration_cap"
    )


def test_density_error_capped_relaxation_and_several_detectors(tmp_path):
    c = classify(run_file(tmp_path, "a", density_error_mean=np.full(200, 0.02)), Bounds(), LIMITS)
    assert c.detector == "density_error" and c.measures["density_error"] == pytest.approx(0.02)
    capped = run_file(tmp_path, "b", status="capped")
    assert classify(capped, Bounds(), LIMITS).detector == "relaxation_capped"
    assert classify(capped, Bounds(relaxation_capped=False), LIMITS).state == "stable"
    behind = np.zeros(200)
    behind[:50] = 1
    c = classify(
        run_file(tmp_path, "c", n_behind=behind, density_error_mean=np.full(200, 0.05), status="capped"),
        Bounds(),
        LIMITS,
    )
    assert c.state == "degraded" and c.detector == "penetration"
    assert c.fired == ["penetration", "density_error", "relaxation_capped"]


# -- bisection ---------------------------------------------------------------------------------------------
def test_bisection_brackets_the_boundary_of_a_synthetic_stability_function():
    limit = 0.0037
    easy, hard, steps = bisect(0.002, 0.008, lambda dt: dt <= limit, rtol=0.01)
    assert easy <= limit < hard and (hard - easy) / easy <= 0.01
    assert steps == 8  # geometric halving of a factor 4 to within 1 %: log2(ln 4 / ln 1.01) = 7.1 -> 8
    easy, hard, steps = bisect(0.002, 0.008, lambda dt: dt <= limit, rtol=0.001, max_steps=3)
    assert steps == 3 and easy <= limit < hard
    # an integer axis that gets harder downwards (an iteration cap): the smallest stable cap
    easy, hard, _ = bisect(100, 10, lambda n: n >= 37, integer=True)
    assert (easy, hard) == (37, 36)
    b = Bisection(0.0, 1.0, 0.05, 10, geometric=True)  # a zero end: arithmetic midpoints
    assert b.next_value() == 0.5


# -- the sweep's scheduling, with a stand-in executor ---------------------------------------------------------
class FakeExecutor:
    """Answers every submitted run at once with an 'ok' outcome (the class comes from classify_run)."""

    submitted: list = []

    def __init__(self, **options) -> None:
        self.description = "fake"
        self.queue: list = []

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def submit(self, key, run) -> None:
        FakeExecutor.submitted.append(run.config.physics.time_step)
        self.queue.append((key, run))

    def as_completed(self):
        from sphbench.sweeps.executor import Outcome

        while self.queue:
            key, run = self.queue.pop(0)
            yield Outcome(key, run.path, "ok", summary={"wall_time_s": 0.0})


def fake_sweep(monkeypatch, registry, tmp_path, axes, stable, **spec):
    """Plan a real sweep (configs resolved) but run it on the stand-in with a synthetic stability rule."""
    import sphbench.sweeps.executor
    from sphbench.run.stability import Classification

    monkeypatch.setattr(sphbench.sweeps.executor, "Executor", FakeExecutor)
    FakeExecutor.submitted = []
    sweep = plan(
        StressSpec(
            experiments=["no_motion_single"],
            variants=["generic"],
            solvers=["dfsph"],
            boundaries=["pm"],
            axes=axes,
            base={"device": "cpu", "relaxation": dict(FAST_RELAXATION)},
            **spec,
        ),
        registry,
        tmp_path / "runs",
    )

    def classify_run(point, path):
        ok = stable(*point.values)
        return Classification("stable" if ok else "unstable", "" if ok else "max_speed")

    monkeypatch.setattr(sweep, "classify_run", classify_run)
    sweep.run()
    return sweep


def test_early_stop_skips_points_beyond_a_failure_and_bisection_finds_the_largest_stable_dt(
    registry, tmp_path, monkeypatch
):
    axes = ["dt=0.0005,0.001,0.002,0.004,0.008"]
    sweep = fake_sweep(monkeypatch, registry, tmp_path, axes, lambda dt: dt <= 0.0015, bisect="dt", bisect_rtol=0.02)
    grid = sweep.grid_points()
    assert [p.result for p in grid] == ["stable", "stable", "unstable", "skipped", "skipped"]
    assert "beyond a failure: dt = 0.002 was unstable" in grid[4].message  # named by the failure, not the skip
    assert 0.004 not in FakeExecutor.submitted and 0.008 not in FakeExecutor.submitted
    (line,) = sweep.lines.values()
    assert line.status == "bracketed" and line.easy <= 0.0015 < line.hard and line.hard / line.easy <= 1.02
    probes = [p for p in sweep.points if p.line is not None]
    assert len(probes) == len(line.probes) >= 4 and all(0.001 < p.values[0] < 0.002 for p in probes)
    ds = map_dataset(sweep)
    assert ds.attrs["sphbench_kind"] == "stress" and float(ds["bisect_stable"][0]) == pytest.approx(line.easy)
    assert list(ds["state"].values[0]) == [0, 0, 2, -1, -1]

    everything = fake_sweep(monkeypatch, registry, tmp_path, axes, lambda dt: dt <= 0.0015, early_stop=False)
    assert [p.result for p in everything.grid_points()] == ["stable", "stable", "unstable", "unstable", "unstable"]
    assert sorted(FakeExecutor.submitted) == [0.0005, 0.001, 0.002, 0.004, 0.008]


def test_early_stop_on_two_monotone_axes_skips_the_dominated_corner(registry, tmp_path, monkeypatch):
    # harder: larger dt, smaller radius; stable while dt / r stays small (a CFL-like rule)
    sweep = fake_sweep(
        monkeypatch, registry, tmp_path, ["dt=0.001,0.002,0.004", "radius=0.03,0.04,0.05"], lambda dt, r: dt / r <= 0.06
    )
    result = {p.values: p.result for p in sweep.grid_points()}
    for (dt, r), res in result.items():
        failed_before = any(
            result[(d2, r2)] == "unstable" and d2 <= dt and r2 >= r and (d2, r2) != (dt, r) for d2, r2 in result
        )
        expected = "skipped" if failed_before else ("stable" if dt / r <= 0.06 else "unstable")
        assert res == expected, (dt, r)
    assert result[(0.004, 0.03)] == "skipped" and result[(0.004, 0.05)] == "unstable"


# -- bad input: exit 2 before any run, nothing written ----------------------------------------------------------
BASE = [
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
    *FAST,
]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--axis", "dt=-0.001,0.001"], "axis dt: value -0.001 cannot run; a time step must be > 0"),
        (["--axis", "radius=0,0.05"], "axis radius: value 0 cannot run; a particle radius must be > 0"),
        (["--axis", "bogus=1,2"], "unknown axis 'bogus'"),
        (["--axis", "physics.viscosty=0,0.1"], "did you mean physics.viscosity?"),
        (["--axis", "physics.pressure_gradient=1,2"], "is not a number field"),
        (["--axis", "jitter=0,0.6"], "no_motion_single.jitter: Input should be less than 0.5 (got 0.6)"),
        (["--axis", "no_motion_bulk.measure_time=1,2"], "[no_motion_bulk] is an installed plugin not selected"),
        (["--axis", "max_iterations=10,20.5"], "an iteration cap is a whole number"),
        (["--axis", "dt=0.001:0.002:0"], "needs a count >= 1"),
        (["--axis", "dt=0.001,0.001"], "value 0.001 is given twice"),
        (["--axis", "dt=0.001,x"], "'x' is not a number"),
        (["--axis", "dt=0.001,0.002", "--axis", "dt=0.003"], "axis dt is given twice"),
        (["--axis", "dt=0.001", "--axis", "radius=0.05", "--axis", "physics.viscosity=0"], "3 axes given"),
        (["--axis", "physics.viscosity=0,0.1", "--bisect", "physics.viscosity"], "the axis is not monotone"),
        (["--axis", "dt=0.001,0.002", "--bisect", "radius"], "--bisect radius: not a swept axis"),
        (["--axis", "dt=0.001,0.002", "--harder", "dt=sideways"], "allowed: up, down, none"),
        (["--axis", "dt=0.001,0.002", "--energy-growth", "-1"], "--energy-growth -1.0"),
        (["--axis", "dt=0.001,0.02"], "the stress sweep was not started"),  # longer than the snapshot interval
        ([], "no --axis given"),
    ],
)
def test_bad_input_is_an_error_before_any_run(tmp_path, args, message):
    out = tmp_path / "runs"
    assert_refused_before_work([*BASE, "--out", str(out), *args], out, message)


def test_a_sweep_above_the_limit_needs_confirmation(tmp_path, monkeypatch):
    import sphbench.cli.stress as cli_stress

    out = tmp_path / "runs"
    args = [*BASE, "--out", str(out), "--axis", "dt=0.001,0.002", "--limit", "1"]
    res = runner.invoke(app, args)  # not a terminal and no --yes
    assert res.exit_code == 2 and "pass --yes" in res.output and "2 run(s) to compute" in res.output
    assert not out.exists()
    monkeypatch.setattr(cli_stress, "_interactive", lambda: True)
    res = runner.invoke(app, args, input="n\n")
    assert res.exit_code == 2 and "not confirmed; nothing was run" in res.output and not out.exists()


# -- a real two-point sweep --------------------------------------------------------------------------------------
def test_a_two_point_dt_sweep_on_the_cpu(tmp_path):
    out = tmp_path / "runs"
    args = [
        *BASE,
        "--out",
        str(out),
        "--axis",
        "dt=0.001,0.002",
        "--bisect",
        "dt",
        "--workers",
        "1",
        "--limit",
        "1",
        "--yes",
        "--json",
    ]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    points = doc["points"]
    assert [p["axes"]["dt"] for p in points] == [0.001, 0.002]
    assert all(p["result"] == "stable" and Path(p["run_file"]).is_file() and not p["reused"] for p in points)
    assert all(p["measures"]["penetration_fraction"] == 0.0 for p in points)
    assert doc["bisection"][0]["status"] == "all_stable" and doc["bisection"][0]["stable"] == 0.002
    nc = Path(doc["map"])
    assert nc.parent == out / "_stress" and Path(doc["png"]).stat().st_size > 1000
    with xr.open_dataset(nc) as ds:
        assert ds.attrs["sphbench_kind"] == "stress" and ds["state"].shape == (1, 2)
        assert list(ds["axis_0"].values) == [0.001, 0.002] and set(ds["run_file"].values[0]) == {
            p["run_file"] for p in points
        }
    again = json.loads(runner.invoke(app, args).stdout)
    assert all(p["reused"] for p in again["points"]) and again["map"] == doc["map"]
    shown = runner.invoke(app, ["show", str(nc)])
    assert shown.exit_code == 2 and "is an sphbench stress map" in shown.output


def test_the_named_solver_axes_set_the_fields_each_solver_declares(registry):
    """No harness module names a solver's fields: a solver declares what `tolerance` and `max_iterations`
    set (Solver.sweep_fields); one that declares nothing is swept by a field of the axis's name, or told
    to sweep its field by path."""
    from pydantic import BaseModel

    from sphbench.api import Solver
    from sphbench.errors import ConfigError
    from sphbench.sweeps.axes import Combination, solver_field

    def combo(cls) -> Combination:
        return Combination("no_motion_single", "generic", cls.name, "pm", {}, classes={"solvers": cls})

    dfsph, iisph = registry.load("solvers", "dfsph"), registry.load("solvers", "iisph")
    assert solver_field(combo(dfsph), "tolerance") == "density_tolerance"
    assert solver_field(combo(iisph), "max_iterations") == "max_iterations"

    class Cfg(BaseModel):
        eta: float = 1e-3
        max_iterations: int = 50

    class Plugin(Solver):  # a third-party solver with its own field names
        name = "plugin"
        Config = Cfg
        sweep_fields = {"tolerance": "eta"}

    assert solver_field(combo(Plugin), "tolerance") == "eta"
    assert solver_field(combo(Plugin), "max_iterations") == "max_iterations"  # same name: found without a map
    Plugin.sweep_fields = {}
    with pytest.raises(ConfigError, match=r"solver plugin has no known tolerance field \(it declares: none\)"):
        solver_field(combo(Plugin), "tolerance")
