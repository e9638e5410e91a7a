"""Launch counts of a step and of a Jacobi sweep (sphbench.core.launches), the fused error sum of the sweeps,
and the step's named timing parts (sphbench.core.regions) as benchmarks/bench_step.py --split uses them."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import warp as wp
from sphbench_iisph import IISPHConfig, IISPHSolver

from conftest import column_scene, make_sim
from sphbench.config import PhysicsConfig
from sphbench.core import launches, regions
from sphbench.scene import Scene, cubic_lattice
from sphbench_boundaries.mls import MLSPressure
from sphbench_boundaries.pb import PressureBoundaries
from sphbench_boundaries.pm import PressureMirroring
from sphbench_dfsph import DFSPHConfig, DFSPHSolver

ROOT = Path(__file__).resolve().parents[1]
BOUNDARIES = {"pm": PressureMirroring, "pb": PressureBoundaries, "mls": MLSPressure}
#: kernels per checked Jacobi sweep (the loop body): the pressure accelerations with the check of the sweep
#: before folded in, and the relaxed update with its error summed per world; MLS adds its extrapolation of the
#: new fluid pressures, PB its row sweep (skipping the worlds that the pending check stops), before the
#: accelerations
SWEEP_KERNELS = {"pm": 2, "pb": 3, "mls": 3}


def tight_solver(name: str, tolerance: float = 1e-9):
    """A tolerance no solve meets (every solve runs to its cap of 8 sweeps, 6 of them checked), or a looser one
    some steps meet earlier."""
    if name == "dfsph":
        return DFSPHSolver(
            DFSPHConfig(
                density_min_iterations=2,
                divergence_min_iterations=2,
                density_tolerance=tolerance,
                divergence_tolerance=tolerance,
                density_max_iterations=8,
                divergence_max_iterations=8,
            )
        )
    return IISPHSolver(IISPHConfig(min_iterations=2, tolerance=tolerance, max_iterations=8))


def counted_steps(sim, steps: int) -> tuple[launches.LaunchCounter, np.ndarray]:
    sim.reset_log()
    sim.start_counting()
    sim.step(steps)
    counter, counted = sim.stop_counting()
    assert counted == steps
    return counter, sim.read_log(steps)[:, 0, :]


def mean_iterations(sim, log: np.ndarray) -> dict[str, float]:
    return {
        name.removesuffix("_iterations"): float(log[:, k].mean())
        for k, name in enumerate(sim.log_names)
        if name.endswith("_iterations")
    }


def test_nothing_is_wrapped_unless_a_counter_is_installed():
    originals = (wp.launch, wp.launch_tiled, wp.copy, wp.array.zero_, wp.HashGrid.build)
    assert launches.active() is None and regions.part("neighbors") is regions.part("probes")  # the shared no-op
    with launches.counting() as c:
        assert wp.launch is not originals[0] and launches.active() is c
        a = wp.zeros(3, dtype=float, device="cpu")
        a.zero_()
        wp.copy(a, a)
    assert (wp.launch, wp.launch_tiled, wp.copy, wp.array.zero_, wp.HashGrid.build) == originals
    assert launches.active() is None
    assert c.total["memsets"] >= 1 and c.total["copies"] == 1


@pytest.mark.parametrize("solver", ["dfsph", "iisph"])
@pytest.mark.parametrize("boundary", ["pm", "pb", "mls"])
def test_kernels_per_sweep_are_the_documented_number(solver, boundary):
    sim = make_sim(column_scene(4, 4), tight_solver(solver), BOUNDARIES[boundary](), graph="off", log_interval=8)
    sim.step(2)
    counter, log = counted_steps(sim, 3)
    solves = ("divergence", "density") if solver == "dfsph" else ("density",)
    assert set(counter.loops) == set(solves)
    its = mean_iterations(sim, log)
    for solve in solves:
        loop = counter.loops[solve]
        assert its[solve] > loop.prelude  # the loop body ran: the count is of real checked sweeps
        assert loop.body["kernels"] == SWEEP_KERNELS[boundary], (solve, loop.body)
        assert loop.body["memsets"] == 0 and loop.body["copies"] == 0  # nothing else is issued per sweep


@pytest.mark.parametrize("solver,boundary", [("dfsph", "pb"), ("iisph", "mls")])
def test_launches_per_step_are_stable_and_the_sum_of_the_parts(solver, boundary):
    sim = make_sim(column_scene(4, 4), tight_solver(solver), BOUNDARIES[boundary](), graph="off", log_interval=8)
    sim.step(2)
    per_step = []
    for _ in range(3):  # step by step: each step's count against its own sweeps
        counter, log = counted_steps(sim, 1)
        its = mean_iterations(sim, log)
        loops = counter.loops
        # the fixed part of a step (everything but the loop bodies) is the same every step
        fixed = counter.kernels() - sum(loop.body_kernels() * (its[s] - loop.prelude) for s, loop in loops.items())
        per_step.append(fixed)
        top = ("neighbors", "pressure_solve", "integrate", "probes")
        assert sum(counter.kernels(p) for p in top) == counter.kernels()  # every launch is in a top-level part
        nested = sum(counter.kernels(p) for p in ("density", "forces"))
        assert 0 < nested < counter.kernels("pressure_solve")
    assert per_step[0] == per_step[1] == per_step[2] > 0


def test_a_captured_step_scaled_to_its_sweeps_counts_what_eager_steps_issue():
    steps = 4
    captured = make_sim(column_scene(4, 4), tight_solver("dfsph"), PressureBoundaries(), graph="on", log_interval=8)
    captured.start_counting()
    captured.prepare()  # the capture issues one step, each loop body once
    assert captured.graph is not None
    counter_c, issued = captured.stop_counting()
    assert issued == 1
    captured.reset_log()
    captured.step(steps)
    its_c = mean_iterations(captured, captured.read_log(steps)[:, 0, :])
    eager = make_sim(column_scene(4, 4), tight_solver("dfsph"), PressureBoundaries(), graph="off", log_interval=8)
    counter_e, log_e = counted_steps(eager, steps)
    its_e = mean_iterations(eager, log_e)
    assert its_c == its_e and its_e["density"] > counter_e.loops["density"].prelude
    scaled = launches.summary(counter_c, 1, its_c, captured=True)
    assert scaled["per_step"]["kernels"] == pytest.approx(counter_e.kernels() / steps)
    assert scaled["kernels_per_sweep"] == {s: loop.body_kernels() for s, loop in counter_e.loops.items()}


def test_the_fused_error_sum_is_the_mean_of_the_last_sweeps_errors():
    """The update kernel adds each particle's error into the world's sum; the check divides by the count.
    After a solve, the final error must be the mean of the error array the last sweep wrote (a sum that
    kept an earlier sweep's errors, or lost some, would not be)."""
    # a block compressed by 2 % without walls or gravity: every sweep has a positive error
    fluid = cubic_lattice((0.5, 0.5, 0.5), (5, 5, 5), 0.1 / 1.02)
    scene = Scene(fluid, np.zeros_like(fluid), np.zeros((0, 3)), np.zeros(3), np.full(3, 2.0))
    sim = make_sim(
        scene, tight_solver("iisph"), PressureMirroring(), PhysicsConfig(gravity=(0, 0, 0)), graph="off", log_interval=8
    )
    sim.step(1)
    loop = sim.solver.solve.loop
    assert int(loop.iterations.numpy()[0]) > loop.min_iterations  # several checked sweeps
    err = loop.error.numpy().astype(np.float64)
    assert loop.final_error.numpy()[0] == pytest.approx(err.sum() / sim.n_fluid, rel=1e-12, abs=1e-15)
    assert loop.final_error.numpy()[0] > 0
    assert int(loop.flag.numpy()[0]) == 0  # no world left counted as iterating
    assert loop.err_sum.numpy()[0] == 0.0  # zeroed by the check for the next solve


def test_timing_parts_are_exclusive_and_cover_the_step():
    sim = make_sim(column_scene(4, 4), IISPHSolver(), PressureBoundaries(), graph="off", log_interval=8)
    sim.step(1)
    with regions.timing(sim.device) as timer:
        t0 = time.perf_counter()
        sim.step(3)
        total = time.perf_counter() - t0
    assert set(timer.seconds) == set(regions.PARTS)
    assert timer.entries["neighbors"] == 3 and timer.entries["boundary"] > 3  # hooks in every sweep
    assert all(v >= 0 for v in timer.seconds.values())
    assert 0.5 * total < timer.total() <= total


def test_bench_step_split_runs_on_the_tiny_size_and_its_parts_sum_to_the_total(tmp_path):
    out = tmp_path / "split.json"
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "bench_step.py"),
        "--device",
        "cpu",
        "--sizes",
        "tiny",
        "--solvers",
        "dfsph",
        "--boundaries",
        "mls",
        "--graph",
        "off",
        "--steps",
        "3",
        "--warmup",
        "1",
        "--split",
        "--out",
        str(out),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    data = json.loads(out.read_text())
    (row,) = data["splits"]
    parts = {k: v for k, v in row.items() if k.startswith("ms_") and k != "ms_total_synced"}
    assert set(parts) == {f"ms_{p}" for p in (*regions.PARTS, "other")}
    named = sum(v for k, v in parts.items() if k != "ms_other")
    assert all(v >= 0 for k, v in parts.items() if k != "ms_other")
    assert 0.5 * row["ms_total_synced"] < named <= row["ms_total_synced"] * (1 + 1e-9)
    assert sum(parts.values()) == pytest.approx(row["ms_total_synced"])
    (case,) = data["results"]
    assert case["launches_per_step"] > 0 and case["launches_per_sweep"] == {"divergence": 3, "density": 3}
    assert "launches/step" in done.stdout


@pytest.mark.parametrize("solver,boundary", [("dfsph", "pm"), ("dfsph", "pb"), ("iisph", "mls")])
def test_reading_the_loop_flag_every_few_sweeps_changes_nothing_but_wasted_launches(solver, boundary):
    """Outside a capture the host may read the loop flag every k bodies (HOST_CHECK_EVERY): the bodies run
    past convergence must leave every result as it was, and waste at most k - 1 bodies per solve."""
    k, steps = 3, 3
    results = []
    for every in (1, k):
        sim = make_sim(
            column_scene(4, 4), tight_solver(solver, 3e-7), BOUNDARIES[boundary](), graph="off", log_interval=8
        )
        loops = [sim.solver.divergence.loop, sim.solver.density.loop] if solver == "dfsph" else [sim.solver.solve.loop]
        for loop in loops:
            loop.host_check_every = every
        counter, log = counted_steps(sim, steps)
        results.append((log, sim.state.x64.numpy(), sim.state.pressure.numpy(), counter, mean_iterations(sim, log)))
    (log1, x1, p1, c1, its), (logk, xk, pk, ck, _) = results
    np.testing.assert_array_equal(log1, logk)
    np.testing.assert_array_equal(x1, xk)
    np.testing.assert_array_equal(p1, pk)
    for solve, loop in ck.loops.items():
        needed = (its[solve] - loop.prelude) * steps  # loop bodies the sweeps needed
        assert c1.loops[solve].issued == pytest.approx(needed)
        assert needed <= loop.issued <= needed + (k - 1) * steps


def test_the_fused_block_sum_gives_the_one_thread_result():
    """With real CPU blocks (Warp >= 1.20, wp.config.enable_cpu_blocks) the one-world update sums each block of
    256 particles' errors by a block reduction, as on a GPU; the result must be that of one thread per block."""
    if not hasattr(wp.config, "enable_cpu_blocks"):
        pytest.skip("this Warp runs CPU blocks as one thread")
    fluid = cubic_lattice((0.5, 0.5, 0.5), (8, 8, 6), 0.1 / 1.02)  # 384 particles: a full and a partial block
    scene = Scene(fluid, np.zeros_like(fluid), np.zeros((0, 3)), np.zeros(3), np.full(3, 2.0))
    runs = []
    before = wp.config.enable_cpu_blocks
    try:
        for blocks in (False, True):
            wp.config.enable_cpu_blocks = blocks
            sim = make_sim(
                scene,
                tight_solver("iisph", 1e-5),
                PressureMirroring(),
                PhysicsConfig(gravity=(0, 0, 0)),
                graph="off",
                log_interval=4,
            )
            sim.step(4)
            runs.append((sim.read_log(4)[:, 0, :], sim.state.pressure.numpy(), sim.log_names))
    finally:
        wp.config.enable_cpu_blocks = before
    (log1, p1, names), (log2, p2, _) = runs
    its = names.index("density_iterations")
    np.testing.assert_array_equal(log1[:, its], log2[:, its])
    assert np.any(log1[:, its] > 2)
    np.testing.assert_allclose(log1, log2, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(p1, p2, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("solver", ["dfsph", "iisph"])
def test_pb_rows_with_the_folded_check_step_exactly_as_with_a_check_kernel(solver):
    """With the check folded into the next sweep, PB's row sweep runs before that check: it must skip the
    worlds the pending check stops (PressureSolveContext.check_pending), so that the rows end at the same
    iterate as with a check kernel of their own. A block hitting the floor at 5 m/s gives the rows work."""
    results = []
    for folded in (True, False):
        scene = column_scene(4, 4)
        scene.fluid_v[:] = (0.0, 0.0, -5.0)
        boundary = PressureBoundaries()
        boundary.folds_check = folded
        sim = make_sim(scene, tight_solver(solver, 1e-5), boundary, graph="off", log_interval=30)
        solve = sim.solver.density if solver == "dfsph" else sim.solver.solve
        assert solve.folded == folded
        pb = []  # the rows' pressures after every step
        for _ in range(30):
            sim.step(1)
            pb.append({k: v.numpy().copy() for k, (_, v) in boundary.persistent_arrays().items()})
        results.append((sim.read_log(30)[:, 0, :], sim.state.x64.numpy(), pb))
    (log1, x1, pb1), (log2, x2, pb2) = results
    assert max(np.abs(v).max() for step in pb1 for v in step.values()) > 0  # the rows carried pressure
    np.testing.assert_array_equal(log1, log2)
    np.testing.assert_array_equal(x1, x2)
    for step1, step2 in zip(pb1, pb2, strict=True):
        for k in step1:
            np.testing.assert_array_equal(step1[k], step2[k])
