"""corner_bulk's flow metrics of stored runs re-evaluated over other windows, without simulating again: the
first ``--flow`` seconds of the flow only, and v_x decay with the nominal impact times multiplied by
``--factor``. This is how runs made before the Froude-scaled protocol (corner_bulk.time_scaling) are put
beside runs made with it: at scale k a Froude run simulates sqrt(k) x 11 s of flow and scales the impact
times by sqrt(k).

Reads the per-frame histograms, moments and quantiles a corner_bulk run file stores (world 0) and
computes what the experiment's metrics compute, on the chosen windows: the pooled 95th percentiles of
v_z and v_x (histogram resolution), the pooled standard deviation of v_y, v_x decay, and the particles
spilled by the window's end.

    python benchmarks/corner_bulk_windows.py RUN.nc [RUN.nc ...] --scale 0.3 [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import xarray as xr

FULL_FLOW = 11.0  # [s]
FULL_IMPACTS = (2.25, 4.5, 10.0)  # [s]


def evaluate(path: Path, flow: float, factor: float) -> dict:
    """Metrics of one run over the first ``flow`` seconds of its flow, impact times x ``factor``."""
    with xr.open_dataset(path, engine="netcdf4") as ds:
        phase = next(p for p in json.loads(ds.attrs["phases"]) if p["name"] == "flow")
        t0 = float(phase["start_time"])
        dt = float(json.loads(ds.attrs["config"])["physics"]["time_step"])
        flow = round(flow / dt) * dt  # a phase lasts whole steps
        t = ds["frame_time"].values - t0
        keep = (t > 1e-9) & (t <= flow + 1e-9)
        t = t[keep]

        def pooled_quantile(name: str, q: float) -> float:
            hist = ds[f"{name}_frame_histogram"].values[keep, 0, :].sum(axis=0)
            cdf = np.cumsum(hist) / hist.sum()
            return float(np.interp(q, cdf, ds[f"{name}_bin"].values))

        mean = ds["vy_frame_mean"].values[keep, 0]
        std = ds["vy_frame_std"].values[keep, 0]
        p95 = ds["vx_frame_quantile"].values[keep, 0, 2]
        i1, i2, i3 = (factor * ti for ti in FULL_IMPACTS)
        between = (t >= i2) & (t <= i3)
        steps_t = ds["time"].values - t0
        removed = ds["n_removed"].values[steps_t <= flow + 1e-9, 0]
        return {"file": path.name, "relaxation_end_s": t0, "frames": int(keep.sum()), "flow_s": flow,
                "impact_windows_s": [i1, i2, i3],
                "vz_p95": pooled_quantile("vz", 0.95), "vx_p95": pooled_quantile("vx", 0.95),
                "vy_std": float(np.sqrt(max(np.mean(std**2 + mean**2) - np.mean(mean) ** 2, 0.0))),
                "vx_decay": float(p95[t < i1].max() / p95[between].max()),
                "vx_peak_before": float(p95[t < i1].max()), "vx_peak_between": float(p95[between].max()),
                "vx_peak_between_at_s": float(t[between][np.argmax(p95[between])]),
                "spilled": int(removed[-1]) if removed.size else 0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--scale", type=float, required=True, help="the runs' corner_bulk.scale: the windows are "
                    "the full-size ones x sqrt(scale)")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    factor = float(np.sqrt(args.scale))
    rows = [evaluate(p, FULL_FLOW * factor, factor) for p in args.runs]
    for r in rows:
        print(f"{r['file']}: vz_p95 {r['vz_p95']:.3f} vx_p95 {r['vx_p95']:.3f} vy_std {r['vy_std']:.4f} m/s, "
              f"vx_decay {r['vx_decay']:.2f} (peaks {r['vx_peak_before']:.2f} / {r['vx_peak_between']:.2f} m/s at "
              f"{r['vx_peak_between_at_s']:.2f} s), spilled {r['spilled']}, {r['frames']} frames")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
