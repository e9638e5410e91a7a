"""The normal-motion group (Akhunov et al. 2023, section 5.3), gravity off: fluid shot at a plane at 10 m/s.
Ideal: the fluid stops where it hits; a boundary that reflects, deflects or lets the fluid through is not.

- normal_single: one particle from each point of a 31 x 31 grid of XY positions covering exactly one
  cell of the boundary lattice, 961 impacts in one simulation (one world each: they never interact, and
  each stops on its own when the particle has no boundary neighbour any more, or after 1 s in contact);
  the metrics are over the final velocities, and the XY velocity field over the grid shows where the
  lattice pushes a particle.
  The rated divergence is the paper's "average divergence of |v_xy|" read as the mean magnitude of the
  divergence of the final XY velocity field over the grid (periodic central differences: the grid covers
  one lattice cell, so its signed mean telescopes to 0 and ranks nothing; it is kept as div_xy_signed).
  It depends on the grid (finer grids resolve sharper changes between neighbouring impacts) and on
  contact_time (impacts stopped by it end with the velocity they have then).
- normal_sheet, normal_bulk: a hexagonal sheet (37 particles) and a ball (the paper's 359), shot at the
  plane; the metric vz_after is the rebound after impact (the paper: "aggregated value of mean |v_z| after
  impact"): the time mean of |mean_i v_z| over the steps from the one on which the fluid's mean v_z stops
  pointing toward the plane (mean v_z >= -turn_tolerance) to the end of the after phase. The window from
  the first boundary neighbour instead (vz_window = "contact", kept as vz_after_contact) is mostly the
  fluid still decelerating into the plane. vz_after uses the per-step log (not the frames), so it does not
  depend on the snapshot interval; it depends on after_time (the window's end), on turn_tolerance and on
  the time step.

Phases that must end by their trigger (``must_trigger``; at the cap instead, the run is ``incomplete``):
every ``approach`` (the fluid reaches the plane within three times its free flight plus 0.1 s; in
normal_single, any of the impacts). Not normal_single's ``contact``: that an impact still in interaction
distance stops after ``contact_time`` is the paper's protocol ("or for 1 s if it stays in interaction
distance").

normal_bulk's ``scale`` (sphbench_experiments.scaling; the quick preset) shrinks the ball's radius, its
start gap and the plane by k, the paper's count (count_mode paper) by k^3, and the speed and the time
after the first contact by sqrt(k). Its metrics (vz_after, vxy_after and their series) then scale as
speeds, by sqrt(k).
"""

from __future__ import annotations

from typing import Literal, TypeVar

import numpy as np
import xarray as xr
from pydantic import Field, field_validator

from sphbench.api import ConfigT, Experiment, JitteredConfig
from sphbench.config import PhysicsConfig
from sphbench.protocol import FrameField, Phase, Probe, Protocol, Trigger
from sphbench.scene import Scene, centred_plane, hex_sheet
from sphbench.store import metric
from sphbench_experiments import CITATION
from sphbench_experiments.common import check_in_cell, described, phase_window, steps_between
from sphbench_experiments.scaling import FroudeScaledConfig

CONTACT = Probe(
    name="contact",
    quantity="boundary_contact",
    reduction="max",
    units="1",
    long_name="1 while any particle has a boundary neighbour",
)
SPEED_XY = Probe(name="v_xy_mean", quantity="speed_xy", reduction="mean", units="m/s", long_name="mean |v_xy|")


class _Normal(Experiment[ConfigT]):
    citation = CITATION

    def physics_overrides(self, variant: str) -> dict:
        return {"gravity": (0.0, 0.0, 0.0)}


# -- normal_single ----------------------------------------------------------------------------------------
class NormalSingleConfig(JitteredConfig):
    grid: int = Field(31, ge=1, le=101, description="start positions per axis over one boundary cell")
    height: float = Field(0.3, gt=0, description="start height above the plane [m]")
    speed: float = Field(10.0, gt=0, description="speed toward the plane [m/s]")
    contact_time: float = Field(1.0, gt=0, description="an impact still in contact after this long stops [s]")
    patch: float | None = Field(
        None, gt=0, description="half side of each impact's plane patch [m] (default: support radius + 0.2 m)"
    )
    grid_offset: tuple[float, float] = Field(
        (0.0, 0.0),
        description="the grid's first start position from a boundary sample, in grid steps (each in "
        "[0, 1)): moves every impact by the same fraction of a step, so the grid still covers one lattice cell "
        "and its divergence still wraps; a convergence check of the sampling (benchmarks/convergence_checks.py)",
    )

    @field_validator("grid_offset")
    @classmethod
    def _in_step(cls, v: tuple[float, float]) -> tuple[float, float]:
        return check_in_cell("grid_offset", v)


class NormalSingle(_Normal[NormalSingleConfig]):
    name = "normal_single"
    description = "one particle shot at the plane from each of 31 x 31 positions over a boundary cell (batched)"
    Config = NormalSingleConfig
    rating_rows = ("normal.single",)

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: NormalSingleConfig = self.config
        s, h = physics.boundary_spacing, physics.support_radius
        half = cfg.patch if cfg.patch is not None else h + 0.2
        plane = centred_plane(half, s)
        step = s / cfg.grid
        gx, gy = cfg.grid_offset
        worlds = []
        for j in range(cfg.grid):
            for i in range(cfg.grid):
                x = np.array([[(i + gx) * step, (j + gy) * step, cfg.height]])
                worlds.append(
                    Scene(
                        x,
                        np.array([[0.0, 0.0, -cfg.speed]]),
                        plane.copy(),
                        domain_lo=np.array([-half - h, -half - h, -h]),
                        domain_hi=np.array([half + h, half + h, cfg.height + 1.0]),
                        fluid_pairs=False,
                        boundary_normals=np.tile([0.0, 0.0, 1.0], (plane.shape[0], 1)),
                    )
                )
        scene = Scene.concat(worlds, gap=3.0 * h)
        scene.info = {
            "paper_count": 961,
            "generated_count": cfg.grid**2,
            "grid": cfg.grid,
            "grid_step_m": step,
            "grid_offset": list(cfg.grid_offset),
            "worlds": cfg.grid**2,
        }
        return scene

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: NormalSingleConfig = self.config
        reach = cfg.height / cfg.speed
        return Protocol(
            phases=(
                Phase(
                    name="approach",
                    until=Trigger(probe="contact", op=">=", value=0.5),
                    max_duration=3.0 * reach + 0.1,
                    record=False,
                    must_trigger=True,
                ),
                Phase(
                    name="contact",
                    until=Trigger(probe="contact", op="<", value=0.5),
                    max_duration=cfg.contact_time,
                    record=True,
                ),
            ),
            probes=(CONTACT,),
            frame_fields=(FrameField(name="velocity"), FrameField(name="position")),
            # the metrics read the final velocities only (the last frame, taken when every impact has
            # stopped): frames every 0.1 s instead of 0.01 s spare the 961-world batch nine in ten host
            # round trips; recording.snapshot_interval asks for finer trajectories
            snapshot_interval=0.1,
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: NormalSingleConfig = self.config
        n = cfg.grid
        vel = run["velocity"].values[-1].astype(np.float64)  # the last frame: every impact has stopped
        world = run["particle_world"].values
        v = np.zeros((n * n, 3))
        v[world] = vel
        status = np.asarray(_status(run))
        ok = status == "ok"
        vz = np.abs(v[:, 2])
        vxy = np.linalg.norm(v[:, :2], axis=1)
        grid_v = v.reshape(n, n, 3)  # [j (y), i (x)]
        step = _grid_step(run, n)
        div = periodic_divergence(grid_v[:, :, 0], grid_v[:, :, 1], step)
        out = {
            "vz_mean": metric(
                float(vz[ok].mean()) if ok.any() else float("nan"),
                "m/s",
                "mean |v_z| of the final velocities (ideal 0: the particle stops)",
            ),
            "vz_max": metric(float(vz[ok].max()) if ok.any() else float("nan"), "m/s", "largest final |v_z|"),
            "vxy_mean": metric(
                float(vxy[ok].mean()) if ok.any() else float("nan"),
                "m/s",
                "mean final |v_xy| (deflection along the plane)",
            ),
            "vxy_max": metric(float(vxy[ok].max()) if ok.any() else float("nan"), "m/s", "largest final |v_xy|"),
            "div_xy": described(
                metric(
                    float(np.abs(div).mean()),
                    "1/s",
                    "mean |divergence| of the final XY velocity field over the "
                    "grid (periodic central differences; ideal 0: no impact is pushed sideways)",
                ),
                depends_on="the grid (step = boundary spacing / grid) and contact_time (the final velocities)",
            ),
            "div_xy_signed": metric(
                float(div.mean()),
                "1/s",
                "signed mean divergence of the final XY velocity field "
                "(0 up to rounding: the grid is one periodic cell)",
            ),
            "unstable_impacts": metric(int((~ok).sum()), "1", "impacts that blew up"),
            "final_velocity": metric(
                grid_v,
                "m/s",
                "final velocity of each impact (the arrow map's data)",
                dims=("grid_y", "grid_x", "component"),
            ),
        }
        gx, gy = cfg.grid_offset
        coords = {
            "grid_x_offset": ("grid_x", (np.arange(n) + gx) * step),
            "grid_y_offset": ("grid_y", (np.arange(n) + gy) * step),
        }
        ds = xr.Dataset(out, coords=coords)
        ds["grid_x_offset"].attrs = {"units": "m", "long_name": "start x offset from a boundary sample"}
        ds["grid_y_offset"].attrs = {"units": "m", "long_name": "start y offset from a boundary sample"}
        return ds


def periodic_divergence(vx: np.ndarray, vy: np.ndarray, step: float) -> np.ndarray:
    """d vx / dx + d vy / dy of a field sampled on an n x n grid [j (y), i (x)] that spans exactly one period
    of the boundary lattice in x and y (the impact at offset n step is the one at 0), by central
    differences across the wrap [1/s]; n < 3 resolves no derivative (zeros)."""
    n = vx.shape[0]
    if n < 3:
        return np.zeros_like(vx)
    dvx = (np.roll(vx, -1, axis=1) - np.roll(vx, 1, axis=1)) / (2.0 * step)
    dvy = (np.roll(vy, -1, axis=0) - np.roll(vy, 1, axis=0)) / (2.0 * step)
    return dvx + dvy


def _status(run: xr.Dataset) -> list[str]:
    import json

    return json.loads(run.attrs.get("world_status") or "[]") or ["ok"] * int(run.sizes.get("world", 1))


def _grid_step(run: xr.Dataset, n: int) -> float:
    import json

    return float(json.loads(run.attrs["scene_info"]).get("grid_step_m", 0.08 / n))


# -- normal_sheet and normal_bulk ---------------------------------------------------------------------------
class NormalConfig(JitteredConfig):
    height: float = Field(0.3, gt=0, description="gap between the fluid's lowest point and the plane [m]")
    speed: float = Field(10.0, gt=0, description="speed toward the plane [m/s]")
    after_time: float = Field(1.0, gt=0, description="simulated time after the first contact [s]")
    plane_size: float = Field(4.0, gt=0, description="side of the square plane [m]")
    vz_window: Literal["rebound", "contact"] = Field(
        "rebound",
        description="where vz_after's window opens: 'rebound', the first step after the first contact "
        "on which the fluid's mean v_z no longer points toward the plane (>= -turn_tolerance; the paper's "
        "'after impact'), or 'contact', the first boundary neighbour (mostly the fluid still decelerating)",
    )
    turn_tolerance: float = Field(
        0.01,
        ge=0,
        description="the approach has stopped once mean v_z >= -this [m/s] "
        "(a fluid that comes to rest from below without reversing still opens the window)",
    )
    splash: Literal["remove", "unstable"] = Field(
        "remove",
        description="a particle splashed out of the domain box above the plane (the impact throws single "
        "particles off at up to twice the impact speed): 'remove' takes it out of the simulation and counts it "
        "(run attribute removed_particles; the per-step means that vz_after reads leave it out), 'unstable' stops "
        "the run; one that leaves below the plane went through it and stops the run either way",
    )
    splash_limit: float = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="with splash = 'remove', the fraction of the fluid "
        "that may splash away before the run counts as unstable",
    )
    lattice_offset: tuple[float, float] = Field(
        (0.31, 0.17),
        description="the fluid's centre (x, y) from a boundary sample, in units of the boundary "
        "spacing (each in [0, 1)); the default is a generic site, off the square lattice's symmetry lines",
    )

    @field_validator("lattice_offset")
    @classmethod
    def _in_cell(cls, v: tuple[float, float]) -> tuple[float, float]:
        return check_in_cell("lattice_offset", v)


def rebound_window(vz: np.ndarray, after: np.ndarray, tolerance: float) -> tuple[np.ndarray, bool]:
    """Indices of the steps of the rebound: from the first step of ``after`` (the step indices after the
    first contact) on which the mean v_z [m/s] is >= -tolerance, to the end; and whether that happened.
    A fluid still moving into the plane at the end never stopped: its window is the whole of ``after``
    (the deceleration included), so it cannot score better than one that stopped."""
    turned = np.nonzero(vz[after] >= -tolerance)[0]
    if turned.size == 0:
        return after, False
    return after[turned[0] :], True


def impact_metrics(run: xr.Dataset, cfg: NormalConfig | None = None) -> xr.Dataset:
    """vz_after (the rebound: the time mean of |mean_i v_z| from the step the approach has stopped to the end
    of the after phase, see rebound_window; or from the first contact with vz_window = 'contact'), with
    the time series of mean v_z and mean |v_xy| over the whole run."""
    cfg = cfg if cfg is not None else NormalConfig()
    t0, t1 = phase_window(run, "after")
    idx = steps_between(run, t0, t1)
    vz = run["v_mean_z"].values[:, 0].astype(np.float64)
    vxy = run["v_xy_mean"].values[:, 0]
    t = run["time"].values
    rebound, stopped = rebound_window(vz, idx, cfg.turn_tolerance)
    window = rebound if cfg.vz_window == "rebound" else idx

    def time_mean_abs(steps: np.ndarray) -> float:
        return float(np.abs(vz[steps]).mean()) if steps.size else float("nan")

    start = float(t[rebound[0]] - t0) if stopped else float("nan")
    out = {
        "vz_particle_after": metric(
            particle_mean_abs_vz(run, float(t[window[0]]) if window.size else float("nan"), t1),
            "m/s",
            "time mean over the frames of vz_after's window of mean_i |v_z,i| (the paper's 'mean |v_z|' read per "
            "particle: particles moving apart in z do not cancel; frame resolution)",
        ),
        "vz_after": described(
            metric(
                time_mean_abs(window),
                "m/s",
                f"time mean of |mean v_z| after impact, window '{cfg.vz_window}' (ideal 0: the fluid stops)",
            ),
            window=cfg.vz_window,
            turn_tolerance=cfg.turn_tolerance,
            depends_on="the window (vz_window, turn_tolerance, after_time) and the time step; read from the per-step "
            "log, so not from the snapshot interval",
        ),
        "vz_after_contact": metric(
            time_mean_abs(idx), "m/s", "time mean of |mean v_z| from the first contact (deceleration included)"
        ),
        "rebound_start": metric(
            start,
            "s",
            "time from the first contact to the step the fluid's mean v_z stopped "
            "pointing toward the plane (NaN: it never did)",
        ),
        "approach_stopped": metric(
            int(stopped), "1", "1 if the fluid's mean v_z stopped pointing toward the plane within the after phase"
        ),
        "vxy_after": metric(
            float(vxy[idx].mean()) if idx.size else float("nan"),
            "m/s",
            "time mean of the mean |v_xy| after the first contact (spreading)",
        ),
        "vz_series": metric(vz, "m/s", "mean v_z over time", dims=("eval_step",)),
        "vxy_series": metric(vxy, "m/s", "mean |v_xy| over time", dims=("eval_step",)),
    }
    ds = xr.Dataset(out, coords={"eval_step_time": ("eval_step", run["time"].values - t0)})
    ds["eval_step_time"].attrs = {"units": "s", "long_name": "time since the first contact"}
    return ds


def particle_mean_abs_vz(run: xr.Dataset, start: float, end: float) -> float:
    """Time mean over the frames in [start, end] [s] of mean_i |v_z,i| [m/s]; NaN without velocity frames
    there (particles taken out of the simulation, NaN in the frames, are left out)."""
    if "velocity" not in run or not np.isfinite(start):
        return float("nan")
    ft = run["frame_time"].values
    sel = np.nonzero((ft >= start - 1e-9) & (ft <= end + 1e-9))[0]
    if sel.size == 0:
        return float("nan")
    vz = np.abs(run["velocity"].values[sel][:, :, 2].astype(np.float64))
    return float(np.nanmean(np.nanmean(vz, axis=1)))


#: the parameter model of a shape shot at the plane (a NormalConfig, or a subclass such as BallConfig)
ShapeConfigT = TypeVar("ShapeConfigT", bound=NormalConfig)


class _NormalShape(_Normal[ShapeConfigT]):
    Config = NormalConfig

    def shape(self, physics: PhysicsConfig) -> tuple[np.ndarray, int]:
        """The fluid's positions around its own centre and the paper's particle count."""
        raise NotImplementedError

    def shape_info(self, fluid: np.ndarray) -> dict:
        """What the scene info records about the fluid's shape besides the counts."""
        return {}

    def sized(self) -> tuple[float, float, float, float]:
        """(height [m], speed [m/s], plane_size [m], after_time [s]) at the config's scale (1 if it has none;
        see sphbench_experiments.scaling)."""
        cfg: NormalConfig = self.config
        k = float(getattr(cfg, "scale", 1.0))
        f = float(np.sqrt(k))
        return cfg.height * k, cfg.speed * f, cfg.plane_size * k, cfg.after_time * f

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        s, h = physics.boundary_spacing, physics.support_radius
        height, speed, plane_size, after_time = self.sized()
        fluid, paper = self.shape(physics)
        info = {
            "paper_count": paper,
            "generated_count": int(fluid.shape[0]),
            **self.shape_info(fluid),
            "scale": float(getattr(self.config, "scale", 1.0)),
            "lattice_offset": list(self.config.lattice_offset),
        }
        fluid[:, 2] += height - fluid[:, 2].min()
        half = 0.5 * plane_size
        plane = centred_plane(half, s)
        v = np.tile([0.0, 0.0, -speed], (fluid.shape[0], 1))
        # The domain box only detects blow-ups: a particle splashed off the plane's edge or back up at up
        # to the impact speed is the method's result, not an instability, so the box holds any particle
        # no faster than the impact speed for the whole run (a particle below the plane has tunnelled).
        reach = speed * (self.approach_cap() + after_time)
        return Scene(
            fluid,
            v,
            plane,
            domain_lo=np.array([-half - h - reach, -half - h - reach, -h]),
            domain_hi=np.array([half + h + reach, half + h + reach, float(fluid[:, 2].max()) + reach]),
            boundary_normals=np.tile([0.0, 0.0, 1.0], (plane.shape[0], 1)),
            info=info,
        )

    def approach_cap(self) -> float:
        """Longest approach before the first contact [s]: three times the free flight, plus 0.1 s."""
        height, speed, _, _ = self.sized()
        return 3.0 * height / speed + 0.1

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: NormalConfig = self.config
        half = 0.5 * self.sized()[2]
        return Protocol(
            phases=(
                Phase(
                    name="approach",
                    until=Trigger(probe="contact", op=">=", value=0.5),
                    max_duration=self.approach_cap(),
                    record=True,
                    must_trigger=True,
                ),
                Phase(name="after", duration=self.sized()[3], record=True),
            ),
            probes=(CONTACT, SPEED_XY),
            frame_fields=(FrameField(name="position"), FrameField(name="velocity")),
            snapshot_interval=0.01,
            escape=cfg.splash,
            escape_limit=cfg.splash_limit,
            # the plane is the footprint with its rim at its own height: a particle that leaves the box above
            # it splashed; one below went through the plane
            escape_container=(-half, -half, half, half, 0.0),
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        return impact_metrics(run, self.config)


class NormalSheet(_NormalShape[NormalConfig]):
    name = "normal_sheet"
    description = "a flat hexagonal sheet of 37 particles shot at the plane"
    rating_rows = ("normal.sheet",)

    def shape(self, physics: PhysicsConfig):
        s = physics.boundary_spacing
        ox, oy = self.config.lattice_offset
        return hex_sheet(3, physics.fluid_spacing, (ox * s, oy * s, 0.0)), 37


class BallConfig(NormalConfig, FroudeScaledConfig):
    radius: float = Field(0.5, gt=0, description="ball radius [m]")
    height: float = Field(1.3, gt=0, description="gap between the ball's lowest point and the plane [m]")
    count_mode: Literal["geometry", "paper"] = Field(
        "paper",
        description="paper: the paper's 359 lattice points nearest the centre, of those within the "
        "radius (a ball of about 0.44 m "
        "radius: at rest density a 0.5 m ball holds 4/3 pi 0.5^3 / V = 524 particles of V = (2 r)^3, so the "
        "paper's radius and count cannot both hold at the rest spacing); geometry: every lattice point within "
        "the radius (527 for 0.5 m)",
    )


def close_packed_ball(radius: float, volume: float) -> np.ndarray:
    """Points of a hexagonal close-packed lattice within ``radius`` of the origin, at the spacing that makes
    one particle per ``volume`` (d^3 / sqrt 2 = volume, so the ball starts at rest density) [m]."""
    d = (np.sqrt(2.0) * volume) ** (1.0 / 3.0)
    dz = d * np.sqrt(2.0 / 3.0)
    n = int(np.ceil(radius / d)) + 2
    rows = []
    for k in range(-n, n + 1):
        shift = (0.0, 0.0) if k % 2 == 0 else (0.5 * d, d * np.sqrt(3.0) / 6.0)
        for j in range(-2 * n, 2 * n + 1):
            for i in range(-n, n + 1):
                x = (i + 0.5 * (j % 2)) * d + shift[0]
                y = j * d * np.sqrt(3.0) / 2.0 + shift[1]
                rows.append((x, y, k * dz))
    pts = np.asarray(rows)
    return pts[np.linalg.norm(pts, axis=1) <= radius + 1e-9]


class NormalBulk(_NormalShape[BallConfig]):
    name = "normal_bulk"
    description = "a ball of close-packed particles (the paper's 359) shot at the plane"
    Config = BallConfig
    rating_rows = ("normal.bulk",)

    def shape(self, physics: PhysicsConfig):
        cfg: BallConfig = self.config
        pts = close_packed_ball(cfg.length(cfg.radius), physics.fluid_volume)
        if cfg.count_mode == "paper":
            pts = pts[np.argsort(np.linalg.norm(pts, axis=1), kind="stable")[: cfg.count(359)]]
        s = physics.boundary_spacing
        ox, oy = cfg.lattice_offset
        return pts + np.array([ox * s, oy * s, 0.0]), 359

    def shape_info(self, fluid: np.ndarray) -> dict:
        centre = fluid.mean(axis=0)
        return {
            "count_mode": self.config.count_mode,
            "configured_radius_m": self.config.radius,
            "ball_radius_m": float(np.linalg.norm(fluid - centre, axis=1).max()),
            "lattice": "hexagonal close-packed at the rest volume per particle",
        }
