"""The scenes whose counts the paper gives and its geometry does not (normal_bulk's 359-particle ball,
corner_sheet's 122-particle sheet): what each count mode builds, and that scene info reports it beside
the paper's."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from sphbench.config import PhysicsConfig
from sphbench_experiments.corner import CornerSheet, paper_count_sheet
from sphbench_experiments.normal import NormalBulk

PHYSICS = PhysicsConfig()


def nearest_distances(x: np.ndarray) -> np.ndarray:
    d, _ = cKDTree(x).query(x, k=2)
    return d[:, 1]


def test_normal_bulk_is_the_paper_s_359_at_rest_density_by_default_and_the_full_ball_on_request():
    paper = NormalBulk().build_scene(PHYSICS, "")
    full = NormalBulk(NormalBulk.Config(count_mode="geometry")).build_scene(PHYSICS, "")
    assert paper.info["paper_count"] == 359 and paper.info["generated_count"] == 359 == paper.fluid_x.shape[0]
    assert full.info["generated_count"] == 527 == full.fluid_x.shape[0]
    # both on the close-packed lattice at one rest volume per particle (d^3 / sqrt 2 = V): rest density
    d = (np.sqrt(2.0) * PHYSICS.fluid_volume) ** (1.0 / 3.0)
    np.testing.assert_allclose(nearest_distances(paper.fluid_x), d, rtol=1e-9)
    # the 359 are a smaller ball, not a sparser one: radius (3 N V / 4 pi)^(1/3) = 0.44 m, recorded
    assert paper.info["ball_radius_m"] == pytest.approx(
        (3 * 359 * PHYSICS.fluid_volume / (4 * np.pi)) ** (1 / 3), rel=0.03
    )
    assert full.info["ball_radius_m"] == pytest.approx(0.5, abs=0.01)
    # its lowest point is still the configured gap above the plane, and it flies at the plane
    assert paper.fluid_x[:, 2].min() == pytest.approx(1.3)
    assert np.all(paper.fluid_v[:, 2] == -10.0)


def test_corner_sheet_at_the_rest_spacing_holds_72_and_the_paper_s_122_needs_a_closer_lattice():
    geometry = CornerSheet().build_scene(PHYSICS, "")
    assert geometry.info["count_mode"] == "geometry"
    assert geometry.info["generated_count"] == 72 and geometry.info["paper_count"] == 122
    xy = geometry.fluid_x[:, :2]
    np.testing.assert_allclose(nearest_distances(xy), PHYSICS.fluid_spacing, rtol=1e-9)
    assert xy.min() >= PHYSICS.fluid_spacing - 1e-12 and xy.max() <= 1.0 - PHYSICS.fluid_spacing + 1e-12
    paper = CornerSheet(CornerSheet.Config(count_mode="paper")).build_scene(PHYSICS, "")
    assert paper.info["generated_count"] == 122 == paper.fluid_x.shape[0]
    spacing = paper.info["sheet_spacing_m"]
    assert spacing < PHYSICS.fluid_spacing
    np.testing.assert_allclose(nearest_distances(paper.fluid_x[:, :2]), spacing, rtol=1e-9)
    pxy = paper.fluid_x[:, :2]
    assert pxy.min() >= PHYSICS.fluid_spacing - 1e-12 and pxy.max() <= 1.0 - PHYSICS.fluid_spacing + 1e-12
    # 122 at the rest spacing do not fit one layer in the 1 m^2 section, even on its walls: 115 at most
    with pytest.raises(ValueError, match="paper_count = 122"):
        paper_count_sheet(0.5, 0.1, 0.1, 122)
    _, at_rest = paper_count_sheet(1.0, 0.0, PHYSICS.fluid_spacing, 115)
    assert at_rest == PHYSICS.fluid_spacing
    _, closer = paper_count_sheet(1.0, 0.0, PHYSICS.fluid_spacing, 116)
    assert closer < PHYSICS.fluid_spacing
