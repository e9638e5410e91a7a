"""Health of the installation: every registered plugin imported and checked, and the shipped data files
read, each reported with its state (what ``sphbench doctor`` prints).

A plugin is ``ok`` when it imports, subclasses its interface, declares its registered name, a citation
and a pydantic Config model, its default Config and an instance can be made, and (experiments) every
variant's protocol and host-side scene can be built with the default physics and passes the scene
checks of :mod:`sphbench.run.preflight`. Otherwise it is ``broken`` (or ``duplicate``: one name registered by
two packages), with the reason.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from sphbench.api import Experiment
from sphbench.errors import SphbenchError
from sphbench.registry import GROUPS, Registry


@dataclass
class Check:
    kind: str  # "solvers", "boundaries", "experiments" or "data"
    name: str
    source: str  # package and version, or the file
    state: str  # ok | broken | duplicate
    detail: str = ""


def _check_plugin(registry: Registry, group: str, name: str) -> str:
    """'' if the plugin is healthy, else the reason."""
    cls = registry.load(group, name)
    try:
        config = cls.Config()
    except Exception as exc:  # noqa: BLE001 - any failure is the plugin's state
        return f"its Config cannot be made with defaults: {type(exc).__name__}: {exc}"
    plugin = cls(config)
    # an experiment's class subclasses Experiment (the registry checked it when it loaded the class)
    if group == "experiments" and isinstance(plugin, Experiment):
        from sphbench.config import PhysicsConfig, RunConfig
        from sphbench.run.preflight import check_scene

        physics = PhysicsConfig()
        variants = tuple(type(plugin).variants)
        if not all(isinstance(v, str) and v for v in variants):
            return f"variants must be non-empty names, got {variants!r}"
        for variant in variants or ("",):
            plugin.protocol(physics, variant)
            scene = plugin.build_scene(physics, variant)
            check_scene(scene, RunConfig(solver="-", boundary="-", experiment=name, variant=variant))
    return ""


def check_plugins(registry: Registry) -> list[Check]:
    out = []
    for group in GROUPS:
        duplicates = registry.duplicates(group)
        for name, entry in registry.entries(group).items():
            source = f"{entry.package} {entry.version}"
            if name in duplicates:
                who = ", ".join(f"{e.package} ({e.target})" for e in duplicates[name])
                out.append(Check(group, name, source, "duplicate", f"registered by {who}"))
                continue
            try:
                problem = _check_plugin(registry, group, name)
            except SphbenchError as exc:
                problem = str(exc)
            except Exception as exc:  # noqa: BLE001
                problem = f"{type(exc).__name__}: {exc}"
            out.append(Check(group, name, source, "broken" if problem else "ok", problem))
    return out


def check_data() -> list[Check]:
    """The shipped weights, run configs, presets, measures, reference ratings and the paper's per-experiment
    tables are readable and valid."""
    from sphbench.config import read_toml
    from sphbench.presets import load_preset
    from sphbench.results.ratings import (
        MEASURES_FILE,
        PAPER_TABLES_FILE,
        load_measures,
        load_paper_tables,
        load_ratings,
    )
    from sphbench.results.score import load_weights
    from sphbench.shipped import DATA, RATINGS, shipped_configs, shipped_presets, shipped_weights

    # each loader reads and validates one kind of file; only whether it raises matters here
    jobs: list[tuple[str, Path, Callable[[Path], object]]]
    jobs = [(f"use case {n}", p, load_weights) for n, p in shipped_weights().items()]
    jobs += [(f"run config {n}", p, read_toml) for n, p in shipped_configs().items()]
    jobs += [(f"preset {n}", p, load_preset) for n, p in shipped_presets().items()]
    jobs += [("measures", MEASURES_FILE, load_measures), ("paper tables", PAPER_TABLES_FILE, load_paper_tables)]
    jobs += [(f"ratings {n}", p, load_ratings) for n, p in RATINGS.items() if n != "reference"]
    out = []
    for name, path, load in jobs:
        try:
            load(path)
            out.append(Check("data", name, str(path.relative_to(DATA.parent)), "ok"))
        except SphbenchError as exc:
            out.append(Check("data", name, str(path), "broken", str(exc)))
    return out
