"""The tangential-motion group (Akhunov et al. 2023, section 5.2): the planar scenes of the no-motion group
pushed along the plane, and a fluid cylinder released on the plane.

tangential_single / tangential_sheet start from the relaxed state of no_motion_single / no_motion_sheet
(the same scene key, so the relaxation is computed once and reused), accelerate at 10 m/s^2 along +x
until the mean x velocity reaches 1 m/s (within 0.01 m/s: the trigger stops the acceleration on the exact
step), then coast for 5 s. Artificial roughness shows as height changes, artificial resistance as the
kinetic energy's decay; a fluid that gains energy with no force acting is physically unreasonable.

Phases that must end by their trigger (``must_trigger``; at the cap instead, the run is ``incomplete``):
tangential_single and tangential_sheet: ``push`` (the mean x velocity reaches 1 - 0.01 m/s within its
cap of 10 times the nominal push plus 1 s). tangential_bulk: none (relaxation, then a fixed release
time). Every ``relax`` phase that hits relaxation.max_time makes the run ``capped``.

tangential_bulk's ``scale`` (sphbench_experiments.scaling; the quick preset) shrinks the radius and the
floor by k, the count by k^3 and the release time by sqrt(k) (the barrel gap stays one rest spacing).
Its metrics then scale as: mu_r (and the radius series and bins) by k; sigma_prob and sigma_r not at all.
"""

from __future__ import annotations

import json
from typing import Literal

import numpy as np
import xarray as xr
from pydantic import Field, ValidationInfo, field_validator, model_validator
from scipy.optimize import least_squares

from sphbench.api import Experiment
from sphbench.config import PhysicsConfig
from sphbench.metrics.planar import average_kinetic_energy, mean_std, relative_height
from sphbench.protocol import Action, FrameField, Phase, Protocol, Trigger
from sphbench.scene import Scene, centred_plane
from sphbench.store import metric
from sphbench_experiments import CITATION
from sphbench_experiments.common import check_push_reachable, described, phase_frames, phase_window
from sphbench_experiments.planar import PlanarConfig, planar_scene, planar_scene_key
from sphbench_experiments.scaling import FroudeScaledConfig

#: the paper's fixed amplitude of the energy fit [J] (Akhunov et al. 2023, section 5.2)
PAPER_AMPLITUDE = 0.25


class TangentialPlanarConfig(PlanarConfig):
    acceleration: float = Field(10.0, gt=0, description="tangential acceleration along +x [m/s^2]")
    target_speed: float = Field(1.0, gt=0, description="mean x velocity at which the push stops [m/s]")
    speed_tolerance: float = Field(0.01, ge=0, description="the push stops at target_speed - tolerance [m/s]")
    measure_time: float = Field(5.0, gt=0, description="coasting time evaluated [s]")
    fit_amplitude: Literal["nominal", "paper", "start_energy"] = Field(
        "nominal",
        description="a of E(t) = a exp(b t). The paper fixes a instead of fitting it (Akhunov et al. "
        "2023, section 5.2: 'calculate the b coefficient while setting a = .25'); its .25 J is the start energy "
        "m v^2 / 2 of its own particles (rho0 (4/3) pi r^3 = 0.52 kg) at the 1 m/s target. 'nominal' (default): "
        "the same rule for this run's particles, a = m target_speed^2 / 2 (0.5 J for the benchmark's 1 kg "
        "cube-volume particles, 0.26 J with physics.particle_volume = 'sphere'); 'paper': a = 0.25 J literally "
        "(with 1 kg particles every lossless coast then fits b = +0.19 1/s: the mass, not the method); "
        "'start_energy': the measured average kinetic energy when the push stops",
    )

    @field_validator("fit_amplitude", mode="before")
    @classmethod
    def _old_name(cls, v: object) -> object:
        # run files written before the rename store 'theoretical' for the measured start energy
        return "start_energy" if v == "theoretical" else v

    @model_validator(mode="after")
    def _push_can_happen(self) -> TangentialPlanarConfig:
        check_push_reachable(self.speed_tolerance, self.target_speed)
        return self


def exponential_rate(t: np.ndarray, energy: np.ndarray, a: float) -> tuple[float, float]:
    """b of E(t) = a exp(b t) with a fixed, by least squares on E (robust where E reaches 0), and the fit's
    root-mean-square residual relative to a [1/s, -].

    The derivative is analytic: a finite-difference step relative to b (curve_fit's) vanishes at b = 0
    and left a constant energy far from a at b = 0. The start value is the slope through the origin of
    log(E / a), which is the least-squares b on log E with the intercept held at log a."""
    t = np.asarray(t, dtype=np.float64)
    e = np.asarray(energy, dtype=np.float64)
    if t.size < 2 or a <= 0 or not np.all(np.isfinite(e)):
        return float("nan"), float("nan")
    positive = e > 0
    tp = t[positive]
    guess = float(np.sum(tp * np.log(e[positive] / a)) / np.sum(tp**2)) if positive.sum() >= 2 and np.any(tp) else -1.0
    fit = least_squares(
        lambda b: a * np.exp(b[0] * t) - e,
        x0=[guess],
        jac=lambda b: (a * t * np.exp(b[0] * t))[:, None],
        method="lm",
        xtol=1e-14,
        ftol=1e-14,
    )
    b = float(fit.x[0])
    residual = float(np.sqrt(np.mean((a * np.exp(b * t) - e) ** 2)) / a)
    return b, residual


class _TangentialPlanar(Experiment[TangentialPlanarConfig]):
    Config = TangentialPlanarConfig
    citation = CITATION

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        return planar_scene(physics, self.config, variant)

    def scene_key(self, physics: PhysicsConfig, variant: str) -> dict:
        return planar_scene_key(self.config, variant)

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: TangentialPlanarConfig = self.config
        push = cfg.target_speed / cfg.acceleration
        return Protocol(
            phases=(
                Phase(name="relax", until_relaxed=True, record=False),
                Phase(
                    name="push",
                    until=Trigger(probe="v_mean_x", op=">=", value=cfg.target_speed - cfg.speed_tolerance),
                    max_duration=10.0 * push + 1.0,
                    record=False,
                    must_trigger=True,
                    actions=(Action(kind="set_acceleration", vector=(cfg.acceleration, 0.0, 0.0)),),
                ),
                Phase(
                    name="coast",
                    duration=cfg.measure_time,
                    record=True,
                    actions=(Action(kind="set_acceleration", vector=(0.0, 0.0, 0.0)),),
                ),
            ),
            frame_fields=(FrameField(name="position"), FrameField(name="velocity")),
            snapshot_interval=0.01,
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: TangentialPlanarConfig = self.config
        ev = phase_frames(run, 2)
        pos = ev["position"].values.astype(np.float64)
        vel = ev["velocity"].values.astype(np.float64)
        mass = float(run.attrs["particle_mass"])
        t0, _ = phase_window(run, "coast")
        t = ev["frame_time"].values - t0
        energy = average_kinetic_energy(vel, mass)
        height = relative_height(pos)
        # the step on which the push's trigger fired is the first one logged with the next phase; the
        # start_energy amplitude is the average kinetic energy then, m v0^2 / 2 with v0 the rms speed
        coasting = np.nonzero(run["phase"].values[:, 0] == 2)[0]
        e0 = float(run["e_kin"].values[coasting[0], 0]) if coasting.size else float("nan")
        v0 = float(np.sqrt(2.0 * e0 / mass))
        nominal = 0.5 * mass * cfg.target_speed**2
        a = {"paper": PAPER_AMPLITUDE, "nominal": nominal}.get(cfg.fit_amplitude, e0)
        b, residual = exponential_rate(t, energy, a)
        h_mean, h_std = mean_std(height)
        e_mean, _ = mean_std(energy)
        out = {
            "b": described(
                metric(b, "1/s", "decay rate b of E_avg(t) = a exp(b t) (b > 0: energy gained with no force)"),
                fit_amplitude=cfg.fit_amplitude,
                a_J=a,
                depends_on="the amplitude a (fit_amplitude), the coasting window (measure_time) and the "
                "snapshot interval (the frames fitted)",
            ),
            "a": metric(a, "J", f"amplitude a of the fit ({cfg.fit_amplitude})"),
            "E_start": metric(e0, "J", "average kinetic energy when the push stopped"),
            "fit_residual": metric(residual, "1", "root-mean-square residual of the fit relative to a"),
            "v0": metric(v0, "m/s", "rms speed when the push stopped"),
            "H_rel_std": metric(h_std, "m", "time standard deviation of the relative height while coasting"),
            "E_avg_mean": metric(e_mean, "J", "time mean of the average kinetic energy while coasting"),
            "distance": metric(
                float(np.mean(pos[-1, :, 0] - pos[0, :, 0])) if pos.shape[0] else float("nan"),
                "m",
                "mean distance travelled while coasting",
            ),
            "H_rel_series": metric(height, "m", "relative height over time", dims=("eval_frame",)),
            "E_avg_series": metric(energy, "J", "average kinetic energy over time", dims=("eval_frame",)),
        }
        ds = xr.Dataset(out, coords={"eval_frame_time": ("eval_frame", t)})
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time since the push stopped"}
        return ds


class TangentialSingle(_TangentialPlanar):
    name = "tangential_single"
    description = "one particle on the plane, pushed tangentially to 1 m/s, then coasting"
    variants = ("generic", "cell_centre", "on_sample")
    rated_variants = ("generic",)
    rating_rows = ("tangential.single",)


class TangentialSheet(_TangentialPlanar):
    name = "tangential_sheet"
    description = "the two hexagonal sheets of no_motion_sheet, pushed tangentially to 1 m/s, then coasting"
    variants = ("ring1", "ring2", "ring1_cell_centre", "ring2_cell_centre")
    rated_variants = ("ring1", "ring2")
    rating_rows = ("tangential.sheet",)


# -- the cylinder ----------------------------------------------------------------------------------------
class CylinderConfig(FroudeScaledConfig):
    radius: float = Field(1.0, gt=0, description="cylinder radius [m]")
    paper_count: int = Field(3876, ge=1, description="particles (the paper's count; the height follows)")
    barrel_gap: float | None = Field(
        None, gt=0, description="barrel radius minus cylinder radius [m] (default: one rest spacing)"
    )
    plane_size: float = Field(12.0, gt=0, description="side of the square floor [m]")
    release_time: float = Field(2.0, gt=0, description="simulated time after the barrel is removed [s]")
    angle_bins: int = Field(200, ge=8, le=3600, description="bins of the polar angle distribution")
    radius_bins: int = Field(64, ge=4, le=4096, description="bins of the polar radius histogram")
    lattice_offset: tuple[float, float] = Field(
        (0.31, 0.17), description="axis position in boundary-lattice units from a floor sample (a generic site)"
    )

    @model_validator(mode="after")
    def _fits(self, info: ValidationInfo) -> CylinderConfig:
        physics = (info.context or {}).get("physics")
        plane, radius = self.length(self.plane_size), self.length(self.radius)
        if physics is not None and plane < 2.0 * (radius + physics.support_radius):
            at = "" if self.scale == 1.0 else f" (x scale = {self.scale!r}: {plane:g} m against radius {radius:g} m)"
            raise ValueError(
                f"plane_size = {self.plane_size!r} m{at} is smaller than the cylinder; allowed: "
                f"plane_size x scale >= {2.0 * (radius + physics.support_radius):.4g} m"
            )
        return self


def cylinder_particles(radius: float, count: int, spacing: float, z0: float) -> np.ndarray:
    """Cubic-lattice points within ``radius`` of the axis, layer by layer from ``z0`` up, the first ``count``."""
    n = int(np.ceil(radius / spacing)) + 1
    k = spacing * np.arange(-n, n + 1)
    xx, yy = np.meshgrid(k, k, indexing="ij")
    inside = xx**2 + yy**2 <= radius**2 + 1e-12
    layer = np.column_stack([xx[inside], yy[inside]])
    layers = int(np.ceil(count / layer.shape[0]))
    pts = np.concatenate([np.column_stack([layer, np.full(layer.shape[0], z0 + spacing * j)]) for j in range(layers)])
    return pts[:count]


class TangentialBulk(Experiment[CylinderConfig]):
    name = "tangential_bulk"
    description = "a fluid cylinder held by a barrel while it relaxes, then released on the plane for 2 s"
    citation = CITATION
    Config = CylinderConfig
    rating_rows = ("tangential.bulk",)

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: CylinderConfig = self.config
        dx = physics.fluid_spacing
        s = physics.boundary_spacing
        h = physics.support_radius
        centre = np.array([cfg.lattice_offset[0] * s, cfg.lattice_offset[1] * s])
        gap = cfg.barrel_gap if cfg.barrel_gap is not None else dx
        radius = cfg.length(cfg.radius)
        fluid = cylinder_particles(radius, cfg.count(cfg.paper_count), dx, 1.25 * dx)
        fluid[:, :2] += centre
        height = float(fluid[:, 2].max()) + dx
        floor = centred_plane(0.5 * cfg.length(cfg.plane_size), s)
        rb = radius + gap
        n_theta = max(8, int(np.round(2.0 * np.pi * rb / s)))
        theta = 2.0 * np.pi * np.arange(n_theta) / n_theta
        zs = s * np.arange(1, int(np.ceil((height + 2 * h) / s)) + 1)
        tt, zz = np.meshgrid(theta, zs, indexing="ij")
        barrel = np.column_stack([centre[0] + rb * np.cos(tt.ravel()), centre[1] + rb * np.sin(tt.ravel()), zz.ravel()])
        boundary = np.concatenate([floor, barrel])
        normals = np.concatenate(
            [
                np.tile([0.0, 0.0, 1.0], (floor.shape[0], 1)),
                np.column_stack([-np.cos(tt.ravel()), -np.sin(tt.ravel()), np.zeros(tt.size)]),
            ]
        )
        half = 0.5 * cfg.length(cfg.plane_size)
        return Scene(
            fluid_x=fluid,
            fluid_v=np.zeros_like(fluid),
            boundary_x=boundary,
            domain_lo=np.array([-half - h, -half - h, -h]),
            domain_hi=np.array([half + h, half + h, height + 10.0]),
            boundary_groups={"barrel": np.arange(floor.shape[0], boundary.shape[0])},
            boundary_normals=normals,
            info={
                "paper_count": 3876,
                "generated_count": int(fluid.shape[0]),
                "height_m": height,
                "barrel_radius_m": rb,
                "axis_xy_m": centre.tolist(),
                "lattice": "cubic at the rest spacing within the radius, layer by layer",
                "scale": cfg.scale,
                "time_factor": cfg.time_factor,
            },
        )

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: CylinderConfig = self.config
        return Protocol(
            phases=(
                Phase(name="relax", until_relaxed=True, record=False),
                Phase(
                    name="release",
                    duration=cfg.release_time * cfg.time_factor,
                    record=True,
                    actions=(Action(kind="remove_boundary", group="barrel"),),
                ),
            ),
            frame_fields=(FrameField(name="position"),),
            snapshot_interval=0.02,
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: CylinderConfig = self.config
        ev = phase_frames(run, 1)
        pos = ev["position"].values.astype(np.float64)
        centre = np.asarray(json.loads(run.attrs["scene_info"])["axis_xy_m"])
        rel = pos[:, :, :2] - centre
        radius = np.linalg.norm(rel, axis=2)
        angle = np.arctan2(rel[:, :, 1], rel[:, :, 0])
        last_r, last_a = radius[-1], angle[-1]
        edges = np.linspace(-np.pi, np.pi, cfg.angle_bins + 1)
        counts, _ = np.histogram(last_a, bins=edges)
        prob = counts / max(counts.sum(), 1)
        sigma_prob = float(np.sqrt(np.mean((prob - 1.0 / cfg.angle_bins) ** 2)))
        mu_r = float(last_r.mean())
        which = np.clip(np.digitize(last_a, edges) - 1, 0, cfg.angle_bins - 1)
        sums = np.bincount(which, weights=last_r, minlength=cfg.angle_bins)
        per_bin = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
        sigma_r = float(np.nanstd(per_bin) / mu_r) if mu_r > 0 else float("nan")
        r_edges = np.linspace(0.0, max(float(radius.max()), 1e-6), cfg.radius_bins + 1)
        hist_r = (
            np.stack([np.histogram(r, bins=r_edges)[0] / r.size for r in radius])
            if radius.size
            else np.zeros((0, cfg.radius_bins))
        )
        t0, _ = phase_window(run, "release")
        out = {
            "sigma_prob": metric(
                sigma_prob,
                "1",
                "root-mean-square deviation of the polar angle bin probabilities from uniform at the end (anisotropy)",
            ),
            "mu_r": metric(mu_r, "m", "mean polar radius at the end (larger: less resistance)"),
            "sigma_r": metric(sigma_r, "1", "std over angle bins of the per-bin mean radius, over mu_r, at the end"),
            "angle_probability": metric(prob, "1", "polar angle distribution at the end", dims=("angle_bin",)),
            "hist_r": metric(
                hist_r, "1", "fraction of particles per polar radius bin and frame", dims=("eval_frame", "r_bin")
            ),
            "mean_radius_series": metric(radius.mean(axis=1), "m", "mean polar radius over time", dims=("eval_frame",)),
        }
        ds = xr.Dataset(
            out,
            coords={
                "eval_frame_time": ("eval_frame", ev["frame_time"].values - t0),
                "angle_bin_center": ("angle_bin", 0.5 * (edges[1:] + edges[:-1])),
                "r_bin_center": ("r_bin", 0.5 * (r_edges[1:] + r_edges[:-1])),
            },
        )
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time since the release"}
        ds["angle_bin_center"].attrs = {"units": "rad", "long_name": "polar angle bin centre"}
        ds["r_bin_center"].attrs = {"units": "m", "long_name": "polar radius bin centre"}
        return ds
