"""Which stored runs a rating table compares: one config per experiment (apart from the method tables).

A run's *setup* is its normalized config without what names or parametrises the method: the
``solver`` and ``boundary`` names, their own tables (``[dfsph]``, ``[pm]``) and the ``device``. Methods
are ranked against each other only within one setup of an experiment (and variant); within it, each
method must have one config (its own table may not vary). A store that holds more is an error that
lists the setups or configs and what differs; ``--select PREFIX`` (a setup hash or a run's config hash,
as listed) or ``--config FILE`` (keep runs whose config agrees with every value the file sets) picks.
Runs of one config that differ only in device or sphbench version count once: the newest is used.
A run that stopped before it finished (status ``error``: a partial file, see
:func:`sphbench.results.ratings.collect_runs`) stands for its method only where that method has no finished run,
and only within the setup chosen from the finished runs; it never makes a selection ambiguous.
"""

from __future__ import annotations

import hashlib
import json
from collections import defaultdict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from sphbench.errors import ConfigError

if TYPE_CHECKING:
    from sphbench.results.ratings import RunRecord

#: top-level keys of a config file given to --config that say what to run, not how
SELECTION_KEYS = ("solver", "boundary", "experiment", "variant", "device")


def _digest(d: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:12]


def _setup(config: dict[str, Any], solver: str, boundary: str) -> dict[str, Any]:
    drop = {"solver", "boundary", "device", solver, boundary}
    return {k: v for k, v in config.items() if k not in drop}


def setup_of(rec: RunRecord) -> dict[str, Any]:
    """The run's config without the method's names, the method's tables and the device."""
    return _setup(rec.config, rec.solver, rec.boundary)


class DefaultSetups:
    """The setup of an experiment (and variant) at the shipped defaults: what ``sphbench matrix`` without
    settings computes. Built from the installed plugins' default configs (with the experiment's own
    physics), once per (experiment, variant); None where a plugin cannot be loaded."""

    def __init__(self, registry=None) -> None:
        self.registry = registry
        self._known: dict[tuple[str, str, str, str], str | None] = {}

    def digest(self, rec: RunRecord) -> str | None:
        key = (rec.experiment, rec.variant, rec.solver, rec.boundary)
        if key not in self._known:
            self._known[key] = self._compute(rec)
        return self._known[key]

    def _compute(self, rec: RunRecord) -> str | None:
        from sphbench.config import build_run_config
        from sphbench.errors import SphbenchError
        from sphbench.registry import Registry

        registry = self.registry if self.registry is not None else Registry()
        try:
            exp_cls = registry.load("experiments", rec.experiment)
            raw: dict[str, Any] = {
                "solver": rec.solver,
                "boundary": rec.boundary,
                "experiment": rec.experiment,
                "variant": rec.variant,
            }
            overrides = exp_cls().physics_overrides(rec.variant)
            if overrides:
                raw["physics"] = dict(overrides)
            cfg = build_run_config(
                raw,
                registry.load("solvers", rec.solver),
                registry.load("boundaries", rec.boundary),
                exp_cls,
                registry.all_names(),
            )
        except (SphbenchError, ImportError, ValueError, TypeError):
            return None
        return _digest(_setup(cfg.normalized(), rec.solver, rec.boundary))


def method_config_of(rec: RunRecord) -> dict[str, Any]:
    """The run's config without the device (what makes two runs of one method the same computation)."""
    return {k: v for k, v in rec.config.items() if k != "device"}


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def differences(configs: dict[str, dict[str, Any]], limit: int = 4) -> str:
    """'physics.time_step = 0.001 (a1b2) / 0.1 (c3d4)' for the keys whose values differ."""
    flat = {h: flatten(c) for h, c in configs.items()}
    keys = sorted({k for f in flat.values() for k in f})
    parts = []
    for k in keys:
        values = {h: f.get(k, "<unset>") for h, f in flat.items()}
        if len({json.dumps(v, sort_keys=True) for v in values.values()}) > 1:
            parts.append(f"{k} = " + " / ".join(f"{json.dumps(v)} ({h[:6]})" for h, v in values.items()))
    more = f" and {len(parts) - limit} more" if len(parts) > limit else ""
    return "; ".join(parts[:limit]) + more if parts else "nothing but the device or versions"


def matches(rec: RunRecord, wanted: dict[str, Any]) -> bool:
    """Whether the run's config agrees with every value of ``wanted`` (a run-config TOML layout). Tables of
    plugins the run does not use, and the selection keys, are ignored. (A run file of an older schema holds
    the settings added since at the defaults it ran with: sphbench.store.MIGRATIONS fills them in.)"""
    config = flatten(rec.config)
    for section, value in wanted.items():
        if section in SELECTION_KEYS or (isinstance(value, dict) and section not in rec.config):
            continue
        for key, v in flatten({section: value}).items():
            if key not in config or config[key] != v:
                return False
    return True


@dataclass
class Selection:
    """What the user picked: hash prefixes and/or a config to agree with."""

    prefixes: list[str] = field(default_factory=list)
    config: dict[str, Any] | None = None

    def hit(self, *hashes: str) -> bool:
        return any(h.startswith(p) for p in self.prefixes for h in hashes)


def select_runs(
    records: list[RunRecord],
    selection: Selection | None = None,
    defaults: DefaultSetups | None = None,
    notes: list[str] | None = None,
) -> list[RunRecord]:
    """One run per (experiment, variant, method), all of one setup per (experiment, variant). Where a store
    holds several setups of an experiment and nothing was selected, the one at the shipped defaults (the
    catalogue's; ``defaults``) is taken if it is there, the others (a sweep's points) left out with a line in
    ``notes``. Raises ConfigError, naming the setups or configs and how they differ, where the choice is
    still ambiguous."""
    selection = selection or Selection()
    defaults = defaults if defaults is not None else DefaultSetups()
    for p in selection.prefixes:
        if len(p) < 4 or any(c not in "0123456789abcdef" for c in p):
            raise ConfigError(f"--select {p!r}: give at least 4 hex digits of a setup or config hash, as listed")
    if selection.config is not None:
        records = [r for r in records if matches(r, selection.config)]
        if not records:
            raise ConfigError("--config: no stored run agrees with every value the file sets")
    known = [h for r in records for h in (_digest(setup_of(r)), r.config_hash)]
    unknown = [p for p in selection.prefixes if not any(h.startswith(p) for h in known)]
    if unknown:
        raise ConfigError(f"--select {', '.join(unknown)}: no stored run has a setup or config hash starting so")
    groups: dict[tuple[str, str], list[RunRecord]] = defaultdict(list)
    for r in records:
        groups[(r.experiment, r.variant)].append(r)
    chosen: list[RunRecord] = []
    for (exp, variant), all_recs in sorted(groups.items()):
        finished = [r for r in all_recs if r.status != "error"]
        failed = [r for r in all_recs if r.status == "error"]
        if finished:
            picked = _select_group(exp, variant, finished, selection, defaults, notes)
        else:  # only stopped runs: shown where they pick themselves, never an error of their own
            try:
                picked = _select_group(exp, variant, failed, selection, defaults, notes)
            except ConfigError:
                picked = []
        chosen.extend(picked)
        if finished and failed and picked:
            setup, have = picked[0].setup, {r.method for r in picked}
            stopped: dict[str, RunRecord] = {}
            for r in failed:
                if r.method not in have and _digest(setup_of(r)) == setup:
                    if r.method not in stopped or r.created > stopped[r.method].created:
                        stopped[r.method] = r
            for r in stopped.values():
                r.setup = setup
                chosen.append(r)
    return chosen


def _select_group(
    exp: str,
    variant: str,
    recs: list[RunRecord],
    selection: Selection,
    defaults: DefaultSetups,
    notes: list[str] | None,
) -> list[RunRecord]:
    """select_runs for one experiment and variant."""
    chosen: list[RunRecord] = []
    where = f"{exp}{'-' + variant if variant else ''}"
    if selection.prefixes:
        # a setup hash keeps that setup; a run's config hash keeps that run for its method (the
        # other methods of the experiment stay)
        recs = [r for r in recs if selection.hit(_digest(setup_of(r)))] or recs
        runs_hit = [r for r in recs if selection.hit(r.config_hash)]
        methods_hit = {r.method for r in runs_hit}
        recs = [r for r in recs if r.method not in methods_hit] + runs_hit
    by_setup: dict[str, list[RunRecord]] = defaultdict(list)
    for r in recs:
        by_setup[_digest(setup_of(r))].append(r)
    if len(by_setup) > 1 and not selection.prefixes and selection.config is None:
        shipped = defaults.digest(recs[0])
        if shipped in by_setup:
            others = sum(len(rs) for h, rs in by_setup.items() if h != shipped)
            if notes is not None:
                notes.append(
                    f"{where}: rated the runs at the shipped defaults (setup {shipped}); {others} run(s) of "
                    f"{len(by_setup) - 1} other setup(s), e.g. a sweep's points, left out (--select HASH "
                    "picks another)"
                )
            by_setup = {shipped: by_setup[shipped]}
    if len(by_setup) > 1:
        listing = "; ".join(
            f"setup {h}: {', '.join(sorted({r.method for r in rs}))} ({len(rs)} run(s))" for h, rs in by_setup.items()
        )
        diff = differences({h: setup_of(rs[0]) for h, rs in by_setup.items()})
        raise ConfigError(
            f"{where}: the run store holds {len(by_setup)} setups (configs apart from the method "
            f"tables), and ratings compare methods within one: {listing}; they differ in {diff}; "
            "pick one with --select HASH or --config FILE, or keep the others in another store"
        )
    ((setup_hash, setup_recs),) = by_setup.items()
    by_method: dict[str, list[RunRecord]] = defaultdict(list)
    for r in setup_recs:
        by_method[r.method].append(r)
    for method, rs in sorted(by_method.items()):
        by_config: dict[str, list[RunRecord]] = defaultdict(list)
        for r in rs:
            by_config[_digest(method_config_of(r))].append(r)
        if len(by_config) > 1:
            listing = "; ".join(f"{', '.join(r.config_hash[:12] for r in c)}" for c in by_config.values())
            diff = differences({c[0].config_hash: method_config_of(c[0]) for c in by_config.values()})
            raise ConfigError(
                f"{where}: {method} has {len(by_config)} configs in setup {setup_hash} (run config "
                f"hashes {listing}); they differ in {diff}; pick one with --select CONFIG_HASH or "
                "--config FILE"
            )
        newest = max(rs, key=lambda r: r.created)
        newest.setup = setup_hash
        chosen.append(newest)
    return chosen
