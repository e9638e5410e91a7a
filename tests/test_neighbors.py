"""Neighbour lists against brute force, and the Akinci boundary volume of a flat sampled plane."""

import numpy as np
import warp as wp
from scipy.spatial import cKDTree

from sphbench.core.kernels_sph import cubic_w_numpy as cubic_w_array
from sphbench.core.model import compute_boundary_volumes, make_model
from sphbench.core.neighbors import NeighborLists
from sphbench.scene import Scene, sample_rectangle
from sphbench_experiments.geometry import boundary_volumes

H = 0.2


def build(fluid: np.ndarray, boundary: np.ndarray, boundary_lists=True, cap=96, scene: Scene | None = None):
    scene = scene or Scene(fluid, np.zeros_like(fluid), boundary, np.zeros(3), np.ones(3) * 2)
    model = make_model(scene, wp.get_device("cpu"))
    lo, hi = scene.domains()
    extent = (hi + scene.origins()).max(axis=0) - (lo + scene.origins()).min(axis=0)
    nl = NeighborLists(model, H, extent, cap, cap, True, boundary_lists)
    x = wp.array(scene.fluid_x.astype(np.float32), dtype=wp.vec3, device="cpu")
    placed = scene.fluid_x + scene.origins()[scene.fluid_worlds()]
    x_grid = wp.array(placed.astype(np.float32), dtype=wp.vec3, device="cpu")
    nl.build(x, x_grid)
    return nl, model


def lists(idx: np.ndarray, cnt: np.ndarray) -> list[set[int]]:
    return [set(idx[: cnt[i], i].tolist()) for i in range(len(cnt))]


def test_neighbour_lists_match_brute_force():
    rng = np.random.default_rng(7)
    fluid = rng.uniform(0.1, 1.1, size=(400, 3))
    boundary = rng.uniform(0.0, 1.2, size=(300, 3))
    nl, _ = build(fluid, boundary)
    ff = lists(nl.ff_idx.numpy(), nl.ff_cnt.numpy())
    fb = lists(nl.fb_idx.numpy(), nl.fb_cnt.numpy())
    bf = lists(nl.bf_idx.numpy(), nl.bf_cnt.numpy())
    d_ff = np.linalg.norm(fluid[:, None] - fluid[None], axis=2)
    d_fb = np.linalg.norm(fluid[:, None] - boundary[None], axis=2)
    for i in range(len(fluid)):
        assert ff[i] == set(np.nonzero((d_ff[i] < H) & (np.arange(len(fluid)) != i))[0].tolist())
        assert fb[i] == set(np.nonzero(d_fb[i] < H)[0].tolist())
    for b in range(len(boundary)):
        assert bf[b] == set(np.nonzero(d_fb[:, b] < H)[0].tolist())
    assert nl.overflow.numpy()[0] == 0


def test_overflow_is_reported():
    fluid = np.full((20, 3), 0.5) + np.linspace(0, 0.01, 20)[:, None]
    nl, _ = build(fluid, np.zeros((0, 3)), cap=8)
    assert nl.overflow.numpy()[0] == 19
    assert nl.ff_cnt.numpy().max() == 8


def test_boundary_volume_of_a_flat_plane():
    plane = sample_rectangle((0, 0, 0.5), (1, 0, 0), (0, 1, 0), 1.6, 1.6, 0.08)
    fluid = np.array([[0.8, 0.8, 0.6]])
    nl, model = build(fluid, plane)
    compute_boundary_volumes(model, nl.grid_b, H, 1.0, 1000.0)
    vol = model.volume_b.numpy()
    assert np.allclose(vol, boundary_volumes(plane, H), rtol=1e-5)
    tree = cKDTree(plane)
    interior = np.all(np.abs(plane[:, :2] - 0.8) < 0.8 - H - 1e-6, axis=1)
    # Interior samples of a regular plane all get the same volume, and the Shepard sum at a sample is 1.
    assert np.ptp(vol[interior]) < 1e-5 * vol[interior].mean()
    for b in np.nonzero(interior)[0][:20]:
        nbrs = tree.query_ball_point(plane[b], H)
        s = (vol[nbrs] * cubic_w_array(np.linalg.norm(plane[nbrs] - plane[b], axis=1), H)).sum()
        assert abs(s - 1.0) < 2e-4
    # Sampled sum approximates the continuous plane integral of W: V_b ~ spacing^2 / int_plane W dA.
    r = np.linspace(0, H, 4001)
    integral = np.trapezoid(cubic_w_array(r, H) * 2 * np.pi * r, r)
    assert abs(vol[interior].mean() - 0.08**2 / integral) / vol[interior].mean() < 0.02


def test_neighbours_never_cross_worlds():
    # two copies of the same random scene as two worlds: each world's lists are those of the scene alone,
    # with the second world's indices offset, although both sit at the same local coordinates
    rng = np.random.default_rng(3)
    fluid = rng.uniform(0.1, 1.1, size=(150, 3))
    boundary = rng.uniform(0.0, 1.2, size=(100, 3))
    one = Scene(fluid, np.zeros_like(fluid), boundary, np.zeros(3), np.ones(3) * 2)
    two = Scene.concat([one, one], gap=3 * H)
    nl1, _ = build(fluid, boundary)
    nl2, _ = build(None, None, scene=two)
    ff1 = lists(nl1.ff_idx.numpy(), nl1.ff_cnt.numpy())
    ff2 = lists(nl2.ff_idx.numpy(), nl2.ff_cnt.numpy())
    fb1 = lists(nl1.fb_idx.numpy(), nl1.fb_cnt.numpy())
    fb2 = lists(nl2.fb_idx.numpy(), nl2.fb_cnt.numpy())
    n, m = len(fluid), len(boundary)
    for i in range(n):
        assert ff2[i] == ff1[i] and ff2[n + i] == {j + n for j in ff1[i]}
        assert fb2[i] == fb1[i] and fb2[n + i] == {b + m for b in fb1[i]}


def test_the_gpu_hash_table_keeps_normal_singles_worlds_apart_and_stays_bounded():
    from sphbench.core.neighbors import GRID_LIMITS, grid_dims_for

    h = 0.2
    layout = np.array([55.8, 55.8, 1.5])  # normal_single: 31 x 31 worlds, 1.8 m apart
    gpu, cpu = grid_dims_for(layout, h, "cuda"), grid_dims_for(layout, h, "cpu")
    assert all(d * h >= e for d, e in zip(gpu, layout, strict=True))  # no wrap: every world has its own cells
    assert cpu[0] == GRID_LIMITS["cpu"][0]  # the CPU table wraps (cleared at every build, it must stay small)
    huge = grid_dims_for(np.array([500.0, 500.0, 500.0]), h, "cuda")
    assert int(np.prod(huge)) <= GRID_LIMITS["cuda"][1] and min(huge) >= 128
