"""Cell order (sphbench.ordering): Morton codes, a renumbering that keeps every scene fact attached to its
particle or sample, neighbours near each other in memory, and the same physics."""

import numpy as np
from scipy.spatial import cKDTree
from sphbench_iisph import IISPHSolver

from conftest import column_scene, filled_column, make_sim
from sphbench.config import PhysicsConfig
from sphbench.ordering import cell_ordered, morton_codes
from sphbench.scene import Scene, box_inward_normals
from sphbench_boundaries.pm import PressureMirroring


def _naive_morton(i: int, j: int, k: int) -> int:
    code = 0
    for bit in range(21):
        code |= ((i >> bit) & 1) << (3 * bit) | ((j >> bit) & 1) << (3 * bit + 1) | ((k >> bit) & 1) << (3 * bit + 2)
    return code


def test_morton_codes_interleave_the_cell_bits():
    rng = np.random.default_rng(3)
    cells = rng.integers(0, 1 << 21, size=(200, 3))
    cells[0] = 0  # the lower corner: cells are counted from the points' minimum
    got = morton_codes(cells + 0.5, 1.0)
    assert [int(c) for c in got] == [_naive_morton(*map(int, c)) for c in cells]


def test_renumbering_keeps_groups_worlds_and_normals_with_their_particles():
    base = column_scene(3, 4)
    lo, hi = base.boundary_x.min(axis=0), base.boundary_x.max(axis=0)
    base.boundary_normals = box_inward_normals(base.boundary_x, lo, hi, 1e-6)
    floor = np.nonzero(base.boundary_x[:, 2] < lo[2] + 1e-9)[0]
    base.boundary_groups = {"floor": floor}
    joined = Scene.concat([base, base], gap=1.0)
    ordered, fp, bp = cell_ordered(joined, 0.1)
    ordered.validate_worlds()  # each world still contiguous and ascending
    assert sorted(fp.tolist()) == list(range(joined.n_fluid)) and sorted(bp.tolist()) == list(range(joined.n_boundary))
    assert not np.array_equal(fp, np.arange(joined.n_fluid))  # it did renumber
    np.testing.assert_array_equal(ordered.fluid_x, joined.fluid_x[fp])
    np.testing.assert_array_equal(ordered.fluid_world, joined.fluid_world[fp])
    np.testing.assert_array_equal(ordered.boundary_normals, joined.boundary_normals[bp])
    # the group names the same samples (by position and world) as before
    old = {(tuple(joined.boundary_x[i]), joined.boundary_world[i]) for i in joined.boundary_groups["floor"]}
    new = {(tuple(ordered.boundary_x[i]), ordered.boundary_world[i]) for i in ordered.boundary_groups["floor"]}
    assert old == new and len(new) == 2 * floor.size


def test_cell_order_puts_neighbours_near_each_other_in_memory():
    rng = np.random.default_rng(0)
    g = np.arange(24) * 0.02
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    shuffled = pts[rng.permutation(len(pts))]
    scene = Scene(shuffled, np.zeros_like(shuffled), np.zeros((0, 3)), np.full(3, -1.0), np.full(3, 1.0))
    ordered, _, _ = cell_ordered(scene, 0.08)

    def median_index_gap(x: np.ndarray) -> float:
        """The median distance in memory (index difference) of particle pairs within 4 spacings."""
        pairs = cKDTree(x).query_pairs(0.08, output_type="ndarray")
        return float(np.median(np.abs(pairs[:, 0] - pairs[:, 1])))

    # better than random numbering, and than the lattice's own row-by-row numbering (626 here)
    assert median_index_gap(ordered.fluid_x) < 0.1 * median_index_gap(shuffled)
    assert median_index_gap(ordered.fluid_x) < 0.5 * median_index_gap(pts)


def test_the_physics_does_not_depend_on_the_numbering():
    """A column thrown at a wall with random velocities: the same trajectories and velocities, particle
    by particle, and the same sweep counts (with 2 sweeps at least, so that they vary from step to step)."""
    scene = filled_column(4, 6, PhysicsConfig())[0]
    scene.fluid_v = np.random.default_rng(1).normal(0.0, 0.3, scene.fluid_x.shape) + np.array([1.0, 0.0, 0.0])
    ordered, fp, _ = cell_ordered(scene, 0.1)
    steps = 40
    runs = []
    for s in (scene, ordered):
        solver = IISPHSolver(IISPHSolver.Config(min_iterations=2))
        sim = make_sim(s, solver, PressureMirroring(), graph="off", log_interval=steps)
        sim.step(steps)
        runs.append((sim.state.x.numpy().copy(), sim.state.v.numpy().copy(), sim.read_log(steps)[:, 0, :]))
        names = sim.log_names
    (x0, v0, log0), (x1, v1, log1) = runs
    assert np.abs(x1 - x0[fp]).max() < 1e-5  # [m]
    assert np.abs(v1 - v0[fp]).max() < 1e-3  # [m/s], of speeds about 1 m/s
    its = log0[:, names.index("density_iterations")]
    assert len(set(its.tolist())) > 1
    np.testing.assert_array_equal(its, log1[:, names.index("density_iterations")])
