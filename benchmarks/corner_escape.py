"""Where do corner_bulk's particles leave the tank? The run with a domain box too large to stop it and
positions in every frame (every 0.05 s); prints, every 0.2 s, how many particles are beyond each wall
plane and above the walls, and the highest particle.

    python benchmarks/corner_escape.py SCALE SOLVER BOUNDARY [short]

``short``: the shortened relaxation of the GPU runs in RESULTS.md (0.5 s cap) instead of the default.
Writes its run into ./corner_escape_runs (``STORE``)."""

from __future__ import annotations

import json
import sys

import numpy as np
import xarray as xr

import sphbench_experiments.corner as corner
from sphbench.protocol import FrameField
from sphbench.registry import Registry
from sphbench.run.resolve import resolve
from sphbench.run.session import execute

scale, solver, boundary = float(sys.argv[1]), sys.argv[2], sys.argv[3]
orig_scene, orig_protocol = corner.CornerBulk.build_scene, corner.CornerBulk.protocol


def scene(self, physics, variant):
    sc = orig_scene(self, physics, variant)
    sc.domain_lo = np.array([-100.0, -100.0, -100.0])
    sc.domain_hi = np.array([100.0, 100.0, 100.0])
    return sc


def protocol(self, physics, variant):
    p = orig_protocol(self, physics, variant)
    keep = tuple(f for f in p.frame_fields if f.name != "position")
    return p.model_copy(update={"frame_fields": (*keep, FrameField(name="position"))})


corner.CornerBulk.build_scene, corner.CornerBulk.protocol = scene, protocol
raw = {
    "solver": solver,
    "boundary": boundary,
    "experiment": "corner_bulk",
    "device": "cpu",
    # 3 s of flow at every scale, as in its RESULTS entry (not the Froude-scaled full-size times)
    "corner_bulk": {"scale": scale, "flow_time": 3.0, "impacts": [1.0, 2.0, 3.0], "time_scaling": "none"},
    "recording": {"snapshot_interval": 0.05},
}
if len(sys.argv) > 4 and sys.argv[4] == "short":
    raw["relaxation"] = {"window": 0.1, "lag": 0.05, "hold": 0.1, "max_time": 0.5}
STORE = "corner_escape_runs"
res = execute(resolve(raw, Registry(), STORE), redo=True)
ds = xr.open_dataset(res.path)
x = ds["position"].values
t = ds["frame_time"].values
cfg = corner.CornerBulk.Config(scale=scale)  # the tank of the default geometry, scaled
lx, ly, lz = cfg.length * scale, cfg.width * scale, cfg.wall_height * scale
for k in range(0, len(t), 4):
    p = x[k]
    out = {
        "x<0": int((p[:, 0] < 0).sum()),
        "x>lx": int((p[:, 0] > lx).sum()),
        "y<0": int((p[:, 1] < 0).sum()),
        "y>ly": int((p[:, 1] > ly).sum()),
        "z<0": int((p[:, 2] < 0).sum()),
        "z>wall": int((p[:, 2] > lz).sum()),
    }
    print(f"t={t[k]:.2f} zmax={p[:, 2].max():.2f} " + json.dumps(out))
print(res.summary["status"], res.summary.get("unstable_reason"))
