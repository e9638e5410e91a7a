"""The report's figures as a person sees them: titles never cut at the figure's edge (one method is the
narrowest figure), and the stress and bench sections in the layout those commands write (swept axes by
name and units, their own heat map and time-against-error figure) instead of raw attributes and panels
against "(index)" axes. No simulation: the stress map comes from a planned sweep run on a stand-in
executor, the bench result from a planned sweep given synthetic outcomes."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg

from sphbench.report import sweeps
from sphbench.report.makers import series_figure, step_log_figure
from sphbench.report.page import Paragraph, Table
from sphbench.report.runs import RunGroup

LONG_TITLE = "a very long measured quantity name that no single narrow panel can hold [m]"


def _run(method: str, status: str = "ok") -> SimpleNamespace:
    t = np.linspace(0.0, 1.0, 20)
    ds = xr.Dataset(
        {
            "D_rel_series": (
                ("eval_frame_time",),
                np.linspace(1e-3, 2e-3, 20),
                {"long_name": LONG_TITLE, "units": "m", "role": "metric"},
            ),
            "v_avg": (
                ("time", "world"),
                np.linspace(1.0, 0.1, 20)[:, None],
                {"long_name": "mean speed, a long name to widen the title further", "units": "m/s"},
            ),
        },
        coords={"eval_frame_time": ("eval_frame_time", t, {"units": "s"}), "time": t},
    )
    return SimpleNamespace(ds=ds, method=method, status=status, digest="d" + method, hash12="0" * 12, path=None)


def _texts_inside(fig) -> list[str]:
    """The figure's titles and axis labels (its own and its panels') that reach outside it (empty: nothing
    is cut)."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    width, height = canvas.get_width_height()
    texts = [fig._suptitle, fig._supxlabel, fig._supylabel]
    for ax in fig.axes:
        if ax.get_visible():
            texts += [ax.title, ax.xaxis.label, ax.yaxis.label]
    cut = []
    for text in texts:
        if text is None or not text.get_visible() or not str(text.get_text()).strip():
            continue
        box = text.get_window_extent(renderer)
        if box.x0 < -1 or box.x1 > width + 1 or box.y0 < -1 or box.y1 > height + 1:
            cut.append(str(text.get_text()))
    return cut


@pytest.mark.parametrize("methods", [["PM+DFSPH"], ["PM+DFSPH", "PB+DFSPH"]])
def test_figure_titles_are_never_cut_at_the_edge_and_clear_the_panel_titles(methods):
    group = RunGroup("no_motion_single", "generic", [_run(m) for m in methods])
    for spec in (series_figure(group, [(None, "D_rel_series")], "D_rel", LONG_TITLE), step_log_figure(group, "v_avg")):
        fig = spec.draw()
        assert fig._suptitle is not None and "no_motion_single" in fig._suptitle.get_text()
        assert _texts_inside(fig) == [], spec.slug
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        ylabel = fig._supylabel.get_window_extent(renderer)
        for ax in fig.axes:  # the shared y label stays clear of the tick labels
            for tick in ax.get_yticklabels():
                if tick.get_visible() and tick.get_text():
                    assert ylabel.x1 <= tick.get_window_extent(renderer).x0 + 1, "y label over the tick labels"
        title = fig._suptitle.get_window_extent(canvas.get_renderer())
        assert not title.overlaps(ylabel) and not fig._supxlabel.get_window_extent(renderer).overlaps(ylabel)
        for ax in fig.axes:
            if ax.get_visible() and ax.get_title():
                assert title.y0 >= ax.title.get_window_extent(canvas.get_renderer()).y1 - 1, "title over a panel"


# -- stress and bench sections ----------------------------------------------------------------------------
@pytest.fixture
def stress_file(monkeypatch, registry, tmp_path):
    from test_stress import fake_sweep

    from sphbench.sweeps.stress_map import map_dataset

    sweep = fake_sweep(monkeypatch, registry, tmp_path, ["dt=0.0005,0.001,0.002"], lambda dt: dt <= 0.001)
    path = tmp_path / "runs" / "_stress" / "map.nc"
    path.parent.mkdir(parents=True, exist_ok=True)
    map_dataset(sweep).to_netcdf(path)
    return path


@pytest.fixture
def bench_file(registry, tmp_path):
    from sphbench.sweeps.bench import BenchSpec, plan
    from sphbench.sweeps.bench_result import bench_dataset

    spec = BenchSpec(
        experiments=["no_motion_single"],
        variants=["generic"],
        solvers=["dfsph"],
        boundaries=["pm"],
        axes=["tolerance=0.001,0.0001"],
        base={"device": "cpu"},
    )
    sweep = plan(spec, registry, tmp_path / "runs")
    for k, (p, wall) in enumerate(zip(sweep.points, (1.0, 2.0), strict=True)):
        p.status, p.density_error = "ok", 1e-3 / (k + 1)
        p.summary = {"wall_time_s": wall, "steps": 10, "metrics": {"D_rel": {"value": 1.0 + 0.1 / (k + 1)}}}
    for r in sweep.references:
        r.status, r.metrics = "ok", {"D_rel": 1.0}
    path = tmp_path / "runs" / "_bench" / "result.nc"
    path.parent.mkdir(parents=True, exist_ok=True)
    bench_dataset(sweep).to_netcdf(path)
    return path


def _all_text(blocks) -> str:
    out = []
    for b in blocks:
        if isinstance(b, Paragraph):
            out.append(b.text)
        elif isinstance(b, Table):
            out += b.header + [c.text for row in b.rows for c in row] + [b.caption]
    return " | ".join(out)


def test_a_stress_map_is_shown_by_its_axes_and_classes_with_the_commands_heat_map(stress_file):
    info = sweeps.describe(stress_file, "digest")
    assert info.layout == "stress"
    blocks = sweeps.stress_blocks(info)
    text = _all_text(blocks)
    assert "dt [s] = 0.0005, 0.001, 0.002" in text and "(index)" not in text
    assert "Bounds of the classes: " in text and "penetration_fraction = " in text
    table = next(b for b in blocks if isinstance(b, Table))
    assert table.header[:2] == ["combination", "scene"] and "stable" in table.header and "unstable" in table.header
    (row,) = table.rows
    cells = dict(zip(table.header, [c.text for c in row], strict=True))
    assert cells["combination"] == "PM+DFSPH" and cells["stable"] == "2" and cells["unstable"] == "1"
    assert cells["first not stable: dt [s]"] == "0.002 (max_speed)"
    assert "sphbench_kind" not in text and "base_config" not in text  # no raw attribute dump
    spec = sweeps.layout_figure("stress", info, stress_file.parents[1])
    fig = spec.draw()
    labels = [ax.get_xlabel() for ax in fig.axes if ax.get_visible()]
    assert "dt [s]" in labels and not any("(index)" in t for t in labels)
    assert "Ideal:" in spec.caption and spec.slug == "stress/map"


def test_a_bench_result_is_shown_by_its_points_with_the_commands_time_error_figure(bench_file):
    info = sweeps.describe(bench_file, "digest")
    assert info.layout == "bench"
    blocks = sweeps.bench_blocks(info)
    table = next(b for b in blocks if isinstance(b, Table))
    assert table.header == [
        "method",
        "scene",
        "tolerance",
        "status",
        "wall time [s]",
        "largest relative metric deviation [-]",
        "Pareto front",
    ]
    rows = [[c.text for c in row] for row in table.rows]
    assert sorted(r[2] for r in rows) == ["0.0001", "0.001"] and {r[3] for r in rows} == {"ok"}
    assert {r[4] for r in rows} == {"1", "2"} and all(r[6] == "yes" for r in rows)  # neither dominates
    fig = sweeps.layout_figure("bench", info, bench_file.parents[1]).draw()
    ax = fig.axes[0]
    assert ax.get_xlabel() == "wall time [s]" and ax.get_ylabel() == "largest relative metric deviation [-]"


def test_a_file_of_another_layout_is_still_drawn_generically(tmp_path):
    path = tmp_path / "_stress" / "old.nc"
    path.parent.mkdir()
    xr.Dataset(
        {"stable": ("time_step", np.array([1.0, 0.0]))},
        coords={"time_step": [1e-3, 2e-3]},
        attrs={"sphbench_kind": "stress"},
    ).to_netcdf(path)
    info = sweeps.describe(path, "digest")
    assert info.layout == "" and info.plotted == ["stable"]
    assert sweeps.figure("stress", info, tmp_path) is not None


def test_the_report_page_shows_both_sections_in_their_layout(stress_file, bench_file, tmp_path):
    from test_bad_input import SINGLE_METRICS, fake_run
    from typer.testing import CliRunner

    from sphbench.cli import app

    store = stress_file.parents[1]
    assert bench_file.parents[1] == store
    for solver in ("dfsph", "iisph"):
        fake_run(store, "no_motion_single", solver, "pm", SINGLE_METRICS, variant="generic")
    result = CliRunner().invoke(
        app, ["report", "--runs", str(store), "--out", str(tmp_path / "reports"), "--name", "sweeps", "--json"]
    )
    assert result.exit_code == 0, result.output
    folder = tmp_path / "reports" / "sweeps"
    md = (folder / "index.md").read_text()
    assert "dt [s] = 0.0005, 0.001, 0.002" in md and "| PM+DFSPH | no_motion_single/generic |" in md
    assert "largest relative metric deviation [-]" in md and "Pareto front" in md
    assert "(index)" not in md and "sphbench_kind" not in md and "base_config" not in md
    for slug in ("stress/map", "bench/result"):
        assert (folder / "figures" / f"{slug}.png").read_bytes()[:4] == b"\x89PNG", slug


def test_figures_come_from_the_registered_figure_plugins_and_a_broken_one_is_left_out(monkeypatch):
    """Experiment packages contribute figures through the sphbench.figures entry point (the built-in one
    too); a module that fails to import is a warning, not a failed report."""
    from importlib.metadata import EntryPoint

    import sphbench.report.figures as figures

    assert "sphbench_experiments" in figures.load_figure_plugins()
    broken = EntryPoint(name="broken", value="no_such_module_anywhere.figures", group=figures.FIGURES_GROUP)
    monkeypatch.setattr(figures, "entry_points", lambda group: [broken])
    figures.load_figure_plugins.cache_clear()
    try:
        with pytest.warns(UserWarning, match="figure plugin 'broken'.*generic figures only"):
            assert figures.load_figure_plugins() == ()
    finally:
        figures.load_figure_plugins.cache_clear()
