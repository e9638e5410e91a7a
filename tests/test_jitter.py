"""Jittered starts (the stress axis ``jitter``): the fluid moves by at most the asked fraction of the
spacing, reproducibly, the run file says so, and a jittered relaxation is never reused for an unjittered
run (or the other way round)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import FAST_RELAXATION
from sphbench.errors import ConfigError
from sphbench.registry import Registry
from sphbench.run.plan import initial_scene
from sphbench.run.resolve import resolve
from sphbench.run.session import execute
from sphbench.store import read_run

REGISTRY = Registry()


def resolved(tmp_path, exp: str, variant: str, **params):
    raw = {
        "solver": "dfsph",
        "boundary": "pm",
        "experiment": exp,
        "variant": variant,
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        exp: params,
    }
    return resolve(raw, REGISTRY, tmp_path)


def test_jitter_moves_the_fluid_within_its_bound_and_the_same_seed_gives_the_same_draw(tmp_path):
    plain = resolved(tmp_path, "no_motion_sheet", "ring2")
    run = resolved(tmp_path, "no_motion_sheet", "ring2", jitter=0.2)
    base = initial_scene(plain.experiment(), plain)
    one, two = (initial_scene(run.experiment(), run) for _ in range(2))
    spacing = run.config.physics.fluid_spacing
    offsets = np.abs(one.fluid_x - base.fluid_x)
    assert offsets.max() <= 0.2 * spacing and offsets.max() > 0.1 * spacing  # 19 x 3 draws fill the range
    np.testing.assert_array_equal(one.fluid_x, two.fluid_x)
    np.testing.assert_array_equal(one.boundary_x, base.boundary_x)
    other = resolved(tmp_path, "no_motion_sheet", "ring2", jitter=0.2, jitter_seed=1)
    assert not np.array_equal(initial_scene(other.experiment(), other).fluid_x, one.fluid_x)
    assert run.config_hash != plain.config_hash != other.config_hash


def test_a_jittered_run_records_its_offsets_and_keeps_its_own_relaxed_state(tmp_path):
    jittered = execute(resolved(tmp_path, "no_motion_single", "generic", jitter=0.3))
    info = json.loads(read_run(jittered.path).attrs["scene_info"])
    spacing = resolved(tmp_path, "no_motion_single", "generic").config.physics.fluid_spacing
    assert info["jitter_m"] == pytest.approx(0.3 * spacing) and info["jitter_seed"] == 0
    assert len(list((tmp_path / "_states").glob("*.nc"))) == 1
    # an unjittered tangential run must relax from its own (unjittered) start
    raw = {
        "solver": "dfsph",
        "boundary": "pm",
        "experiment": "tangential_single",
        "variant": "generic",
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        "tangential_single": {"measure_time": 0.05},
    }
    tang = execute(resolve(raw, REGISTRY, tmp_path))
    assert not json.loads(read_run(tang.path).attrs["phases"])[0]["reused"]
    assert len(list((tmp_path / "_states").glob("*.nc"))) == 2


def test_a_jitter_of_half_the_spacing_or_more_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match=r"jitter"):
        resolved(tmp_path, "no_motion_single", "generic", jitter=0.5)
