"""Every rated metric (sphbench/data/measures.toml) can fail: fed synthetic run files of known motion, each
takes a bad value for motion the benchmark calls bad (drift, bobbing, rebound, deflection, anisotropic or
resisted spreading, splashing, scatter, a wave that loses its speed) and a good value for the motion it
calls good. The files are shaped like the recorder's (tests/synthetic_runs.py), so the metric functions
read them as they read real runs: the windows they take from the phases are exercised too."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_runs import make_run, phase_records

from sphbench_experiments.corner import CornerBulk, CornerSheet, CornerSingle
from sphbench_experiments.no_motion import NoMotionBulk, NoMotionSheet, NoMotionSingle
from sphbench_experiments.normal import NormalBulk, NormalSheet, NormalSingle, periodic_divergence
from sphbench_experiments.tangential import TangentialBulk, TangentialSheet, TangentialSingle


def scalar(ds, name: str) -> float:
    return float(ds[name].values)


# -- no_motion_single / no_motion_sheet: D_rel_mean, D_rel_std, H_rel_std, E_avg_mean, E_avg_std ------------------
def planar_rest_run(n: int, drift: float = 0.0, bob: float = 0.0, sink: float = 0.0, shake: float = 0.0):
    """n particles over a 2 s relaxation, then 1 s of a later phase in which they fly off (which the
    metrics must not see): ``drift`` [m/s] along x, ``bob`` [m] amplitude of a 1 Hz height oscillation,
    ``sink`` [m/s] steady sinking, ``shake`` [m/s] amplitude of a 5 Hz velocity oscillation."""
    t = np.round(np.arange(0.0, 3.0 + 1e-9, 0.01), 10)
    phases = phase_records(("relax", 0.0, 2.0), ("later", 2.0, 3.0))
    base = np.column_stack([0.1 * np.arange(n), np.zeros(n), np.full(n, 0.05)])
    pos = np.repeat(base[None], t.size, axis=0)
    pos[:, :, 0] += drift * t[:, None]
    pos[:, :, 2] += bob * np.sin(2 * np.pi * t)[:, None] - sink * t[:, None]
    vel = np.zeros_like(pos)
    vel[:, :, 0] = drift
    vel[:, :, 2] = 2 * np.pi * bob * np.cos(2 * np.pi * t)[:, None] - sink
    vel[:, :, 1] += shake * np.sin(2 * np.pi * 5 * t)[:, None]
    later = t > 2.0
    pos[later, :, 0] += 10.0 * (t[later, None] - 2.0)
    vel[later, :, 0] += 10.0
    return make_run(phases, frame_time=t, frames={"position": pos, "velocity": vel}, particle_mass=1.0)


@pytest.mark.parametrize("experiment,n", [(NoMotionSingle, 1), (NoMotionSheet, 7)])
def test_planar_rest_metrics_rate_a_particle_at_rest_good_and_each_kind_of_motion_bad(experiment, n):
    exp = experiment()
    rest = exp.metrics(planar_rest_run(n))
    for name in ("D_rel_mean", "D_rel_std", "H_rel_std", "E_avg_mean", "E_avg_std"):
        assert scalar(rest, name) < 1e-12, name  # the later phase's flight is outside the window
    drift = exp.metrics(planar_rest_run(n, drift=1e-3))
    assert scalar(drift, "D_rel_mean") == pytest.approx(1e-3, rel=0.02)  # mean of 1e-3 t over [0, 2] s
    assert scalar(drift, "D_rel_std") == pytest.approx(1e-3 * 2 / np.sqrt(12), rel=0.02)
    assert scalar(drift, "H_rel_std") < 1e-12
    bob = exp.metrics(planar_rest_run(n, bob=1e-3))
    assert scalar(bob, "H_rel_std") == pytest.approx(1e-3 / np.sqrt(2), rel=0.02)
    assert scalar(bob, "D_rel_mean") < 1e-12  # vertical motion is no tangential displacement
    sink = exp.metrics(planar_rest_run(n, sink=1e-3))
    assert scalar(sink, "H_rel_std") > 5e-4
    shake = exp.metrics(planar_rest_run(n, shake=0.1))
    assert scalar(shake, "E_avg_mean") == pytest.approx(0.5 * 0.1**2 / 2, rel=0.05)  # m <v^2> / 2, <sin^2> = 1/2
    assert scalar(shake, "E_avg_std") > 1e-3
    # steady drift: energy constant, so its spread over time is 0 while its mean is not
    assert scalar(drift, "E_avg_std") < 1e-15 < scalar(drift, "E_avg_mean")


# -- no_motion_bulk: sigma_p_near, sigma_p_bulk, sigma_v_near, sigma_v_bulk, W_p --------------------------------------
def column_run(p_wobble: float = 0.0, v_wobble: float = 0.0, p_scale: float = 1.0, n_side: int = 4, layers: int = 10):
    """A resting column of n_side^2 x layers particles in a 0.4 x 0.4 m container (BULK), hydrostatic
    pressures (times ``p_scale``), a per-frame pressure oscillation of relative amplitude ``p_wobble`` and
    speeds ``v_wobble`` |sin| over 2 s of the measure phase; the outer ring of each layer is near the walls."""
    dx, g, rho0 = 0.1, 9.8, 1000.0
    n = n_side * n_side * layers
    k = np.arange(n)
    ix, iy, iz = k % n_side, (k // n_side) % n_side, k // (n_side * n_side)
    z = 0.1 + dx * iz
    surface = z.max() + 0.5 * dx
    p_hydro = rho0 * g * (surface - z)
    t = np.round(np.arange(0.0, 2.0 + 1e-9, 0.02), 10) + 1.0
    phases = phase_records(("relax", 0.0, 1.0), ("measure", 1.0, 3.0))
    wob = np.sin(2 * np.pi * 3 * t)[:, None]
    p = p_scale * p_hydro[None, :] * (1.0 + p_wobble * wob)
    v = np.repeat(np.abs(v_wobble * np.sin(2 * np.pi * 2 * t))[:, None], n, axis=1) + 1e-6 * k[None, :] / n
    outer = (ix == 0) | (iy == 0) | (ix == n_side - 1) | (iy == n_side - 1) | (iz == 0)
    dist = np.where(outer, 0.1, 0.5)[None, :].repeat(t.size, axis=0)
    pos = np.zeros((t.size, n, 3))
    pos[:, :, 0], pos[:, :, 1], pos[:, :, 2] = 0.35 + dx * ix, 0.35 + dx * iy, z
    step_t = np.round(np.arange(1.001, 3.0 + 1e-9, 0.001), 10)
    return make_run(
        phases,
        frame_time=t,
        frames={"position": pos, "pressure": p, "speed": v, "boundary_distance": dist},
        step_time=step_t,
        steps={"p_mean": np.full(step_t.size, p_hydro.mean())},
        config={"physics": {}},
        n_fluid=n,
    )


BULK = NoMotionBulk.Config(container=(0.4, 0.4, 20.0))  # 4 x 4 particles of 0.1 m fill its floor


def test_bulk_rest_metrics_rate_a_steady_hydrostatic_column_good_and_oscillation_and_wrong_pressure_bad():
    exp = NoMotionBulk(BULK)
    steady = exp.metrics(column_run())
    for name in ("sigma_p_near", "sigma_p_bulk", "sigma_v_near", "sigma_v_bulk"):
        assert scalar(steady, name) < 1e-9, name
    wobbly_p = exp.metrics(column_run(p_wobble=0.1))
    p95 = 9.8 * 1000.0 * 0.95  # about the bottom pressure of the 1 m column
    assert scalar(wobbly_p, "sigma_p_near") > 0.03 * p95 and scalar(wobbly_p, "sigma_p_bulk") > 0.02 * p95
    assert scalar(wobbly_p, "sigma_v_near") < 1e-9  # pressure noise is not velocity noise
    wobbly_v = exp.metrics(column_run(v_wobble=0.2))
    assert scalar(wobbly_v, "sigma_v_near") > 0.05 and scalar(wobbly_v, "sigma_v_bulk") > 0.05
    # W_p: the hydrostatic column's pressures spread evenly over [0, p_max] (p_max = rho0 g V / A is the
    # column's own bottom pressure here): close; a column at half the pressure is far
    good_w = scalar(steady, "W_p")
    half = exp.metrics(column_run(p_scale=0.5))
    p_max = scalar(steady, "p_max")
    assert good_w < 0.06 * p_max
    assert scalar(half, "W_p") > 0.2 * p_max > 3 * good_w


# -- tangential_single / tangential_sheet: b, H_rel_std -----------------------------------------------------------
def coasting_run(n: int, mass: float, rate: float = 0.0, bump: float = 0.0, v0: float = 1.0):
    """n particles coasting for 5 s after a push, the kinetic energy E0 exp(rate t) (E0 = m v0^2 / 2), a
    1 Hz height oscillation of amplitude ``bump`` [m]."""
    t_push, t_end = 0.5, 5.5
    phases = phase_records(("relax", 0.0, 0.4), ("push", 0.4, t_push), ("coast", t_push, t_end))
    ft = np.round(np.arange(t_push, t_end + 1e-9, 0.01), 10)
    tc = ft - t_push
    speed = v0 * np.exp(0.5 * rate * tc)
    vel = np.zeros((ft.size, n, 3))
    vel[:, :, 0] = speed[:, None]
    pos = np.zeros_like(vel)
    pos[:, :, 0] = np.cumsum(speed * 0.01)[:, None] + 0.1 * np.arange(n)[None, :]
    pos[:, :, 2] = 0.05 + bump * np.sin(2 * np.pi * tc)[:, None]
    st = np.round(np.arange(0.401, t_end + 1e-9, 0.001), 10)
    e_kin = np.where(
        st <= t_push + 1e-9,
        0.5 * mass * (v0 * (st - 0.4) / 0.1) ** 2,
        0.5 * mass * v0**2 * np.exp(rate * np.clip(st - t_push, 0, None)),
    )
    return make_run(
        phases,
        frame_time=ft,
        frames={"position": pos, "velocity": vel},
        step_time=st,
        steps={"e_kin": e_kin},
        particle_mass=mass,
    )


@pytest.mark.parametrize("experiment,n", [(TangentialSingle, 1), (TangentialSheet, 7)])
def test_energy_fit_rates_resistance_and_energy_gain_and_its_amplitude_is_the_paper_s(experiment, n):
    # the paper's fit fixes a at its particles' start energy (0.25 J ~ 0.52 kg at 1 m/s); the default does the
    # same for the run's particles, a = m v_target^2 / 2, whatever their mass
    nominal = experiment(experiment.Config())
    assert nominal.config.fit_amplitude == "nominal"
    for mass in (0.5, 1.0):
        lossless = nominal.metrics(coasting_run(n, mass))
        resisted = nominal.metrics(coasting_run(n, mass, rate=-1.4))
        gaining = nominal.metrics(coasting_run(n, mass, rate=0.03))
        assert scalar(lossless, "a") == pytest.approx(0.5 * mass)
        assert abs(scalar(lossless, "b")) < 1e-6
        assert scalar(resisted, "b") == pytest.approx(-1.4, rel=0.02)
        assert scalar(gaining, "b") == pytest.approx(0.03, rel=0.02)  # > 0: the unreasonable side
    # the literal 0.25 J with 1 kg particles (0.5 J at the start): a lossless coast fits b > 0, the bias of
    # a fixed amplitude that is not the start energy; the start-energy option has none
    paper = experiment(experiment.Config(fit_amplitude="paper"))
    heavy_paper = paper.metrics(coasting_run(n, 1.0))
    start = experiment(experiment.Config(fit_amplitude="start_energy"))
    heavy_start = start.metrics(coasting_run(n, 1.0))
    assert scalar(heavy_paper, "a") == 0.25 and scalar(heavy_paper, "b") > 0.1
    assert abs(scalar(heavy_start, "b")) < 1e-6 and scalar(heavy_start, "a") == pytest.approx(0.5)
    assert heavy_paper["b"].attrs["fit_amplitude"] == "paper"
    assert heavy_start["b"].attrs["fit_amplitude"] == "start_energy"
    # files written before the rename keep recomputing with their amplitude
    assert experiment.Config(fit_amplitude="theoretical").fit_amplitude == "start_energy"


@pytest.mark.parametrize("experiment,n", [(TangentialSingle, 1), (TangentialSheet, 7)])
def test_tangential_height_spread_rates_a_straight_coast_good_and_a_bumpy_one_bad(experiment, n):
    exp = experiment()
    flat = exp.metrics(coasting_run(n, 0.5))
    bumpy = exp.metrics(coasting_run(n, 0.5, bump=2e-3))
    assert scalar(flat, "H_rel_std") < 1e-12
    assert scalar(bumpy, "H_rel_std") == pytest.approx(2e-3 / np.sqrt(2), rel=0.02)


# -- tangential_bulk: sigma_prob, sigma_r, mu_r ------------------------------------------------------------------
def spread_run(radius, angle_warp: float = 0.0, n: int = 4000, centre=(0.0248, 0.0136)):
    """A cylinder of n particles released at 0.3 s that has spread by 2 s into a thin ring: at the end
    particle k sits at angle theta_k and radius ``radius(theta_k)``; angle_warp > 0 crowds the angles
    toward the lattice axes (density proportional to 1 + angle_warp cos 4 theta)."""
    u = 2 * np.pi * (np.arange(n) + 0.5) / n - np.pi
    theta = u + angle_warp * np.sin(4 * u) / 4  # d theta / du = 1 + warp cos 4u: fewer where it is large
    theta = np.angle(np.exp(1j * theta))
    r_end = radius(theta)
    phases = phase_records(("relax", 0.0, 0.3), ("release", 0.3, 2.3))
    ft = np.round(np.arange(0.3, 2.3 + 1e-9, 0.1), 10)
    frac = ((ft - 0.3) / 2.0)[:, None]
    r = 0.2 + frac * (r_end[None, :] - 0.2)
    pos = np.zeros((ft.size, n, 3))
    pos[:, :, 0] = centre[0] + r * np.cos(theta)[None, :]
    pos[:, :, 1] = centre[1] + r * np.sin(theta)[None, :]
    return make_run(phases, frame_time=ft, frames={"position": pos}, scene_info={"axis_xy_m": list(centre)})


def test_cylinder_spread_metrics_rate_isotropic_wide_spreading_good_and_anisotropic_or_resisted_bad():
    exp = TangentialBulk()
    round_wide = exp.metrics(spread_run(lambda th: np.full(th.shape, 5.5)))
    round_narrow = exp.metrics(spread_run(lambda th: np.full(th.shape, 4.3)))
    square = exp.metrics(spread_run(lambda th: 5.0 * (1 + 0.2 * np.cos(4 * th))))
    crowded = exp.metrics(spread_run(lambda th: np.full(th.shape, 5.5), angle_warp=0.5))
    # isotropic: bin probabilities 1/200 and radii equal, about the recorded axis (not the origin)
    assert scalar(round_wide, "sigma_prob") < 2e-4 and scalar(round_wide, "sigma_r") < 1e-3
    assert scalar(crowded, "sigma_prob") > 10 * scalar(round_wide, "sigma_prob")
    # the crowded angles' density over the bins is 1 / (1 + 0.5 cos 4u) at u(theta): its rms deviation
    u = np.linspace(-np.pi, np.pi, 200001)
    dens = 1.0 / (1.0 + 0.5 * np.cos(4 * u))
    expected = np.sqrt(np.sum((dens - 1.0) ** 2 / dens) / np.sum(1.0 / dens)) / 200  # d theta = (1/dens) du
    assert scalar(crowded, "sigma_prob") == pytest.approx(expected, rel=0.05)
    assert scalar(square, "sigma_r") == pytest.approx(0.2 / np.sqrt(2), rel=0.05)
    # mu_r: the end's mean radius (larger: less resistance)
    assert scalar(round_wide, "mu_r") == pytest.approx(5.5, rel=1e-6)
    assert scalar(round_narrow, "mu_r") == pytest.approx(4.3, rel=1e-6)


# -- normal_single: vz_mean, vz_max, vxy_mean, vxy_max, div_xy ------------------------------------------------------
def impacts_run(final_v: np.ndarray, status: list[str] | None = None, spacing: float = 0.08):
    """The last frame of normal_single's batch: final_v (grid_y, grid_x, 3) [m/s] of the n x n impacts."""
    n = final_v.shape[0]
    v = final_v.reshape(n * n, 3)
    frames = np.stack([np.zeros_like(v), v])
    phases = phase_records(("approach", 0.0, 0.03), ("contact", 0.03, 0.5))
    return make_run(
        phases,
        frame_time=np.array([0.0, 0.5]),
        frames={"velocity": frames},
        extra={"particle_world": (("particle",), np.arange(n * n))},
        world_status=status or ["ok"] * (n * n),
        scene_info={"grid_step_m": spacing / n},
    )


def grid_field(n: int = 31, spacing: float = 0.08):
    x = np.arange(n) * spacing / n
    return np.meshgrid(x, x)  # xx[j, i] = x_i, yy[j, i] = y_j


def test_normal_single_rates_a_stop_good_and_rebound_or_deflection_bad():
    n = 31
    exp = NormalSingle(NormalSingle.Config(grid=n))
    stopped = exp.metrics(impacts_run(np.zeros((n, n, 3))))
    for name in ("vz_mean", "vz_max", "vxy_mean", "vxy_max", "div_xy"):
        assert scalar(stopped, name) == 0.0, name
    xx, _ = grid_field(n)
    bounced = np.zeros((n, n, 3))
    bounced[:, :, 2] = 0.5 + 0.5 * np.cos(2 * np.pi * xx / 0.08)  # 0 .. 1 m/s back up
    b = exp.metrics(impacts_run(bounced))
    assert scalar(b, "vz_mean") == pytest.approx(0.5, abs=1e-9) and scalar(b, "vz_max") == pytest.approx(1.0)
    assert scalar(b, "vxy_max") == 0.0
    slid = np.zeros((n, n, 3))
    slid[:, :, 0], slid[:, :, 1] = 0.3, 0.4  # every impact deflected alike: sideways, but no divergence
    s = exp.metrics(impacts_run(slid))
    assert scalar(s, "vxy_mean") == pytest.approx(0.5) and scalar(s, "vxy_max") == pytest.approx(0.5)
    assert scalar(s, "div_xy") < 1e-9 and scalar(s, "vz_max") == 0.0
    # a blown-up impact is counted, not averaged
    wild = slid.copy()
    wild[3, 4] = (0.0, 0.0, 500.0)
    status = ["ok"] * (n * n)
    status[3 * n + 4] = "unstable"
    w = exp.metrics(impacts_run(wild, status))
    assert scalar(w, "vz_max") == 0.0 and int(w["unstable_impacts"]) == 1


def test_div_xy_is_the_mean_divergence_magnitude_which_a_signed_mean_over_the_periodic_cell_would_hide():
    n, s = 31, 0.08
    exp = NormalSingle(NormalSingle.Config(grid=n))
    xx, yy = grid_field(n, s)
    k = 2 * np.pi / s
    weak, strong = np.zeros((n, n, 3)), np.zeros((n, n, 3))
    weak[:, :, 0] = 0.1 * np.sin(k * xx)  # pushed toward / away from the samples' rows: d vx/dx = 0.1 k cos
    strong[:, :, 0] = 0.5 * np.sin(k * xx)
    strong[:, :, 1] = 0.5 * np.sin(k * yy)
    dw, ds = exp.metrics(impacts_run(weak)), exp.metrics(impacts_run(strong))
    # mean |0.1 k cos| = 0.1 k 2 / pi, times sin(k step) / (k step) for the central difference
    discrete = np.sin(k * s / n) / (k * s / n)
    assert scalar(dw, "div_xy") == pytest.approx(0.1 * k * 2 / np.pi * discrete, rel=0.02)
    assert scalar(ds, "div_xy") > 5 * scalar(dw, "div_xy")
    # the signed mean telescopes to 0 for any field over the periodic cell: it cannot tell them apart
    assert abs(scalar(dw, "div_xy_signed")) < 1e-9 and abs(scalar(ds, "div_xy_signed")) < 1e-9
    # the wrap is a neighbour: the divergence at the grid's edge column is as large as inside it
    div = periodic_divergence(weak[:, :, 0], weak[:, :, 1], s / n)
    assert div[:, 0].mean() == pytest.approx(0.1 * k * discrete, rel=1e-6)


# -- normal_sheet / normal_bulk: vz_after ------------------------------------------------------------------------
def impact_run(after: str, after_time: float = 1.0):
    """The per-step log of a sheet shot at 10 m/s that first touches at 0.03 s and decelerates to rest in
    0.05 s; then ``after``: 'rest' (it stays, creeping to -0.004 m/s), 'rebound' (it leaves at 2 m/s),
    or 'through' (it never stops: 3 m/s on into the plane)."""
    t = np.round(np.arange(0.001, 0.03 + after_time + 1e-9, 0.001), 10)
    vz = np.full(t.size, -10.0)
    tc = t - 0.03
    decel = (tc > 0) & (tc <= 0.05)
    vz[decel] = -10.0 + 200.0 * tc[decel]
    later = tc > 0.05
    if after == "rest":
        vz[decel] = np.minimum(vz[decel], -0.004)
        vz[later] = -0.004
    elif after == "rebound":
        vz[later] = np.minimum(2.0, 100.0 * (tc[later] - 0.05))
    else:
        vz[decel] = np.minimum(vz[decel], -3.0)
        vz[later] = -3.0
    phases = phase_records(("approach", 0.0, 0.03), ("after", 0.03, 0.03 + after_time))
    return make_run(phases, step_time=t, steps={"v_mean_z": vz, "v_xy_mean": np.zeros(t.size)})


def test_the_per_particle_reading_of_vz_after_sees_particles_that_part_in_z():
    # half the sheet bounces back at 1 m/s, half goes on into the plane at 1 m/s: the mean v_z is 0 and
    # vz_after (|mean v_z|) cannot see it, mean_i |v_z,i| from the frames can
    run = impact_run("rest")
    ft = np.round(np.arange(0.0, 1.03 + 1e-9, 0.01), 10)
    vel = np.zeros((ft.size, 4, 3))
    vel[:, :, 2] = np.where(ft[:, None] <= 0.03, -10.0, 0.0)
    after = ft > 0.1
    vel[after, :2, 2], vel[after, 2:, 2] = 1.0, -1.0
    run["frame_time"] = ("frame_time", ft)
    run["velocity"] = (("frame_time", "particle", "component"), vel)
    m = NormalSheet().metrics(run)
    assert scalar(m, "vz_after") < 0.005
    assert scalar(m, "vz_particle_after") == pytest.approx(1.0 * (1.03 - 0.1) / (1.03 - 0.08), rel=0.03)


@pytest.mark.parametrize("experiment", [NormalSheet, NormalBulk])
def test_vz_after_rates_a_stop_good_and_a_rebound_or_penetration_bad(experiment):
    exp = experiment()
    rest, rebound, through = (exp.metrics(impact_run(k)) for k in ("rest", "rebound", "through"))
    assert scalar(rest, "vz_after") < 0.005
    assert scalar(rebound, "vz_after") == pytest.approx(2.0, rel=0.02)
    assert scalar(through, "vz_after") > 2.5 and int(through["approach_stopped"]) == 0
    assert int(rest["approach_stopped"]) == 1 and int(rebound["approach_stopped"]) == 1
    # the window opens where the approach stopped (0.05 s after contact), not at the first contact:
    # from the contact on, a fluid that stops dead scores its own deceleration, 0.25 m/s over 1 s
    assert scalar(rebound, "rebound_start") == pytest.approx(0.05, abs=2e-3)
    assert scalar(rest, "vz_after_contact") == pytest.approx(0.25, rel=0.05)
    contact = experiment(experiment.Config(vz_window="contact")).metrics(impact_run("rest"))
    assert scalar(contact, "vz_after") == pytest.approx(scalar(rest, "vz_after_contact"))


def test_vz_after_of_a_steady_rebound_does_not_depend_on_the_window_length():
    exp = NormalSheet()
    long, short = exp.metrics(impact_run("rebound", 1.0)), exp.metrics(impact_run("rebound", 0.5))
    assert scalar(short, "vz_after") == pytest.approx(scalar(long, "vz_after"), rel=0.03)


# -- corner_single: vz_max ---------------------------------------------------------------------------------------
def corner_single_run(deflect: float, hop_before: float = 0.0):
    """A particle coasting at 1 m/s along x reaches the wall at 1.0 s; after it either stops or is thrown
    up at ``deflect`` m/s (decaying); ``hop_before`` m/s of upward velocity 0.2 s before the impact (a bump
    on the way, inside the evaluated window but not the impact's)."""
    phases = phase_records(("relax", 0.0, 0.1), ("push", 0.1, 0.2), ("coast", 0.2, 1.0), ("impact", 1.0, 1.5))
    ft = np.round(np.arange(0.2, 1.5 + 1e-9, 0.002), 10)
    vel = np.zeros((ft.size, 1, 3))
    vel[ft < 1.0, 0, 0] = 1.0
    after = ft >= 1.0
    vel[after, 0, 2] = deflect * np.exp(-(ft[after] - 1.0) / 0.05)
    vel[np.abs(ft - 0.8) < 1e-6, 0, 2] = hop_before
    pos = np.zeros_like(vel)
    pos[:, 0, 0] = np.minimum(ft, 1.0)
    pos[:, 0, 2] = 0.05 + np.cumsum(vel[:, 0, 2]) * 0.002
    return make_run(phases, frame_time=ft, frames={"position": pos, "velocity": vel})


def test_corner_single_vz_max_rates_a_stop_good_and_an_upward_deflection_bad():
    exp = CornerSingle()
    stop = exp.metrics(corner_single_run(0.0, hop_before=3.0))  # the hop before the impact is no deflection
    deflected = exp.metrics(corner_single_run(0.4))
    assert scalar(stop, "vz_max") == 0.0
    assert scalar(deflected, "vz_max") == pytest.approx(0.4)


# -- corner_sheet: vz_p95, vx_std_mean, vy_std_mean -------------------------------------------------------------
def corner_sheet_run(splash: float = 0.0, scatter: float = 0.0, n: int = 100):
    """A sheet that hit the far wall at 1.0 s, evaluated for 2 s: it stops (all velocities 0), except a
    fifth of the particles thrown up at ``splash`` m/s and a v_x, v_y scatter of standard deviation
    ``scatter``; before the impact (the push, outside the window) everything moves fast."""
    phases = phase_records(("relax", 0.0, 0.2), ("push", 0.2, 0.4), ("coast", 0.4, 1.0), ("evaluate", 1.0, 3.0))
    ft = np.round(np.arange(0.4, 3.0 + 1e-9, 0.01), 10)
    vel = np.zeros((ft.size, n, 3))
    vel[:, :, 0] = scatter * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[None, :]  # +- scatter: std = scatter
    vel[:, :, 1] = scatter * np.where(np.arange(n) % 4 < 2, 1.0, -1.0)[None, :]
    vel[:, : n // 5, 2] = splash
    before = ft < 1.0 - 1e-9
    vel[before] = (1.0, 3.0, 5.0)
    return make_run(phases, frame_time=ft, frames={"velocity": vel})


def test_corner_sheet_metrics_rate_a_stop_good_and_splash_and_scatter_bad():
    exp = CornerSheet()
    stop = exp.metrics(corner_sheet_run())
    for name in ("vz_p95", "vx_std_mean", "vy_std_mean"):
        assert scalar(stop, name) == 0.0, name  # the fast push before the impact is not evaluated
    splash = exp.metrics(corner_sheet_run(splash=0.6))
    assert scalar(splash, "vz_p95") == pytest.approx(0.6)
    assert scalar(splash, "vx_std_mean") == 0.0
    scatter = exp.metrics(corner_sheet_run(scatter=0.3))
    assert scalar(scatter, "vx_std_mean") == pytest.approx(0.3) and scalar(scatter, "vy_std_mean") == pytest.approx(0.3)
    assert scalar(scatter, "vz_p95") == 0.0


# -- corner_bulk: vz_p95, vy_std, vx_p95, vx_decay ----------------------------------------------------------------
STATS = ("vx", "vy", "vz", "speed")


def dam_break_run(
    vx_p95: np.ndarray,
    samples,
    ft: np.ndarray,
    first_contact: float,
    scene_info: dict | None = None,
    velocity_range: float = 15.0,
    bins: int = 600,
):
    """A dam break's frame statistics over the flow phase (release at 1.0 s): per frame, the 95th-percentile
    series ``vx_p95`` and, for histograms and moments, ``samples(c, k)`` -> the velocity component c's
    values in frame k; the far wall first reached ``first_contact`` s after the release."""
    t0 = 1.0
    phases = phase_records(("relax", 0.0, t0), ("flow", t0, t0 + ft[-1]))
    frame_t = np.concatenate([[t0], t0 + ft])
    edges = {c: np.linspace(-velocity_range if c != "speed" else 0.0, velocity_range, bins + 1) for c in STATS}
    extra = {}
    for c in STATS:
        per_frame = [samples(c, 0)] + [samples(c, k) for k in range(ft.size)]
        hist = np.stack(
            [np.histogram(np.clip(s, edges[c][0], edges[c][-1]), bins=edges[c])[0] / s.size for s in per_frame]
        )
        q = np.stack([np.quantile(s, (0.05, 0.5, 0.95)) for s in per_frame])
        if c == "vx":
            q[1:, 2] = vx_p95
        extra[f"{c}_frame_histogram"] = (("frame_time", "world", f"{c}_bin"), hist[:, None, :])
        extra[f"{c}_frame_quantile"] = (("frame_time", "world", f"{c}_quantile_level"), q[:, None, :])
        extra[f"{c}_frame_mean"] = (("frame_time", "world"), np.array([s.mean() for s in per_frame])[:, None])
        extra[f"{c}_frame_std"] = (("frame_time", "world"), np.array([s.std() for s in per_frame])[:, None])
        extra[f"{c}_bin"] = ((f"{c}_bin",), 0.5 * (edges[c][1:] + edges[c][:-1]))
    st = np.round(np.arange(0.001, t0 + ft[-1] + 1e-9, 0.001), 10)
    contact = (st - t0 >= first_contact).astype(float)
    return make_run(
        phases,
        frame_time=frame_t,
        step_time=st,
        steps={"far_wall_contact": contact, "n_removed": np.zeros(st.size)},
        n_particles=1000,
        extra=extra,
        scene_info=scene_info or {"time_factor": 1.0},
    )


def wave_p95(ft: np.ndarray, first_peak: float, later_peak: float, splash_at: float | None = None) -> np.ndarray:
    """A 95th-percentile v_x series: the front's peak at 1.0 s, the returning wave's at 6 s, and an
    optional spike of 12 m/s at ``splash_at`` s."""
    p = first_peak * np.exp(-(((ft - 1.0) / 0.3) ** 2)) + later_peak * np.exp(-(((ft - 6.0) / 0.5) ** 2))
    if splash_at is not None:
        p = np.maximum(p, 12.0 * np.exp(-(((ft - splash_at) / 0.05) ** 2)))
    return p


FT = np.round(np.arange(0.02, 11.0 + 1e-9, 0.02), 10)


def calm(c: str, k: int) -> np.ndarray:
    u = (np.arange(1000) + 0.5) / 1000
    return {
        "vx": 3.0 + 0.5 * np.sin(2 * np.pi * u),
        "vy": 0.05 * np.sin(2 * np.pi * u),
        "vz": 0.1 * np.sin(2 * np.pi * u),
        "speed": np.full(1000, 3.0),
    }[c]


def test_dam_break_spread_metrics_rate_calm_fast_flow_good_and_splash_scatter_slowness_bad():
    exp = CornerBulk()
    p95 = wave_p95(FT, 8.0, 7.0)
    good = exp.metrics(dam_break_run(p95, calm, FT, 1.04))

    def wild(c: str, k: int) -> np.ndarray:
        s = calm(c, k).copy()
        if c == "vz":
            s[:100] = 5.0  # a tenth splashes up at 5 m/s
        if c == "vy":
            s = s + (1.0 if k % 2 else -1.0)  # sloshing sideways: each frame's spread is small, the run's not
        if c == "vx":
            s = s - 2.0  # slower flow
        return s

    bad = exp.metrics(dam_break_run(p95, wild, FT, 1.04))
    assert scalar(good, "vz_p95") < 0.2 and scalar(bad, "vz_p95") == pytest.approx(5.0, abs=0.05)
    assert scalar(good, "vy_std") < 0.06 and scalar(bad, "vy_std") == pytest.approx(1.0, rel=0.01)
    assert scalar(good, "vx_p95") == pytest.approx(3.5, abs=0.05)  # larger is better (direction max)
    assert scalar(bad, "vx_p95") == pytest.approx(1.5, abs=0.05)


def test_vx_decay_rates_a_wave_that_keeps_its_speed_good_and_one_that_loses_it_bad():
    exp = CornerBulk()
    keeps = exp.metrics(dam_break_run(wave_p95(FT, 8.0, 7.0), calm, FT, 1.04))
    loses = exp.metrics(dam_break_run(wave_p95(FT, 8.0, 2.0), calm, FT, 1.04))
    assert scalar(keeps, "vx_decay") == pytest.approx(8.0 / 7.0, rel=0.01)
    assert scalar(loses, "vx_decay") == pytest.approx(4.0, rel=0.01)


def test_vx_decay_windows_are_on_the_paper_s_clock_after_the_release_or_the_run_s_measured_impact():
    # the paper's impacts at 2.25 / 4.5 / 10 s include 1 s before the release: 1.25 / 3.5 / 9 s after it.
    # A splash spike 2 s after the release lies after the first impact, so the nominal windows leave it out
    p95 = wave_p95(FT, 8.0, 7.0, splash_at=2.0)
    nominal = CornerBulk().metrics(dam_break_run(p95, calm, FT, 2.1))
    np.testing.assert_allclose(nominal["impact_windows"].values, (1.25, 3.5, 9.0))
    assert scalar(nominal, "vx_decay") == pytest.approx(8.0 / 7.0, rel=0.01)
    assert nominal["vx_decay"].attrs["impact_clock"] == "nominal"
    # measured: this run's front reached the far wall only 2.1 s after the release; its windows follow
    measured = CornerBulk(CornerBulk.Config(impact_clock="measured")).metrics(dam_break_run(p95, calm, FT, 2.1))
    np.testing.assert_allclose(measured["impact_windows"].values, (2.1, 4.35, 9.85))
    assert scalar(measured, "vx_decay") == pytest.approx(12.0 / 7.0, rel=0.01)
    assert scalar(measured, "first_impact_time") == pytest.approx(2.1, abs=1e-3)


def test_vx_decay_windows_of_a_shrunk_dam_break_scale_by_froude_on_either_clock():
    k = np.sqrt(0.1)
    ft = np.round(np.arange(0.01, 11.0 * k + 1e-9, 0.01), 10)
    p95 = wave_p95(ft / k, 8.0, 7.0)
    run = dam_break_run(p95, calm, ft, 0.4, scene_info={"time_factor": k})
    nominal = CornerBulk(CornerBulk.Config(scale=0.1)).metrics(run)
    np.testing.assert_allclose(nominal["impact_windows"].values, np.array([1.25, 3.5, 9.0]) * k)
    assert scalar(nominal, "vx_decay") == pytest.approx(8.0 / 7.0, rel=0.01)
    measured = CornerBulk(CornerBulk.Config(scale=0.1, impact_clock="measured")).metrics(run)
    first = scalar(measured, "first_impact_time")
    assert first == pytest.approx(0.4, abs=1.5e-3)
    np.testing.assert_allclose(measured["impact_windows"].values, first + np.array([0.0, 2.25, 7.75]) * k, atol=1e-9)
    # a front that never reaches the far wall falls back to the nominal clock, and says so
    never = CornerBulk(CornerBulk.Config(scale=0.1, impact_clock="measured")).metrics(
        dam_break_run(p95, calm, ft, 99.0, scene_info={"time_factor": k})
    )
    assert never["vx_decay"].attrs["impact_clock"] == "nominal"
    assert np.isnan(scalar(never, "first_impact_time"))


def test_the_rated_metrics_all_have_a_test_here():
    """Each rated metric of measures.toml is exercised above (by name in this file's source)."""
    from pathlib import Path

    from sphbench.results.ratings import MEASURES_FILE, load_measures

    source = Path(__file__).read_text()
    for measure in load_measures(MEASURES_FILE).measure:
        for name in measure.metrics:
            assert f'"{name}"' in source, f"{measure.experiment} {name} has no test"
