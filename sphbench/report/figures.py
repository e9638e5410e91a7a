"""An experiment group's figures: its registered makers' figures, then the generic fallback for every
variable they left. Importing this module registers the built-in makers (the no-motion figures)."""

from __future__ import annotations

import sphbench.report.no_motion  # noqa: F401  (registers the no-motion makers)
from sphbench.report.makers import FigureSpec, generic_figures, registered_makers
from sphbench.report.runs import RunGroup


def group_figures(group: RunGroup) -> list[FigureSpec]:
    """The experiment's own figures, then the generic fallback for every variable they left."""
    specs: list[FigureSpec] = []
    for maker in registered_makers(group.experiment):
        specs.extend(maker(group))
    claimed = {v for s in specs for v in s.variables}
    specs.extend(generic_figures(group, claimed))
    return specs
