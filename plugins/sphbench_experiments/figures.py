"""The experiments' own figures for ``sphbench report`` (registered through the ``sphbench.figures`` entry
point, as a third-party experiment package would add its own). The no-motion experiments' figures, laid out
as Akhunov et al. 2023 (section 5.1) show them: the
planar scenes' D_rel, height and E_avg over time (logarithmic where the values span decades and are
positive), and the settling column's pressure and speed histograms over time near the wall and in the
bulk, with the 95th-percentile series whose spread sigma_p and sigma_v rate."""

from __future__ import annotations

from sphbench.report.makers import FigureSpec, figure_maker, histogram_figure, series_figure
from sphbench.report.runs import ReportRun, RunGroup

PLANAR = "no_motion.planar/1"
BULK = "no_motion.bulk/1"


@figure_maker("no_motion_single", "no_motion_sheet")
def planar_figures(group: RunGroup) -> list[FigureSpec]:
    have = group.variables
    specs = []
    if "D_rel_series" in have:
        specs.append(
            series_figure(
                group, [(None, "D_rel_series")], "D_rel", "D_rel, tangential displacement", scale="log", maker=PLANAR
            )
        )
    height = [
        (label, name) for label, name in (("H_shift", "H_shift_series"), ("H_rel", "H_rel_series")) if name in have
    ]
    if height:
        specs.append(
            series_figure(
                group, height, "height", "height change H_shift and relative height H_rel", scale="linear", maker=PLANAR
            )
        )
    if "E_avg_series" in have:
        specs.append(
            series_figure(
                group, [(None, "E_avg_series")], "E_avg", "E_avg, average kinetic energy", scale="log", maker=PLANAR
            )
        )
    return specs


def _scalar(run: ReportRun, name: str) -> float:
    return float(run.record.metrics.get(name, float("nan")))


def _pressure_references(run: ReportRun) -> list[tuple[float, str]]:
    return [(_scalar(run, "p_max"), "p_max"), (_scalar(run, "p_bottom_hydrostatic"), "hydrostatic bottom")]


@figure_maker("no_motion_bulk")
def bulk_figures(group: RunGroup) -> list[FigureSpec]:
    have = group.variables
    specs = []

    def pair(prefix: str, suffix: str = "") -> list[tuple[str, str]]:
        return [
            (region, f"{prefix}_{region}{suffix}")
            for region in ("near", "bulk")
            if f"{prefix}_{region}{suffix}" in have
        ]

    if rows := pair("hist_p"):
        specs.append(
            histogram_figure(
                group,
                rows,
                "hist_p",
                "pressure over time, near the wall and in the bulk",
                reference=_pressure_references,
                ideal="in the bulk, a band from 0 to the bottom pressure that does not change in time (hydrostatic, "
                "uniform in depth); near the wall the same band without spread over time",
                maker=BULK,
                note="Dashed: the paper's p_max = rho0 |g| V / A and the hydrostatic pressure of the measured column's "
                "bottom layer. Near: closer than near_boundary_factor x h to a boundary sample.",
            )
        )
    if rows := pair("hist_v"):
        specs.append(
            histogram_figure(
                group,
                rows,
                "hist_v",
                "speed over time, near the wall and in the bulk",
                ideal="every particle in the lowest speed bin in every frame: the column rests",
                maker=BULK,
            )
        )
    if rows := pair("p95", "_series"):
        specs.append(
            series_figure(
                group,
                rows,
                "p95",
                "95th percentile of pressure, near and bulk",
                scale="linear",
                ideal="a flat line (its standard deviation over time is sigma_p, the rated "
                "measure: 0 for a steady pressure field)",
                maker=BULK,
            )
        )
    if rows := pair("v95", "_series"):
        specs.append(
            series_figure(
                group,
                rows,
                "v95",
                "95th percentile of speed, near and bulk",
                ideal="0 m/s and flat (sigma_v = 0)",
                maker=BULK,
            )
        )
    w = [
        (label, name)
        for label, name in (("to U[0, p_max]", "W_p_series"), ("to hydrostatic", "W_p_hydrostatic_series"))
        if name in have
    ]
    if w:
        specs.append(
            series_figure(group, w, "W_p", "Wasserstein distance of the pressures", scale="linear", maker=BULK)
        )
    return specs
