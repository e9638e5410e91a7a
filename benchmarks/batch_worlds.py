"""Independent worlds in one simulation against one run at a time, side by side in one process:

- normal_single: the 31 x 31 = 961 impacts as one batched run, against a single impact (grid 1);
- the planar no-motion group: the variants of no_motion_single and of no_motion_sheet as worlds of one
  simulation (``execute_batch``), against the same runs one after another.

    python benchmarks/batch_worlds.py --device cuda:0 --solver dfsph --boundary pm --out batch.json

Kernels are compiled by a warm-up run first; every timed run is recomputed (``redo``). Writes JSON with the
device name, Warp version and date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import tempfile
import time
from pathlib import Path

import warp as wp

import sphbench
import sphbench.core  # noqa: F401  (quiet Warp)
from sphbench.registry import Registry
from sphbench.run.resolve import resolve
from sphbench.run.session import execute, execute_batch


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--solver", default="dfsph")
    ap.add_argument("--boundary", default="pm")
    ap.add_argument("--grid", type=int, default=31)
    ap.add_argument("--out", default=None)
    ap.add_argument("--set", action="append", default=[], help="relaxation overrides for the planar runs, k=v")
    ap.add_argument("--skip-planar", action="store_true", help="only normal_single (the planar runs take minutes)")
    args = ap.parse_args()
    reg = Registry()
    store = Path(tempfile.mkdtemp(prefix="sphbench-batch-"))
    base = {"solver": args.solver, "boundary": args.boundary, "device": args.device}
    relax = {k: float(v) for k, v in (s.split("=", 1) for s in args.set)}
    out: dict = {}

    def run(exp: str, params: dict | None = None, variant: str = "", redo: bool = True):
        raw = dict(base, experiment=exp, **({exp: params} if params else {}))
        if variant:
            raw["variant"] = variant
        if relax and exp.startswith("no_motion"):
            raw["relaxation"] = relax
        return execute(resolve(raw, reg, store), redo=redo)

    run("normal_single", {"grid": 1})  # compile
    single = run("normal_single", {"grid": 1})
    t1 = timed(lambda: run("normal_single", {"grid": 1}))
    tn = timed(lambda: run("normal_single", {"grid": args.grid}))
    out["normal_single"] = {
        "one_impact_s": t1,
        f"{args.grid}x{args.grid}_impacts_s": tn,
        "ratio": tn / t1,
        "one_impact_steps": single.summary["steps"],
    }
    print(f"normal_single: 1 impact {t1:.2f} s, {args.grid**2} impacts {tn:.2f} s, ratio {tn / t1:.2f}", flush=True)
    planar = (
        ("no_motion_single", ("generic", "cell_centre", "on_sample")),
        ("no_motion_sheet", ("ring1", "ring2", "ring1_cell_centre", "ring2_cell_centre")),
    )
    for exp, variants in () if args.skip_planar else planar:
        resolved = []
        for v in variants:
            raw = dict(base, experiment=exp, variant=v)
            if relax:
                raw["relaxation"] = relax
            resolved.append(resolve(raw, reg, store))
        execute(resolved[0], redo=True)  # compile
        seq = timed(lambda: [execute(r, redo=True) for r in resolved])  # noqa: B023
        bat = timed(lambda: execute_batch(resolved, redo=True))  # noqa: B023
        out[exp] = {"variants": list(variants), "one_at_a_time_s": seq, "batched_s": bat, "ratio": bat / seq}
        print(f"{exp}: {len(variants)} variants one at a time {seq:.2f} s, batched {bat:.2f} s", flush=True)
    device = resolve(dict(base, experiment="normal_single"), reg, store).device
    dev = wp.get_device(device)
    meta = {
        "device": device,
        "device_name": dev.name,
        "warp": wp.config.version,
        "sphbench": sphbench.__version__,
        "solver": args.solver,
        "boundary": args.boundary,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "relaxation": relax,
    }
    if args.out:
        with open(args.out + ".tmp", "w") as f:
            json.dump({"meta": meta, "results": out}, f, indent=1)
        os.replace(args.out + ".tmp", args.out)


if __name__ == "__main__":
    main()
