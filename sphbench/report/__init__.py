"""``sphbench report``: a results page from a run store (``reports/<name>/index.html`` and ``index.md``
with PNG figures).

Modules, one job each: :mod:`.runs` (which stored runs the page shows, with content fingerprints),
:mod:`.cache` (the manifest that keeps figures whose runs did not change), :mod:`.style` (shared
plotting pieces), :mod:`.makers` (the registry of figure makers by experiment and the generic fallback
that plots any experiment), :mod:`.figures` (a group's figures:
the makers that experiment packages register through the ``sphbench.figures`` entry point, then the
generic fallback), :mod:`.ideals`
(captions: what ideal looks like), :mod:`.tables` (rating table, use cases, comparison, run times),
:mod:`.overview` (figures across experiments), :mod:`.sweeps` (stress and time-vs-error results, where
they exist), :mod:`.page` with :mod:`.html` and :mod:`.markdown` (the page and its two renderings) and
:mod:`.build` (all of it in order). Nothing here imports Warp: a report runs on any machine that can read
the run files.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sphbench.report.build import ReportOptions, ReportResult

__all__ = ["ReportOptions", "ReportResult", "build_report"]


def build_report(options: ReportOptions, **kwargs: Any) -> ReportResult:
    from sphbench.report.build import build_report as build

    return build(options, **kwargs)


def __getattr__(name: str) -> Any:
    if name in ("ReportOptions", "ReportResult"):
        from sphbench.report import build

        return getattr(build, name)
    raise AttributeError(name)
