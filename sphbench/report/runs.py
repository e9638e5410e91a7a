"""Which stored runs a report shows: the same selection as ``sphbench score`` (one setup per experiment
and variant, one config per method; see :mod:`sphbench.results.selection`), grouped by experiment and variant,
each with a content digest that keys the figure cache. Run files are opened lazily: a figure that is
already drawn never loads its data."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import xarray as xr

from sphbench.errors import ConfigError
from sphbench.results.ratings import CONFIGS, MOTIONS, RunRecord, _method_sort_key, collect_runs
from sphbench.results.selection import Selection, select_runs


@dataclass
class ReportRun:
    """One selected run: its record (metadata and scalar metrics), content digest and, on demand, data."""

    record: RunRecord
    digest: str
    _ds: xr.Dataset | None = field(default=None, repr=False)

    @property
    def method(self) -> str:
        return self.record.method

    @property
    def status(self) -> str:
        return self.record.status

    @property
    def path(self) -> Path:
        return self.record.path

    @property
    def hash12(self) -> str:
        return self.record.config_hash[:12]

    @property
    def ds(self) -> xr.Dataset:
        """The run file, opened lazily (variables load when read)."""
        if self._ds is None:
            from sphbench.store import open_run

            self._ds = open_run(self.path)
        return self._ds

    @property
    def attrs(self) -> dict:
        return dict(self.ds.attrs)

    def close(self) -> None:
        if self._ds is not None:
            self._ds.close()
            self._ds = None


@dataclass
class RunGroup:
    """The runs of one experiment and variant, one per method, in the rating table's column order."""

    experiment: str
    variant: str
    runs: list[ReportRun]

    @property
    def key(self) -> str:
        return f"{self.experiment}-{self.variant}" if self.variant else self.experiment

    @property
    def title(self) -> str:
        return f"{self.experiment} ({self.variant})" if self.variant else self.experiment

    @cached_property
    def variables(self) -> dict[str, xr.DataArray]:
        """Every data variable any of the runs holds (the first run's copy of each: for names, dims and
        attributes; the data of each run is read by the figures)."""
        out: dict[str, xr.DataArray] = {}
        for run in self.runs:
            for name, var in run.ds.data_vars.items():
                out.setdefault(str(name), var)
        return out


@dataclass
class StoreView:
    root: Path
    groups: list[RunGroup]
    #: every readable run file of the store
    records: list[RunRecord]
    #: readable runs the selection did not pick (another setup or config, or an older copy of one)
    left_out: list[RunRecord]
    #: files under the store that are not readable run files of this schema, with the reason
    skipped: list[str]

    @property
    def runs(self) -> list[ReportRun]:
        return [r for g in self.groups for r in g.runs]

    def close(self) -> None:
        for r in self.runs:
            r.close()


def _experiment_order(experiment: str, variant: str) -> tuple:
    """The rating table's order (motion group, then single, sheet, bulk), other experiments after."""
    motion, _, config = experiment.rpartition("_")
    return (
        MOTIONS.index(motion) if motion in MOTIONS else len(MOTIONS),
        CONFIGS.index(config) if config in CONFIGS else len(CONFIGS),
        experiment,
        variant,
    )


def load_store(root: Path, selection: Selection, digest: Callable[[Path], str]) -> StoreView:
    """Read the store's run files, select as the ratings do, and group the chosen runs. Raises
    ConfigError (with the store's setups and how they differ) where the choice is ambiguous."""
    skipped: list[str] = []
    records = collect_runs(Path(root), skipped)
    if not records:
        raise ConfigError(f"no run files in {root}; run experiments first (sphbench matrix)")
    notes: list[str] = []
    chosen = select_runs(records, selection, notes=notes)
    skipped.extend(notes)
    picked = {r.path for r in chosen}
    left_out = [r for r in records if r.path not in picked]
    groups: dict[tuple[str, str], list[ReportRun]] = {}
    for rec in chosen:
        groups.setdefault((rec.experiment, rec.variant), []).append(ReportRun(rec, digest(rec.path)))
    ordered = [
        RunGroup(exp, variant, sorted(runs, key=lambda r: _method_sort_key(r.method)))
        for (exp, variant), runs in sorted(groups.items(), key=lambda kv: _experiment_order(*kv[0]))
    ]
    return StoreView(Path(root), ordered, records, left_out, skipped)
