"""How a sweep's wall time scales with the number of local workers: the same small sweep (experiments x
solvers x boundaries x time steps, every run computed from scratch into a fresh store) timed with 1, 2
and 4 workers, side by side in one process, through :class:`sphbench.sweeps.executor.Executor` (what
``sphbench matrix`` and ``sphbench stress`` use).

    python benchmarks/sweep_scaling.py --workers 1,2,4 --out sweep_scaling.json
    python benchmarks/sweep_scaling.py --device cuda:0 --workers 1,2,4 --out gpu_workers.json

``--device cpu`` (default): CPU-core workers, one process per worker (Warp's CPU device runs a kernel on
one core). ``--device cuda:0``: the workers share that GPU (several processes per card, which pays for
launch-bound small scenes); ``--device auto`` spreads them over every GPU. With 1 worker the sweep runs
in this process, as ``--workers 1`` does; with more, the wall time includes starting the worker processes
(Python, Warp and its kernel cache), since a user's sweep pays that too. Kernels are compiled before
the first timed sweep (one untimed run), so no variant pays for compilation. The runs relax until
``--sim-time`` seconds of simulated time (the relaxation threshold is set so low that it runs to its
cap), so every run does the same work in every variant. Prints a Markdown table; writes JSON with the
machine (host, CPU model and count, device name, Warp version, date, command).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import sphbench
import sphbench.core  # noqa: F401  (quiet Warp)


def sweep_configs(args) -> list[dict]:
    """The raw run configs of the sweep: every combination at every time step."""
    relax = {
        "window": 0.02,
        "lag": 0.01,
        "hold": 0.02,
        "check_interval": 0.01,
        "delta": 1e-12,
        "max_time": args.sim_time,
    }
    out = []
    for exp in args.exp.split(","):
        name, _, variant = exp.partition("/")
        for dt_ in (float(v) for v in args.dt.split(",")):
            for solver in args.solvers.split(","):
                for boundary in args.boundaries.split(","):
                    out.append(
                        {
                            "experiment": name,
                            "variant": variant,
                            "solver": solver,
                            "boundary": boundary,
                            "device": args.device,
                            "physics": {"time_step": dt_},
                            "relaxation": relax,
                        }
                    )
    return out


def time_sweep(raws: list[dict], workers: int, registry) -> dict:
    """Wall time of the whole sweep into a fresh store with ``workers`` workers."""
    from sphbench.run.resolve import resolve
    from sphbench.sweeps.executor import Executor

    with tempfile.TemporaryDirectory(prefix="sweep-scaling-") as store:
        runs = [resolve(raw, registry, Path(store)) for raw in raws]
        t0 = time.perf_counter()
        with Executor(workers=workers) as ex:
            outcomes = ex.map(runs)
            where = ex.description
        wall = time.perf_counter() - t0
    bad = [o for o in outcomes if o.status in ("error", "claimed") or o.reused]
    if bad:
        raise RuntimeError(f"{len(bad)} run(s) were not computed: {bad[0].status} {bad[0].message}")
    run_wall = [o.summary.get("wall_time_s", 0.0) for o in outcomes]
    steps = sum(int(o.summary.get("steps", 0)) for o in outcomes)
    return {
        "workers": workers,
        "executor": where,
        "runs": len(outcomes),
        "wall_s": wall,
        "steps": steps,
        "runs_per_s": len(outcomes) / wall,
        "sum_of_run_step_times_s": sum(run_wall),
        "statuses": sorted({o.status for o in outcomes}),
    }


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine(device: str) -> dict:
    import warp as wp

    wp.init()
    from sphbench.core.simulation import resolve_device

    resolved = resolve_device(device)
    cards = [wp.get_device(f"cuda:{k}").name for k in range(wp.get_cuda_device_count())]
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "device": resolved,
        "device_name": wp.get_device(resolved).name,
        "gpus": cards,
        "warp": wp.config.version,
        "sphbench": sphbench.__version__,
        "commit": _commit(),
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "host": platform.node(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "load_average_before": list(os.getloadavg()),
        "python": platform.python_version(),
        "command": " ".join([os.path.basename(sys.executable), *sys.argv]),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--workers", default="1,2,4", help="comma-separated worker counts to time")
    ap.add_argument("--device", default="cpu", help="cpu, cuda:N (workers share the card) or auto (all GPUs)")
    ap.add_argument("--exp", default="no_motion_sheet/ring1", help="comma-separated experiment[/variant]")
    ap.add_argument("--solvers", default="dfsph,iisph")
    ap.add_argument("--boundaries", default="pm,mls")
    ap.add_argument("--dt", default="0.001,0.002", help="comma-separated time steps [s]")
    ap.add_argument("--sim-time", type=float, default=1.0, help="simulated seconds per run [s]")
    ap.add_argument("--repeat", type=int, default=1, help="time each worker count this many times")
    ap.add_argument("--out", help="JSON file to write")
    args = ap.parse_args()
    counts = [int(v) for v in args.workers.split(",")]
    if any(n < 1 for n in counts) or args.repeat < 1 or not args.sim_time > 0:
        ap.error("--workers, --repeat and --sim-time must be positive")
    from sphbench.registry import Registry
    from sphbench.run.resolve import resolve
    from sphbench.sweeps.executor import Executor

    registry = Registry()
    raws = sweep_configs(args)
    meta = machine(args.device)
    with tempfile.TemporaryDirectory(prefix="sweep-scaling-warm-") as store:  # compile every kernel once
        warm = [dict(raw, relaxation=dict(raw["relaxation"], max_time=0.06)) for raw in raws]
        with Executor(workers=1) as ex:
            ex.map([resolve(raw, registry, Path(store)) for raw in warm])
    results = []
    for _ in range(args.repeat):
        for n in counts:
            r = time_sweep(raws, n, registry)
            results.append(r)
            print(json.dumps(r), flush=True)
    base = min(r["wall_s"] for r in results if r["workers"] == min(counts))
    for r in results:
        r["speedup"] = base / r["wall_s"]
        r["efficiency"] = r["speedup"] / r["workers"] * min(counts)
    meta["load_average_after"] = list(os.getloadavg())
    doc = {
        "meta": meta,
        "sweep": {
            "configs": len(raws),
            "exp": args.exp,
            "solvers": args.solvers,
            "boundaries": args.boundaries,
            "dt": args.dt,
            "sim_time_s": args.sim_time,
        },
        "results": results,
    }
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_suffix(out.suffix + ".tmp")
        tmp.write_text(json.dumps(doc, indent=2))
        os.replace(tmp, out)
    print(
        f"\n{meta['device_name']} ({meta['device']}), {meta['cpu_model']}, {meta['cpus_usable']} usable CPUs, "
        f"Warp {meta['warp']}, {meta['date']}\n"
    )
    print("| workers | executor | runs | wall s | runs/s | speedup | efficiency |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['workers']} | {r['executor']} | {r['runs']} | {r['wall_s']:.2f} | {r['runs_per_s']:.3f} | "
            f"{r['speedup']:.2f} | {r['efficiency']:.2f} |"
        )


if __name__ == "__main__":
    main()
