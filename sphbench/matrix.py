"""A run matrix: experiments x solvers x boundaries (x variants), skipping runs whose files are up to
date, going on past unstable runs and broken plugins."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sphbench.errors import SphbenchError
from sphbench.registry import Registry


@dataclass
class MatrixEntry:
    experiment: str
    variant: str
    solver: str
    boundary: str
    raw: dict[str, Any]
    status: str = "pending"  # ok | unstable | skipped-ok | error
    path: Path | None = None
    message: str = ""
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        exp = f"{self.experiment}/{self.variant}" if self.variant else self.experiment
        return f"{exp} {self.boundary.upper()}+{self.solver.upper()}"


def plan(registry: Registry, base: dict[str, Any], experiments: list[str] | None, solvers: list[str] | None,
         boundaries: list[str] | None, variants: list[str] | None = None) -> list[MatrixEntry]:
    """All combinations (default: every registered solver and boundary, every variant)."""
    experiments = experiments or registry.names("experiments")
    solvers = solvers or registry.names("solvers")
    boundaries = boundaries or registry.names("boundaries")
    entries = []
    for exp in experiments:
        cls = registry.load("experiments", exp)
        exp_variants = list(cls.variants) or [""]
        chosen = [v for v in exp_variants if not variants or v in variants] or exp_variants
        for variant in chosen:
            for solver in solvers:
                for boundary in boundaries:
                    raw = dict(base, experiment=exp, variant=variant, solver=solver, boundary=boundary)
                    entries.append(MatrixEntry(exp, variant, solver, boundary, raw))
    return entries


def run_matrix(entries: list[MatrixEntry], registry: Registry, out_dir: Path, redo: bool = False,
               on_start: Callable[[int, MatrixEntry], None] | None = None,
               on_progress: Callable[[Any], None] | None = None,
               on_done: Callable[[int, MatrixEntry], None] | None = None) -> list[MatrixEntry]:
    from sphbench.runner import execute, resolve

    for k, entry in enumerate(entries):
        if on_start:
            on_start(k, entry)
        try:
            run = resolve(entry.raw, registry, out_dir)
            result = execute(run, redo=redo, on_progress=on_progress)
            entry.path = result.path
            entry.summary = result.summary
            entry.status = ("skipped-" if result.skipped else "") + result.status
            entry.message = result.summary.get("unstable_reason") or ""
        except SphbenchError as exc:  # a bad combination or a broken plugin: report it, go on
            entry.status = "error"
            entry.message = str(exc)
        if on_done:
            on_done(k, entry)
    return entries
