"""The plugin interfaces: pressure solvers, boundary methods and experiments.

A plugin is a class with a ``name``, a ``citation``, a pydantic ``Config`` model for its own
parameters, and the methods below. Built-in plugins (``plugins/``) register through the same entry
points as third-party packages (groups ``sphbench.solvers``, ``sphbench.boundaries``,
``sphbench.experiments``).

How a boundary method enters a solver (and why no solver asks which one it has): every method is
expressed through the pair rule of physics.md (6.1),

    a_i^p = -sum_f m (p_i/rho_i^2 + p_f/rho_f^2) gradW_if - sum_b Psi_b (c_b p_i + p_b)/rho_i^2 gradW_ib,

so a boundary supplies a number, ``pair_factor`` (c_b), and a per-sample array, ``pressure`` (p_b),
which it may update at fixed points: once per step (:meth:`Boundary.begin_step`), at the start of every
pressure solve (:meth:`Boundary.begin_solve`) and inside every pressure iteration, before the solver
evaluates pressure accelerations (:meth:`Boundary.update_pressure`). The solver's diagonal uses
``diagonal_factor`` (c_b unless the method says otherwise).

The :class:`PressureSolveContext` tells the boundary what the solver iterates on, in solver-neutral
terms: whether ``pressure`` holds the total pressure iterate (IISPH) or per-iteration increments
(DFSPH), the velocity the pressures act on, and the pressure acceleration of the current iterate.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from pydantic import BaseModel, ConfigDict

if TYPE_CHECKING:
    import warp as wp
    import xarray as xr

    from sphbench.config import PhysicsConfig
    from sphbench.core.simulation import Simulation
    from sphbench.protocol import Phase
    from sphbench.scene import Scene


class PluginConfig(BaseModel):
    """Base of every plugin's parameter model: unknown keys are errors, numbers must be finite.

    sphbench validates a plugin's table with ``Config.model_validate(table, context=...)``; the
    context holds ``physics`` (the run's :class:`~sphbench.config.PhysicsConfig`) and, for the selected
    experiment, ``variant``, so that a model validator can check geometry against the particle size
    (see the no-motion experiments). Without a context such checks are skipped.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Plugin(ABC):
    """Common metadata of every plugin."""

    name: ClassVar[str]
    citation: ClassVar[str]
    description: ClassVar[str] = ""
    Config: ClassVar[type[PluginConfig]] = PluginConfig

    def __init__(self, config: PluginConfig | None = None) -> None:
        self.config = config if config is not None else self.Config()


@dataclass
class PressureSolveContext:
    """What a boundary method sees inside a pressure solve.

    Attributes:
        kind: "density" (the source is the density deviation) or "divergence" (velocity divergence only).
        increments: False if ``pressure`` is the total pressure iterate (the boundary keeps a total p_b and
            relaxes it); True if ``pressure`` holds this iteration's increments (the boundary returns the
            increment of p_b for the same iteration).
        pressure: the fluid pressures (or increments) the solver is about to apply [Pa].
        velocity: the fluid velocity the pressures act on (IISPH: v_adv; DFSPH: the corrected v) [m/s].
        acceleration: the pressure acceleration of the current iterate, or zeros where the solver folds
            it into ``velocity`` [m/s^2].
        omega: the solver's relaxation factor [-].
    """

    kind: str
    increments: bool
    pressure: wp.array
    velocity: wp.array
    acceleration: wp.array
    omega: float = 1.0


class Boundary(Plugin):
    """A boundary handling method (pressure mirroring, pressure boundaries, MLS, ...)."""

    #: whether the method needs boundary -> fluid neighbour lists (boundary-centric kernels)
    needs_boundary_lists: ClassVar[bool] = False

    @property
    @abstractmethod
    def pair_factor(self) -> float:
        """c_b of the pair rule (6.1) [-]."""

    @property
    def diagonal_factor(self) -> float:
        """The c_b that the solver's diagonal (IISPH a_ii, DFSPH alpha) uses [-]; defaults to ``pair_factor``."""
        return self.pair_factor

    def bind(self, sim: Simulation) -> None:
        """Allocate per-sample arrays; called once before the first step. Sets ``self.pressure``."""
        import warp as wp

        self.sim = sim
        self.pressure = wp.zeros(max(1, sim.model.n_boundary), dtype=float, device=sim.device)

    def begin_step(self, sim: Simulation) -> None:  # noqa: B027 - optional hook
        """Once per step, after neighbours and densities are known."""

    def begin_solve(self, ctx: PressureSolveContext) -> None:  # noqa: B027 - optional hook
        """At the start of every pressure solve, after densities and the fluid's initial guess are set."""

    def update_pressure(self, ctx: PressureSolveContext) -> None:  # noqa: B027 - optional hook
        """Inside every pressure iteration, before the solver evaluates pressure accelerations."""

    def versions(self) -> dict[str, str]:
        return {}


class Solver(Plugin):
    """A pressure solver. :meth:`step` turns ``state.v`` into ``state.v_star`` (the end-of-step
    velocity) and sets ``state.rho`` and ``state.pressure``; the driver integrates positions."""

    #: names of the per-step values the solver writes into ``self.stats`` (float64 device array)
    stats_names: ClassVar[tuple[str, ...]] = ()
    #: units of those values, same order
    stats_units: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def bind(self, sim: Simulation, boundary: Boundary) -> None:
        """Allocate scratch arrays and build kernels (never inside :meth:`step`)."""

    @abstractmethod
    def step(self) -> None:
        """One time step's launches: no allocation, no host synchronisation except convergence flags."""

    @abstractmethod
    def convergence_limits(self) -> dict[str, tuple[float, int]]:
        """Solve name -> (tolerance, max iterations); the stats hold ``<name>_iterations`` and ``<name>_error``."""


class Experiment(Plugin):
    """A benchmark experiment: a scene, a protocol of phases and the metrics computed from a run file."""

    #: variants (e.g. sheet sizes); empty if the experiment has none
    variants: ClassVar[tuple[str, ...]] = ()
    #: rating-table rows that this experiment feeds, e.g. ("no_motion.single",)
    rating_rows: ClassVar[tuple[str, ...]] = ()
    #: per-particle fields recorded in snapshot frames (see sphbench.recorder.SNAPSHOT_FIELDS)
    snapshot_fields: ClassVar[tuple[str, ...]] = ("position", "velocity")
    #: default time between snapshot frames [s]
    default_snapshot_interval: ClassVar[float] = 0.01

    @abstractmethod
    def build_scene(self, physics: PhysicsConfig, variant: str) -> Scene:
        """The initial particle configuration."""

    @abstractmethod
    def phases(self, physics: PhysicsConfig, variant: str) -> list[Phase]:
        """The protocol, in order."""

    @abstractmethod
    def metrics(self, run: xr.Dataset) -> xr.Dataset:
        """Metric variables (with ``units``/``long_name`` attrs) computed from a run file's data."""

    def default_variant(self) -> str:
        return self.variants[0] if self.variants else ""
