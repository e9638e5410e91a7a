"""A sweep's runs beside the catalogue's do not break rating: the setup at the shipped defaults is rated."""

from __future__ import annotations

from pathlib import Path

import pytest

from sphbench.config import build_run_config
from sphbench.errors import ConfigError
from sphbench.registry import Registry
from sphbench.results.ratings import RunRecord, method_name
from sphbench.results.selection import DefaultSetups, Selection, select_runs

REGISTRY = Registry()


def record(solver: str, boundary: str, tag: str, **physics) -> RunRecord:
    raw = {"solver": solver, "boundary": boundary, "experiment": "no_motion_single", "variant": "generic"}
    if physics:
        raw["physics"] = physics
    cfg = build_run_config(
        raw,
        REGISTRY.load("solvers", solver),
        REGISTRY.load("boundaries", boundary),
        REGISTRY.load("experiments", "no_motion_single"),
        REGISTRY.all_names(),
    )
    return RunRecord(
        "no_motion_single",
        "generic",
        method_name(boundary, solver),
        "ok",
        "2026-12-20",
        {},
        Path(f"{tag}-{solver}-{boundary}.nc"),
        cfg.normalized(),
        f"{tag}{solver}{boundary}",
        solver,
        boundary,
    )


def test_the_setup_at_the_shipped_defaults_is_rated_and_the_sweep_noted():
    catalogue = [record(s, b, "cat") for s in ("iisph", "dfsph") for b in ("pm", "pb")]
    sweep = [record("dfsph", "pm", "dt2", time_step=0.002), record("dfsph", "pm", "dt4", time_step=0.004)]
    notes: list[str] = []
    chosen = select_runs(catalogue + sweep, Selection(), DefaultSetups(REGISTRY), notes)
    assert sorted(r.path.name for r in chosen) == sorted(r.path.name for r in catalogue)
    assert len(notes) == 1 and "shipped defaults" in notes[0] and "2 run(s) of 2 other setup(s)" in notes[0]


def test_without_a_run_at_the_defaults_the_choice_is_still_the_users():
    sweep = [record("dfsph", "pm", "dt2", time_step=0.002), record("dfsph", "pm", "dt4", time_step=0.004)]
    with pytest.raises(ConfigError, match="2 setups"):
        select_runs(sweep, Selection(), DefaultSetups(REGISTRY))
    # and an explicit selection wins over the default
    catalogue = [record("dfsph", "pm", "cat")]
    chosen = select_runs(
        catalogue + sweep, Selection(config={"physics": {"time_step": 0.004}}), DefaultSetups(REGISTRY)
    )
    assert [r.path.name for r in chosen] == ["dt4-dfsph-pm.nc"]
