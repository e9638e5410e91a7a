"""The dam-break benchmark scene (benchmarks/dambreak.py) and its SPlisHSPlasH twin
(benchmarks/splishsplash_dambreak.py): sizes, placement, no compressed start, same geometry in both codes.
Host-side only; pysplishsplash is not needed."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import dambreak  # noqa: E402
import splishsplash_dambreak as peer  # noqa: E402

from sphbench.core.kernels_sph import cubic_w_numpy  # noqa: E402
from sphbench_experiments.geometry import boundary_volumes  # noqa: E402


def test_the_issue_resolution_holds_about_110k_particles_and_the_named_sizes_scale_by_8():
    assert dambreak.particle_count(dambreak.COLLAPSE_RADIUS) == 43 * 60 * 43 == 110_940
    small = dambreak.particle_count(dambreak.RADII["collapse_small"])
    large = dambreak.particle_count(dambreak.RADII["collapse_large"])
    assert abs(small - 13_900) / 13_900 < 0.05
    assert abs(large - 1_170_000) / 1_170_000 < 0.01
    # the lattice fills the block: one more particle per edge would not fit in 1 x 1.4 x 1 m
    lat = dambreak.lattice(dambreak.COLLAPSE_RADIUS)
    for k, length in enumerate(dambreak.BLOCK):
        assert lat.counts[k] * lat.spacing <= length < (lat.counts[k] + 1) * lat.spacing


@pytest.mark.parametrize("radius", [0.05, 0.0115])
def test_the_block_stands_in_the_tank_at_the_back_wall_on_the_floor(radius):
    scene, physics = dambreak.dambreak_scene(radius)
    x, b = scene.fluid_x, scene.boundary_x
    assert scene.n_fluid == dambreak.particle_count(radius)
    # every sample lies on the floor z = 0 or a wall x = 0, 4 or y = 0, 1.5 (no lid), up to about 3 m
    lx, ly, lz = dambreak.TANK
    on_face = (
        np.isclose(b[:, 2], 0.0)
        | np.isclose(b[:, 0], 0.0)
        | np.isclose(b[:, 0], lx)
        | np.isclose(b[:, 1], 0.0)
        | np.isclose(b[:, 1], ly)
    )
    assert on_face.all()
    assert np.all(b >= -1e-12) and np.all(b <= np.array(dambreak.TANK) + 1e-12)
    assert b[:, 2].max() > lz - physics.boundary_spacing
    gap = dambreak.WALL_GAP_RADII * radius
    assert x[:, 0].min() == pytest.approx(gap) and x[:, 2].min() == pytest.approx(gap)
    assert x[:, 0].max() < dambreak.BLOCK[0] + gap and x[:, 2].max() < dambreak.BLOCK[2] + gap
    # centred across the tank, 1.4 m wide
    assert x[:, 1].min() + x[:, 1].max() == pytest.approx(dambreak.TANK[1])
    assert x[:, 1].max() - x[:, 1].min() <= dambreak.BLOCK[1]
    # no fluid particle closer to a wall sample than the gap
    assert cKDTree(b).query(x)[0].min() >= gap - 1e-9
    assert physics.support_radius == pytest.approx(4 * radius)
    assert physics.boundary_spacing == pytest.approx(1.6 * radius)
    assert physics.surface_tension == 0.0 and physics.time_step == 1e-3


@pytest.mark.parametrize("radius", [0.05, 0.03])
def test_no_particle_starts_compressed_at_the_walls(radius):
    """Density by summation (fluid m W plus wall rho0 V_b W, Akinci 2012 volumes) stays at or below rho0
    everywhere at the start, so the first pressure solve does not launch the block's bottom edge; one
    spacing from the walls it would not."""
    scene, physics = dambreak.dambreak_scene(radius)
    h, m, rho0 = physics.support_radius, physics.fluid_mass, physics.rest_density
    # the wall samples near the block, with their Akinci volumes (from all their neighbours)
    reach = scene.fluid_x.max(axis=0) + 2 * h
    near = scene.boundary_x[(scene.boundary_x[:, 0] < reach[0]) & (scene.boundary_x[:, 2] < reach[2])]
    volumes = boundary_volumes(near, h)

    def density(x: np.ndarray) -> np.ndarray:
        # the pairs include each particle with itself (distance 0)
        ff = cKDTree(x).sparse_distance_matrix(cKDTree(x), h, output_type="ndarray")
        fb = cKDTree(x).sparse_distance_matrix(cKDTree(near), h, output_type="ndarray")
        rho = m * np.bincount(ff["i"], cubic_w_numpy(ff["v"], h), len(x))
        return rho + rho0 * np.bincount(fb["i"], volumes[fb["j"]] * cubic_w_numpy(fb["v"], h), len(x))

    rho = density(scene.fluid_x)
    assert rho.max() <= rho0
    # the lattice's interior is at rest density (the sums above are the solver's)
    lo, hi = scene.fluid_x.min(axis=0) + h, scene.fluid_x.max(axis=0) - h
    inner = np.all((scene.fluid_x > lo) & (scene.fluid_x < hi), axis=1)
    assert np.allclose(rho[inner], rho0, rtol=1e-3)
    closer = scene.fluid_x.copy()
    closer[:, [0, 2]] -= (dambreak.WALL_GAP_RADII - 2.0) * radius  # first layer one spacing from the walls
    assert density(closer).max() > 1.05 * rho0


@pytest.mark.parametrize("radius", [dambreak.COLLAPSE_RADIUS, 0.023, 0.037])
def test_splishsplash_builds_the_same_block_in_its_axes(radius):
    scene = peer.scene_json(radius, "dfsph", "UnitBox.obj", 0.2995)
    (block,) = scene["FluidBlocks"]
    theirs = peer.block_positions(block, radius)
    ours = peer.to_splishsplash(dambreak.lattice(radius).positions())
    assert theirs.shape == ours.shape
    assert cKDTree(ours).query(theirs)[0].max() < 1e-9


def test_splishsplash_tank_physics_and_tolerances_match_sphbench():
    radius = 0.02
    physics = dambreak.physics(radius)
    dfsph = peer.scene_json(radius, "dfsph", "UnitBox.obj", 0.2995)
    iisph = peer.scene_json(radius, "iisph", "UnitBox.obj", 0.2995)
    (tank,) = dfsph["RigidBodies"]
    # the unit box [-0.5, 0.5]^3, scaled and moved, mapped back to sphbench's axes: the tank's interior
    corners = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])
    spi = corners * np.array(tank["scale"]) + np.array(tank["translation"])
    back = np.stack([spi[:, 0], -spi[:, 2], spi[:, 1]], axis=1)  # inverse of (x, y, z) -> (x, z, -y)
    assert np.allclose(peer.to_splishsplash(back), spi)
    assert np.allclose(back.min(axis=0), 0.0) and np.allclose(back.max(axis=0), dambreak.TANK)
    assert tank["isWall"] and tank["mapInvert"] and not tank["isDynamic"]
    c = dfsph["Configuration"]
    assert c["particleRadius"] == physics.particle_radius and c["timeStepSize"] == physics.time_step
    assert c["cflMethod"] == 0 and c["boundaryHandlingMethod"] == 0
    assert c["simulationMethod"] == 4 and iisph["Configuration"]["simulationMethod"] == 3
    assert np.allclose(c["gravitation"], peer.to_splishsplash(np.array(physics.gravity)))
    # maxError in percent: 0.01 % density, 0.1 % divergence
    assert c["DFSPH"]["maxError"] == pytest.approx(100 * dambreak.DENSITY_TOLERANCE) == pytest.approx(0.01)
    assert c["DFSPH"]["maxErrorV"] == pytest.approx(0.1) and c["IISPH"]["maxError"] == pytest.approx(0.01)
    (mat,) = dfsph["Materials"]
    assert mat["XSPH"]["xsph"] == physics.viscosity and mat["viscosityMethod"] == 0
    assert mat["surfaceTensionMethod"] == 0 and physics.surface_tension == 0.0


def test_bench_step_collapse_sizes_carry_their_own_physics_and_tolerances():
    import bench_step

    case = bench_step.build_case("collapse_small")
    assert case.kind == "dambreak_collapse" and case.scene.n_fluid == 13_230
    assert case.physics.particle_radius == 0.023 and (case.warmup, case.steps) == (10, 290)
    custom = bench_step.build_case(bench_step.radius_size_name(0.04), {bench_step.radius_size_name(0.04): 0.04})
    assert custom.scene.n_fluid == dambreak.particle_count(0.04)
    from sphbench.registry import Registry

    registry = Registry()
    dfsph = bench_step.make_solver(registry.load("solvers", "dfsph"), case).config
    iisph = bench_step.make_solver(registry.load("solvers", "iisph"), case).config
    assert (dfsph.density_tolerance, dfsph.divergence_tolerance, iisph.tolerance) == (1e-4, 1e-3, 1e-4)
    with pytest.raises(ValueError, match="unknown size"):
        bench_step.build_case("collapse_huge")
