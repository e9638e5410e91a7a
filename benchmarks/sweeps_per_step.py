"""Per-step pressure sweeps on the dam-break collapse, and where the residual sits on each step: to find
which steps are the long ones and why.

Steps the collapse (benchmarks/dambreak.py) one step at a time, eagerly, and records per step: the
solver's sweep counts, the largest speed, and for solvers with a single Jacobi density solve (IISPH) the
mean of the last sweep's per-particle error contributions with where its 20 largest contributions sit
(height, fluid and boundary neighbour counts, pressure over the median positive pressure).

    python benchmarks/sweeps_per_step.py --radius 0.025 --solver iisph --boundary pm --steps 300 --out OUT.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_step  # noqa: E402

from sphbench.config import NumericsConfig  # noqa: E402
from sphbench.core.simulation import Simulation  # noqa: E402
from sphbench.registry import Registry  # noqa: E402

TOP = 20


def residual_row(sim: Simulation, solver: object) -> dict[str, float | None]:
    """Where the last density sweep's error contributions sit (solvers with ``solve.loop.error`` only); on a
    step whose error is zero everywhere (no particle compressed) there is nothing to locate: None."""
    loop = getattr(getattr(solver, "solve", None), "loop", None)
    if loop is None:
        return {}
    err = loop.error.numpy().astype(np.float64)
    if not np.any(err):
        return {"error_mean": 0.0}
    x = sim.context.state.x.numpy()
    p = sim.context.state.pressure.numpy()
    ff, fb = sim.nb.ff_cnt.numpy(), sim.nb.fb_cnt.numpy()
    top = np.argsort(-np.abs(err))[:TOP]
    positive = p[p > 0]
    pressure_ratio = float(np.median(p[top]) / np.median(positive)) if positive.size else None
    return {
        "error_mean": float(err.mean()),
        "top_share": float(np.abs(err[top]).sum() / max(np.abs(err).sum(), 1e-30)),
        "top_height_m": float(x[top, 2].mean()),
        "top_fluid_neighbours": float(ff[top].mean()),
        "top_boundary_neighbours": float(fb[top].mean()),
        "top_pressure_over_median": pressure_ratio,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--radius", type=float, default=0.025, help="particle radius [m]")
    ap.add_argument("--solver", default="iisph")
    ap.add_argument("--boundary", default="pm")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--behaviour", default="default", choices=sorted(bench_step.SETTINGS))
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    registry = Registry()
    size = f"collapse_r{args.radius:g}"
    case = bench_step.build_case(size, {size: args.radius}, "scene")
    solver = bench_step.make_solver(registry.load("solvers", args.solver), case, args.behaviour)
    boundary = bench_step.make_boundary(registry.load("boundaries", args.boundary), args.behaviour)
    sim = Simulation(
        case.scene, case.physics, NumericsConfig(graph="off", log_interval=1), solver, boundary, args.device
    )
    sim.prepare()
    sim.reset_log()
    rows = []
    for step in range(1, args.steps + 1):
        sim.step(1)
        values = dict(zip(sim.log_names, sim.read_log(1)[-1, 0, :], strict=True))
        row: dict[str, float | int | None] = {"step": step, "v_max": float(values["v_max"])}
        row.update({k: int(v) for k, v in values.items() if k.endswith("_iterations")})
        row.update(residual_row(sim, solver))
        rows.append(row)
        sweeps = " ".join(f"{k.removesuffix('_iterations')} {v}" for k, v in row.items() if k.endswith("_iterations"))
        print(f"step {step}: {sweeps}, v_max {row['v_max']:.3f} m/s", flush=True)
    meta = {
        "radius": args.radius,
        "n_fluid": case.scene.n_fluid,
        "solver": args.solver,
        "boundary": args.boundary,
        "behaviour": args.behaviour,
        "device": str(sim.device),
        "warp": wp.__version__,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    args.out.write_text(json.dumps({"meta": meta, "steps": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
