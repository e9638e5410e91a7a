"""The no-motion group (experiments.md): a lone particle, hexagonal sheets and a settling column.

Scenes are generated from geometry with documented lattices; counts are recorded beside the paper's.
"""

from __future__ import annotations

import json
from typing import ClassVar, Literal

import numpy as np
import xarray as xr
from pydantic import Field, ValidationInfo, model_validator

from sphbench.api import Experiment, PluginConfig
from sphbench.config import PhysicsConfig
from sphbench.metrics.bulk import percentile_std, time_histogram, wasserstein_to_uniform
from sphbench.metrics.planar import average_kinetic_energy, mean_std, relative_height, tangential_displacement
from sphbench.protocol import Phase
from sphbench.scene import Scene, cubic_lattice, hex_sheet, sample_open_box, sample_rectangle
from sphbench.store import metric
from sphbench_experiments import CITATION
from sphbench_experiments.geometry import rest_height

RINGS = {"single": 0, "ring1": 1, "ring2": 2}
PAPER_COUNTS = {"single": 1, "ring1": 7, "ring2": 19}


class PlanarConfig(PluginConfig):
    plane_size: float = Field(3.0, gt=0, description="side of the square boundary plane [m]")
    start_height: float | Literal["rest"] = Field(
        "rest", description="fluid height above the plane [m], or 'rest': where the summed density is rho0"
    )

    @model_validator(mode="after")
    def _geometry_fits(self, info: ValidationInfo) -> PlanarConfig:
        """Start above the plane and below the domain top (the plane size); with the run's physics in the
        validation context: a plane reaching one support radius beyond the sheet on every side (a
        smaller one leaves the fluid without the boundary's support), and a buildable sample count."""
        if self.start_height != "rest":
            if not self.start_height > 0:
                raise ValueError(f"start_height = {self.start_height!r} m is not above the plane; "
                                 "allowed: a height > 0 m, or 'rest'")
            if self.start_height >= self.plane_size:
                raise ValueError(f"start_height = {self.start_height!r} m is above the domain, whose top is at "
                                 f"plane_size = {self.plane_size!r} m; allowed: 0 < start_height < plane_size")
        context = info.context or {}
        physics = context.get("physics")
        if physics is not None:
            rings = RINGS.get(context.get("variant") or "single", 0)
            needed = 2.0 * (rings * physics.fluid_spacing + physics.support_radius)
            if self.plane_size < needed:
                raise ValueError(f"plane_size = {self.plane_size!r} m is too small: the plane must reach one "
                                 f"support radius beyond the fluid on every side; allowed: >= {needed:.4g} m")
            from sphbench.validate import check_buildable

            check_buildable((self.plane_size / physics.boundary_spacing + 1.0) ** 2,
                            f"plane_size = {self.plane_size!r} m (sampled at {physics.boundary_spacing!r} m)")
        return self


def planar_scene(physics: PhysicsConfig, cfg: PlanarConfig, rings: int, paper_count: int) -> Scene:
    size = cfg.plane_size
    centre = np.array([0.5 * size, 0.5 * size, 0.0])
    plane = sample_rectangle((0.0, 0.0, 0.0), (1, 0, 0), (0, 1, 0), size, size, physics.boundary_spacing)
    sheet = hex_sheet(rings, physics.fluid_spacing, centre)
    z = rest_height(sheet[:, :2], plane, physics) if cfg.start_height == "rest" else float(cfg.start_height)
    sheet[:, 2] = z
    h = physics.support_radius
    return Scene(
        fluid_x=sheet,
        fluid_v=np.zeros_like(sheet),
        boundary_x=plane,
        domain_lo=np.array([0.0, 0.0, -h]),
        domain_hi=np.array([size, size, size]),
        fluid_pairs=sheet.shape[0] > 1,
        info={"paper_count": paper_count, "generated_count": int(sheet.shape[0]), "start_height_m": float(z),
              "lattice": "hexagonal in-plane at 2 r"},
    )


def relaxation_frames(run: xr.Dataset) -> xr.Dataset:
    """Frames of the relaxation phase up to the relaxation time t0."""
    phases = json.loads(run.attrs["phases"])
    t0 = phases[0]["start_time"] + phases[0]["relaxation_time"]
    keep = (run["frame_phase"].values == 0) & (run["frame_time"].values <= t0 + 1e-9)
    return run.isel(frame=np.nonzero(keep)[0])


def planar_metrics(run: xr.Dataset) -> xr.Dataset:
    ev = relaxation_frames(run)
    pos = ev["position"].values.astype(np.float64)
    vel = ev["velocity"].values.astype(np.float64)
    mass = float(run.attrs["particle_mass"])
    t = ev["frame_time"].values
    series = {
        "D_rel": (tangential_displacement(pos), "m", "relative tangential displacement"),
        "H_rel": (relative_height(pos), "m", "relative height"),
        "E_avg": (average_kinetic_energy(vel, mass), "J", "average kinetic energy"),
    }
    out = {}
    for name, (s, units, long_name) in series.items():
        out[f"{name}_series"] = metric(s, units, f"{long_name} over time", dims=("eval_frame",))
        mu, sd = mean_std(s)
        out[f"{name}_mean"] = metric(mu, units, f"time mean of the {long_name}")
        out[f"{name}_std"] = metric(sd, units, f"time standard deviation of the {long_name}")
    ds = xr.Dataset(out, coords={"eval_frame_time": ("eval_frame", t)})
    ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time of the evaluated frame"}
    return ds


class _Planar(Experiment):
    Config = PlanarConfig
    citation = CITATION
    snapshot_fields: ClassVar[tuple[str, ...]] = ("position", "velocity")
    default_snapshot_interval: ClassVar[float] = 0.01

    def _rings(self, variant: str) -> str:
        return "single"

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        key = self._rings(variant)
        return planar_scene(physics, self.config, RINGS[key], PAPER_COUNTS[key])

    def phases(self, physics: PhysicsConfig, variant: str) -> list[Phase]:
        return [Phase("relax", until_relaxed=True, record=True)]

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        return planar_metrics(run)


class NoMotionSingle(_Planar):
    name = "no_motion_single"
    description = "one fluid particle resting on a horizontal boundary plane"
    rating_rows = ("no_motion.single",)


class NoMotionSheet(_Planar):
    name = "no_motion_sheet"
    description = "a hexagonal sheet (1 + 6 or 1 + 6 + 12 particles) resting on a plane"
    variants = ("ring1", "ring2")
    rating_rows = ("no_motion.sheet",)

    def _rings(self, variant: str) -> str:
        return variant


class BulkConfig(PluginConfig):
    container: tuple[float, float, float] = Field((1.0, 1.0, 20.0), description="box interior [m]")
    block_side: float = Field(0.75, gt=0, description="fluid block cross-section side [m]")
    paper_count: int = Field(1478, ge=1, description="the paper's particle count")
    count_mode: Literal["paper", "geometry"] = Field(
        "paper",
        description="paper: fill the block's lattice layer by layer up to paper_count particles; "
        "geometry: full layers only, as many as the paper's volume allows",
    )
    bottom_gap_radii: float = Field(5.0, ge=0, description="gap between floor and block, in particle radii")
    measure_time: float = Field(10.0, gt=0, description="evaluated time after relaxation [s]")
    near_boundary_factor: float = Field(1.5, gt=0, description="near-boundary particles: closer than this x h")
    wasserstein_order: Literal[1, 2] = Field(1, description="order of the Wasserstein distance W(p)")
    histogram_bins: int = Field(64, ge=4, le=4096, description="value bins of the 2D time histograms")

    @model_validator(mode="after")
    def _column_fits(self, info: ValidationInfo) -> BulkConfig:
        """A container of positive size; with the run's physics in the validation context: a block
        cross-section that holds at least one particle and fits the floor, a column of paper_count
        particles (laid out as the scene does, layer by layer) that fits below the container's top, and
        a buildable sample count."""
        if not all(side > 0 for side in self.container):
            raise ValueError(f"container = {list(self.container)} m: every side must be > 0 m")
        physics = (info.context or {}).get("physics")
        if physics is None:
            return self
        dx, r = physics.fluid_spacing, physics.particle_radius
        lx, ly, lz = self.container
        n_side = int(np.floor(self.block_side / dx + 1e-9))
        if n_side < 1:
            raise ValueError(f"block_side = {self.block_side!r} m holds no particle of diameter 2 r = {dx:g} m; "
                             f"allowed: block_side >= {dx:g} m")
        if n_side * dx > min(lx, ly) + 1e-9:
            raise ValueError(f"block_side = {self.block_side!r} m holds {n_side} x {n_side} particles "
                             f"({n_side * dx:g} m wide), wider than the container floor ({lx:g} x {ly:g} m); "
                             f"allowed: block_side <= {min(lx, ly):g} m")
        per_layer = n_side * n_side
        layers = (int(np.ceil(self.paper_count / per_layer)) if self.count_mode == "paper"
                  else max(1, self.paper_count // per_layer))
        top = (self.bottom_gap_radii + 1.0) * r + (layers - 1) * dx + r
        if top > lz:
            room = int(np.floor((lz - (self.bottom_gap_radii + 2.0) * r) / dx + 1e-9)) + 1
            largest = max(0, room) * per_layer
            raise ValueError(f"paper_count = {self.paper_count} particles make {layers} layers of {per_layer}, a "
                             f"column reaching {top:.4g} m, above the container's top at {lz:g} m; allowed with "
                             f"this container and gap: paper_count <= {largest}")
        from sphbench.validate import check_buildable

        spacing = physics.boundary_spacing
        samples = (lx / spacing + 1) * (ly / spacing + 1) + 2 * (lx + ly) / spacing * (lz / spacing + 1)
        check_buildable(samples, f"container = {list(self.container)} m (walls sampled at {spacing!r} m)")
        check_buildable(float(layers) * per_layer, f"block_side = {self.block_side!r} m at particle_radius = {r!r} m "
                        f"({n_side} x {n_side} x {layers} lattice)")
        return self


class NoMotionBulk(Experiment):
    name = "no_motion_bulk"
    description = "a fluid column settling in a tall box container"
    citation = CITATION
    Config = BulkConfig
    rating_rows = ("no_motion.bulk",)
    snapshot_fields: ClassVar[tuple[str, ...]] = ("pressure", "speed", "boundary_distance")
    default_snapshot_interval: ClassVar[float] = 0.02

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: BulkConfig = self.config
        dx = physics.fluid_spacing
        r = physics.particle_radius
        lx, ly, lz = cfg.container
        # Particles (of diameter dx) that fit in the block's cross-section: 7 x 7 for 0.75 m.
        n_side = max(1, int(np.floor(cfg.block_side / dx + 1e-9)))
        per_layer = n_side * n_side
        if cfg.count_mode == "paper":
            layers = int(np.ceil(cfg.paper_count / per_layer))
            count = cfg.paper_count
        else:
            layers = max(1, int(cfg.paper_count // per_layer))
            count = layers * per_layer
        span = (n_side - 1) * dx
        origin = np.array([0.5 * (lx - span), 0.5 * (ly - span), (cfg.bottom_gap_radii + 1.0) * r])
        fluid = cubic_lattice(origin, (n_side, n_side, layers), dx)[:count]
        box = sample_open_box((0.0, 0.0, 0.0), (lx, ly, lz), physics.boundary_spacing)
        h = physics.support_radius
        return Scene(
            fluid_x=fluid,
            fluid_v=np.zeros_like(fluid),
            boundary_x=box,
            domain_lo=np.array([-h, -h, -h]),
            domain_hi=np.array([lx + h, ly + h, lz + h]),
            info={"paper_count": cfg.paper_count, "generated_count": int(count), "count_mode": cfg.count_mode,
                  "lattice": f"cubic at 2 r, {n_side} x {n_side} per layer, {layers} layers",
                  "fluid_volume_m3": float(count * dx**3)},
        )

    def phases(self, physics: PhysicsConfig, variant: str) -> list[Phase]:
        return [Phase("relax", until_relaxed=True, record=False),
                Phase("measure", duration=self.config.measure_time, record=True)]

    def reference_pressure(self, n_fluid: int, physics: PhysicsConfig) -> float:
        """p_max = rho0 |g| V / A, V = N (2 r)^3 and A the container's floor area [Pa]."""
        lx, ly, _ = self.config.container
        volume = n_fluid * physics.fluid_spacing**3
        return physics.rest_density * float(np.linalg.norm(physics.gravity)) * volume / (lx * ly)

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: BulkConfig = self.config
        physics = PhysicsConfig(**json.loads(run.attrs["config"])["physics"])
        keep = np.nonzero(run["frame_phase"].values == 1)[0]
        ev = run.isel(frame=keep)
        p = ev["pressure"].values.astype(np.float64)
        v = ev["speed"].values.astype(np.float64)
        near = ev["boundary_distance"].values < cfg.near_boundary_factor * physics.support_radius
        bulk = ~near
        p_max = self.reference_pressure(int(run.attrs["n_fluid"]), physics)
        out = {"p_max": metric(p_max, "Pa", "hydrostatic reference pressure at the bottom")}
        for label, values, units in (("p", p, "Pa"), ("v", v, "m/s")):
            for region, mask in (("near", near), ("bulk", bulk)):
                sigma, series = percentile_std(values, mask)
                what = "pressure" if label == "p" else "velocity"
                out[f"sigma_{label}_{region}"] = metric(
                    sigma, units, f"std over time of the per-frame 95th percentile of {what}, {region} particles")
                out[f"{label}95_{region}_series"] = metric(
                    series, units, f"per-frame 95th percentile of {what}, {region} particles", dims=("eval_frame",))
        w = np.array([wasserstein_to_uniform(p[f], p_max, cfg.wasserstein_order) for f in range(p.shape[0])])
        out["W_p"] = metric(float(w.mean()) if w.size else float("nan"), "Pa",
                            f"mean order-{cfg.wasserstein_order} Wasserstein distance of pressures to U[0, p_max]")
        out["W_p_series"] = metric(w, "Pa", "per-frame Wasserstein distance to the ideal", dims=("eval_frame",))
        p_edges = np.linspace(0.0, 1.5 * p_max, cfg.histogram_bins + 1)
        v_top = max(float(v.max()) if v.size else 0.0, 1e-6)
        v_edges = np.linspace(0.0, v_top, cfg.histogram_bins + 1)
        for region, mask in (("near", near), ("bulk", bulk)):
            out[f"hist_p_{region}"] = metric(time_histogram(p, p_edges, mask), "1",
                                             f"fraction of {region} particles per pressure bin and frame",
                                             dims=("eval_frame", "p_bin"))
            out[f"hist_v_{region}"] = metric(time_histogram(v, v_edges, mask), "1",
                                             f"fraction of {region} particles per speed bin and frame",
                                             dims=("eval_frame", "v_bin"))
        out["near_fraction"] = metric(float(near.mean()) if near.size else float("nan"), "1",
                                      "mean fraction of near-boundary particles")
        coords = {
            "eval_frame_time": ("eval_frame", ev["frame_time"].values),
            "p_bin_center": ("p_bin", 0.5 * (p_edges[1:] + p_edges[:-1])),
            "v_bin_center": ("v_bin", 0.5 * (v_edges[1:] + v_edges[:-1])),
        }
        ds = xr.Dataset(out, coords=coords)
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time of the evaluated frame"}
        ds["p_bin_center"].attrs = {"units": "Pa", "long_name": "pressure bin centre"}
        ds["v_bin_center"].attrs = {"units": "m/s", "long_name": "speed bin centre"}
        return ds
