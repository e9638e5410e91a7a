"""The corner group (Akhunov et al. 2023, section 5.4): fluid driven into a concave corner where a floor
meets a wall, from one particle to the classical dam break.

- corner_single: a particle rests on the floor, is pushed along +x to 1 m/s and coasts into the wall;
  ideal is that it stops at the corner, while artificial corner smoothing deflects it upward.
- corner_sheet: a one-layer sheet in one half of a divided container; the divider is removed, the sheet
  pushed to 1 m/s (within 5 %) toward the far wall; evaluated for 2 s after its first impact.
- corner_bulk: the dam break: a column in the small section of a divided tank; the divider is removed
  and the flow runs 11 s with three wave impacts. Whole frames of 113k particles over 11 s would not
  fit in memory, so the frames hold device-computed statistics of the velocity components and one
  whole snapshot at 5/6 s after the release.

Phases that must end by their trigger (``must_trigger``; at the cap instead, the run is ``incomplete``):
corner_single and corner_sheet: ``push`` (the speed is reached) and ``coast`` (the particle or sheet
reaches the far wall: no impact, nothing to evaluate). corner_bulk: none (relaxation, then a fixed flow
time). Every ``relax`` phase that hits relaxation.max_time makes the run ``capped``.
"""

from __future__ import annotations

import json
from typing import Any, Literal

import numpy as np
import xarray as xr
from pydantic import Field, SerializerFunctionWrapHandler, model_serializer, model_validator

from sphbench.api import Experiment, JitteredConfig
from sphbench.config import PhysicsConfig
from sphbench.protocol import Action, FrameField, FrameStat, Phase, Probe, Protocol, Trigger
from sphbench.scene import Scene, box_inward_normals, cubic_lattice, grid_points, hex_sheet, sample_open_box
from sphbench.store import metric
from sphbench_experiments import CITATION
from sphbench_experiments.common import check_push_reachable, described, frames_between, phase_window
from sphbench_experiments.geometry import rest_height


def wall_contact_probe(group: str) -> Probe:
    return Probe(
        name=f"{group}_contact",
        quantity="group_contact",
        reduction="max",
        units="1",
        long_name=f"1 once any particle has a neighbour in the {group} group",
        group=group,
    )


def divider_plane(x: float, ly: float, lz: float, spacing: float) -> np.ndarray:
    """A removable wall across an open box at x: samples on the box's lattice, without the rows it would
    share with the floor and the side walls [m]."""
    y = grid_points(ly, spacing)[1:-1]
    z = grid_points(lz, spacing)[1:]
    yy, zz = np.meshgrid(y, z, indexing="ij")
    return np.column_stack([np.full(yy.size, x), yy.ravel(), zz.ravel()])


def tank(lo, hi, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """An open box's samples (floor and four walls, one layer) and their inward normals."""
    box = sample_open_box(lo, hi, spacing)
    return box, box_inward_normals(box, lo, hi, 1e-6 * spacing)


# -- corner_single --------------------------------------------------------------------------------------
class CornerSingleConfig(JitteredConfig):
    approach: float = Field(1.0, gt=0, description="start distance from the wall [m]")
    width: float = Field(1.2, gt=0, description="floor and wall width along y [m]")
    wall_height: float = Field(0.6, gt=0, description="wall height [m]")
    acceleration: float = Field(10.0, gt=0, description="push along +x [m/s^2]")
    target_speed: float = Field(1.0, gt=0, description="the push stops at this speed minus the tolerance [m/s]")
    speed_tolerance: float = Field(0.01, ge=0, description="[m/s]")
    window: float = Field(0.5, gt=0, description="evaluated time before and after the impact [s]")
    lattice_offset: tuple[float, float] = Field((0.31, 0.17), description="start site in boundary-lattice units")

    @model_validator(mode="after")
    def _push_can_happen(self) -> CornerSingleConfig:
        check_push_reachable(self.speed_tolerance, self.target_speed)
        return self


class CornerSingle(Experiment[CornerSingleConfig]):
    name = "corner_single"
    description = "one particle pushed along the floor into a concave corner"
    citation = CITATION
    Config = CornerSingleConfig
    rating_rows = ("corner.single",)

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: CornerSingleConfig = self.config
        s, h = physics.boundary_spacing, physics.support_radius
        # floor samples at (s i, s j), the wall a column of samples at x_wall = s n; the particle starts
        # about ``approach`` before it, at a generic site of the floor's lattice
        n = int(np.ceil(cfg.approach / s))
        x_wall = n * s
        m = int(np.ceil(0.5 * cfg.width / s))
        i = np.arange(-int(np.ceil(0.5 / s)), n + 1)
        j = np.arange(-m, m + 1)
        ii, jj = np.meshgrid(i, j, indexing="ij")
        floor = np.column_stack([s * ii.ravel(), s * jj.ravel(), np.zeros(ii.size)])
        kk, zz = np.meshgrid(j, np.arange(1, int(np.ceil(cfg.wall_height / s)) + 1), indexing="ij")
        wall = np.column_stack([np.full(kk.size, x_wall), s * kk.ravel(), s * zz.ravel()])
        boundary = np.concatenate([floor, wall])
        normals = np.concatenate(
            [np.tile([0.0, 0.0, 1.0], (floor.shape[0], 1)), np.tile([-1.0, 0.0, 0.0], (wall.shape[0], 1))]
        )
        x0 = s * (cfg.lattice_offset[0] + np.round((x_wall - cfg.approach) / s))
        fluid = np.array([[x0, s * cfg.lattice_offset[1], 0.0]])
        fluid[0, 2] = rest_height(fluid[:, :2], floor, physics)
        return Scene(
            fluid,
            np.zeros_like(fluid),
            boundary,
            domain_lo=np.array([floor[:, 0].min() - h, -m * s - h, -h]),
            domain_hi=np.array([x_wall + h, m * s + h, cfg.wall_height + 1.0]),
            boundary_groups={"wall": np.arange(floor.shape[0], boundary.shape[0])},
            fluid_pairs=False,
            boundary_normals=normals,
            info={"paper_count": 1, "generated_count": 1, "start_x_m": float(x0), "wall_x_m": x_wall},
        )

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: CornerSingleConfig = self.config
        coast = cfg.approach / max(cfg.target_speed, 1e-6) * 3.0 + 1.0
        return Protocol(
            phases=(
                Phase(name="relax", until_relaxed=True, record=False),
                Phase(
                    name="push",
                    until=Trigger(probe="v_mean_x", op=">=", value=cfg.target_speed - cfg.speed_tolerance),
                    max_duration=10.0 * cfg.target_speed / cfg.acceleration + 1.0,
                    record=True,
                    must_trigger=True,
                    actions=(Action(kind="set_acceleration", vector=(cfg.acceleration, 0.0, 0.0)),),
                ),
                Phase(
                    name="coast",
                    until=Trigger(probe="wall_contact", op=">=", value=0.5),
                    max_duration=coast,
                    record=True,
                    must_trigger=True,
                    actions=(Action(kind="set_acceleration", vector=(0.0, 0.0, 0.0)),),
                ),
                Phase(name="impact", duration=cfg.window, record=True),
            ),
            probes=(wall_contact_probe("wall"),),
            frame_fields=(FrameField(name="position"), FrameField(name="velocity")),
            snapshot_interval=0.002,
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: CornerSingleConfig = self.config
        t_impact, _ = phase_window(run, "impact")
        ev = frames_between(run, t_impact - cfg.window, t_impact + cfg.window)
        t = ev["frame_time"].values - t_impact
        pos = ev["position"].values[:, 0, :]
        vel = ev["velocity"].values[:, 0, :]
        after = t >= 0
        vz_max = float(vel[after, 2].max()) if after.any() else float("nan")
        out = {
            "vz_max": metric(vz_max, "m/s", "largest upward velocity after reaching the wall (corner smoothing)"),
            "vx_after": metric(
                float(np.abs(vel[after, 0]).mean()) if after.any() else float("nan"),
                "m/s",
                "mean |v_x| after reaching the wall (ideal: the particle stops)",
            ),
            "rise": metric(
                float(pos[after, 2].max() - pos[~after, 2].mean()) if after.any() and (~after).any() else float("nan"),
                "m",
                "largest rise above the approach height after the impact",
            ),
        }
        for c, j in (("x", 0), ("z", 2)):
            out[f"{c}_series"] = metric(pos[:, j], "m", f"{c} position around the impact", dims=("eval_frame",))
            out[f"v{c}_series"] = metric(vel[:, j], "m/s", f"{c} velocity around the impact", dims=("eval_frame",))
        ds = xr.Dataset(out, coords={"eval_frame_time": ("eval_frame", t)})
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time since the particle reached the wall"}
        return ds


# -- corner_sheet ---------------------------------------------------------------------------------------
class CornerSheetConfig(JitteredConfig):
    section: float = Field(1.0, gt=0, description="side of each of the two square sections [m]")
    wall_height: float = Field(0.5, gt=0, description="container wall height [m]")
    wall_gap: float | None = Field(
        None, gt=0, description="gap between the sheet and the walls [m] (default: one rest spacing)"
    )
    acceleration: float = Field(10.0, gt=0, description="push toward the far wall [m/s^2]")
    target_speed: float = Field(1.0, gt=0, description="[m/s]")
    speed_tolerance: float = Field(
        0.05,
        ge=0,
        lt=1,
        description="relative: the push stops at (1 - tol) target_speed (below 1: at 1 the trigger holds at rest)",
    )
    evaluate_time: float = Field(2.0, gt=0, description="evaluated time after the first impact [s]")
    histogram_bins: int = Field(64, ge=4, le=4096)
    velocity_range: float = Field(2.0, gt=0, description="velocity histograms span +- this [m/s]")
    paper_count: int = Field(122, ge=1, description="particles of the sheet with count_mode = 'paper'")
    count_mode: Literal["geometry", "paper"] = Field(
        "geometry",
        description="geometry: the hexagonal lattice at the rest spacing within wall_gap of the "
        "section's walls (72 in a 1 m section); paper: paper_count particles on the hexagonal lattice of the "
        "largest spacing (at most the rest spacing) at which the section holds them within wall_gap, the ones "
        "nearest the section's centre. At the rest spacing 0.1 m a hexagonal sheet of 122 covers 122 sqrt(3)/2 "
        "0.1^2 = 1.06 m^2, more than the 1 m^2 section, so the paper's count needs a lattice closer than the rest "
        "spacing: 0.077 m within 0.1 m of the walls, where the sheet's own summed density is 1.37 rho0 (below "
        "0.09 m a one-layer sheet exceeds rho0 with no boundary at all), and it blows up in its first steps; "
        "0.087 m with wall_gap = 0.05 m, which overlaps the wall samples and blows up too (IISPH+PM, CPU)",
    )


def section_sheet(side: float, gap: float, spacing: float) -> np.ndarray:
    """The sites of a hexagonal lattice of ``spacing`` centred on a square section [0, side]^2 that lie at
    least ``gap`` from its walls, sorted by distance from the centre (stable) [m]."""
    sheet = hex_sheet(int(np.ceil(side / spacing)) + 2, spacing, (0.5 * side, 0.5 * side, 0.0))
    inside = np.all((sheet[:, :2] >= gap) & (sheet[:, :2] <= side - gap), axis=1)
    sheet = sheet[inside]
    return sheet[np.argsort(np.hypot(sheet[:, 0] - 0.5 * side, sheet[:, 1] - 0.5 * side), kind="stable")]


def paper_count_sheet(side: float, gap: float, rest_spacing: float, count: int) -> tuple[np.ndarray, float]:
    """``count`` sites of the hexagonal lattice with the largest spacing (rest_spacing down in steps of
    0.1 %) at which ``section_sheet`` holds at least ``count``, the ones nearest the centre, and that spacing
    [m]; a section too small for them even at half the rest spacing is an error."""
    for k in range(501):
        d = rest_spacing * (1.0 - 1e-3 * k)
        sheet = section_sheet(side, gap, d)
        if sheet.shape[0] >= count:
            return sheet[:count], d
    raise ValueError(
        f"corner_sheet.paper_count = {count} particles do not fit a {side:g} m section "
        f"{gap:g} m from its walls at any spacing >= {0.5 * rest_spacing:g} m; allowed: fewer particles, "
        "or count_mode = 'geometry'"
    )


class CornerSheet(Experiment[CornerSheetConfig]):
    name = "corner_sheet"
    description = "a one-layer sheet pushed from one section of a divided container into its far wall"
    citation = CITATION
    Config = CornerSheetConfig
    rating_rows = ("corner.sheet",)

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: CornerSheetConfig = self.config
        s, h, dx = physics.boundary_spacing, physics.support_radius, physics.fluid_spacing
        L, H = cfg.section, cfg.wall_height
        lo, hi = np.array([0.0, 0.0, 0.0]), np.array([2 * L, L, H])
        box, box_normals = tank(lo, hi, s)
        divider = divider_plane(L, L, H, s)
        boundary = np.concatenate([box, divider])
        normals = np.concatenate([box_normals, np.tile([-1.0, 0.0, 0.0], (divider.shape[0], 1))])
        gap = cfg.wall_gap if cfg.wall_gap is not None else dx
        if cfg.count_mode == "paper":
            sheet, spacing = paper_count_sheet(L, gap, dx, cfg.paper_count)
        else:
            sheet, spacing = section_sheet(L, gap, dx), dx
        sheet[:, 2] = rest_height(sheet[:, :2], box[box[:, 2] < 1e-9], physics)
        far = np.nonzero(np.abs(boundary[:, 0] - 2 * L) < 1e-6)[0]
        return Scene(
            sheet,
            np.zeros_like(sheet),
            boundary,
            domain_lo=lo - h,
            domain_hi=hi + np.array([h, h, 1.0]),
            boundary_groups={"divider": np.arange(box.shape[0], boundary.shape[0]), "far_wall": far},
            boundary_normals=normals,
            info={
                "paper_count": cfg.paper_count,
                "generated_count": int(sheet.shape[0]),
                "count_mode": cfg.count_mode,
                "sheet_spacing_m": spacing,
                "wall_gap_m": gap,
                "lattice": f"hexagonal in-plane at {spacing:.4g} m (rest spacing {dx:g} m), one layer, "
                f"{gap:g} m from the walls",
            },
        )

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: CornerSheetConfig = self.config
        v = cfg.target_speed * (1.0 - cfg.speed_tolerance)
        return Protocol(
            phases=(
                Phase(name="relax", until_relaxed=True, record=False),
                Phase(
                    name="push",
                    until=Trigger(probe="v_mean_x", op=">=", value=v),
                    max_duration=10.0 * cfg.target_speed / cfg.acceleration + 1.0,
                    record=False,
                    must_trigger=True,
                    actions=(
                        Action(kind="remove_boundary", group="divider"),
                        Action(kind="set_acceleration", vector=(cfg.acceleration, 0.0, 0.0)),
                    ),
                ),
                Phase(
                    name="coast",
                    until=Trigger(probe="far_wall_contact", op=">=", value=0.5),
                    max_duration=3.0 * cfg.section / cfg.target_speed + 1.0,
                    record=False,
                    must_trigger=True,
                    actions=(Action(kind="set_acceleration", vector=(0.0, 0.0, 0.0)),),
                ),
                Phase(name="evaluate", duration=cfg.evaluate_time, record=True),
            ),
            probes=(wall_contact_probe("far_wall"),),
            frame_fields=(FrameField(name="velocity"),),
            snapshot_interval=0.01,
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: CornerSheetConfig = self.config
        t_impact, t_end = phase_window(run, "evaluate")
        ev = frames_between(run, t_impact, t_end)
        vel = ev["velocity"].values.astype(np.float64)
        edges = np.linspace(-cfg.velocity_range, cfg.velocity_range, cfg.histogram_bins + 1)
        out = {
            "vz_p95": metric(
                float(np.percentile(vel[:, :, 2], 95)) if vel.size else float("nan"),
                "m/s",
                "95th percentile of v_z over the evaluated window (upward deflection)",
            ),
            "vx_std_mean": metric(
                float(vel[:, :, 0].std(axis=1).mean()) if vel.size else float("nan"),
                "m/s",
                "time mean of the per-frame standard deviation of v_x",
            ),
            "vy_std_mean": metric(
                float(vel[:, :, 1].std(axis=1).mean()) if vel.size else float("nan"),
                "m/s",
                "time mean of the per-frame standard deviation of v_y",
            ),
        }
        for j, c in enumerate("xyz"):
            hist = (
                np.stack(
                    [
                        np.histogram(np.clip(f, edges[0], edges[-1]), bins=edges)[0] / max(f.size, 1)
                        for f in vel[:, :, j]
                    ]
                )
                if vel.size
                else np.zeros((0, cfg.histogram_bins))
            )
            out[f"hist_v{c}"] = metric(
                hist, "1", f"fraction of particles per v_{c} bin and frame", dims=("eval_frame", "v_bin")
            )
        ds = xr.Dataset(
            out,
            coords={
                "eval_frame_time": ("eval_frame", ev["frame_time"].values - t_impact),
                "v_bin_center": ("v_bin", 0.5 * (edges[1:] + edges[:-1])),
            },
        )
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time since the first impact"}
        ds["v_bin_center"].attrs = {"units": "m/s", "long_name": "velocity bin centre"}
        return ds


# -- corner_bulk (dam break) ------------------------------------------------------------------------------
def impact_windows(cfg: DamBreakConfig, factor: float, first_measured: float) -> tuple[tuple[float, ...], str]:
    """The three impact times after the release that bound v_x decay's windows [s], and the clock used:
    the nominal impacts times ``factor``, or (impact_clock = 'measured' with a measured first impact) the
    measured first impact and the nominal spacings after it times ``factor``."""
    nominal = tuple(t_i * factor for t_i in cfg.impacts)
    if cfg.impact_clock == "measured" and np.isfinite(first_measured):
        return tuple(first_measured + (t_i - cfg.impacts[0]) * factor for t_i in cfg.impacts), "measured"
    return nominal, "nominal"


def vx_decay(t: np.ndarray, p95: np.ndarray, windows: tuple[float, ...]) -> float:
    """Peak of the per-frame 95th-percentile v_x before the first impact over its peak between the second
    and third (t [s] after the release, one value per frame) [-]; NaN where a window holds no frame."""
    i1, i2, i3 = windows
    before = p95[t < i1]
    between = p95[(t >= i2) & (t <= i3)]
    if not (before.size and between.size) or not between.max() > 0:
        return float("nan")
    return float(before.max() / between.max())


class DamBreakConfig(JitteredConfig):
    length: float = Field(12.0, gt=0, description="tank floor length along x [m]")
    width: float = Field(4.0, gt=0, description="tank floor width along y [m]")
    section: float = Field(4.0, gt=0, description="length of the small section holding the fluid [m]")
    wall_height: float = Field(
        12.0, gt=0, description="tank wall height [m] (the 7 m column's wave climbs the far wall)"
    )
    paper_count: int = Field(113189, ge=1, description="particles in the small section (the paper's count)")
    wall_gap: float | None = Field(
        None, gt=0, description="gap between the block and the walls [m] (default: 1.25 rest spacings)"
    )
    flow_time: float = Field(
        11.0,
        gt=0,
        description="simulated time after the divider is removed [s] (full size: times time_factor at scale < 1)",
    )
    impacts: tuple[float, float, float] = Field(
        (1.25, 3.5, 9.0),
        description="nominal times of the three wave impacts after the release [s] (full size: "
        "times time_factor at scale < 1): the paper's 2.25, 4.5 and 10 s on its clock, whose sequence 'includes "
        "1 s before release'; v_x decay compares the peaks before the first and between the second and third",
    )
    impact_clock: Literal["nominal", "measured"] = Field(
        "nominal",
        description="where v_x decay's windows come from: 'nominal', the impacts above; 'measured', "
        "the run's own first far-wall contact, with the second and third impacts at the nominal spacing after it "
        "(times time_factor); a run whose front never reaches the far wall falls back to the nominal times",
    )
    picture_time: float = Field(
        5.0 / 6.0,
        gt=0,
        description="whole snapshot this long after the release [s] (full size: times time_factor at scale < 1)",
    )
    velocity_range: float = Field(15.0, gt=0, description="velocity statistics' histograms span +- this [m/s]")
    histogram_bins: int = Field(600, ge=8, le=8192, description="bins of the per-frame histograms")
    scale: float = Field(1.0, gt=0, le=1.0, description="shrink every length (and the count by scale^3) for tests")
    time_scaling: Literal["froude", "none"] = Field(
        "froude",
        description="at scale < 1: 'froude' multiplies flow_time, impacts and picture_time by "
        "sqrt(scale) (gravity unchanged, a scene shrunk by k runs the same waves in sqrt(k) the time, so the "
        "windows stay on the same waves as at full size); 'none' keeps the full-size times",
    )
    spill: Literal["remove", "unstable"] = Field(
        "remove",
        description="a particle thrown out of the open tank (beyond a wall, or above the headroom): "
        "'remove' takes it out of the simulation and counts it (metric spilled_fraction), 'unstable' stops the run; "
        "a particle that leaves the tank under its rim went through a wall and stops the run either way",
    )
    spill_limit: float = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="with spill = 'remove', the fraction of the fluid that may leave before the run counts as unstable",
    )
    headroom: float = Field(
        24.0,
        gt=0,
        description="height above the walls a jet may reach and still fall back [m] "
        "(the far-wall jet climbs to about 3.6 column heights, 25 m, with some methods)",
    )

    @property
    def time_factor(self) -> float:
        """What the full-size times (flow_time, impacts, picture_time) are multiplied by at this scale [-]."""
        return float(np.sqrt(self.scale)) if self.time_scaling == "froude" else 1.0

    @model_serializer(mode="wrap")
    def _without_no_op_scaling(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        # At full size time_scaling changes nothing, so it is left out of the dump the run's identity is
        # hashed from: full-size runs stored before the field existed stay valid. At scale < 1 it stays in
        # (and the protocol's scaled times differ anyway).
        data = handler(self)
        if self.scale == 1.0:
            data.pop("time_scaling", None)
        return data


class CornerBulk(Experiment[DamBreakConfig]):
    name = "corner_bulk"
    description = "the classical dam break: a column released from a divided tank for 11 s"
    citation = CITATION
    Config = DamBreakConfig
    rating_rows = ("corner.bulk",)

    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        cfg: DamBreakConfig = self.config
        k = cfg.scale
        s, h, dx = physics.boundary_spacing, physics.support_radius, physics.fluid_spacing
        lx, ly, lz, sec = cfg.length * k, cfg.width * k, cfg.wall_height * k, cfg.section * k
        gap = cfg.wall_gap if cfg.wall_gap is not None else 1.25 * dx
        lo, hi = np.zeros(3), np.array([lx, ly, lz])
        box, box_normals = tank(lo, hi, s)
        divider = divider_plane(sec, ly, lz, s)
        boundary = np.concatenate([box, divider])
        normals = np.concatenate([box_normals, np.tile([-1.0, 0.0, 0.0], (divider.shape[0], 1))])
        nx = int(np.floor((sec - 2 * gap) / dx + 1e-9)) + 1
        ny = int(np.floor((ly - 2 * gap) / dx + 1e-9)) + 1
        count = max(1, int(round(cfg.paper_count * k**3)))
        layers = int(np.ceil(count / (nx * ny)))
        fluid = cubic_lattice((gap, gap, gap), (nx, ny, layers), dx)[:count]
        far = np.nonzero(np.abs(boundary[:, 0] - lx) < 1e-6)[0]
        # the domain box is the open tank's footprint (one support radius beyond its walls) up to the headroom
        # above them: a particle outside it has left the tank
        return Scene(
            fluid,
            np.zeros_like(fluid),
            boundary,
            domain_lo=lo - h,
            domain_hi=hi + np.array([h, h, cfg.headroom * k]),
            boundary_groups={"divider": np.arange(box.shape[0], boundary.shape[0]), "far_wall": far},
            boundary_normals=normals,
            info={
                "paper_count": cfg.paper_count,
                "generated_count": int(fluid.shape[0]),
                "lattice": f"cubic at the rest spacing, {nx} x {ny} per layer, {layers} layers",
                "column_height_m": float(fluid[:, 2].max() + 0.5 * dx),
                "scale": k,
                "time_factor": cfg.time_factor,
            },
        )

    def protocol(self, physics: PhysicsConfig, variant: str) -> Protocol:
        cfg: DamBreakConfig = self.config
        vr, nb = cfg.velocity_range, cfg.histogram_bins
        stats = tuple(
            FrameStat(name=name, quantity=q, absolute=absolute, quantiles=(0.05, 0.5, 0.95), bins=(lo, vr, nb))
            for name, q, absolute, lo in (
                ("vx", "velocity_x", False, -vr),
                ("vy", "velocity_y", False, -vr),
                ("vz", "velocity_z", False, -vr),
                ("speed", "speed", False, 0.0),
            )
        )
        return Protocol(
            phases=(
                Phase(name="relax", until_relaxed=True, record=False),
                Phase(
                    name="flow",
                    duration=cfg.flow_time * cfg.time_factor,
                    record=True,
                    actions=(Action(kind="remove_boundary", group="divider"),),
                ),
            ),
            probes=(wall_contact_probe("far_wall"),),
            frame_stats=stats,
            frame_fields=(
                FrameField(name="position", phase="flow", at=(cfg.picture_time * cfg.time_factor,)),
                FrameField(name="velocity", phase="flow", at=(cfg.picture_time * cfg.time_factor,)),
            ),
            snapshot_interval=0.01,
            escape=cfg.spill,
            escape_limit=cfg.spill_limit,
            # spilled: over the rim (a particle radius of tolerance); one that leaves the tank lower went
            # through a wall, which fails the run
            escape_container=(
                0.0,
                0.0,
                cfg.length * cfg.scale,
                cfg.width * cfg.scale,
                cfg.wall_height * cfg.scale - physics.particle_radius,
            ),
        )

    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        cfg: DamBreakConfig = self.config
        t0, t_end = phase_window(run, "flow")
        ev = frames_between(run, t0 + 1e-9, t_end)
        t = ev["frame_time"].values - t0
        out: dict = {}

        def pooled_quantile(name: str, q: float) -> float:
            """The q-quantile of all particle-frame values, from the per-frame histograms (resolution: one
            bin, 2 velocity_range / histogram_bins)."""
            hist = ev[f"{name}_frame_histogram"].values[:, 0, :].sum(axis=0)
            centres = ev[f"{name}_bin"].values
            if hist.sum() <= 0:
                return float("nan")
            cdf = np.cumsum(hist) / hist.sum()
            return float(np.interp(q, cdf, centres))

        out["vz_p95"] = metric(
            pooled_quantile("vz", 0.95), "m/s", "95th percentile of v_z over the whole flow (histogram resolution)"
        )
        out["vx_p95"] = metric(
            pooled_quantile("vx", 0.95), "m/s", "95th percentile of v_x over the whole flow (histogram resolution)"
        )
        mean = ev["vy_frame_mean"].values[:, 0]
        std = ev["vy_frame_std"].values[:, 0]
        pooled_var = float(np.mean(std**2 + mean**2) - np.mean(mean) ** 2) if mean.size else float("nan")
        out["vy_std"] = metric(
            float(np.sqrt(max(pooled_var, 0.0))),
            "m/s",
            "standard deviation of v_y over the whole flow (pooled from the per-frame moments)",
        )
        p95 = ev["vx_frame_quantile"].values[:, 0, 2]
        # the factor the run's times were scaled by, as its scene recorded it (files from before time_scaling
        # ran the full-size times at every scale)
        factor = float(json.loads(run.attrs.get("scene_info", "{}")).get("time_factor", 1.0))
        contact = run["far_wall_contact"].values[:, 0]
        steps_t = run["time"].values - t0
        hit = np.nonzero((contact > 0.5) & (steps_t > 0))[0]
        first = float(steps_t[hit[0]]) if hit.size else float("nan")
        windows, clock = impact_windows(cfg, factor, first)
        decay = vx_decay(t, p95, windows)
        out["vx_decay"] = described(
            metric(
                decay,
                "1",
                "peak per-frame 95th-percentile v_x before the first impact over the peak between the "
                "second and third impacts",
            ),
            impact_clock=clock,
            impacts_s=", ".join(f"{w:.4g}" for w in windows),
            depends_on="the impact windows (impacts, impact_clock, time_factor) and the snapshot interval (the "
            "peaks are over the frames' 95th percentiles)",
        )
        out["impact_windows"] = metric(
            np.asarray(windows),
            "s",
            f"impacts after the release that v_x decay's windows used ({clock} clock)",
            dims=("impact",),
        )
        out["first_impact_time"] = metric(
            first, "s", "time from the release until the fluid first reached the far wall"
        )
        removed = run["n_removed"].values[:, 0] if "n_removed" in run else np.zeros(0)  # older files: none
        count = int(run.sizes["particle"])
        out["spilled_fraction"] = metric(
            float(removed[-1]) / count if removed.size else 0.0,
            "1",
            "fraction of the fluid thrown out of the open tank by the end (taken out "
            "of the simulation and of every statistic from then on)",
        )
        for c in ("vx", "vy", "vz", "speed"):
            out[f"{c}_p95_series"] = metric(
                ev[f"{c}_frame_quantile"].values[:, 0, 2],
                "m/s",
                f"per-frame 95th percentile of {c}",
                dims=("eval_frame",),
            )
            out[f"hist_{c}"] = metric(
                ev[f"{c}_frame_histogram"].values[:, 0, :],
                "1",
                f"fraction of particles per {c} bin and frame",
                dims=("eval_frame", f"{c}_bin"),
            )
        ds = xr.Dataset(out, coords={"eval_frame_time": ("eval_frame", t)})
        ds["eval_frame_time"].attrs = {"units": "s", "long_name": "time since the release"}
        return ds
