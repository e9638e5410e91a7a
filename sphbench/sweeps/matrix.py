"""A run matrix: experiments x solvers x boundaries (x variants), skipping runs whose files are up to
date, going on past unstable runs and broken plugins.

Without an experiment list the matrix is the whole catalogue: every installed experiment's rated
variants (an experiment's symmetric control variants only with ``controls``) for every combination,
at the sizes of a preset (:mod:`sphbench.presets`; ``paper`` is the default).

Every entry is resolved (validated, its scene and memory checked) by :func:`prepare` before the first
run starts: a bad value in the shared config stops the whole matrix before any work, while an unknown,
broken or doubly registered plugin only marks the entries that name it as errors.

Placement (``device = "auto"``, :func:`place`): a launch-bound scene (planar and single-particle ones,
the sheets, normal_single's batch of 961 one-particle worlds) runs on a CPU worker process; a bulk
scene (an experiment that feeds a ``*.bulk`` rating row, or one that says nothing of its rows) on the
GPUs where there are any, else on a CPU worker too. A GPU step costs about the same for a few particles
as for thousands (its kernels' launch latency dominates), so small scenes gain nothing there and are
better spread over the cores.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sphbench.errors import ConfigError, RegistryError, SphbenchError
from sphbench.presets import Preset, with_preset
from sphbench.registry import Registry


@dataclass
class MatrixEntry:
    experiment: str
    variant: str
    solver: str
    boundary: str
    raw: dict[str, Any]
    status: str = "pending"  # ok | capped | incomplete | unstable | skipped-<those> | error | claimed
    path: Path | None = None
    message: str = ""
    summary: dict[str, Any] = field(default_factory=dict)
    resolved: Any = None  # the ResolvedRun once prepared
    preset: str = ""  # the preset whose overrides apply to this run ("" where none does)
    placed: str = ""  # the device --device auto chose for it ("" where the config names one)

    @property
    def device_kind(self) -> str:
        """Where it runs: "cpu" or "cuda" (the resolved device's kind, else the configured one)."""
        device = self.resolved.device if self.resolved is not None else str(self.raw.get("device") or "auto")
        return device.split(":")[0]

    @property
    def label(self) -> str:
        exp = f"{self.experiment}/{self.variant}" if self.variant else self.experiment
        return f"{exp} {self.boundary.upper()}+{self.solver.upper()}"


def is_bulk(experiment_cls) -> bool:
    """Whether an experiment's scene is a bulk one (it feeds a ``*.bulk`` rating row; an experiment that
    names no rows counts as bulk: nothing says it is small)."""
    rows = tuple(getattr(experiment_cls, "rating_rows", ()) or ())
    return not rows or any(str(r).endswith(".bulk") for r in rows)


def place(bulk: bool, cuda_devices: Sequence[str]) -> str:
    """The device ``--device auto`` gives a run: "cuda" (the executor spreads such runs over every card)
    for a bulk scene where there is a GPU, else "cpu" (launch-bound scenes always; bulk ones without a
    GPU). ``cuda_devices``: the CUDA devices there are, e.g. ["cuda:0", "cuda:1"]."""
    return "cuda" if bulk and len(cuda_devices) > 0 else "cpu"


def cuda_devices() -> list[str]:
    """The CUDA devices Warp sees here (none on a machine without a driver)."""
    import warp as wp

    import sphbench.core  # noqa: F401  (sets Warp's log level)

    return [f"cuda:{k}" for k in range(wp.get_cuda_device_count())]


def plan(
    registry: Registry,
    base: dict[str, Any],
    experiments: list[str] | None,
    solvers: list[str] | None,
    boundaries: list[str] | None,
    variants: list[str] | None = None,
    controls: bool = False,
    preset: Preset | None = None,
    devices: Sequence[str] | None = None,
) -> list[MatrixEntry]:
    """All combinations (default: every registered experiment that feeds a rating row, every solver and boundary;
    of each experiment its
    rated variants, or with ``controls`` every variant; ``variants`` names them instead). An experiment
    that cannot be loaded gets error entries; a requested variant that no selected experiment has, or a
    selected experiment with variants of which none is requested, is a ConfigError.

    ``preset``'s overrides go under ``base`` (its values win). ``devices``: the CUDA devices for
    placement (:func:`place`); given, every entry whose config says ``auto`` (or nothing) is placed."""
    named = experiments is not None
    experiments = experiments if experiments is not None else registry.names("experiments")
    solvers = solvers if solvers is not None else registry.names("solvers")
    boundaries = boundaries if boundaries is not None else registry.names("boundaries")
    loaded: dict[str, tuple[str, ...] | str] = {}  # name -> its variants, or the load error
    rated: dict[str, tuple[str, ...]] = {}
    bulk: dict[str, bool] = {}
    for exp in experiments:
        try:
            cls = registry.load("experiments", exp)
            if not named and not getattr(cls, "rating_rows", ()):
                continue  # the catalogue is the rated experiments; an example scene runs when it is named
            loaded[exp] = tuple(cls.variants)
            rated_variants = getattr(cls, "rated_variants", None)  # a bare plugin class may not declare it
            rated[exp] = tuple(cls.variants if rated_variants is None else rated_variants)
            bulk[exp] = is_bulk(cls)
        except RegistryError as exc:
            loaded[exp] = str(exc)
    if variants is not None:
        known = {v for vs in loaded.values() if isinstance(vs, tuple) for v in vs}
        unknown = [v for v in variants if v not in known]
        if unknown:
            listing = "; ".join(f"{e}: {', '.join(vs) or 'none'}" for e, vs in loaded.items() if isinstance(vs, tuple))
            raise ConfigError(
                f"--variants: unknown variant(s) {', '.join(unknown)} of the selected experiments; "
                f"their variants: {listing}"
            )
        for exp, vs in loaded.items():
            if isinstance(vs, tuple) and vs and not set(vs) & set(variants):
                raise ConfigError(
                    f"--variants {','.join(variants)} names none of {exp}'s variants "
                    f"({', '.join(vs)}); add one of them, or leave {exp} out of --exp"
                )
    entries = []
    for exp, vs in loaded.items():
        if isinstance(vs, str) or not vs:
            chosen = [""]
        elif variants is not None:
            chosen = [v for v in vs if v in variants]
        else:
            chosen = [v for v in vs if controls or v in rated[exp]]
        for variant in chosen:
            for solver in solvers:
                for boundary in boundaries:
                    raw = dict(base, experiment=exp, variant=variant, solver=solver, boundary=boundary)
                    entry = MatrixEntry(exp, variant, solver, boundary, with_preset(raw, preset))
                    if preset is not None and preset.applies_to(raw):
                        entry.preset = preset.name
                    if devices is not None and str(raw.get("device") or "auto") == "auto" and exp in bulk:
                        entry.placed = entry.raw["device"] = place(bulk[exp], devices)
                    if isinstance(vs, str):
                        entry.status, entry.message = "error", vs
                    entries.append(entry)
    return entries


def prepare(entries: list[MatrixEntry], registry: Registry, out_dir: Path) -> list[str]:
    """Resolve every pending entry before any run. A plugin that cannot be used marks its entries as
    errors; any bad value raises one ConfigError that names every entry it affects. Returns the
    resolution warnings, each once."""
    from sphbench.run.resolve import resolve

    problems: dict[str, list[str]] = {}
    warnings: list[str] = []
    for entry in entries:
        if entry.status != "pending":
            continue
        try:
            entry.resolved = dataclasses.replace(resolve(entry.raw, registry, out_dir), preset=entry.preset)
        except RegistryError as exc:
            entry.status, entry.message = "error", str(exc)
            continue
        except ConfigError as exc:
            problems.setdefault(str(exc), []).append(entry.label)
            continue
        warnings.extend(w for w in entry.resolved.warnings if w not in warnings)
    if problems:
        lines = [
            f"{msg} [in {len(labels)} of {len(entries)} entries: {', '.join(labels[:4])}"
            f"{', ...' if len(labels) > 4 else ''}]"
            for msg, labels in problems.items()
        ]
        raise ConfigError("the matrix was not started: " + " | ".join(lines))
    return warnings


def run_matrix(
    entries: list[MatrixEntry],
    registry: Registry,
    out_dir: Path,
    redo: bool = False,
    on_start: Callable[[int, MatrixEntry, str], None] | None = None,
    on_progress: Callable[[int, Any], None] | None = None,
    on_done: Callable[[int, MatrixEntry], None] | None = None,
    executor: dict[str, Any] | None = None,
) -> list[MatrixEntry]:
    """Run every prepared entry on a :class:`sphbench.sweeps.executor.Executor` (``executor``: its options, e.g.
    ``{"workers": 2}``). Callbacks get the entry's index: ``on_start(k, entry, worker)``,
    ``on_progress(k, run Progress)``, ``on_done(k, entry)`` (in the order runs finish)."""
    from sphbench.run.resolve import resolve
    from sphbench.sweeps.executor import Executor

    todo = []
    for k, entry in enumerate(entries):
        if entry.status == "error":  # could not be prepared: already reported
            if on_done:
                on_done(k, entry)
            continue
        try:
            run = (
                entry.resolved
                if entry.resolved is not None
                else dataclasses.replace(resolve(entry.raw, registry, out_dir), preset=entry.preset)
            )
            todo.append((k, run))
        except SphbenchError as exc:  # a bad combination or a broken plugin: report it, go on
            entry.status, entry.message = "error", str(exc)
            if on_done:
                on_done(k, entry)
    options = dict(executor or {})
    options.setdefault("expected", len(todo))
    with Executor(
        redo=redo,
        on_start=(lambda k, worker: on_start(_index(k), entries[_index(k)], worker)) if on_start else None,
        on_progress=(lambda k, pr: on_progress(_index(k), pr)) if on_progress else None,
        **options,
    ) as ex:
        for k, run in todo:
            ex.submit(k, run)
        for outcome in ex.as_completed():
            k = _index(outcome.key)
            entry = entries[k]
            apply_outcome(entry, outcome)
            if on_done:
                on_done(k, entry)
    return entries


def _index(key: Hashable) -> int:
    """An executor key of :func:`run_matrix` as the entry index it is (the executor takes any hashable)."""
    if not isinstance(key, int):
        raise TypeError(f"run_matrix submits entry indices as keys, got {key!r}")
    return key


def apply_outcome(entry: MatrixEntry, outcome) -> None:
    """An executor's outcome as the entry's status: ok, capped, incomplete, unstable (``skipped-`` before it when the
    file was reused), error, or claimed (another process holds the run and it was not waited for)."""
    entry.path = outcome.path
    entry.summary = outcome.summary
    if outcome.status in ("error", "claimed"):
        entry.status = outcome.status
    else:
        entry.status = ("skipped-" if outcome.reused else "") + outcome.status
    entry.message = outcome.message


# -- the plan's time estimate ----------------------------------------------------------------------------
#: statuses of runs whose wall time stands for a run like them that goes the protocol's whole way
_FULL_LENGTH = ("ok", "capped", "incomplete")


def timing_key(config: dict[str, Any], experiment: str, variant: str, device: str, method: str = "") -> str:
    """What makes two runs cost alike: the experiment, its variant and parameters, the physics (time step,
    particle size), the device kind, and optionally the method ("solver+boundary"). ``config``: the
    normalized config (TOML layout, a run file's ``config`` attribute)."""
    parts = {
        "experiment": experiment,
        "variant": variant,
        "device": device.split(":")[0],
        "params": config.get(experiment, {}),
        "physics": config.get("physics", {}),
        "method": method,
    }
    return json.dumps(parts, sort_keys=True, default=str)


def run_timing_keys(run) -> tuple[str, str]:
    """(with the method, without it) of a resolved run."""
    cfg = run.config.normalized()
    c = run.config
    return (
        timing_key(cfg, c.experiment, c.variant, run.device, f"{c.solver}+{c.boundary}"),
        timing_key(cfg, c.experiment, c.variant, run.device),
    )


@dataclass
class Timings:
    """Measured wall times [s] of finished runs, by :func:`timing_key` with and without the method."""

    by_method: dict[str, list[float]] = field(default_factory=dict)
    by_scene: dict[str, list[float]] = field(default_factory=dict)

    def add(
        self,
        config: dict[str, Any],
        experiment: str,
        variant: str,
        device: str,
        method: str,
        status: str,
        wall_s: float,
    ) -> None:
        if not (isinstance(wall_s, int | float) and math.isfinite(wall_s) and wall_s > 0):
            return
        self.by_method.setdefault(timing_key(config, experiment, variant, device, method), []).append(float(wall_s))
        if status in _FULL_LENGTH:
            self.by_scene.setdefault(timing_key(config, experiment, variant, device), []).append(float(wall_s))

    def add_run(self, run, status: str, wall_s: float) -> None:
        c = run.config
        self.add(c.normalized(), c.experiment, c.variant, run.device, f"{c.solver}+{c.boundary}", status, wall_s)

    def guess(self, run) -> float | None:
        """The expected wall time of a run [s]: the mean of the same run's earlier times (same method), else
        of runs of the same scene with any method; None if none was timed."""
        with_method, scene = run_timing_keys(run)
        for table, key in ((self.by_method, with_method), (self.by_scene, scene)):
            if table.get(key):
                return sum(table[key]) / len(table[key])
        return None


def store_timings(out_dir: Path) -> Timings:
    """The wall times of every finished run file in a store (relaxed states and partial files left out)."""
    import netCDF4

    timings = Timings()
    if not Path(out_dir).is_dir():
        return timings
    for path in sorted(Path(out_dir).rglob("*.nc")):
        if "_states" in path.parts or path.name.startswith("."):
            continue
        try:
            with netCDF4.Dataset(path) as ds:
                a = {
                    k: ds.getncattr(k)
                    for k in (
                        "config",
                        "experiment",
                        "variant",
                        "device",
                        "solver",
                        "boundary",
                        "status",
                        "wall_time_s",
                    )
                    if k in ds.ncattrs()
                }
            timings.add(
                json.loads(a["config"]),
                str(a["experiment"]),
                str(a.get("variant", "")),
                str(a["device"]),
                f"{a['solver']}+{a['boundary']}",
                str(a.get("status", "ok")),
                float(a["wall_time_s"]),
            )
        except (OSError, KeyError, ValueError, TypeError):  # not a run file, or one of an older layout
            continue
    return timings


@dataclass
class DeviceQueue:
    """The runs a matrix computes on one kind of device and the time they take there."""

    device: str
    workers: int
    runs: int = 0
    timed: int = 0
    seconds: float = 0.0  # the timed runs' sum [s]
    longest: float = 0.0  # [s]

    @property
    def wall_s(self) -> float:
        """At least the timed work spread evenly over the workers, and at least the longest run [s]."""
        return max(self.seconds / max(self.workers, 1), self.longest)


@dataclass
class Estimate:
    """A matrix's time estimate from measured wall times: per device kind, and per entry (None: not timed)."""

    queues: dict[str, DeviceQueue]
    per_entry: dict[int, float | None]

    @property
    def wall_s(self) -> float:
        """The devices work at the same time: the slowest queue [s]."""
        return max((q.wall_s for q in self.queues.values()), default=0.0)

    @property
    def untimed(self) -> int:
        return sum(q.runs - q.timed for q in self.queues.values())

    def text(self) -> str:
        """One line: the wall time, and how much of the plan it covers."""
        todo = sum(q.runs for q in self.queues.values())
        if not todo:
            return "nothing to compute"
        parts = [
            f"{q.device}: {q.runs} run(s) on {q.workers} worker(s), "
            + (
                "none timed yet"
                if not q.timed
                else format_seconds(q.wall_s) + (f" + {q.runs - q.timed} not yet timed" if q.timed < q.runs else "")
            )
            for q in self.queues.values()
        ]
        head = (
            f"about {format_seconds(self.wall_s)}" if self.untimed < todo else "unknown (no run like these timed yet)"
        )
        if 0 < self.untimed < todo:
            head = f"at least {format_seconds(self.wall_s)}"
        return f"{head} ({'; '.join(parts)})"


def format_seconds(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def estimate(
    entries: list[MatrixEntry],
    todo: Sequence[int],
    timings: Timings,
    workers: dict[str, int],
    elapsed: dict[int, float] | None = None,
) -> Estimate:
    """The time the entries ``todo`` (indices; runs to compute, resolved) take: each one's expected wall time
    (:meth:`Timings.guess`), less what ``elapsed`` says it has run already [s] (a run past its guess counts
    as about to end), summed per device kind and spread over that kind's ``workers``."""
    queues: dict[str, DeviceQueue] = {}
    per_entry: dict[int, float | None] = {}
    for k in todo:
        entry = entries[k]
        kind = entry.device_kind
        q = queues.setdefault(kind, DeviceQueue(kind, workers.get(kind, 1)))
        q.runs += 1
        guess = timings.guess(entry.resolved) if entry.resolved is not None else None
        if guess is not None and elapsed and k in elapsed:
            guess = max(guess - elapsed[k], 0.0)
        per_entry[k] = guess
        if guess is not None:
            q.timed += 1
            q.seconds += guess
            q.longest = max(q.longest, guess)
    return Estimate(queues, per_entry)


def reuse_state(entry: MatrixEntry, redo: bool = False) -> str:
    """What a matrix would do with a prepared entry: "reuse" (its file is up to date), "compute", "claimed"
    (another live process is computing it: it would wait and reuse the file) or "error"."""
    from sphbench.store import is_up_to_date, lock_holder

    if entry.status == "error" or entry.resolved is None:
        return "error"
    run = entry.resolved
    if not redo and is_up_to_date(run.path, run.config_hash, run.versions):
        return "reuse"
    return "claimed" if lock_holder(run.path) is not None else "compute"


def worker_counts(entries: list[MatrixEntry], workers: int | None) -> dict[str, int]:
    """Local worker processes per device kind: ``workers``, or one per CPU core and one per GPU."""
    from sphbench.sweeps.executor import _cpu_count

    kinds = {e.device_kind for e in entries}
    out = {}
    for kind in kinds:
        if workers is not None:
            out[kind] = workers
        elif kind == "cuda":
            out[kind] = max(1, len(cuda_devices()))
        else:
            out[kind] = _cpu_count()
    return out
