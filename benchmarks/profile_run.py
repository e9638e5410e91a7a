"""Where a run's wall time goes: the host functions (cProfile) and, with ``--kernels``, the device time of
each kernel (Warp's activity timing; the step is then launched eagerly, not as a graph, so that each
kernel is timed on its own).

    python benchmarks/profile_run.py --exp normal_single --set normal_single.grid=31 --device cuda:0
    python benchmarks/profile_run.py --exp normal_single --set normal_single.grid=31 --kernels

A warm-up run of the same config compiles the kernels first; the profiled run is recomputed (``redo``).
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import warp as wp

import sphbench.core  # noqa: F401  (quiet Warp)
from sphbench.config import apply_override, parse_override
from sphbench.registry import Registry
from sphbench.run.resolve import resolve
from sphbench.run.session import execute


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--exp", required=True)
    ap.add_argument("--solver", default="dfsph")
    ap.add_argument("--boundary", default="pm")
    ap.add_argument("--variant", default="")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--set", action="append", default=[], help="section.key=value, as `sphbench run --set`")
    ap.add_argument("--top", type=int, default=25, help="host functions to list")
    ap.add_argument("--kernels", action="store_true", help="time each kernel on the device (graph off)")
    args = ap.parse_args()
    raw: dict = {"solver": args.solver, "boundary": args.boundary, "experiment": args.exp, "device": args.device}
    if args.variant:
        raw["variant"] = args.variant
    for item in args.set:
        apply_override(raw, *parse_override(item))
    if args.kernels:
        apply_override(raw, ["numerics", "graph"], "off")
    reg = Registry()
    store = Path(tempfile.mkdtemp(prefix="sphbench-profile-"))
    resolved = resolve(raw, reg, store)
    execute(resolved, redo=True)  # compile
    if args.kernels:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_MEMCPY | wp.TIMING_MEMSET)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    result = execute(resolved, redo=True)
    prof.disable()
    wall = time.perf_counter() - t0
    print(
        f"{args.exp} {args.solver}+{args.boundary} on {resolved.device}: {wall:.2f} s wall, "
        f"{result.summary.get('steps')} steps, status {result.summary.get('status')}, "
        f"graph {result.dataset.attrs.get('graph', '?')}, "
        f"solver iterations {result.summary.get('solver_iterations')}"
    )
    if args.kernels:
        per_name: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])
        for r in wp.timing_end():
            entry = per_name[r.name]
            entry[0] += r.elapsed
            entry[1] += 1
        total = sum(v[0] for v in per_name.values())
        print(f"device time {total / 1000:.3f} s over {sum(v[1] for v in per_name.values())} activities")
        for name, (ms, n) in sorted(per_name.items(), key=lambda kv: -kv[1][0])[: args.top]:
            print(f"{ms:10.1f} ms {n:8d} x {ms / n * 1000:9.1f} us  {name}")
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("tottime").print_stats(args.top)
    print(buf.getvalue())


if __name__ == "__main__":
    main()
