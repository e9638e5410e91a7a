"""Catalogue smoke test: every registered experiment with every solver and boundary method, at its
smallest scale (tiny scenes, phases of a few steps, a relaxation that ends within 0.2 s), runs end to end
to a stored run file whose status is a result (ok, capped, incomplete or unstable), never an error.

It checks that the pieces fit (scene, protocol, recording, metrics), not what the numbers are: the
physics has its own tests. One parametrized test per experiment, the six combinations in each."""

from __future__ import annotations

import time

import pytest

from conftest import FAST_RELAXATION
from sphbench.registry import Registry
from sphbench.run.resolve import resolve
from sphbench.run.session import execute
from sphbench.store import read_run

#: runs in the normal ``python -m pytest`` (CI); ``-m "not catalogue"`` leaves it out locally
pytestmark = pytest.mark.catalogue

SOLVERS = ("dfsph", "iisph")
BOUNDARIES = ("pm", "pb", "mls")
#: finished-run statuses: results, not errors (a combination may be unstable or incomplete at this size)
RESULTS = ("ok", "capped", "incomplete", "unstable")

#: the smallest scale of each experiment: its own size settings and short phases (defaults otherwise); the
#: pushes at 100 m/s^2 shorten their caps (10 x nominal + 1 s) to 1.1 s for the combinations that never
#: reach the speed
SMALLEST: dict[str, dict] = {
    "no_motion_single": {},
    "no_motion_sheet": {},
    "no_motion_bulk": {"container": (0.5, 0.5, 1.0), "block_side": 0.3, "paper_count": 27, "measure_time": 0.02},
    "tangential_single": {"measure_time": 0.02, "acceleration": 100.0},
    "tangential_sheet": {"measure_time": 0.02, "acceleration": 100.0},
    "tangential_bulk": {"radius": 0.25, "paper_count": 40, "plane_size": 1.4, "release_time": 0.02},
    "normal_single": {"grid": 2, "contact_time": 0.02},
    "normal_sheet": {"after_time": 0.02, "plane_size": 1.0},
    "normal_bulk": {"radius": 0.15, "height": 0.2, "after_time": 0.02, "plane_size": 1.0},
    "corner_single": {"approach": 0.25, "window": 0.02, "acceleration": 100.0},
    "corner_sheet": {"section": 0.4, "wall_height": 0.3, "evaluate_time": 0.02, "acceleration": 100.0},
    "corner_bulk": {"scale": 0.1, "paper_count": 20000, "flow_time": 0.1, "picture_time": 0.05},
    "usecase_sloshing": {"tank": (0.6, 0.3, 0.4), "half_period": 0.02, "half_waves": 1, "slosh_time": 0.02},
    "usecase_pouring": {
        "column": (2, 3),
        "drop_height": 0.1,
        "glass_radius": 0.3,
        "glass_height": 0.4,
        "pour_time": 0.05,
    },
}


def test_every_registered_experiment_has_a_smallest_scale():
    assert set(SMALLEST) == set(Registry().names("experiments"))


@pytest.mark.parametrize("experiment", sorted(SMALLEST))
def test_every_combination_runs_to_a_result(experiment, registry, tmp_path):
    t0 = time.perf_counter()
    seen = []
    for solver in SOLVERS:
        for boundary in BOUNDARIES:
            raw = {
                "solver": solver,
                "boundary": boundary,
                "experiment": experiment,
                "device": "cpu",
                "relaxation": dict(FAST_RELAXATION),
                experiment: SMALLEST[experiment],
            }
            result = execute(resolve(raw, registry, tmp_path))
            assert result.status in RESULTS, (solver, boundary, result.status)
            seen.append(f"{boundary}+{solver}: {result.status}")
            ds = read_run(result.path)
            assert ds.attrs["status"] == result.status and ds.attrs["steps"] > 0
            if result.status != "unstable":  # a finished protocol has its metrics, incomplete or not
                assert result.summary["metrics"], (solver, boundary)
    print(f"{experiment}: 6 combinations in {time.perf_counter() - t0:.1f} s ({', '.join(seen)})")
