"""SPlisHSPlasH (pysplishsplash, CPU/OpenMP) on the dam break of ``benchmarks/dambreak.py``: a peer run
to compare sphbench's step time with, on the same scene, tolerances and machine.

    OMP_NUM_THREADS=16 LD_PRELOAD=/lib/x86_64-linux-gnu/libGLdispatch.so.0 \\
        python benchmarks/splishsplash_dambreak.py --radius 0.0115 --methods dfsph,iisph --out peer.json

Each method runs in a child process of its own (SPlisHSPlasH keeps global state; a crash loses one
method, not the run). The child writes a JSON scene, initialises SPlisHSPlasH headless, checks that the
fluid it generated is sphbench's lattice (count and positions), runs ``--steps`` steps (300 by default)
and times each one with a host clock in SPlisHSPlasH's per-step callback; steps after the ``--warmup``
(10) are the timed ones: steps 11-300 of the collapse by default. Prints a table and writes JSON with
the per-step times, median and mean ms/step, M particle-steps/s, solver iterations per step, threads,
CPU model, versions and date. ``--write-scene FILE`` writes the scene only (needs no pysplishsplash).

The scene in SPlisHSPlasH's axes (its y points up): sphbench (x, y, z) maps to (x, z, -y), a rotation
by -90 degrees about x. Choices made to match sphbench (``benchmarks/dambreak.py``):

- simulationMethod 4 (DFSPH) or 3 (IISPH); min/max iterations 2/100 as sphbench's solvers; maxError
  0.01 (percent, mean density error) and DFSPH's maxErrorV 0.1 (percent, mean divergence error);
- cflMethod 0: the fixed 1 ms step; gravity 9.8 m/s^2; h = 4 r (SPlisHSPlasH's fixed choice);
- boundaryHandlingMethod 0 (Akinci et al. 2012 boundary particles); the tank is the wheel's own
  models/UnitBox.obj scaled to 4 x 3 x 1.5 m (isWall, mapInvert), sampled regularly on its triangles
  (samplingMode 1, spacing 1.5 r; sphbench samples a 1.6 r grid). The box is closed: its lid, 3 m up,
  is never reached by the fluid in the timed window;
- XSPH with coefficient 0.05 in the fluid and none at the boundary, viscosityMethod 0: the same
  velocity filter as sphbench's (a_i = -(alpha / dt) sum_j (m_j / rho_j)(v_i - v_j) W_ij), no other
  viscosity; surface tension, vorticity, drag and elasticity off;
- the FluidBlocks box is chosen so that SPlisHSPlasH's own block rule (denseMode 0: particles at
  start + 2r k, k = 1 .. round(L / 2r) - 1 per axis) yields exactly sphbench's positions; the child
  checks the generated particles against them;
- kernels: SPlisHSPlasH's own choice, read back and recorded (2.19.0 reports the precomputed cubic spline,
  4/4, for DFSPH's kernel and gradient, the cubic spline, 0/0, for IISPH's); ``--grad-kernel spiky`` sets
  the spiky gradient that sphbench's pressure solve uses (after initialisation: SPlisHSPlasH overrides a
  scene file's ``gradKernel``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import dambreak  # noqa: E402  (benchmarks/dambreak.py, next to this script)

#: SPlisHSPlasH's simulationMethod numbers
METHODS = {"dfsph": 4, "iisph": 3}
#: SPlisHSPlasH's gradKernel numbers (3D): 3 = spiky; "default" leaves its choice (precomputed cubic)
GRAD_KERNELS = {"default": None, "spiky": 3}
MIN_ITERATIONS, MAX_ITERATIONS = 2, 100
GRAVITY = 9.8  # [m/s^2], sphbench's PhysicsConfig default
#: the tank as the unit box [-0.5, 0.5]^3, scaled and moved, in SPlisHSPlasH's axes [m]
TANK_SCALE = (dambreak.TANK[0], dambreak.TANK[2], dambreak.TANK[1])
TANK_CENTRE = (0.5 * dambreak.TANK[0], 0.5 * dambreak.TANK[2], -0.5 * dambreak.TANK[1])
PRELOAD_HINT = (
    "pysplishsplash's import needs libGL and the X11 client libraries, and on some machines "
    "LD_PRELOAD=/lib/x86_64-linux-gnu/libGLdispatch.so.0 (see benchmarks/RESULTS.md)"
)


def to_splishsplash(p: np.ndarray) -> np.ndarray:
    """sphbench (x, y, z), z up -> SPlisHSPlasH (x, z, -y), y up [m]."""
    p = np.asarray(p, dtype=np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def fluid_block(radius: float) -> dict:
    """The FluidBlocks entry whose denseMode-0 lattice is exactly sphbench's (SPI axes) [m]."""
    lat = dambreak.lattice(radius)
    dx = lat.spacing
    start, end = [], []
    # SPlisHSPlasH's axes are sphbench's x, z and y, the last one mirrored
    for axis, sign in ((0, 1.0), (2, 1.0), (1, -1.0)):
        coords = sign * lat.axis(axis)
        lo = float(coords.min()) - dx  # first particle at start + 2r
        start.append(lo)
        end.append(lo + (lat.counts[axis] + 1) * dx)  # round(L / 2r) - 1 = n particles
    return {
        "id": "Fluid",
        "denseMode": 0,
        "start": start,
        "end": end,
        "translation": [0.0, 0.0, 0.0],
        "scale": [1.0, 1.0, 1.0],
    }


def block_positions(block: dict, radius: float) -> np.ndarray:
    """Positions SPlisHSPlasH generates for a denseMode-0 FluidBlocks entry (its rule, SPI axes) [m]."""
    if block.get("denseMode", 0) != 0:
        raise ValueError("only denseMode 0 is reproduced")
    dx = 2.0 * radius
    lo = np.asarray(block["scale"]) * np.asarray(block["start"]) + np.asarray(block["translation"])
    hi = np.asarray(block["scale"]) * np.asarray(block["end"]) + np.asarray(block["translation"])
    steps = [int(round((hi[k] - lo[k]) / dx)) - 1 for k in range(3)]
    axes = [lo[k] + dx + dx * np.arange(steps[k]) for k in range(3)]
    xx, yy, zz = np.meshgrid(*axes, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=1)


def scene_json(radius: float, method: str, unit_box: str, stop_at: float, max_error: float | None = None) -> dict:
    """The SPlisHSPlasH scene of the dam break at radius ``radius`` [m] for ``method`` (dfsph, iisph);
    ``max_error`` [-] replaces the density tolerance (SPlisHSPlasH's maxError, given in percent)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; known: {', '.join(METHODS)}")
    dambreak.check_radius(radius)
    tol_percent = 100.0 * (dambreak.DENSITY_TOLERANCE if max_error is None else max_error)
    config: dict = {
        "particleRadius": radius,
        "timeStepSize": dambreak.TIME_STEP,
        "cflMethod": 0,
        "simulationMethod": METHODS[method],
        "boundaryHandlingMethod": 0,
        "gravitation": [0.0, -GRAVITY, 0.0],
        "stopAt": stop_at,
        "enablePartioExport": False,
        "enableVTKExport": False,
        "enableStateExport": False,
        "DFSPH": {
            "minIterations": MIN_ITERATIONS,
            "maxIterations": MAX_ITERATIONS,
            "maxError": tol_percent,
            "maxIterationsV": MAX_ITERATIONS,
            "maxErrorV": 100.0 * dambreak.DIVERGENCE_TOLERANCE,
            "enableDivergenceSolver": True,
        },
        "IISPH": {"minIterations": MIN_ITERATIONS, "maxIterations": MAX_ITERATIONS, "maxError": tol_percent},
    }
    return {
        "Configuration": config,
        "Materials": [
            {
                "id": "Fluid",
                "density0": 1000.0,
                "viscosityMethod": 0,
                "surfaceTensionMethod": 0,
                "vorticityMethod": 0,
                "dragMethod": 0,
                "elasticityMethod": 0,
                "XSPH": {"xsph": dambreak.XSPH, "xsphBoundary": 0.0},
            }
        ],
        "RigidBodies": [
            {
                "geometryFile": unit_box,
                "translation": list(TANK_CENTRE),
                "rotationAxis": [1.0, 0.0, 0.0],
                "rotationAngle": 0.0,
                "scale": list(TANK_SCALE),
                "isDynamic": False,
                "isWall": True,
                "mapInvert": True,
                "mapThickness": 0.0,
                "mapResolution": [40, 30, 15],
                "samplingMode": 1,
            }
        ],
        "FluidBlocks": [fluid_block(radius)],
    }


def find_unit_box() -> str:
    """The wheel's models/UnitBox.obj: its installed data folder (bin/data next to the environment, or
    next to the module with ``pip install --target``)."""
    candidates = []
    try:
        for f in importlib.metadata.distribution("pysplishsplash").files or []:
            if str(f).endswith("models/UnitBox.obj"):
                candidates.append(Path(f.locate()))
    except importlib.metadata.PackageNotFoundError:
        pass
    for base in [*sys.path, sys.prefix]:
        if base:
            candidates.append(Path(base) / "bin" / "data" / "models" / "UnitBox.obj")
    for c in candidates:
        if c.is_file():
            return str(c.resolve())
    raise FileNotFoundError("pysplishsplash's models/UnitBox.obj not found; pass --unit-box")


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def openmp_threads(module_file: str) -> int | None:
    """omp_get_max_threads() of the libgomp bundled with the wheel (the copy SPlisHSPlasH runs with)."""
    import ctypes
    import glob

    libs = glob.glob(os.path.join(os.path.dirname(module_file), "pysplishsplash.libs", "libgomp*.so*"))
    try:
        return int(ctypes.CDLL(libs[0]).omp_get_max_threads()) if libs else None
    except (OSError, AttributeError):
        return None


def write_json(path: str, data: dict) -> None:
    """Write atomically: a reader never sees half a file."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2)
    os.replace(tmp, path)


def summarise(times_ms: list[float]) -> dict[str, float]:
    return {
        "median_ms": statistics.median(times_ms),
        "mean_ms": statistics.fmean(times_ms),
        "min_ms": min(times_ms),
        "max_ms": max(times_ms),
    }


# -- the child: one method, one process ---------------------------------------------------------------


def run_method(
    method: str,
    radius: float,
    steps: int,
    warmup: int,
    workdir: Path,
    unit_box: str | None,
    grad_kernel: str,
    max_error: float | None = None,
) -> dict:
    import pysplishsplash as sph

    dt_step = dambreak.TIME_STEP
    # SPlisHSPlasH stops once time > stopAt, checked before each step: half a step past the last one
    stop_at = (steps - 0.5) * dt_step
    scene = scene_json(radius, method, unit_box or find_unit_box(), stop_at, max_error)
    scene_file = workdir / f"dambreak_{method}.json"
    scene_file.write_text(json.dumps(scene, indent=2))
    expected = to_splishsplash(dambreak.lattice(radius).positions())

    base = sph.Exec.SimulatorBase()
    t0 = time.perf_counter()
    base.init(
        sceneFile=str(scene_file),
        programName="sphbench-peer",
        useCache=True,
        stateFile="",
        outputDir=str(workdir / "output"),
        initialPause=False,
        useGui=False,
        stopAt=stop_at,
        param="",
    )
    stamps: list[float] = []
    iterations: dict[str, list[int]] = {"density": []} if method == "iisph" else {"density": [], "divergence": []}
    state: dict = {}

    def after_step() -> None:
        stamps.append(time.perf_counter())
        ts = state["time_step"]
        iterations["density"].append(int(ts.getValueUInt(state["it"])))
        if "divergence" in iterations:
            iterations["divergence"].append(int(ts.getValueUInt(state["it_v"])))

    base.setTimeStepCB(after_step)
    base.initSimulation()
    sim = sph.Simulation.getCurrent()
    ts = sim.getTimeStep()
    cls = sph.TimeStepIISPH if method == "iisph" else sph.TimeStepDFSPH
    if not isinstance(ts, cls):
        raise RuntimeError(f"SPlisHSPlasH runs {type(ts).__name__}, not {cls.__name__}")
    if GRAD_KERNELS[grad_kernel] is not None:
        sim.setValueInt(sph.Simulation.GRAD_KERNEL_METHOD, GRAD_KERNELS[grad_kernel])
    state.update(time_step=ts, it=cls.SOLVER_ITERATIONS, it_v=getattr(cls, "SOLVER_ITERATIONS_V", None))
    fm = sim.getFluidModel(0)
    n = int(fm.numActiveParticles())
    got = np.array([np.asarray(fm.getPosition(i)).ravel() for i in range(n)], dtype=np.float64)
    if n != expected.shape[0]:
        position_error = math.inf
    else:
        from scipy.spatial import cKDTree

        position_error = float(cKDTree(expected).query(got)[0].max())
    init_s = time.perf_counter() - t0
    if n != expected.shape[0] or position_error > 1e-3 * radius:
        print(
            f"warning: SPlisHSPlasH generated {n} particles (sphbench: {expected.shape[0]}), largest distance to "
            f"sphbench's lattice {position_error:.3g} m",
            flush=True,
        )
    t_run = time.perf_counter()
    base.runSimulation()
    wall = time.perf_counter() - t_run
    # after the run: the boundary particles and the kernels are set up in its deferred initialisation
    n_boundary = sum(int(sim.getBoundaryModel(b).numberOfParticles()) for b in range(sim.numberOfBoundaryModels()))
    kernel = int(sim.getValueInt(sph.Simulation.KERNEL_METHOD))
    grad = int(sim.getValueInt(sph.Simulation.GRAD_KERNEL_METHOD))
    dt_used = float(sph.TimeManager.getCurrent().getTimeStepSize())
    if GRAD_KERNELS[grad_kernel] is not None and grad != GRAD_KERNELS[grad_kernel]:
        raise RuntimeError(f"asked for gradient kernel {GRAD_KERNELS[grad_kernel]}, SPlisHSPlasH ran {grad}")
    # read after the last timestamp: not part of any timed step
    rho = np.array([fm.getDensity(i) for i in range(n)], dtype=np.float64)
    vel = np.array([np.linalg.norm(np.asarray(fm.getVelocity(i))) for i in range(n)], dtype=np.float64)
    rho0 = float(fm.getDensity0())
    sim_time = float(sph.TimeManager.getCurrent().getTime())
    base.cleanup()
    if len(stamps) != steps:
        raise RuntimeError(f"SPlisHSPlasH ran {len(stamps)} steps, not {steps} (stopAt {stop_at} s)")
    # step k (1-based) took stamps[k-1] - stamps[k-2]; step 1 includes SPlisHSPlasH's deferred init
    step_ms = [1e3 * (stamps[k] - stamps[k - 1]) for k in range(1, steps)]
    timed = step_ms[warmup - 1 :] if warmup >= 1 else step_ms
    first_timed = max(warmup + 1, 2)
    excess = np.maximum(rho - rho0, 0.0) / rho0
    result = {
        "code": "SPlisHSPlasH",
        "method": method,
        "simulation_method": METHODS[method],
        "boundary": "Akinci 2012 (boundaryHandlingMethod 0)",
        "particle_radius": radius,
        "n_fluid": n,
        "n_fluid_sphbench": int(expected.shape[0]),
        "n_boundary": n_boundary,
        "position_max_deviation_m": position_error,
        "steps": steps,
        "warmup": warmup,
        "timed_steps": [first_timed, steps],
        "n_timed": len(timed),
        "time_step": dt_used,
        "sim_time_end": sim_time,
        "kernel_method": kernel,
        "grad_kernel_method": grad,
        "grad_kernel_option": grad_kernel,
        "density_tolerance": scene["Configuration"]["IISPH" if method == "iisph" else "DFSPH"]["maxError"] / 100.0,
        "init_s": init_s,
        "run_wall_s": wall,
        "step_ms": timed,
        "warmup_step_ms": step_ms[: first_timed - 2],
        **summarise(timed),
        "iterations": {k: v[first_timed - 1 :] for k, v in iterations.items()},
        "iterations_mean": {k: float(np.mean(v[first_timed - 1 :])) for k, v in iterations.items()},
        "iterations_max": {k: int(np.max(v[first_timed - 1 :])) for k, v in iterations.items()},
        "last_step": {
            "density_error_mean": float(excess.mean()),
            "density_error_max": float(excess.max()),
            "v_max": float(vel.max()),
            "v_avg": float(vel.mean()),
            "finite": bool(np.isfinite(vel).all()),
        },
        "scene": scene,
    }
    mean_s = result["mean_ms"] / 1e3
    result["mparticle_steps_per_s"] = n / mean_s / 1e6
    result["mparticle_steps_per_s_median"] = n / (result["median_ms"] / 1e3) / 1e6
    result["threads"] = {
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS"),
        "omp_get_max_threads": openmp_threads(sph.__file__),
    }
    return result


# -- the parent ----------------------------------------------------------------------------------------


def probe_import(env: dict[str, str]) -> str | None:
    """Import pysplishsplash in a child first: a missing wheel or library is an error before any work."""
    p = subprocess.run([sys.executable, "-c", "import pysplishsplash"], env=env, capture_output=True, text=True)
    if p.returncode == 0:
        return None
    how = f"signal {-p.returncode}" if p.returncode < 0 else f"exit {p.returncode}"
    return f"importing pysplishsplash failed ({how}): {p.stderr.strip()[-400:]}\n{PRELOAD_HINT}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--radius", type=float, default=dambreak.COLLAPSE_RADIUS, help="particle radius r [m]")
    ap.add_argument("--methods", default="dfsph,iisph", help=f"comma-separated: {', '.join(METHODS)}")
    ap.add_argument("--steps", type=int, default=300, help="steps to run in all (default 300)")
    ap.add_argument("--warmup", type=int, default=10, help="untimed first steps (default 10: time steps 11-300)")
    ap.add_argument("--grad-kernel", default="default", choices=sorted(GRAD_KERNELS))
    ap.add_argument(
        "--max-error",
        type=float,
        default=None,
        help=f"density tolerance [-] of every method run (DFSPH's too) instead of the benchmark's "
        f"{dambreak.DENSITY_TOLERANCE:g}. SPlisHSPlasH's IISPH error reads (1 - omega) = half the "
        "residual, so at 5e-5 it stops where sphbench's signed IISPH error does at 1e-4",
    )
    ap.add_argument("--unit-box", default=None, help="path of the wheel's models/UnitBox.obj (default: found)")
    ap.add_argument("--workdir", default=None, help="scene files, SPlisHSPlasH's output and logs (default: temp)")
    ap.add_argument("--out", default=None, help="write the results as JSON here")
    ap.add_argument(
        "--write-scene",
        default=None,
        metavar="FILE",
        help="only write the scene of the first method to FILE (no pysplishsplash needed)",
    )
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)  # internal: JSON file of one method
    args = ap.parse_args(argv)
    methods = [m for m in args.methods.split(",") if m]
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        ap.error(f"unknown method(s) {', '.join(bad) or '(none)'}; known: {', '.join(METHODS)}")
    try:
        dambreak.check_radius(args.radius)
    except ValueError as exc:
        ap.error(f"--radius: {exc}")
    if args.steps < 2 or not 0 <= args.warmup < args.steps - 1:
        ap.error(f"need --steps >= 2 and 0 <= --warmup < --steps - 1 (got {args.steps}, {args.warmup})")
    if args.max_error is not None and not 0 < args.max_error < 1:
        ap.error(f"--max-error must lie in (0, 1) (a fraction: 5e-5 is 0.005 %), got {args.max_error}")
    if args.write_scene:
        try:
            box = args.unit_box or find_unit_box()
        except FileNotFoundError:
            box = "models/UnitBox.obj"  # relative to the scene file, as in SPlisHSPlasH's own scenes
        text = json.dumps(
            scene_json(args.radius, methods[0], box, (args.steps - 0.5) * dambreak.TIME_STEP, args.max_error), indent=2
        )
        Path(args.write_scene).write_text(text)
        print(f"wrote {args.write_scene}")
        return 0
    workdir = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="sph-peer-"))
    workdir.mkdir(parents=True, exist_ok=True)
    if args.child:
        result = run_method(
            methods[0], args.radius, args.steps, args.warmup, workdir, args.unit_box, args.grad_kernel, args.max_error
        )
        Path(args.child).write_text(json.dumps(result))
        return 0

    env = dict(os.environ)
    problem = probe_import(env)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    expected = dambreak.particle_count(args.radius)
    print(
        f"dam break r = {args.radius} m: {expected:,} fluid particles (sphbench's lattice), "
        f"{args.steps} steps, timed from step {args.warmup + 1}; OMP_NUM_THREADS={env.get('OMP_NUM_THREADS')}; "
        f"work folder {workdir}",
        flush=True,
    )
    meta = {
        "code": "SPlisHSPlasH",
        "pysplishsplash": importlib.metadata.version("pysplishsplash"),
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "host": platform.node(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)),
        "OMP_NUM_THREADS": env.get("OMP_NUM_THREADS"),
        "python": platform.python_version(),
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
        "radius": args.radius,
    }
    results, failures = [], []
    for method in methods:
        child_json = workdir / f"result_{method}.json"
        log = workdir / f"splishsplash_{method}.log"
        cmd = [
            sys.executable,
            os.path.abspath(__file__),
            "--child",
            str(child_json),
            "--methods",
            method,
            "--radius",
            repr(args.radius),
            "--steps",
            str(args.steps),
            "--warmup",
            str(args.warmup),
            "--grad-kernel",
            args.grad_kernel,
            "--workdir",
            str(workdir),
        ]
        if args.max_error is not None:
            cmd += ["--max-error", repr(args.max_error)]
        if args.unit_box:
            cmd += ["--unit-box", args.unit_box]
        print(f"running SPlisHSPlasH {method.upper()} (log: {log}) ...", flush=True)
        t0 = time.perf_counter()
        with open(log, "w") as f:
            p = subprocess.run(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)
        if p.returncode != 0 or not child_json.is_file():
            tail = log.read_text(errors="replace")[-1500:]
            failures.append({"method": method, "returncode": p.returncode, "log_tail": tail})
            print(f"FAILED {method}: exit {p.returncode}\n{tail}", flush=True)
            continue
        r = json.loads(child_json.read_text())
        r["log"] = str(log)
        results.append(r)
        print(
            f"  {method}: {r['n_fluid']:,} particles, median {r['median_ms']:.1f} ms/step, "
            f"{time.perf_counter() - t0:.0f} s in all",
            flush=True,
        )
        if args.out:  # after each method: a later one that hangs loses only itself
            write_json(args.out, {"meta": meta, "results": results, "failures": failures})
    if args.out:
        write_json(args.out, {"meta": meta, "results": results, "failures": failures})
    threads = results[0]["threads"]["omp_get_max_threads"] if results else None
    print(
        f"\nSPlisHSPlasH {meta['pysplishsplash']} on {meta['cpu_model']} ({meta['cpu_count']} CPUs, "
        f"{threads} OpenMP threads), {meta['date']}\n"
    )
    print(
        "| particles | method | timed steps | ms/step median | ms/step mean | M particle-steps/s (mean) "
        "| iterations (mean/max) |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in results:
        its = ", ".join(f"{k} {r['iterations_mean'][k]:.1f}/{r['iterations_max'][k]}" for k in r["iterations_mean"])
        print(
            f"| {r['n_fluid']:,} | SPlisHSPlasH {r['method'].upper()} | {r['timed_steps'][0]}-{r['timed_steps'][1]} "
            f"| {r['median_ms']:.1f} | {r['mean_ms']:.1f} | {r['mparticle_steps_per_s']:.3f} | {its} |"
        )
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
