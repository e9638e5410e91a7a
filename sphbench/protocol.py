"""Protocol phases and the relaxation stopping criterion (experiments.md, "Relaxation stopping criterion").

With per-step mean speeds v_avg(t):
    v5(t)  = mean of v_avg over the last ``window`` seconds,
    rel(t) = (v5(t) - v5(t - lag)) / v5(t - lag),
and the fluid is relaxed at the first t0 with |rel(t0 - tau)| < delta for every tau in [0, hold]
(default |rel|; ``sign="signed"`` uses rel < delta as the paper writes it). Relaxation is capped at
``max_time``. With the defaults it lasts at least 11 s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from sphbench.config import RelaxationConfig

if TYPE_CHECKING:
    from sphbench.core.simulation import Simulation

Vec3 = tuple[float, float, float]


@dataclass
class Phase:
    """One protocol phase.

    Attributes:
        name: shown in the progress bar and stored in the run file.
        duration: fixed length [s]; None for a phase that ends by ``until_relaxed`` (or ``until``).
        until_relaxed: end at the relaxation criterion (capped at ``relaxation.max_time``).
        record: whether snapshot frames are recorded during this phase.
        external_acceleration: acceleration applied to every fluid particle during the phase [m/s^2].
        on_enter: action at the phase start (e.g. remove a wall).
    """

    name: str
    duration: float | None = None
    until_relaxed: bool = False
    record: bool = True
    external_acceleration: Vec3 = (0.0, 0.0, 0.0)
    on_enter: Callable[[Simulation], None] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if (self.duration is None) == (not self.until_relaxed):
            raise ValueError(f"phase {self.name!r} needs exactly one of duration or until_relaxed")


class RelaxationMonitor:
    """Incremental evaluation of the relaxation criterion over a stream of per-step v_avg values."""

    def __init__(self, cfg: RelaxationConfig, dt: float) -> None:
        self.cfg = cfg
        self.window = max(1, int(round(cfg.window / dt)))
        self.lag = max(1, int(round(cfg.lag / dt)))
        self.hold = int(round(cfg.hold / dt))
        self._cum = np.zeros(1)  # cumulative sums, _cum[k] = sum of the first k values
        self._run = 0  # consecutive steps (so far) whose rel is below delta
        self.relaxed_step: int | None = None  # index of the step at which the criterion first held

    @property
    def n(self) -> int:
        return self._cum.size - 1

    def v5(self, k: np.ndarray) -> np.ndarray:
        """Window means ending at step indices k (k >= window - 1)."""
        return (self._cum[k + 1] - self._cum[k + 1 - self.window]) / self.window

    def update(self, v_avg: np.ndarray) -> int | None:
        """Append steps; return the step index (from the first step fed) at which the fluid is relaxed."""
        if self.relaxed_step is not None:
            return self.relaxed_step
        start = self.n
        v = np.asarray(v_avg, dtype=np.float64)
        self._cum = np.concatenate([self._cum, self._cum[-1] + np.cumsum(v)])
        first = max(start, self.window - 1 + self.lag)
        if first >= self.n:
            return None
        k = np.arange(first, self.n)
        now = self.v5(k)
        before = self.v5(k - self.lag)
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(before > 0, (now - before) / np.where(before > 0, before, 1.0),
                           np.where(now > 0, np.inf, 0.0))  # v5 = 0: a perfectly still fluid is relaxed
        ok = (np.abs(rel) if self.cfg.sign == "abs" else rel) < self.cfg.delta
        for idx, good in zip(k, ok, strict=True):
            self._run = self._run + 1 if good else 0
            if self._run >= self.hold + 1:
                self.relaxed_step = int(idx)
                return self.relaxed_step
        return None


def relaxation_step(v_avg: np.ndarray, cfg: RelaxationConfig, dt: float) -> int | None:
    """The step index at which a complete v_avg series first meets the criterion (None if never)."""
    return RelaxationMonitor(cfg, dt).update(v_avg)
