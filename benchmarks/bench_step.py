"""Time one simulation step (steps/s, particle-steps/s, solver iterations) for solver x boundary
combinations at several scene sizes, with and without graph capture, side by side in one process.

    python benchmarks/bench_step.py --device cuda:0 --sizes bulk,dambreak --steps 300 --out results.json
    python benchmarks/bench_step.py --device cuda:0 --sizes collapse --graph on --out collapse.json

Sizes: resting blocks in open boxes (``bulk``, ``dambreak``, ``million``; a block settling from its
lattice) and the dam-break collapse of ``benchmarks/dambreak.py`` (``collapse_small``, ``collapse``,
``collapse_large``, and ``--radius R`` for any radius), each collapse with its own physics (h = 4 r,
boundary grid 1.6 r, surface tension off) and tolerances (0.01 % / 0.1 %).

Variants side by side: ``--behaviour`` (solver settings), ``--lanes`` and ``--error-sum`` (numerics),
``--order`` (particles numbered as the scene made them, or in cell order: sphbench.ordering).

Each case: build, compile and capture (excluded from timing), run ``--warmup`` steps, then time
``--steps`` steps between two device synchronisations. Defaults: a resting block warms up 50 steps and
times 200; a collapse warms up 10 and times steps 11-300 (290 steps), from the block's release. Prints a
Markdown table and writes JSON with the device name, Warp version, CPU, command and date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
import time
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

import sphbench
import sphbench.core  # noqa: F401  (quiet Warp)
from sphbench.config import NumericsConfig, PhysicsConfig, format_validation_error
from sphbench.core import launches, regions
from sphbench.core.simulation import Simulation
from sphbench.ordering import cell_ordered
from sphbench.registry import Registry
from sphbench.scene import Scene, cubic_lattice, sample_open_box

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import dambreak  # noqa: E402  (benchmarks/dambreak.py, next to this script)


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
    # a few particles: for the tests of this script, not for timing
    "tiny": lambda ph: resting_block(27, 3, ph),
    # the no_motion_bulk column's size
    "bulk": lambda ph: resting_block(1478, 7, ph),
    # the dam break's particle count (Akhunov et al. 2023, corner_bulk: 113189) as one resting block
    "dambreak": lambda ph: resting_block(113189, 40, ph),
    # the size of shared/gpu/README.md's second reference figure
    "million": lambda ph: resting_block(1_000_000, 100, ph),
}


@dataclass(frozen=True)
class Case:
    """One benchmark size: its scene, its physics and its default warm-up and timed steps."""

    scene: Scene
    physics: PhysicsConfig
    kind: str  # "resting_block" or "dambreak_collapse"
    warmup: int
    steps: int
    radius: float


#: the dam-break collapse sizes (benchmarks/dambreak.py), name -> particle radius [m]
COLLAPSE_SIZES = dict(dambreak.RADII)
#: the collapse's defaults: warm up with the first 10 steps, time steps 11-300
COLLAPSE_WARMUP, COLLAPSE_STEPS = 10, 290
RESTING_WARMUP, RESTING_STEPS = 50, 200


def radius_size_name(radius: float) -> str:
    """The size name under which ``--radius R`` runs the collapse at radius R [m]."""
    return f"collapse_r{radius:g}"


#: particle numbering to compare: the scene's own (lattice and sampling order) or cell order
#: (sphbench.ordering: a Morton curve of support-radius cells)
ORDERS = ("scene", "cells")


def build_case(size: str, radii: dict[str, float] | None = None, order: str = "scene") -> Case:
    """The scene and physics of a size name (``radii`` adds collapse sizes, name -> radius), its
    particles numbered in ``order`` (ORDERS)."""
    if order not in ORDERS:
        raise ValueError(f"unknown particle order {order!r}; allowed: {', '.join(ORDERS)}")
    radii = {**COLLAPSE_SIZES, **(radii or {})}
    if size in radii:
        scene, physics = dambreak.dambreak_scene(radii[size])
        case = Case(scene, physics, "dambreak_collapse", COLLAPSE_WARMUP, COLLAPSE_STEPS, radii[size])
    elif size in SIZES:
        physics = PhysicsConfig()
        case = Case(
            SIZES[size](physics), physics, "resting_block", RESTING_WARMUP, RESTING_STEPS, physics.particle_radius
        )
    else:
        raise ValueError(f"unknown size {size!r}; known: {', '.join([*SIZES, *radii])}")
    if order == "cells":
        case = replace(case, scene=cell_ordered(case.scene, case.physics.support_radius)[0])
    return case


#: the solver and boundary settings of sphbench 0.1 (before steady-pressure solves), to time the cost of
#: the new defaults side by side: DFSPH's kappa increments without warm start, SPlisHSPlasH's minimum
#: iterations (2 density, 1 divergence), MLS with the diagonal factor 1
LEGACY = {
    "dfsph": {"formulation": "kappa", "warm_start": False, "density_min_iterations": 2, "divergence_min_iterations": 1},
    "iisph": {"min_iterations": 2},
    "mls": {"diagonal_factor": 1},
}
#: IISPH stopping on the signed error of the particles with pressure, at least 2 sweeps
SIGNED_ERROR = {"iisph": {"error": "signed_pressurized", "min_iterations": 2}}
#: SPlisHSPlasH's IISPH stopping rule exactly (the signed error times 1 - omega, at least 2 sweeps), to
#: compare iteration counts with it
SPLISHSPLASH_ERROR = {"iisph": {"error": "splishsplash", "min_iterations": 2}}
SETTINGS = {"default": {}, "legacy": LEGACY, "signed_error": SIGNED_ERROR, "splishsplash_error": SPLISHSPLASH_ERROR}


def make_solver(solver_cls, case: Case, behaviour: str = "default"):
    """A collapse sets the benchmark's tolerances explicitly; a resting block uses the solver's defaults;
    ``behaviour`` names settings applied on top (SETTINGS)."""
    values = dambreak.solver_config(solver_cls).model_dump() if case.kind == "dambreak_collapse" else {}
    values.update(SETTINGS[behaviour].get(solver_cls.name, {}))
    return solver_cls(solver_cls.Config(**values))


def make_boundary(boundary_cls, behaviour: str = "default"):
    return boundary_cls(boundary_cls.Config(**SETTINGS[behaviour].get(boundary_cls.name, {})))


def density_error_stats(sim: Simulation, log: np.ndarray, tolerance: float | None = None) -> dict[str, float]:
    """The measured density error over the timed steps: mean and maximum of the per-step mean, and the
    largest per-particle value (sphbench's log: max(rho - rho0, 0) / rho0 by summation at the step's
    start) [-]; with the solver's ``tolerance``, the fraction of steps whose mean is above it (the solver
    stops on its predicted error, which the next summation need not reproduce)."""
    cols = {n: log[:, i] for i, n in enumerate(sim.log_names)}
    out: dict[str, float] = {}
    if "density_error_mean" in cols:
        out["mean_of_mean"] = float(cols["density_error_mean"].mean())
        out["max_of_mean"] = float(cols["density_error_mean"].max())
        if tolerance is not None:
            out["tolerance"] = tolerance
            out["steps_over_tolerance"] = float((cols["density_error_mean"] > tolerance).mean())
    if "density_error_max" in cols:
        out["max"] = float(cols["density_error_max"].max())
    return out


def last_step_stats(sim: Simulation, log: np.ndarray) -> dict[str, float]:
    """Mean and largest speed at the last timed step [m/s]: to compare the flow with another code's."""
    row = dict(zip(sim.log_names, log[-1], strict=True))
    return {k: float(row[k]) for k in ("v_avg", "v_max") if k in row}


def iteration_stats(sim: Simulation, log: np.ndarray) -> dict[str, tuple[float, int]]:
    """Mean and max solver iterations per step, per solve, from the step log."""
    cols = {n: log[:, i] for i, n in enumerate(sim.log_names)}
    return {k: (float(v.mean()), int(v.max())) for k, v in cols.items() if k.endswith("_iterations")}


def time_case(
    size: str,
    solver: str,
    boundary: str,
    graph: str,
    device: str,
    steps: int | None,
    warmup: int | None,
    registry: Registry,
    radii: dict[str, float] | None = None,
    behaviour: str = "default",
    lanes: int = 1,
    error_sum: str = "strided",
    order: str = "scene",
) -> dict:
    case = build_case(size, radii, order)
    scene, physics = case.scene, case.physics
    steps = case.steps if steps is None else steps
    warmup = case.warmup if warmup is None else warmup
    solver_cls = registry.load("solvers", solver)
    boundary_cls = registry.load("boundaries", boundary)
    # "on" is asked as "auto": a failed capture then falls back to eager launches and is reported
    # (graph_error) instead of ending the whole sweep.
    numerics = NumericsConfig(
        graph="auto" if graph == "on" else graph, log_interval=max(steps, warmup, 1), lanes=lanes, error_sum=error_sum
    )
    solver_obj = make_solver(solver_cls, case, behaviour)
    sim = Simulation(scene, physics, numerics, solver_obj, make_boundary(boundary_cls, behaviour), device)
    t0 = time.perf_counter()
    # launches are counted while capturing (one step, loop bodies once) or over the eager warm-up steps,
    # never in the timed window
    sim.start_counting()
    sim.prepare()
    sim.reset_log()
    sim.step(warmup)
    sim.read_log(warmup)
    counter, counted = sim.stop_counting()
    prep = time.perf_counter() - t0
    sim.reset_log()
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    sim.step(steps)
    wp.synchronize_device(sim.device)
    elapsed = time.perf_counter() - t0
    log = sim.read_log(steps)[:, 0, :]  # one world
    iters = iteration_stats(sim, log)
    counts = (
        launches.summary(
            counter, counted, {k.removesuffix("_iterations"): m for k, (m, _) in iters.items()}, sim.graph is not None
        )
        if counter is not None and counted
        else None
    )
    gpu_mem = None
    if sim.device.is_cuda:  # the mempool's high-water mark: what this case's arrays and graph needed
        try:
            gpu_mem = int(wp.get_mempool_used_mem_high(sim.device))
        except Exception:
            gpu_mem = None
    return {
        "gpu_memory_high_bytes": gpu_mem,
        "size": size,
        "n_fluid": scene.n_fluid,
        "n_boundary": scene.n_boundary,
        "solver": solver,
        "boundary": boundary,
        "graph": "captured" if sim.graph is not None else "eager",
        "graph_error": sim.graph_error,
        "behaviour": behaviour,
        "lanes": lanes,
        "error_sum": error_sum,
        "order": order,
        "steps": steps,
        "seconds": elapsed,
        "ms_per_step": 1e3 * elapsed / steps,
        "steps_per_s": steps / elapsed,
        "mparticle_steps_per_s": scene.n_fluid * steps / elapsed / 1e6,
        "iterations": iters,
        "prepare_s": prep,
        "finite": bool(np.isfinite(log).all()),
        # added with the dam-break collapse (issue 12); the fields above keep their names and meaning
        "scene": case.kind,
        "particle_radius": case.radius,
        "support_radius": physics.support_radius,
        "boundary_spacing": physics.boundary_spacing,
        "time_step": physics.time_step,
        "surface_tension": physics.surface_tension,
        "viscosity": physics.viscosity,
        "warmup": warmup,
        "timed_steps": [warmup + 1, warmup + steps],
        "density_error": density_error_stats(sim, log, solver_obj.convergence_limits().get("density", (None,))[0]),
        "neighbor_overflow": int(sim.neighbor_overflow().max()),
        "last_step": last_step_stats(sim, log),
        "solver_config": solver_obj.config.model_dump(mode="json"),
        # added with issue 27: kernel launches per timed step (scaled to its sweeps) and per checked sweep
        "launches_per_step": counts["per_step"]["kernels"] if counts else None,
        "launches_per_sweep": counts["kernels_per_sweep"] if counts else None,
        "launch_counts": counts,
    }


def _split_sim(
    size: str,
    solver: str,
    boundary: str,
    device: str,
    warmup: int,
    steps: int,
    registry: Registry,
    radii: dict[str, float] | None = None,
    lanes: int = 1,
    error_sum: str = "strided",
    order: str = "scene",
) -> tuple[Simulation, Scene]:
    case = build_case(size, radii, order)
    scene, physics = case.scene, case.physics
    sim = Simulation(
        scene,
        physics,
        NumericsConfig(graph="off", log_interval=max(steps, warmup, 1), lanes=lanes, error_sum=error_sum),
        make_solver(registry.load("solvers", solver), case),
        registry.load("boundaries", boundary)(),
        device,
    )
    sim.step(warmup)
    wp.synchronize_device(sim.device)
    sim.reset_log()
    return sim, scene


#: the split's columns: the step parts of sphbench.core.regions, then what no part covers
SPLIT_PARTS = (*regions.PARTS, "other")


def _split_result(
    sim: Simulation,
    scene: Scene,
    size: str,
    solver: str,
    boundary: str,
    method: str,
    steps: int,
    wall_s: float,
    parts_ms: dict[str, float],
) -> dict:
    """One split row; ``parts_ms`` holds each part's own (exclusive) time per step [ms]."""
    row = {
        "size": size,
        "n_fluid": scene.n_fluid,
        "solver": solver,
        "boundary": boundary,
        "method": method,
        "iterations": iteration_stats(sim, sim.read_log(steps)[:, 0, :]),
        "ms_total_synced": 1e3 * wall_s / steps,
    }
    for name in SPLIT_PARTS:
        row[f"ms_{name}"] = parts_ms.get(name, 0.0)
    return row


def time_split(
    size: str,
    solver: str,
    boundary: str,
    device: str,
    steps: int,
    warmup: int,
    registry: Registry,
    radii: dict[str, float] | None = None,
    lanes: int = 1,
    error_sum: str = "strided",
    order: str = "scene",
) -> dict:
    """Per-step time split into the step driver's named parts (sphbench.core.regions: neighbour search,
    densities, boundary hooks, non-pressure forces, the rest of the pressure solve, integration, probes),
    measured eagerly with a synchronisation around each part (wall clock; used on the CPU, where every
    kernel runs synchronously anyway). Each part's time is its own (exclusive of nested parts); "other" is
    the rest of the synchronised total."""
    sim, scene = _split_sim(size, solver, boundary, device, warmup, steps, registry, radii, lanes, error_sum, order)
    with regions.timing(sim.device) as timer:
        wp.synchronize_device(sim.device)
        t0 = time.perf_counter()
        sim.step(steps)
        wp.synchronize_device(sim.device)
        total = time.perf_counter() - t0
    t = {k: 1e3 * v / steps for k, v in timer.seconds.items()}
    t["other"] = 1e3 * total / steps - sum(t.values())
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

    def enter(self, name: str) -> None:
        """A step part begins (sphbench.core.regions listener)."""
        self._stack.append(name)
        self._mark()

    def leave(self) -> None:
        self._stack.pop()
        self._mark()

    def wrap(self, name: str, fn):
        def tracked(*args, **kwargs):
            self.enter(name)
            try:
                return fn(*args, **kwargs)
            finally:
                self.leave()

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


def time_split_kernels(
    size: str,
    solver: str,
    boundary: str,
    device: str,
    steps: int,
    warmup: int,
    registry: Registry,
    radii: dict[str, float] | None = None,
    lanes: int = 1,
    error_sum: str = "strided",
    order: str = "scene",
) -> dict:
    """Per-step GPU time of each part (CUDA only): the summed device time of the activities each part
    launched, from Warp's activity timing, eager launches with no added synchronisation. Idle gaps
    (launch latency, the eager convergence loop's flag reads) belong to no part; ``ms_busy`` is the sum."""
    sim, scene = _split_sim(size, solver, boundary, device, warmup, steps, registry, radii, lanes, error_sum, order)
    tracker = KernelPhaseTracker(sim.device)
    with regions.listening(tracker):
        wp.timing_begin(cuda_filter=wp.TIMING_ALL)
        t0 = time.perf_counter()
        sim.step(steps)
        results = wp.timing_end()
        wall = time.perf_counter() - t0
    t = {k: v / steps for k, v in split_by_markers(results, tracker.sequence).items()}
    row = _split_result(
        sim, scene, size, solver, boundary, "GPU activity time per part (wp.timing_begin)", steps, wall, t
    )
    row["ms_busy"] = sum(t.values())
    row["kernels"] = per_kernel(results, steps)
    return row


def per_kernel(results: list, steps: int, marker: str = KernelPhaseTracker.MARKER) -> dict[str, list[float]]:
    """Device time and launches per step of each activity name (the markers left out), largest first:
    name -> [ms per step, launches per step]."""
    acc: dict[str, list[float]] = {}
    for r in results:
        if marker in r.name:
            continue
        e = acc.setdefault(r.name, [0.0, 0.0])
        e[0] += r.elapsed / steps
        e[1] += 1.0 / steps
    return dict(sorted(acc.items(), key=lambda kv: -kv[1][0]))


#: the split table's column headings
SPLIT_HEADINGS = {
    "neighbors": "neighbours",
    "density": "densities",
    "boundary": "boundary",
    "forces": "non-pressure",
    "pressure_solve": "pressure solve",
    "integrate": "integrate",
    "probes": "probes",
    "other": "other",
}


def _launches(r: dict) -> str:
    """Kernel launches per step | per checked sweep of each solve, or '-' where not counted."""
    if r.get("launches_per_step") is None:
        return "- | -"
    sweeps = ", ".join(f"{k} {v}" for k, v in (r.get("launches_per_sweep") or {}).items()) or "-"
    return f"{r['launches_per_step']:.1f} | {sweeps}"


def _iters(r: dict) -> str:
    return ", ".join(f"{k.split('_')[0]} {m:.1f}/{x}" for k, (m, x) in r["iterations"].items())


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _parse_radii(text: str | None) -> dict[str, float]:
    """``--radius 0.02,0.015`` -> {"collapse_r0.02": 0.02, ...}; bad values are errors before any work."""
    radii: dict[str, float] = {}
    for item in (text or "").split(","):
        if not item.strip():
            continue
        try:
            r = float(item)
            dambreak.check_radius(r)
        except ValueError as exc:
            raise SystemExit(f"error: --radius {item!r}: {exc}") from None
        radii[radius_size_name(r)] = r
    return radii


def _write_json_atomically(path: str, data: dict) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)


def _density_error(r: dict) -> str:
    d = r.get("density_error") or {}
    if "mean_of_mean" not in d:
        return "-"
    over = f" ({100 * d['steps_over_tolerance']:.0f} % of steps over)" if "steps_over_tolerance" in d else ""
    return f"{100 * d['mean_of_mean']:.4f}/{100 * d['max_of_mean']:.4f}{over}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--sizes", default="bulk,dambreak", help=f"comma-separated: {', '.join([*SIZES, *COLLAPSE_SIZES])}")
    ap.add_argument(
        "--radius",
        default=None,
        help="also run the dam-break collapse at these particle radii [m], comma-separated (size name collapse_r<R>)",
    )
    ap.add_argument("--solvers", default="iisph,dfsph")
    ap.add_argument("--boundaries", default="pm,pb,mls")
    ap.add_argument("--graph", default="on,off", help="graph modes to compare: on, off or both")
    ap.add_argument(
        "--behaviour",
        default="default",
        help="solver settings to compare, comma-separated: default, legacy (sphbench 0.1's), "
        "signed_error (IISPH stopping on the signed error of the pressurized particles), "
        "splishsplash_error (IISPH with SPlisHSPlasH's stopping error exactly)",
    )
    ap.add_argument(
        "--lanes",
        default="1",
        help="threads per particle in the pressure sweeps (numerics.lanes) to compare: 1, 32, 64",
    )
    ap.add_argument(
        "--error-sum",
        default="strided",
        help="how a sweep's error is summed (numerics.error_sum) to compare: strided, blocks",
    )
    ap.add_argument(
        "--order",
        default="scene",
        help="particle numbering to compare: scene (the scene's own), cells (Morton order of "
        "support-radius cells, sphbench.ordering)",
    )
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help=f"timed steps (default: {RESTING_STEPS} for a resting block, {COLLAPSE_STEPS} for a collapse)",
    )
    ap.add_argument(
        "--warmup",
        type=int,
        default=None,
        help=f"untimed steps first (default: {RESTING_WARMUP} resting, {COLLAPSE_WARMUP} collapse)",
    )
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument("--split", action="store_true", help="also measure the per-part time split (eager, synced)")
    ap.add_argument("--split-sizes", default=None, help="sizes for the split (default: --sizes)")
    args = ap.parse_args()
    radii = _parse_radii(args.radius)
    sizes = [s for s in args.sizes.split(",") if s] + [n for n in radii if n not in args.sizes.split(",")]
    split_sizes = [s for s in (args.split_sizes or ",".join(sizes)).split(",") if s]
    known = {*SIZES, *COLLAPSE_SIZES, *radii}
    unknown = [s for s in {*sizes, *split_sizes} if s not in known]
    if unknown:
        ap.error(f"unknown size(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(known))}")
    try:  # NumericsConfig names the field, the value and what is allowed
        lanes_list = [int(v) for v in args.lanes.split(",")]
        error_sums = args.error_sum.split(",")
        for v in lanes_list:
            NumericsConfig(lanes=v)
        for v in error_sums:
            NumericsConfig(error_sum=v)
    except ValueError as exc:
        ap.error(
            f"--lanes {args.lanes!r} / --error-sum {args.error_sum!r}: {format_validation_error(exc)}"
            if hasattr(exc, "errors")
            else f"--lanes {args.lanes!r}: not a list of integers"
        )
    orders = args.order.split(",")
    if any(o not in ORDERS for o in orders):
        ap.error(f"--order {args.order!r}: allowed: {', '.join(ORDERS)}")
    variants = [(lanes, es, o) for lanes in lanes_list for es in error_sums for o in orders]
    for name, value in (("--steps", args.steps), ("--warmup", args.warmup)):
        if value is not None and value < (1 if name == "--steps" else 0):
            ap.error(f"{name} must be {'at least 1' if name == '--steps' else 'non-negative'}, got {value}")
    from sphbench.core.simulation import resolve_device

    device = resolve_device(args.device)
    registry = Registry()
    results = []
    for size in sizes:
        for solver in args.solvers.split(","):
            for boundary in args.boundaries.split(","):
                for graph in args.graph.split(","):
                    for behaviour in args.behaviour.split(","):
                        for lanes, error_sum, order in variants:
                            try:
                                r = time_case(
                                    size,
                                    solver,
                                    boundary,
                                    graph,
                                    device,
                                    args.steps,
                                    args.warmup,
                                    registry,
                                    radii,
                                    behaviour,
                                    lanes,
                                    error_sum,
                                    order,
                                )
                            except Exception as exc:  # one broken case must not end the sweep
                                print(
                                    f"FAILED {size} {solver}+{boundary} graph={graph} {behaviour} lanes={lanes} "
                                    f"error_sum={error_sum} order={order}: {type(exc).__name__}: {exc}",
                                    flush=True,
                                )
                                continue
                            results.append(r)
                            print(json.dumps(r), flush=True)
    splits = []
    if args.split:
        split = time_split_kernels if wp.get_device(device).is_cuda else time_split
        for size in split_sizes:
            default = build_case(size, radii)
            steps = default.steps if args.steps is None else args.steps
            warmup = default.warmup if args.warmup is None else args.warmup
            for solver in args.solvers.split(","):
                cases = [(b, v) for b in args.boundaries.split(",") for v in variants]
                for boundary, (lanes, error_sum, order) in cases:
                    try:
                        # the same timed window as the cases above
                        r = split(
                            size, solver, boundary, device, steps, warmup, registry, radii, lanes, error_sum, order
                        )
                    except Exception as exc:
                        print(
                            f"FAILED split {size} {solver}+{boundary} lanes={lanes} error_sum={error_sum} "
                            f"order={order}: {type(exc).__name__}: {exc}",
                            flush=True,
                        )
                        continue
                    r.update(timed_steps=[warmup + 1, warmup + steps], lanes=lanes, error_sum=error_sum, order=order)
                    splits.append(r)
                    print(json.dumps(r), flush=True)
    dev = wp.get_device(device)
    meta = {
        "device": device,
        "device_name": dev.name,
        "warp": wp.config.version,
        "sphbench": sphbench.__version__,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        # added with issue 12: the host, for side-by-side runs with CPU codes
        "host": platform.node(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        # Warp's CPU device runs a kernel's threads one after another on one core
        "cpu_threads_used": 1 if dev.is_cpu else None,
        "python": platform.python_version(),
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
    }
    if args.out:
        _write_json_atomically(args.out, {"meta": meta, "results": results, "splits": splits})
    print(f"\n{meta['device_name']} ({device}), Warp {meta['warp']}, {meta['date']}\n")
    print(
        "| particles | method | settings | graph | ms/step | steps/s | M particle-steps/s | iterations (mean/max) "
        "| density error % (mean/max of per-step mean) | launches/step | launches/sweep |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['n_fluid']:,} | {r['boundary'].upper()}+{r['solver'].upper()} | {r['behaviour']}"
            f"{'' if r.get('lanes', 1) == 1 else ', lanes ' + str(r['lanes'])}"
            f"{'' if r.get('error_sum', 'strided') == 'strided' else ', block error sum'}"
            f"{'' if r.get('order', 'scene') == 'scene' else ', cell order'} | {r['graph']} | "
            f"{r['ms_per_step']:.3f} | {r['steps_per_s']:.0f} | {r['mparticle_steps_per_s']:.2f} | {_iters(r)} | "
            f"{_density_error(r)} | {_launches(r)} |"
        )
    for r in results:
        if r.get("graph_error"):
            print(f"capture failed for {r['boundary']}+{r['solver']} ({r['n_fluid']:,}): {r['graph_error']}")
        if r.get("neighbor_overflow"):
            print(
                f"neighbour lists overflowed for {r['boundary']}+{r['solver']} ({r['n_fluid']:,}): "
                f"{r['neighbor_overflow']} entries dropped"
            )
    if splits:
        print(f"\nsplit: {splits[0]['method']}, ms per step")
        print(
            "\n| particles | method | eager wall ms/step | busy | "
            + " | ".join(SPLIT_HEADINGS[p] for p in SPLIT_PARTS)
            + " | iterations (mean/max) |"
        )
        print("|---|---|---|---|" + "---|" * len(SPLIT_PARTS) + "---|")
        for r in splits:
            busy = f"{r['ms_busy']:.3f}" if "ms_busy" in r else "-"
            order = "" if r.get("order", "scene") == "scene" else ", cell order"
            print(
                f"| {r['n_fluid']:,} | {r['boundary'].upper()}+{r['solver'].upper()}{order} | "
                f"{r['ms_total_synced']:.3f} | {busy} | "
                + " | ".join(f"{r.get('ms_' + p, 0.0):.3f}" for p in SPLIT_PARTS)
                + f" | {_iters(r)} |"
            )
        for r in splits:
            if r.get("kernels"):
                print(
                    f"\nper kernel, {r['boundary'].upper()}+{r['solver'].upper()} ({r['n_fluid']:,}, lanes "
                    f"{r.get('lanes', 1)}, error sum {r.get('error_sum', 'strided')}, "
                    f"order {r.get('order', 'scene')}): "
                    "us per step, launches per step, us per launch"
                )
                for name, (ms, n) in list(r["kernels"].items())[:18]:
                    print(f"  {1e3 * ms:9.1f} {n:7.1f} {1e3 * ms / max(n, 1e-9):8.1f}  {name[:90]}")


if __name__ == "__main__":
    main()
