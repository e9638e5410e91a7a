"""DFSPH converges to its tolerances and records what it did."""

import numpy as np
import warp as wp

from conftest import column_scene, make_sim
from sphbench.config import PhysicsConfig
from sphbench.scene import Scene, cubic_lattice
from sphbench_boundaries.pm import PressureMirroring
from sphbench_dfsph import DFSPHConfig, DFSPHSolver


def compressed_block(spacing: float, jitter: float = 0.0) -> Scene:
    fluid = cubic_lattice((0.5, 0.5, 0.5), (6, 6, 6), spacing)
    fluid += jitter * np.random.default_rng(5).uniform(-1, 1, size=fluid.shape)
    return Scene(fluid, np.zeros_like(fluid), np.zeros((0, 3)), np.zeros(3), np.full(3, 2.0))


def log_of(sim, steps):
    sim.reset_log()
    sim.step(steps)
    return dict(zip(sim.log_names, sim.read_log(steps)[:, 0, :].T, strict=True))


def test_density_solve_reaches_its_tolerance_from_a_compressed_start():
    # 3 % compression everywhere: one step must bring the predicted density error under 0.01 %
    physics = PhysicsConfig(gravity=(0, 0, 0), viscosity=0.0, surface_tension=0.0)
    cfg = DFSPHConfig(warm_start=False)
    sim = make_sim(compressed_block(0.1 / 1.01), DFSPHSolver(cfg), PressureMirroring(), physics, graph="off")
    log = log_of(sim, 1)
    assert log["density_error_mean"][0] > 0.005  # measured at the step's start: really compressed
    assert 2 <= log["density_iterations"][0] < cfg.density_max_iterations
    assert log["density_error"][0] <= cfg.density_tolerance


def test_solver_iteration_limits_are_respected():
    physics = PhysicsConfig(gravity=(0, 0, 0))
    cfg = DFSPHConfig(density_min_iterations=1, density_max_iterations=1, density_tolerance=1e-9, warm_start=False)
    scene = compressed_block(0.1 / 1.02, jitter=0.01)
    sim = make_sim(scene, DFSPHSolver(cfg), PressureMirroring(), physics, graph="off")
    log = log_of(sim, 1)
    assert log["density_iterations"][0] == 1
    assert log["density_error"][0] > 1e-9  # stopped by the limit, not by convergence


def test_resting_column_converges_every_step_with_graph_and_without():
    physics = PhysicsConfig()
    logs = []
    for graph in ("on", "off"):
        sim = make_sim(column_scene(4, 4), DFSPHSolver(), PressureMirroring(), physics, graph=graph, log_interval=200)
        sim.prepare()
        logs.append(log_of(sim, 200))
        assert (sim.graph is not None) == (graph == "on")
    on, off = logs
    assert np.all(on["density_error"] <= DFSPHConfig().density_tolerance)
    assert np.all(on["divergence_error"] <= DFSPHConfig().divergence_tolerance)
    assert np.all(on["density_iterations"] >= 2)
    # the captured graph runs exactly the same computation
    for key in ("v_avg", "density_iterations", "divergence_iterations"):
        np.testing.assert_allclose(on[key], off[key], rtol=1e-5, atol=1e-7)


def test_lone_particle_skips_fluid_passes_with_identical_results():
    physics = PhysicsConfig()
    from sphbench_experiments.no_motion import NoMotionSingle

    results = []
    for pairs in (False, True):
        scene = NoMotionSingle().build_scene(physics, "")
        scene.fluid_pairs = pairs
        scene.fluid_x[0, 2] += 0.02  # start above rest so that it moves
        sim = make_sim(scene, DFSPHSolver(), PressureMirroring(), physics)
        assert sim.forces.xsph == pairs and sim.forces.surface_tension == pairs
        sim.prepare()
        sim.step(300)
        results.append(sim.state.x.numpy())
    np.testing.assert_array_equal(results[0], results[1])


def test_boundary_pressure_term_keeps_fluid_above_the_plane():
    physics = PhysicsConfig()
    sim = make_sim(column_scene(4, 6), DFSPHSolver(), PressureMirroring(), physics)
    sim.prepare()
    sim.step(1500)
    x = sim.state.x.numpy()
    assert x[:, 2].min() > 0.0
    assert np.isfinite(x).all()
    wp.synchronize()


def _normal_single_metrics(tmp_path, solver: str, extra: dict | None = None) -> dict[str, float]:
    from sphbench.registry import Registry
    from sphbench.run.resolve import resolve
    from sphbench.run.session import execute
    from sphbench.store import read_run, scalar_metrics

    raw = {
        "solver": solver,
        "boundary": "pm",
        "experiment": "normal_single",
        "device": "cpu",
        "normal_single": {"grid": 5},
        **({"dfsph": extra} if extra else {}),
    }
    result = execute(resolve(raw, Registry(), tmp_path / f"{solver}-{extra}"))
    assert result.status == "ok"
    return {k: v[0] for k, v in scalar_metrics(read_run(result.path)).items()}


def test_a_lone_particle_at_a_wall_is_deficient_so_dfsph_impacts_match_iisph(tmp_path):
    # Bender & Koschier 2017's deficiency rule is about an incomplete neighbourhood: a lone particle on a plane
    # has no fluid and about 19 sample-volumes of wall, so DFSPH's divergence solve must leave it alone and its
    # impacts match IISPH's (one density solve). Counting the ~20 samples within h of the wall as 20
    # neighbours (the old rule) made DFSPH rebound ~8x more.
    iisph = _normal_single_metrics(tmp_path, "iisph")
    dfsph = _normal_single_metrics(tmp_path, "dfsph")
    samples = _normal_single_metrics(tmp_path, "dfsph", {"deficiency_count": "samples"})
    for name in ("vz_mean", "vz_max", "vxy_mean", "vxy_max"):
        assert abs(dfsph[name] - iisph[name]) <= 0.1 * abs(iisph[name]), name
    assert samples["vz_mean"] > 2.0 * iisph["vz_mean"]  # the sample count does reach the lone particle
