"""Time one simulation step (steps/s, particle-steps/s, solver iterations) for solver x boundary
combinations at several scene sizes, with and without graph capture, side by side in one process.

    python benchmarks/bench_step.py --device cuda:0 --sizes bulk,dambreak --steps 300 --out results.json

Each case: build, compile and capture (excluded from timing), run ``--warmup`` steps, then time
``--steps`` steps between two device synchronisations. Prints a Markdown table and writes JSON with the
device name, Warp version and date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import time

import numpy as np
import warp as wp

import sphbench
import sphbench.core  # noqa: F401  (quiet Warp)
from sphbench.config import NumericsConfig, PhysicsConfig
from sphbench.core.simulation import Simulation
from sphbench.registry import Registry
from sphbench.scene import Scene, cubic_lattice, sample_open_box


def resting_block(n_target: int, n_side: int, physics: PhysicsConfig, gap: float = 0.15) -> Scene:
    """A block of ``n_target`` particles, ``n_side`` x ``n_side`` per layer, in an open box."""
    dx = physics.fluid_spacing
    layers = int(np.ceil(n_target / (n_side * n_side)))
    side = 2 * gap + (n_side - 1) * dx
    height = 2 * gap + layers * dx + 1.0
    fluid = cubic_lattice((gap, gap, gap), (n_side, n_side, layers), dx)[:n_target]
    box = sample_open_box((0, 0, 0), (side, side, height), physics.boundary_spacing)
    h = physics.support_radius
    return Scene(fluid, np.zeros_like(fluid), box, np.full(3, -h), np.array([side + h, side + h, height + h]))


SIZES = {
    # the no_motion_bulk column's size
    "bulk": lambda ph: resting_block(1478, 7, ph),
    # the dam break's particle count (experiments.md: 113189) as one resting block
    "dambreak": lambda ph: resting_block(113189, 40, ph),
    # the size of shared/gpu/README.md's second reference figure
    "million": lambda ph: resting_block(1_000_000, 100, ph),
}


def iteration_stats(sim: Simulation, log: np.ndarray) -> dict[str, tuple[float, int]]:
    """Mean and max solver iterations per step, per solve, from the step log."""
    cols = {n: log[:, i] for i, n in enumerate(sim.log_names)}
    return {k: (float(v.mean()), int(v.max())) for k, v in cols.items() if k.endswith("_iterations")}


def time_case(size: str, solver: str, boundary: str, graph: str, device: str, steps: int, warmup: int,
              registry: Registry) -> dict:
    physics = PhysicsConfig()
    scene = SIZES[size](physics)
    solver_cls = registry.load("solvers", solver)
    boundary_cls = registry.load("boundaries", boundary)
    # "on" is asked as "auto": a failed capture then falls back to eager launches and is reported
    # (graph_error) instead of ending the whole sweep.
    numerics = NumericsConfig(graph="auto" if graph == "on" else graph, log_interval=max(steps, warmup, 1))
    sim = Simulation(scene, physics, numerics, solver_cls(), boundary_cls(), device)
    t0 = time.perf_counter()
    sim.prepare()
    sim.reset_log()
    sim.step(warmup)
    sim.read_log(warmup)
    prep = time.perf_counter() - t0
    sim.reset_log()
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    sim.step(steps)
    wp.synchronize_device(sim.device)
    elapsed = time.perf_counter() - t0
    log = sim.read_log(steps)
    return {
        "size": size, "n_fluid": scene.n_fluid, "n_boundary": scene.n_boundary, "solver": solver,
        "boundary": boundary, "graph": "captured" if sim.graph is not None else "eager",
        "graph_error": sim.graph_error,
        "steps": steps, "seconds": elapsed, "ms_per_step": 1e3 * elapsed / steps,
        "steps_per_s": steps / elapsed, "mparticle_steps_per_s": scene.n_fluid * steps / elapsed / 1e6,
        "iterations": iteration_stats(sim, log), "prepare_s": prep, "finite": bool(np.isfinite(log).all()),
    }


class SectionTimer:
    """Wraps callables with device-synchronised wall clocks (eager runs only: it adds syncs)."""

    def __init__(self, device) -> None:
        self.device = device
        self.totals: dict[str, float] = {}
        self._depth: list[str] = []

    def wrap(self, name: str, fn):
        def timed(*args, **kwargs):
            wp.synchronize_device(self.device)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                wp.synchronize_device(self.device)
                self.totals[name] = self.totals.get(name, 0.0) + time.perf_counter() - t0

        return timed


def _timed_sections(sim: Simulation, wrap) -> None:
    """Route the step's parts through ``wrap(category, fn)``: neighbour search, boundary hooks,
    non-pressure forces and the solver (whose own time is what remains after the nested parts)."""
    sim.neighbors.build = wrap("neighbors", sim.neighbors.build)
    for hook in ("begin_step", "begin_solve", "update_pressure"):
        setattr(sim.boundary, hook, wrap("boundary", getattr(sim.boundary, hook)))
    sim.forces.apply = wrap("forces", sim.forces.apply)
    sim.solver.step = wrap("solver", sim.solver.step)


def _split_sim(size: str, solver: str, boundary: str, device: str, warmup: int, steps: int,
               registry: Registry) -> tuple[Simulation, Scene]:
    physics = PhysicsConfig()
    scene = SIZES[size](physics)
    sim = Simulation(scene, physics, NumericsConfig(graph="off", log_interval=max(steps, warmup, 1)),
                     registry.load("solvers", solver)(), registry.load("boundaries", boundary)(), device)
    sim.step(warmup)
    wp.synchronize_device(sim.device)
    sim.reset_log()
    return sim, scene


def _split_result(sim: Simulation, scene: Scene, size: str, solver: str, boundary: str, method: str,
                  steps: int, wall_s: float, parts_ms: dict[str, float]) -> dict:
    """One split row; ``parts_ms`` holds each part's own (exclusive) time per step [ms]."""
    row = {"size": size, "n_fluid": scene.n_fluid, "solver": solver, "boundary": boundary, "method": method,
           "iterations": iteration_stats(sim, sim.read_log(steps)), "ms_total_synced": 1e3 * wall_s / steps}
    for key, part in (("neighbors", "neighbors"), ("boundary", "boundary"), ("forces", "forces"),
                      ("pressure_solve", "solver"), ("other", "other")):
        row[f"ms_{key}"] = parts_ms.get(part, 0.0)
    return row


def time_split(size: str, solver: str, boundary: str, device: str, steps: int, warmup: int,
               registry: Registry) -> dict:
    """Per-step time split into neighbour search, boundary work, non-pressure forces and the rest of the
    pressure solve, measured eagerly with a synchronisation around each part (wall clock; used on the
    CPU, where every kernel runs synchronously anyway)."""
    sim, scene = _split_sim(size, solver, boundary, device, warmup, steps, registry)
    timer = SectionTimer(sim.device)
    _timed_sections(sim, timer.wrap)
    t0 = time.perf_counter()
    sim.step(steps)
    wp.synchronize_device(sim.device)
    total = time.perf_counter() - t0
    # the wall clocks nest (boundary hooks and forces run inside the solver): make them exclusive
    t = {k: 1e3 * v / steps for k, v in timer.totals.items()}
    solver_inclusive = t.get("solver", 0.0)
    t["solver"] = solver_inclusive - t.get("boundary", 0.0) - t.get("forces", 0.0)
    t["other"] = 1e3 * total / steps - t.get("neighbors", 0.0) - solver_inclusive
    return _split_result(sim, scene, size, solver, boundary, "synchronised wall clock per part", steps, total, t)


@wp.kernel
def phase_marker_kernel(tag: wp.array(dtype=wp.int32)):
    """Does nothing useful: its launches delimit the parts of a step in Warp's activity timing."""
    tag[0] = tag[0] + 1


class KernelPhaseTracker:
    """Attributes GPU activity (kernels, builtin kernels, memsets, copies, as timed by
    ``wp.timing_begin``) to the part of the step that launched it, without adding any host
    synchronisation: every change of part launches a marker kernel and notes the new part on the host;
    the timing results come back in launch order, so the markers cut them into parts."""

    MARKER = "phase_marker_kernel"

    def __init__(self, device) -> None:
        self.device = device
        self._tag = wp.zeros(1, dtype=wp.int32, device=device)
        self._stack = ["other"]
        self.sequence: list[str] = []  # the part that starts at each marker

    def _mark(self) -> None:
        wp.launch(phase_marker_kernel, 1, inputs=[self._tag], device=self.device)
        self.sequence.append(self._stack[-1])

    def wrap(self, name: str, fn):
        def tracked(*args, **kwargs):
            self._stack.append(name)
            self._mark()
            try:
                return fn(*args, **kwargs)
            finally:
                self._stack.pop()
                self._mark()

        return tracked


def split_by_markers(results: list, sequence: list[str], marker: str = KernelPhaseTracker.MARKER) -> dict[str, float]:
    """Sum ``elapsed`` (ms) of timing results per part; ``sequence[k]`` is the part after the k-th marker.
    Activity before the first marker counts as "other"."""
    totals: dict[str, float] = {}
    part, k = "other", 0
    for r in results:
        if marker in r.name:
            if k >= len(sequence):
                raise ValueError("more markers in the timing results than were launched")
            part = sequence[k]
            k += 1
            continue
        totals[part] = totals.get(part, 0.0) + r.elapsed
    if k != len(sequence):
        raise ValueError(f"{len(sequence) - k} markers missing from the timing results")
    return totals


def time_split_kernels(size: str, solver: str, boundary: str, device: str, steps: int, warmup: int,
                       registry: Registry) -> dict:
    """Per-step GPU time of each part (CUDA only): the summed device time of the activities each part
    launched, from Warp's activity timing, eager launches with no added synchronisation. Idle gaps
    (launch latency, the eager convergence loop's flag reads) belong to no part; ``ms_busy`` is the sum."""
    sim, scene = _split_sim(size, solver, boundary, device, warmup, steps, registry)
    tracker = KernelPhaseTracker(sim.device)
    _timed_sections(sim, tracker.wrap)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    t0 = time.perf_counter()
    sim.step(steps)
    results = wp.timing_end()
    wall = time.perf_counter() - t0
    t = {k: v / steps for k, v in split_by_markers(results, tracker.sequence).items()}
    row = _split_result(sim, scene, size, solver, boundary, "GPU activity time per part (wp.timing_begin)", steps,
                        wall, t)
    row["ms_busy"] = sum(t.values())
    return row


def _iters(r: dict) -> str:
    return ", ".join(f"{k.split('_')[0]} {m:.1f}/{x}" for k, (m, x) in r["iterations"].items())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--sizes", default="bulk,dambreak")
    ap.add_argument("--solvers", default="iisph,dfsph")
    ap.add_argument("--boundaries", default="pm,pb,mls")
    ap.add_argument("--graph", default="on,off", help="graph modes to compare: on, off or both")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=50)
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--split", action="store_true", help="also measure the per-part time split (eager, synced)")
    ap.add_argument("--split-sizes", default=None, help="sizes for the split (default: --sizes)")
    args = ap.parse_args()
    from sphbench.core.simulation import resolve_device

    device = resolve_device(args.device)
    registry = Registry()
    results = []
    for size in args.sizes.split(","):
        for solver in args.solvers.split(","):
            for boundary in args.boundaries.split(","):
                for graph in args.graph.split(","):
                    try:
                        r = time_case(size, solver, boundary, graph, device, args.steps, args.warmup, registry)
                    except Exception as exc:  # one broken case must not end the sweep
                        print(f"FAILED {size} {solver}+{boundary} graph={graph}: {type(exc).__name__}: {exc}",
                              flush=True)
                        continue
                    results.append(r)
                    print(json.dumps(r), flush=True)
    splits = []
    if args.split:
        split = time_split_kernels if wp.get_device(device).is_cuda else time_split
        for size in (args.split_sizes or args.sizes).split(","):
            for solver in args.solvers.split(","):
                for boundary in args.boundaries.split(","):
                    try:
                        # the same timed window as the cases above
                        r = split(size, solver, boundary, device, args.steps, args.warmup, registry)
                    except Exception as exc:
                        print(f"FAILED split {size} {solver}+{boundary}: {type(exc).__name__}: {exc}", flush=True)
                        continue
                    splits.append(r)
                    print(json.dumps(r), flush=True)
    dev = wp.get_device(device)
    meta = {"device": device, "device_name": dev.name, "warp": wp.config.version, "sphbench": sphbench.__version__,
            "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")}
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"meta": meta, "results": results, "splits": splits}, f, indent=2)
    print(f"\n{meta['device_name']} ({device}), Warp {meta['warp']}, {meta['date']}\n")
    print("| particles | method | graph | ms/step | steps/s | M particle-steps/s | iterations (mean/max) |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['n_fluid']:,} | {r['boundary'].upper()}+{r['solver'].upper()} | {r['graph']} | "
              f"{r['ms_per_step']:.3f} | {r['steps_per_s']:.0f} | {r['mparticle_steps_per_s']:.2f} | {_iters(r)} |")
    for r in results:
        if r.get("graph_error"):
            print(f"capture failed for {r['boundary']}+{r['solver']} ({r['n_fluid']:,}): {r['graph_error']}")
    if splits:
        print(f"\nsplit: {splits[0]['method']}, ms per step")
        print("\n| particles | method | eager wall ms/step | busy | neighbours | boundary | non-pressure "
              "| pressure solve | other | iterations (mean/max) |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in splits:
            busy = f"{r['ms_busy']:.3f}" if "ms_busy" in r else "-"
            print(f"| {r['n_fluid']:,} | {r['boundary'].upper()}+{r['solver'].upper()} | {r['ms_total_synced']:.3f} | "
                  f"{busy} | {r['ms_neighbors']:.3f} | {r['ms_boundary']:.3f} | {r['ms_forces']:.3f} | "
                  f"{r['ms_pressure_solve']:.3f} | {r['ms_other']:.3f} | {_iters(r)} |")


if __name__ == "__main__":
    main()
