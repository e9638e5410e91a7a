"""An experiment group's figures: its registered makers' figures, then the generic fallback for every
variable they left. Makers come from the packages that register them: each entry point of the group
``sphbench.figures`` names a module whose import registers its makers (``sphbench.report.makers.figure_maker``),
so an experiment package contributes its figures the way it contributes its experiments. A module that
fails to import is left out with a warning: the generic figures still show its experiments' data."""

from __future__ import annotations

import functools
import warnings
from importlib.metadata import entry_points

from sphbench.report.makers import FigureSpec, generic_figures, registered_makers
from sphbench.report.runs import RunGroup

#: the entry-point group of figure modules
FIGURES_GROUP = "sphbench.figures"


@functools.cache
def load_figure_plugins() -> tuple[str, ...]:
    """Import every registered figure module once; returns the names of those that loaded."""
    loaded = []
    for ep in sorted(entry_points(group=FIGURES_GROUP), key=lambda e: e.name):
        try:
            ep.load()
        except Exception as exc:  # a broken plugin must not stop a report: its data still gets generic figures
            warnings.warn(
                f"figure plugin {ep.name!r} ({ep.value}) could not be loaded: {type(exc).__name__}: "
                f"{exc}; its experiments get the generic figures only",
                stacklevel=2,
            )
            continue
        loaded.append(ep.name)
    return tuple(loaded)


def group_figures(group: RunGroup) -> list[FigureSpec]:
    """The experiment's own figures, then the generic fallback for every variable they left."""
    load_figure_plugins()
    specs: list[FigureSpec] = []
    for maker in registered_makers(group.experiment):
        specs.extend(maker(group))
    claimed = {v for s in specs for v in s.variables}
    specs.extend(generic_figures(group, claimed))
    return specs
