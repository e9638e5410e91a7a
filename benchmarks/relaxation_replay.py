"""Replay the relaxation criterion on stored runs: how the relative change of the 5 s mean speed evolves,
and when other settings of the criterion would have ended the relaxation, without simulating again.

Reads each run file's per-step ``v_avg`` (world 0) up to the end of its ``relax`` phase (or the whole log
of a partial file), and prints:
- per interval of simulated time: the mean speed and the mean, min and max of rel (the relative change
  of the window mean over the lag), with the fractions of steps above +delta and below -delta;
- for each variant of the criterion (``--variant key=value,...``; default: the run's own, the paper's
  signed form (the default since sphbench's relaxation.sign default changed), the abs form, delta 0.1,
  hold 2 s) the time the run's relaxation would have ended: where
  ``sphbench.protocol``'s monitor says the criterion holds, rounded up to the check grid
  (``relaxation.check_interval``) as the run session does. The log must start with the relaxation (a run
  that reused a stored relaxed state has none).

    python benchmarks/relaxation_replay.py RUN.nc [RUN.nc ...] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import xarray as xr

from sphbench.config import RelaxationConfig
from sphbench.protocol import RelaxationMonitor

DEFAULT_VARIANTS = ("", "sign=signed", "sign=abs", "delta=0.1", "hold=2.0")
INTERVALS = ((6, 11), (11, 20), (20, 30), (30, 40), (40, 50), (50, 70), (70, 100), (100, 300))


def relax_series(ds: xr.Dataset) -> tuple[np.ndarray, float, dict]:
    """World 0's per-step mean speed [m/s] during relaxation, the time step [s] and the run's criterion."""
    config = json.loads(ds.attrs["config"])
    dt = float(config["physics"]["time_step"])
    v = ds["v_avg"].values[:, 0]
    end = v.size
    for ph in json.loads(ds.attrs.get("phases", "[]")):
        if ph.get("name") == "relax" and "end_time" in ph:
            end = int(round((ph["end_time"] - ph["start_time"]) / dt))
    return v[:end], dt, dict(config.get("relaxation", {}))


def parse_variant(text: str) -> dict:
    out: dict = {}
    for item in filter(None, text.split(",")):
        key, _, value = item.partition("=")
        try:
            out[key] = float(value)
        except ValueError:
            out[key] = value
    return out


def replay(path: Path, variants: list[str]) -> dict:
    with xr.open_dataset(path, engine="netcdf4") as ds:
        v, dt, own = relax_series(ds)
    cfg = RelaxationConfig(**own)
    monitor = RelaxationMonitor(cfg, dt)
    monitor.update(v)
    k = np.arange(monitor.window - 1 + monitor.lag, v.size)  # steps whose window and lag are complete
    now, before = monitor.v5(k), monitor.v5(k - monitor.lag)
    rel = (now - before) / np.where(before > 0, before, np.inf)
    t_rel = (k + 1) * dt
    t_v = (np.arange(v.size) + 1) * dt
    rows = []
    for a, b in INTERVALS:
        m = (t_rel >= a) & (t_rel < b)
        if not m.any():
            continue
        r = rel[m]
        rows.append(
            {
                "from_s": a,
                "to_s": b,
                "v_avg_mean": float(v[(t_v >= a) & (t_v < b)].mean()),
                "rel_mean": float(r.mean()),
                "rel_min": float(r.min()),
                "rel_max": float(r.max()),
                "above_delta": float(np.mean(r > cfg.delta)),
                "below_minus_delta": float(np.mean(r < -cfg.delta)),
            }
        )
    ends = {}
    for text in variants:
        variant = RelaxationConfig(**{**own, **parse_variant(text)})
        step = RelaxationMonitor(variant, dt).update(v)
        # the run session ends the phase at the first point of its check grid at which the criterion has held
        check = max(1, int(round(variant.check_interval / dt)))
        ends[text or "own"] = None if step is None else -(-(step + 1) // check) * check * dt
    return {
        "file": str(path),
        "relax_steps": int(v.size),
        "v_avg_last": float(v[-1]) if v.size else None,
        "intervals": rows,
        "relaxed_at_s": ends,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument(
        "--variant",
        action="append",
        default=None,
        help="criterion settings to replay, e.g. 'sign=signed' or 'delta=0.1,hold=2'",
    )
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    variants = args.variant if args.variant is not None else list(DEFAULT_VARIANTS)
    results = []
    for path in args.runs:
        res = replay(path, variants)
        results.append(res)
        print(f"{path.name}: {res['relax_steps']} relaxation steps, v_avg at the end {res['v_avg_last']:.3g} m/s")
        for row in res["intervals"]:
            print(
                f"  [{row['from_s']:g}, {row['to_s']:g}) s  v_avg {row['v_avg_mean']:.3g} m/s  rel mean "
                f"{row['rel_mean']:+.3f} (min {row['rel_min']:+.3f}, max {row['rel_max']:+.3f})  "
                f"above +delta {row['above_delta']:.2f}, below -delta {row['below_minus_delta']:.2f}"
            )
        for name, t in res["relaxed_at_s"].items():
            print(f"  criterion {name}: " + ("not met" if t is None else f"relaxation ends at {t:.3f} s"))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
