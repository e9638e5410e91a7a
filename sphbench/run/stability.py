"""Classify a finished run as stable, degraded or unstable from its run file (the per-step log the
device probes wrote and the attributes the run session set).

**unstable**: the run session stopped at least one world (attribute ``unstable_worlds`` > 0): non-finite
values, mean density error above ``numerics.unstable_density_error``, a particle faster than
``numerics.max_speed``, a particle leaving the domain, or a neighbour-list overflow. The detector is
the failure code the run session recorded (attribute ``unstable_code``: ``non_finite``, ``density_blowup``,
``max_speed``, ``left_domain``, ``neighbour_overflow``), never parsed from the sentence beside it.

**degraded**: the run finished, but one of these fired (bounds in :class:`Bounds`; every world is checked
and the worst one counts):

- ``penetration``: ``n_behind`` > 0 (a fluid particle behind the wall plane of its nearest boundary
  sample) on more than ``penetration_fraction`` of the steps. Scenes without boundary normals report no
  penetration (the probe needs the normals).
- ``energy_growth``: the mechanical energy ``e_mech`` (kinetic plus gravitational potential, per
  particle) rises above its value at the start of the phase by more than ``0.5 m u^2`` with
  ``u = energy_growth`` [m/s], within a phase in which no external acceleration acts. Gravity does no
  net work on ``e_mech`` (its potential is part of it); viscosity only takes energy away; the pressure
  forces of fluid and walls store energy as compression and give it back, like a spring. With no work
  done, ``e_mech`` plus that stored energy cannot grow, so ``e_mech`` cannot rise above its value at a
  moment with nothing stored. The built-in scenes start so (at the rest height, on a lattice at the
  rest spacing), hence the reference is the phase's first step (``energy_reference = "start"``). The
  alternative ``"minimum"`` (the running minimum) also catches energy created after the fluid lost
  some, but counts every elastic rebound from a wall as growth: a lone particle that sinks 0.5 mm
  into the wall's support and springs back reads as 0.1 m/s. Each phase is checked on its own (a new
  gravity or a removed wall starts a new balance); phases with an external acceleration
  (``set_acceleration``) are not checked. The bound as a speed makes it independent of the particle
  mass and the height origin: it fires when the spurious energy equals every particle gaining ``u``
  of speed. Where particles spill out of an open tank (``n_removed``), the energy they carried away
  (``e_removed``) stays in the balance (``energy_with_spills``).
- ``iteration_cap``: a pressure solve stopped at the solver's iteration cap without reaching its
  tolerance (``<solve>_iterations`` >= the cap and ``<solve>_error`` > the tolerance) on more than
  ``cap_fraction`` of the steps. The cap and tolerance come from the solver's
  ``convergence_limits()`` for the run's config.
- ``density_error``: the time mean of the measured mean density error ``density_error_mean``
  (compression by summation at the step's start) exceeds ``density_error``.
- ``incomplete``: a phase that the experiment needs to end by its trigger ended at its cap (status
  ``incomplete``, the phase and the reason in ``unreached_phase`` / ``unreached_reason``): the push never
  reached its speed, the particle never reached the wall; the protocol did not happen, so the run is not
  stable whatever its log shows (only while ``incomplete`` is on).
- ``relaxation_capped``: a relaxation phase hit its cap (status ``capped``): the fluid never came to
  rest (only while ``relaxation_capped`` is on).

The run's own status (``sphbench run``, ``matrix``) and this class agree where the status decides: status
``unstable`` is class unstable, ``incomplete`` and ``capped`` fire the detectors of the same names
(:data:`STATUS_DETECTORS`, :func:`status_detector`); ``ok`` leaves the class to the detectors on the log,
so an ``ok`` run can still be degraded (energy growth, penetration, ...). The runner stores the class at
the default bounds in every run file it writes (attributes ``stability``, ``stability_detectors``,
``stability_reason``), and ``run`` and ``matrix`` print it where it is not stable: one classification of
one file, whichever command looks at it (``stress`` recomputes it at its own bounds).

**stable**: none of them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import xarray as xr
from pydantic import BaseModel, ConfigDict, Field

from sphbench.store import open_run

STATES = ("stable", "degraded", "unstable")
#: degraded detectors, in the order they are reported
DEGRADED_DETECTORS = (
    "incomplete",
    "penetration",
    "energy_growth",
    "iteration_cap",
    "density_error",
    "relaxation_capped",
)
#: a finished run's status -> the degraded detector it fires (status unstable is the class unstable)
STATUS_DETECTORS = {"incomplete": "incomplete", "capped": "relaxation_capped"}
#: why the run session froze a world (attribute ``unstable_code``), each the name of its unstable detector
NON_FINITE, DENSITY_BLOWUP, MAX_SPEED, LEFT_DOMAIN, NEIGHBOUR_OVERFLOW = (
    "non_finite",
    "density_blowup",
    "max_speed",
    "left_domain",
    "neighbour_overflow",
)
FAILURE_CODES = (NON_FINITE, DENSITY_BLOWUP, MAX_SPEED, LEFT_DOMAIN, NEIGHBOUR_OVERFLOW)


class Bounds(BaseModel):
    """The bounds of the degraded detectors (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    energy_growth: float = Field(
        0.1, gt=0, description="energy created with no work done, as the speed every particle would gain from it [m/s]"
    )
    energy_reference: Literal["start", "minimum"] = Field(
        "start",
        description="energy growth is measured from the phase's first step (start) or from the running "
        "minimum (minimum: also flags elastic rebounds)",
    )
    penetration_fraction: float = Field(
        0.01, ge=0, lt=1, description="largest fraction of steps with a fluid particle behind a wall [-]"
    )
    cap_fraction: float = Field(
        0.05,
        ge=0,
        lt=1,
        description="largest fraction of steps whose pressure solve stops at the iteration cap unconverged [-]",
    )
    density_error: float = Field(0.01, gt=0, description="largest time mean of the measured mean density error [-]")
    relaxation_capped: bool = Field(True, description="a relaxation that hits its cap counts as degraded")
    incomplete: bool = Field(
        True, description="a run whose must-trigger phase ended at its cap (status incomplete) counts as degraded"
    )


@dataclass
class Classification:
    """A run's stability class and what decided it.

    Attributes:
        state: stable, degraded or unstable.
        detector: the detector that decided it ('' if stable): the first of ``fired``.
        fired: every detector that fired.
        reason: one line for people.
        measures: the measured values behind the degraded detectors (worst world): ``energy_growth``
            [m/s], ``penetration_fraction``, ``cap_fraction``, ``density_error`` [-]; nan if not measurable.
    """

    state: str
    detector: str = ""
    fired: list[str] = field(default_factory=list)
    reason: str = ""
    measures: dict[str, float] = field(default_factory=dict)


def status_detector(attrs: dict[str, Any], bounds: Bounds) -> tuple[str, str] | None:
    """(detector, reason) that a finished run's status fires (incomplete, capped), if the bounds count it."""
    det = STATUS_DETECTORS.get(str(attrs.get("status", "")))
    if det is None or not getattr(bounds, det):
        return None
    why = str(attrs.get("unreached_reason", ""))
    if det == "incomplete":
        return det, f"incomplete: {why or 'a phase the protocol needs ended at its cap'}"
    tail = f": {why}" if why else ""
    return det, f"a relaxation phase hit its cap (relaxation.max_time) without coming to rest{tail}"


def unstable_detector(code: str) -> str:
    """The unstable detector of a failure code ("unstable" for a file that names none it knows)."""
    return code if code in FAILURE_CODES else "unstable"


def external_work_phases(protocol: dict[str, Any]) -> list[bool]:
    """Per phase of a protocol (as recorded in a run file): whether an external acceleration acts in it
    (set by a ``set_acceleration`` action and kept until another one changes it)."""
    accel = np.zeros(3)
    out = []
    for phase in protocol.get("phases", []):
        for act in phase.get("actions", []):
            if act.get("kind") == "set_acceleration":
                accel = np.asarray(act.get("vector") or (0.0, 0.0, 0.0), dtype=np.float64)
        out.append(bool(np.any(accel != 0.0)))
    return out


def energy_growth(
    e_mech: np.ndarray, phase: np.ndarray, work: list[bool], mass: float, reference: str = "start"
) -> tuple[float, int]:
    """Largest rise of e_mech [J] above its reference (the phase's first value, or with ``reference =
    "minimum"`` its running minimum) within phases without external work, as the speed sqrt(2 rise / m)
    [m/s], and the row where it happens (-1 if none). ``e_mech`` and ``phase`` are one world's columns
    of the step log."""
    best, at = 0.0, -1
    n = len(work)
    if e_mech.size == 0:
        return 0.0, -1
    change = np.flatnonzero(np.diff(phase)) + 1
    for start, stop in zip(np.r_[0, change], np.r_[change, phase.size], strict=True):
        p = int(phase[start])
        if p < 0 or p >= n or work[p]:
            continue
        seg = e_mech[start:stop]
        finite = np.isfinite(seg)
        if not finite.all():
            seg = seg[finite]
            if seg.size == 0:
                continue
        rise = seg - (np.minimum.accumulate(seg) if reference == "minimum" else seg[0])
        k = int(np.argmax(rise))
        if rise[k] > best:
            best, at = float(rise[k]), start + k
    return float(np.sqrt(2.0 * best / mass)) if mass > 0 else float("nan"), at


def energy_with_spills(
    e_mech: np.ndarray, n_removed: np.ndarray, count: int, e_removed: np.ndarray | None = None
) -> np.ndarray:
    """The mean mechanical energy per particle of a world's whole fluid [J], particles taken out of the
    simulation (spilled) counted at the energy they carried away. ``e_mech`` [J] is the mean over the
    particles still in, so taking out a fast, high-flying one lowers it and could hide energy created in
    the rest; ``n_removed`` is the step log's count of those taken out, ``count`` the world's fluid
    particles, ``e_removed`` [J] the log's sum of the energies they had when taken out (probe
    ``e_removed``). Files from before that probe: the drop of the total over a step in which
    ``n_removed`` changed is booked as carried away, which also books that step's change of the rest (a
    sustained spill hides the rest's energy change over its steps), and particles already out at the
    first row are left out of the balance."""
    n_removed = np.asarray(n_removed, dtype=np.float64)
    total = np.asarray(e_mech, dtype=np.float64) * (count - n_removed)
    if e_removed is not None:
        return (total + np.asarray(e_removed, dtype=np.float64)) / count
    carried = np.zeros_like(total)
    k = np.flatnonzero(np.diff(n_removed) != 0) + 1
    carried[k] = total[k - 1] - total[k]
    carried[~np.isfinite(carried)] = 0.0  # a non-finite row loses itself, not every row after it
    base = count - (n_removed[0] if n_removed.size else 0.0)
    return (total + np.cumsum(carried)) / max(base, 1.0)


def solver_limits(ds: xr.Dataset, registry) -> dict[str, tuple[float, int]]:
    """The solver's {solve: (tolerance, iteration cap)} for the run's config (from its plugin)."""
    from sphbench.config import stored_table

    config = json.loads(ds.attrs["config"])
    solver = ds.attrs["solver"]
    cls = registry.load("solvers", solver)
    where = ds.encoding.get("source", "(run file)")
    return cls(stored_table(cls.Config, config.get(solver, {}), where, solver)).convergence_limits()


def classify(
    run: Path | xr.Dataset, bounds: Bounds, limits: dict[str, tuple[float, int]] | None = None, registry=None
) -> Classification:
    """The class of one run file (see the module docstring). ``limits`` defaults to the solver's, looked up
    through ``registry``."""
    if isinstance(run, xr.Dataset):
        return _classify(run, bounds, limits, registry)
    with open_run(run) as ds:
        return _classify(ds, bounds, limits, registry)


def _classify(ds: xr.Dataset, bounds: Bounds, limits, registry) -> Classification:
    a = ds.attrs
    measures = {
        name: float("nan") for name in ("energy_growth", "penetration_fraction", "cap_fraction", "density_error")
    }
    n_unstable = int(a.get("unstable_worlds", 0))
    if a.get("status") == "unstable" or n_unstable > 0:
        reason = str(a.get("unstable_reason", "")) or "unstable"
        worlds = int(a.get("n_worlds", 1))
        where = f" ({n_unstable} of {worlds} worlds)" if worlds > 1 else ""
        step = int(a.get("unstable_step", -1))
        det = unstable_detector(str(a.get("unstable_code", "")))
        return Classification("unstable", det, [det], f"{reason} at step {step}{where}", measures)
    if limits is None:
        if registry is None:
            raise ValueError("classify needs the solver's limits or a registry to look them up")
        limits = solver_limits(ds, registry)
    fired: dict[str, str] = {}
    rows = ds.sizes.get("time", 0)
    if rows:
        if "n_behind" in ds:
            frac = float(np.max(np.mean(ds["n_behind"].values > 0, axis=0)))
            measures["penetration_fraction"] = frac
            if frac > bounds.penetration_fraction:
                fired["penetration"] = (
                    f"a fluid particle behind a wall on {100 * frac:.3g} % of the steps "
                    f"(bound {100 * bounds.penetration_fraction:g} %)"
                )
        if "e_mech" in ds and "phase" in ds:
            work = external_work_phases(json.loads(a.get("protocol", "{}")))
            mass = float(a.get("particle_mass", 0.0))
            e = ds["e_mech"].values
            ph = ds["phase"].values
            if "n_removed" in ds and "particle_world" in ds and np.any(ds["n_removed"].values > 0):
                counts = np.bincount(ds["particle_world"].values, minlength=e.shape[1])
                carried = ds["e_removed"].values if "e_removed" in ds else None
                e = np.stack(
                    [
                        energy_with_spills(
                            e[:, w],
                            ds["n_removed"].values[:, w],
                            int(counts[w]),
                            None if carried is None else carried[:, w],
                        )
                        for w in range(e.shape[1])
                    ],
                    axis=1,
                )
            growth = [energy_growth(e[:, w], ph[:, w], work, mass, bounds.energy_reference) for w in range(e.shape[1])]
            u, row = max(growth, key=lambda g: g[0] if np.isfinite(g[0]) else -1.0)
            measures["energy_growth"] = u
            if u > bounds.energy_growth:
                step = int(ds["step"].values[row]) if "step" in ds else row
                fired["energy_growth"] = (
                    f"mechanical energy rose above its {bounds.energy_reference} value with "
                    f"no work done by the equivalent of "
                    f"{u:.3g} m/s per particle (bound {bounds.energy_growth:g} m/s), "
                    f"by step {step}"
                )
        caps = []
        for solve, (tol, cap) in limits.items():
            it_name, err_name = f"{solve}_iterations", f"{solve}_error"
            if it_name not in ds:
                continue
            hit = ds[it_name].values >= cap
            if err_name in ds:
                hit &= ds[err_name].values > tol
            caps.append((float(np.max(np.mean(hit, axis=0))), solve, cap))
        if caps:
            frac, solve, cap = max(caps)
            measures["cap_fraction"] = frac
            if frac > bounds.cap_fraction:
                fired["iteration_cap"] = (
                    f"the {solve} solve stopped at its cap of {cap} iterations unconverged on "
                    f"{100 * frac:.3g} % of the steps (bound {100 * bounds.cap_fraction:g} %)"
                )
        if "density_error_mean" in ds:
            err = float(np.max(np.nanmean(ds["density_error_mean"].values, axis=0)))
            measures["density_error"] = err
            if err > bounds.density_error:
                fired["density_error"] = (
                    f"mean measured density error {100 * err:.3g} % over the run "
                    f"(bound {100 * bounds.density_error:g} %)"
                )
    by_status = status_detector(a, bounds)
    if by_status is not None:
        fired[by_status[0]] = by_status[1]
    if fired:
        order = [d for d in DEGRADED_DETECTORS if d in fired]
        return Classification("degraded", order[0], order, "; ".join(fired[d] for d in order), measures)
    return Classification("stable", "", [], "", measures)


__all__ = [
    "Bounds",
    "Classification",
    "DEGRADED_DETECTORS",
    "STATES",
    "STATUS_DETECTORS",
    "classify",
    "energy_growth",
    "energy_with_spills",
    "external_work_phases",
    "solver_limits",
    "status_detector",
    "unstable_detector",
]
