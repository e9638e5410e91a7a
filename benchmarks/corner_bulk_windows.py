"""corner_bulk's flow metrics of stored runs re-evaluated over other windows, without simulating again: the
first ``sqrt(scale) x 11 s`` of the flow only, and v_x decay with the nominal impact times multiplied by
sqrt(scale). This is how runs made before the Froude-scaled protocol (corner_bulk.time_scaling) are put
beside runs made with it: at scale k a Froude run simulates sqrt(k) x 11 s of flow and scales the impact
times by sqrt(k).

The run file is cut to that flow (its steps, frames and flow phase end) and told the time factor (its scene
info), and then the experiment's own metrics are computed on it; the peaks behind v_x decay are read from
the metric's per-frame series.

    python benchmarks/corner_bulk_windows.py RUN.nc [RUN.nc ...] --scale 0.3 [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import xarray as xr

from sphbench.registry import Registry


def cut(ds: xr.Dataset, flow: float, factor: float) -> xr.Dataset:
    """The run as if its flow had lasted ``flow`` seconds and its times had been scaled by ``factor``."""
    phases = json.loads(ds.attrs["phases"])
    flow_phase = next(p for p in phases if p["name"] == "flow")
    dt = float(json.loads(ds.attrs["config"])["physics"]["time_step"])
    end = flow_phase["start_time"] + round(flow / dt) * dt  # a phase lasts whole steps
    flow_phase["end_time"] = end
    info = json.loads(ds.attrs.get("scene_info", "{}"))
    info["time_factor"] = factor
    out = ds.isel(
        time=np.nonzero(ds["time"].values <= end + 1e-9)[0],
        frame_time=np.nonzero(ds["frame_time"].values <= end + 1e-9)[0],
    )
    return out.assign_attrs(phases=json.dumps(phases), scene_info=json.dumps(info), world_phases="")


def evaluate(path: Path, scale: float, registry: Registry) -> dict:
    factor = float(np.sqrt(scale))
    with xr.open_dataset(path, engine="netcdf4") as ds:
        experiment = registry.load("experiments", "corner_bulk")
        params = json.loads(ds.attrs["config"]).get("corner_bulk", {})
        config = experiment.Config(**params)
        m = experiment(config).metrics(cut(ds.load(), config.flow_time * factor, factor))
        count = int(ds.sizes["particle"])
    t = m["eval_frame_time"].values
    p95 = m["vx_p95_series"].values
    i1, i2, i3 = (factor * ti for ti in config.impacts)
    between = (t >= i2) & (t <= i3)
    return {
        "file": path.name,
        "frames": int(t.size),
        "impact_windows_s": [i1, i2, i3],
        **{k: float(m[k]) for k in ("vz_p95", "vx_p95", "vy_std", "vx_decay")},
        "vx_peak_before": float(p95[t < i1].max()),
        "vx_peak_between": float(p95[between].max()),
        "vx_peak_between_at_s": float(t[between][np.argmax(p95[between])]),
        "spilled": int(round(float(m["spilled_fraction"]) * count)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument(
        "--scale",
        type=float,
        required=True,
        help="the runs' corner_bulk.scale: the windows are the full-size ones x sqrt(scale)",
    )
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    registry = Registry()
    rows = [evaluate(p, args.scale, registry) for p in args.runs]
    for r in rows:
        print(
            f"{r['file']}: vz_p95 {r['vz_p95']:.3f} vx_p95 {r['vx_p95']:.3f} vy_std {r['vy_std']:.4f} m/s, "
            f"vx_decay {r['vx_decay']:.2f} (peaks {r['vx_peak_before']:.2f} / {r['vx_peak_between']:.2f} m/s at "
            f"{r['vx_peak_between_at_s']:.2f} s), spilled {r['spilled']}, {r['frames']} frames"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
