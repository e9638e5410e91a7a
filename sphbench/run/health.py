"""Health checks between chunks: worlds that blew up are frozen and recorded as unstable with the reason and
the step; a trigger phase's probe value where its cap ended it; the finished file's stability class."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sphbench.config import RunConfig
from sphbench.protocol import Protocol
from sphbench.run.stability import (
    DENSITY_BLOWUP,
    LEFT_DOMAIN,
    MAX_SPEED,
    NEIGHBOUR_OVERFLOW,
    NON_FINITE,
    Bounds,
    classify,
)
from sphbench.run.state import WorldState

if TYPE_CHECKING:
    pass


def check_worlds(
    sim, rows: np.ndarray, first_step: int, state, worlds: list[WorldState], cfg: RunConfig, protocol: Protocol
) -> None:
    """Mark worlds that blew up in this chunk: frozen, recorded as unstable with the reason and the step. Where
    the protocol takes escaped particles out, a world fails only when more than ``escape_limit`` of its
    particles have left."""
    names = sim.log_names
    col = {n: i for i, n in enumerate(names)}
    sizes = np.diff(sim.model.fluid_ranges, axis=1)[:, 0]
    overflow = sim.neighbor_overflow()
    failed = state.failed
    num = cfg.numerics
    removed_bounds = (
        protocol.escape_limit * sizes.astype(float) if protocol.escape == "remove" else np.full(sizes.shape, np.inf)
    )
    # the bounds on step-log columns, once: (column, bound per world, failure code, reason with {v} and {n})
    limits = (
        ("n_outside", np.full(sizes.shape, 0.5), LEFT_DOMAIN, "{v:.0f} particle(s) left the domain"),
        (
            "n_removed",
            removed_bounds,
            LEFT_DOMAIN,
            "{v:.0f} particle(s) left the domain, more than escape_limit = "
            f"{protocol.escape_limit:g} of the world's {{n}}",
        ),
        (
            "v_max",
            np.full(sizes.shape, num.max_speed),
            MAX_SPEED,
            f"particle speed {{v:.3g}} m/s exceeds numerics.max_speed = {num.max_speed:g} m/s",
        ),
        (
            "density_error_mean",
            np.full(sizes.shape, num.unstable_density_error),
            DENSITY_BLOWUP,
            f"mean density error {{v:.3g}} exceeds numerics.unstable_density_error = {num.unstable_density_error:g}",
        ),
    )
    # one pass over all worlds picks the suspects; the reason is then worked out world by world (961 worlds
    # examined one at a time cost as much host time as their steps)
    with np.errstate(invalid="ignore"):
        over = {name: rows[:, :, col[name]] > bound for name, bound, _, _ in limits}  # (steps, worlds)
        suspect = (failed > 0) | (overflow > 0) | ~np.all(np.isfinite(rows), axis=(0, 2))
        for hit in over.values():
            suspect |= hit.any(axis=0)
    bad = []
    for w in np.nonzero(suspect)[0]:
        info = worlds[w]
        if info.status != "ok":
            continue
        r = rows[:, w, :]
        code, reason, at = "", "", -1
        if failed[w] > 0:
            code, reason, at = NON_FINITE, "non-finite values (NaN or inf) in particle data", int(failed[w])
        elif not np.all(np.isfinite(r)):
            code, reason, at = (
                NON_FINITE,
                "non-finite values (NaN or inf) in the step log",
                first_step + int(np.argmax(~np.all(np.isfinite(r), axis=1))),
            )
        elif overflow[w] > 0:
            code, reason, at = (
                NEIGHBOUR_OVERFLOW,
                f"neighbour list overflow ({int(overflow[w])} neighbours; extreme compression)",
                first_step,
            )
        else:
            for name, _, what, text in limits:
                steps = np.nonzero(over[name][:, w])[0]
                if steps.size:
                    code, reason = what, text.format(v=r[steps[0], col[name]], n=int(sizes[w]))
                    at = first_step + int(steps[0])
                    break
        if code:
            info.status, info.code, info.reason, info.unstable_step = "unstable", code, reason, at
            bad.append(int(w))
    sim.phases.mark_failed(bad)


def note_capped(
    protocol: Protocol, state, rows: np.ndarray, first_step: int, worlds: list[WorldState], names: list[str]
) -> None:
    """Keep, per world, the trigger probe's value on the step at which a trigger phase ended at its cap
    in this chunk (row k of ``rows`` is step first_step + k): what an incomplete run's reason reports."""
    last = first_step + rows.shape[0] - 1
    for p, ph in enumerate(protocol.phases):
        if ph.until is None:
            continue
        col = names.index(ph.until.probe)
        for w in np.nonzero(state.capped[:, p] > 0)[0]:
            ended = int(state.ended_at[w, p])
            if p not in worlds[w].capped_probe and first_step <= ended <= last:
                worlds[w].capped_probe[p] = float(rows[ended - first_step, w, col])


def write_stability(path: Path, limits: dict[str, tuple[float, int]]) -> None:
    """The run's stability class at the default bounds (sphbench.run.stability, what ``stress`` computes), as the
    attributes ``stability``, ``stability_detectors`` (comma-separated) and ``stability_reason``: so that
    ``run``, ``matrix`` and ``stress`` tell one story about one file (an ``ok`` run can still be degraded by
    energy growth, penetration, ...)."""
    import netCDF4

    c = classify(path, Bounds(), limits)
    with netCDF4.Dataset(path, "a") as nc:
        nc.setncatts({"stability": c.state, "stability_detectors": ",".join(c.fired), "stability_reason": c.reason})
