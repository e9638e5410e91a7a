"""Two example use-case scenes, not rated: what ``sphbench classify`` measures weights from.

Akhunov et al. 2023 (section 6) weight their rating table by hand for two use cases: shallow water (60 %
tangential sheet, 40 % corner sheet) and pouring water into a glass (30 % normal bulk, 70 % no-motion bulk).
These scenes are small versions of both, so that the hand-set weights can be compared with measured ones
(docs/classify.md). They feed no rating row (``rating_rows`` is empty), so ratings and scores ignore them.

usecase_sloshing: a layer two particles deep in a closed tank, settled for 1 s, shaken along x by a square-wave tank
acceleration (in the tank's frame a uniform body force; velocities are then relative to the walls), then
left to slosh. usecase_pouring: a square column of water leaving a spout at 1 m/s downwards, falling into a
cylindrical glass and settling; particles that splash over the rim and leave the domain are taken out.
"""

from __future__ import annotations

import numpy as np
import xarray as xr
from pydantic import Field

from sphbench.api import Experiment, PluginConfig
from sphbench.config import PhysicsConfig
from sphbench.metrics.planar import average_kinetic_energy
from sphbench.protocol import Action, FrameField, Phase, Protocol
from sphbench.scene import Scene, box_inward_normals, cubic_lattice, sample_open_box, sample_rectangle, unique_points
from sphbench.store import metric
from sphbench_experiments import CITATION
from sphbench_experiments.common import phase_window


class SloshingConfig(PluginConfig):
    tank: tuple[float, float, float] = Field((2.0, 0.5, 0.6), description="inner size of the closed tank [m]")
    layers: int = Field(2, ge=1, le=20, description="depth of the resting layer in fluid particle layers")
    acceleration: float = Field(2.0, gt=0, description="amplitude of the square-wave tank acceleration along x [m/s^2]")
    half_period: float = Field(0.4, gt=0, description="duration of each half wave of the shaking [s]")
    half_waves: int = Field(3, ge=1, le=20, description="half waves of shaking (+a, -a, +a, ...)")
    slosh_time: float = Field(2.0, gt=0, description="free sloshing after the shaking [s]")
    settle_time: float = Field(
        1.0,
        gt=0,
        description="settling from the lattice before the shaking, not recorded "
        "[s] (a fixed time: the relaxation criterion takes about 20 s of simulated time "
        "for this thin layer, and an example scene needs no relaxed state)",
    )


class UsecaseSloshing(Experiment[SloshingConfig]):
    name = "usecase_sloshing"
    description = "example use case (not rated): a shallow layer sloshing in a closed tank"
    citation = CITATION
    Config = SloshingConfig
    rating_rows = ()

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: SloshingConfig = self.config
        dx = physics.fluid_spacing
        lx, ly, lz = cfg.tank
        nx = max(1, int(np.floor((lx - 2 * dx) / dx + 1e-9)) + 1)
        ny = max(1, int(np.floor((ly - 2 * dx) / dx + 1e-9)) + 1)
        fluid = cubic_lattice((dx, dx, 2.0 * physics.particle_radius), (nx, ny, cfg.layers), dx)
        s = physics.boundary_spacing
        lid = sample_rectangle((0.0, 0.0, lz), (1, 0, 0), (0, 1, 0), lx, ly, s)
        box = unique_points(np.concatenate([sample_open_box((0, 0, 0), (lx, ly, lz), s), lid]), 1e-3 * s)
        h = physics.support_radius
        return Scene(
            fluid_x=fluid,
            fluid_v=np.zeros_like(fluid),
            boundary_x=box,
            domain_lo=np.array([-h, -h, -h]),
            domain_hi=np.array([lx + h, ly + h, lz + h]),
            boundary_normals=box_inward_normals(box, (0, 0, 0), (lx, ly, lz), 1e-6),
            info={
                "generated_count": int(fluid.shape[0]),
                "lattice": f"cubic at the rest spacing, {nx} x {ny} x {cfg.layers}",
            },
        )

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: SloshingConfig = self.config
        shakes = tuple(
            Phase(
                name=f"shake{k}",
                duration=cfg.half_period,
                record=True,
                actions=(
                    Action(
                        kind="set_acceleration", vector=((1.0 if k % 2 == 0 else -1.0) * cfg.acceleration, 0.0, 0.0)
                    ),
                ),
            )
            for k in range(cfg.half_waves)
        )
        return Protocol(
            phases=(
                Phase(name="settle", duration=cfg.settle_time, record=False),
                *shakes,
                Phase(
                    name="slosh",
                    duration=cfg.slosh_time,
                    record=True,
                    actions=(Action(kind="set_acceleration", vector=(0.0, 0.0, 0.0)),),
                ),
            ),
            frame_fields=(FrameField(name="position"), FrameField(name="velocity")),
            snapshot_interval=0.02,
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: SloshingConfig = self.config
        pos = run["position"].values.astype(np.float64)
        vel = run["velocity"].values.astype(np.float64)
        t0, _ = phase_window(run, "shake0")
        t = run["frame_time"].values - t0
        energy = average_kinetic_energy(vel, float(run.attrs["particle_mass"]))
        lx = cfg.tank[0]
        # run-up: how high the fluid climbs at the end walls (within a quarter of the tank of either end)
        near_end = (pos[:, :, 0] < 0.25 * lx) | (pos[:, :, 0] > 0.75 * lx)
        run_up = np.where(near_end, pos[:, :, 2], np.nan)
        run_up = np.nanmax(run_up, axis=1, initial=-np.inf) if pos.shape[0] else np.zeros(0)
        run_up = np.where(np.isfinite(run_up), run_up, np.nan)  # no particle near an end wall
        out = {
            "E_avg_series": metric(energy, "J", "average kinetic energy over time", dims=("eval_frame",)),
            "run_up_series": metric(run_up, "m", "highest particle near the end walls over time", dims=("eval_frame",)),
            "run_up_max": metric(
                float(np.nanmax(run_up)) if np.isfinite(run_up).any() else float("nan"),
                "m",
                "highest particle near the end walls",
            ),
        }
        ds = xr.Dataset(out, coords={"eval_frame_time": ("eval_frame", t)})
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time since the shaking began"}
        return ds


class PouringConfig(PluginConfig):
    glass_radius: float = Field(0.35, gt=0, description="inner radius of the cylindrical glass [m]")
    glass_height: float = Field(1.0, gt=0, description="height of the glass wall [m]")
    column: tuple[int, int] = Field(
        (3, 25), description="the falling column: particles per side of its square section, and layers"
    )
    drop_height: float = Field(1.0, gt=0, description="height of the column's lowest layer above the glass floor [m]")
    spout_speed: float = Field(1.0, ge=0, description="downward speed of the column at the start [m/s]")
    pour_time: float = Field(2.5, gt=0, description="simulated time [s]")


def glass_samples(radius: float, height: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Boundary samples and inward unit normals of an open cylindrical glass: a floor disc at z = 0 on a square
    grid and the wall ring by ring, axis at x = y = 0 [m]."""
    n = int(np.floor(radius / spacing))
    k = spacing * np.arange(-n, n + 1)
    xx, yy = np.meshgrid(k, k, indexing="ij")
    inside = xx**2 + yy**2 <= (radius - 0.5 * spacing) ** 2
    floor = np.column_stack([xx[inside], yy[inside], np.zeros(int(inside.sum()))])
    n_theta = max(8, int(np.round(2.0 * np.pi * radius / spacing)))
    theta = 2.0 * np.pi * np.arange(n_theta) / n_theta
    zs = spacing * np.arange(0, int(np.floor(height / spacing)) + 1)
    tt, zz = np.meshgrid(theta, zs, indexing="ij")
    wall = np.column_stack([radius * np.cos(tt.ravel()), radius * np.sin(tt.ravel()), zz.ravel()])
    normals = np.concatenate(
        [
            np.tile([0.0, 0.0, 1.0], (floor.shape[0], 1)),
            np.column_stack([-np.cos(tt.ravel()), -np.sin(tt.ravel()), np.zeros(tt.size)]),
        ]
    )
    return np.concatenate([floor, wall]), normals


class UsecasePouring(Experiment[PouringConfig]):
    name = "usecase_pouring"
    description = "example use case (not rated): a column of water poured into a cylindrical glass"
    citation = CITATION
    Config = PouringConfig
    rating_rows = ()

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: PouringConfig = self.config
        dx = physics.fluid_spacing
        side, layers = cfg.column
        span = (side - 1) * dx
        fluid = cubic_lattice((-0.5 * span, -0.5 * span, cfg.drop_height), (side, side, layers), dx)
        boundary, normals = glass_samples(cfg.glass_radius, cfg.glass_height, physics.boundary_spacing)
        top = float(fluid[:, 2].max())
        reach = cfg.glass_radius + 1.0
        return Scene(
            fluid_x=fluid,
            fluid_v=np.tile([0.0, 0.0, -cfg.spout_speed], (fluid.shape[0], 1)),
            boundary_x=boundary,
            boundary_normals=normals,
            domain_lo=np.array([-reach, -reach, -physics.support_radius]),
            domain_hi=np.array([reach, reach, top + 1.0]),
            info={
                "generated_count": int(fluid.shape[0]),
                "column_top_m": top,
                "lattice": f"cubic at the rest spacing, {side} x {side} x {layers}",
            },
        )

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: PouringConfig = self.config
        r = cfg.glass_radius
        return Protocol(
            phases=(Phase(name="pour", duration=cfg.pour_time, record=True),),
            frame_fields=(FrameField(name="position"), FrameField(name="velocity")),
            snapshot_interval=0.02,
            escape="remove",
            escape_limit=0.5,
            escape_container=(-r, -r, r, r, cfg.glass_height),
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: PouringConfig = self.config
        pos = run["position"].values.astype(np.float64)
        vel = run["velocity"].values.astype(np.float64)
        live = np.all(np.isfinite(pos), axis=2)
        inside = (
            live
            & (np.hypot(pos[:, :, 0], pos[:, :, 1]) < cfg.glass_radius)
            & (np.where(live, pos[:, :, 2], np.inf) < cfg.glass_height)
        )
        filled = inside.mean(axis=1) if pos.shape[0] else np.zeros(0)
        speed2 = np.where(live[:, :, None], vel, 0.0)
        energy = (
            average_kinetic_energy(speed2, float(run.attrs["particle_mass"]))
            * pos.shape[1]
            / np.maximum(live.sum(axis=1), 1)
        )
        t = run["frame_time"].values
        out = {
            "fill_fraction_series": metric(
                filled, "1", "fraction of the particles inside the glass over time", dims=("eval_frame",)
            ),
            "fill_fraction_end": metric(
                float(filled[-1]) if filled.size else float("nan"),
                "1",
                "fraction of the particles inside the glass at the end",
            ),
            "E_avg_series": metric(energy, "J", "average kinetic energy over time", dims=("eval_frame",)),
        }
        ds = xr.Dataset(out, coords={"eval_frame_time": ("eval_frame", t)})
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time since the pour began"}
        return ds
