"""A run config resolved: validated against its plugins' schemas, the plugins loaded, the device chosen, its
identity (config hash, versions) and its run file's path found (:func:`resolve`); which resolved runs can
share one simulation (:func:`batch_key`)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import sphbench
from sphbench.api import Boundary, Experiment, Solver
from sphbench.config import RunConfig
from sphbench.protocol import Protocol
from sphbench.registry import Registry
from sphbench.run.identity import core_digest, package_digest
from sphbench.store import run_path


@dataclass
class ResolvedRun:
    """A validated config with its plugin classes, device and identity."""

    config: RunConfig
    solver_cls: type[Solver]
    boundary_cls: type[Boundary]
    experiment_cls: type[Experiment]
    device: str
    config_hash: str
    versions: dict[str, str]
    path: Path
    warnings: list[str] = field(default_factory=list)
    #: the preset whose overrides made this config ("" if none applies; sphbench.presets): recorded in the
    #: run file, not part of its identity (the overrides are)
    preset: str = ""

    def experiment(self) -> Experiment:
        return self.experiment_cls(self.experiment_cls.Config(**self.config.experiment_params))

    def protocol(self) -> Protocol:
        return self.experiment().protocol(self.config.physics, self.config.variant)


def plugin_versions(registry: Registry, cfg: RunConfig) -> dict[str, str]:
    """The versions a run was made with, part of its identity (a stored run with other versions is not
    reused): sphbench's, Warp's and each plugin's distribution version, and the digests of the source code
    that makes the result (sphbench.run.identity): a code change invalidates stored runs as a config change
    does."""
    import warp as wp

    def source(group: str, name: str) -> str:
        entry = registry.entries(group).get(name)
        return package_digest(entry.module) if entry else "unknown"

    return {
        "sphbench": sphbench.__version__,
        "warp": wp.config.version,
        "solver": registry.version_of("solvers", cfg.solver),
        "boundary": registry.version_of("boundaries", cfg.boundary),
        "experiment": registry.version_of("experiments", cfg.experiment),
        "sphbench_source": core_digest(),
        "solver_source": source("solvers", cfg.solver),
        "boundary_source": source("boundaries", cfg.boundary),
        "experiment_source": source("experiments", cfg.experiment),
    }


def resolve(raw: dict[str, Any], registry: Registry, out_dir: Path) -> ResolvedRun:
    """Validate a raw (TOML-layout) config and find its run file path. Imports only the selected plugins.
    The experiment's own physics (e.g. no gravity) applies on top of the defaults and under the user's
    settings, before the hash is taken."""
    from sphbench.config import build_run_config, check_top_level_keys
    from sphbench.errors import ConfigError
    from sphbench.run.preflight import preflight

    check_top_level_keys(raw, registry.all_names())
    for key in ("solver", "boundary", "experiment"):
        if not raw.get(key):
            raise ConfigError(
                f"no {key} given: set --{'exp' if key == 'experiment' else key} or '{key}' in the config file"
            )
    solver_cls = registry.load("solvers", raw["solver"])
    boundary_cls = registry.load("boundaries", raw["boundary"])
    exp_cls = registry.load("experiments", raw["experiment"])
    raw = dict(raw)
    if not raw.get("variant"):
        raw["variant"] = exp_cls().default_variant()
    if exp_cls.variants and raw["variant"] not in exp_cls.variants:
        allowed = ", ".join(exp_cls.variants)
        raise ConfigError(f"unknown variant {raw['variant']!r} of {exp_cls.name}; allowed: {allowed}")
    if not exp_cls.variants and raw["variant"]:
        raise ConfigError(f"experiment {exp_cls.name} has no variants (got {raw['variant']!r})")
    overrides = exp_cls().physics_overrides(raw["variant"])
    if overrides:
        user = raw.get("physics", {})
        if not isinstance(user, dict):
            raise ConfigError(f"[physics] must be a table, got {user!r}")
        raw["physics"] = {**overrides, **user}
    cfg = build_run_config(raw, solver_cls, boundary_cls, exp_cls, registry.all_names())
    from sphbench.core.simulation import resolve_device

    try:
        device = resolve_device(cfg.device)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    protocol = exp_cls(exp_cls.Config(**cfg.experiment_params)).protocol(cfg.physics, cfg.variant)
    h = cfg.config_hash(device, extra={"protocol": protocol.identity()})
    versions = plugin_versions(registry, cfg)
    path = run_path(out_dir, cfg.experiment, cfg.variant, cfg.solver, cfg.boundary, h)
    warnings = preflight(raw, cfg, registry, solver_cls, boundary_cls, exp_cls, device, path)
    return ResolvedRun(cfg, solver_cls, boundary_cls, exp_cls, device, h, versions, path, warnings)


def batch_key(run: ResolvedRun) -> str:
    """Runs with equal keys can be worlds of one simulation (their configs differ in the variant only)."""
    d = run.config.identity(run.device)
    d.pop("variant", None)
    d.pop("recording", None)
    return json.dumps(d, sort_keys=True)
