"""`sphbench report` on a small store made in the session: every figure file, valid HTML whose images all
exist, the tables the page promises, figure caching by the runs' content, the generic fallback for an
experiment nobody wrote figures for, and bad input that writes nothing."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

from sphbench.cli import app

runner = CliRunner()

#: the figures the no-motion experiments and the overview must have (beside the generic ones)
EXPECTED = [
    "overview/ratings",
    "overview/speed",
    "overview/use_cases",
    "no_motion_single-generic/D_rel",
    "no_motion_single-generic/height",
    "no_motion_single-generic/E_avg",
    "no_motion_sheet-ring1/D_rel",
    "no_motion_sheet-ring1/height",
    "no_motion_sheet-ring1/E_avg",
    "no_motion_bulk/hist_p",
    "no_motion_bulk/hist_v",
    "no_motion_bulk/p95",
    "no_motion_bulk/v95",
    "no_motion_bulk/W_p",
    "no_motion_bulk/log_v_avg",
    "no_motion_single-generic/log_density_error_mean",
]
VOID = {"meta", "img", "br", "hr", "link", "input", "source", "col", "area", "base", "wbr"}


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


class PageParser(HTMLParser):
    """Collects images, links, ids and captions, and checks that every element is closed in order."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.images: list[str] = []
        self.links: list[str] = []
        self.ids: list[str] = []
        self.captions: list[str] = []
        self.tags: dict[str, int] = {}
        self._in_caption = False

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags[tag] = self.tags.get(tag, 0) + 1
        if "id" in a:
            self.ids.append(a["id"])
        if tag == "img":
            self.images.append(a.get("src", ""))
            if not a.get("alt"):
                self.errors.append(f"img {a.get('src')} without alt text")
        if tag == "a" and "href" in a:
            self.links.append(a["href"])
        if tag == "script":
            self.errors.append("a script element")
        if tag == "figcaption":
            self._in_caption = True
            self.captions.append("")
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag == "figcaption":
            self._in_caption = False
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
            return
        self.stack.pop()

    def handle_data(self, data):
        if self._in_caption:
            self.captions[-1] += data


@pytest.fixture(scope="session")
def stress_result(small_store):
    """A result file of the shape `sphbench stress` may write (any NetCDF with sphbench_kind)."""
    path = small_store / "_stress" / "dfsph-pm.nc"
    path.parent.mkdir(parents=True, exist_ok=True)
    dt = np.array([0.5e-3, 1e-3, 2e-3, 4e-3])
    ds = xr.Dataset(
        {
            "stable": ("time_step", np.array([1.0, 1.0, 1.0, 0.0]), {"long_name": "run stayed stable"}),
            "error": (("time_step", "scale"), np.arange(8.0).reshape(4, 2), {"units": "1"}),
            "largest_stable_step": ((), 2e-3, {"units": "s"}),
        },
        coords={"time_step": ("time_step", dt, {"units": "s"}), "scale": [1.0, 2.0]},
        attrs={"sphbench_kind": "stress", "method": "PM+DFSPH"},
    )
    ds.to_netcdf(path)
    return path


@pytest.fixture(scope="session")
def weights_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("weights") / "resting.toml"
    path.write_text(
        'name = "resting water"\ndescription = "a still tank"\n[weights]\n'
        '"no_motion.bulk" = 0.5\n"no_motion.sheet" = 0.5\n'
    )
    return path


@pytest.fixture(scope="session")
def report(small_store, stress_result, weights_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("reports")
    result = invoke(
        "report",
        "--runs",
        small_store,
        "--out",
        out,
        "--name",
        "small",
        "--compare",
        "reference",
        "--weights",
        weights_file,
    )
    assert result.exit_code == 0, result.output
    return out / "small", result.output


def parse(page: Path) -> PageParser:
    parser = PageParser()
    parser.feed(page.read_text(encoding="utf-8"))
    parser.close()
    return parser


def test_report_writes_every_figure_and_valid_html(report):
    folder, _ = report
    page = parse(folder / "index.html")
    assert not page.errors and not page.stack, (page.errors, page.stack)
    assert page.tags.get("h1") == 1 and page.tags.get("html") == 1
    assert len(page.ids) == len(set(page.ids)), "section ids must be unique"
    for href in page.links:
        if href.startswith("#"):
            assert href[1:] in page.ids, f"dangling anchor {href}"
        else:
            assert (folder / href).is_file(), href
    images = set(page.images)
    on_disk = {str(p.relative_to(folder)) for p in (folder / "figures").rglob("*.png")}
    manifest = json.loads((folder / "manifest.json").read_text())
    assert images == on_disk == set(manifest["figures"]), "page, folder and manifest list the same figures"
    for slug in EXPECTED:
        assert f"figures/{slug}.png" in images, slug
    for rel in images:
        assert (folder / rel).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(page.captions) == len(images)
    assert all("Ideal:" in c for c in page.captions)
    markdown = (folder / "index.md").read_text()
    for rel in images:
        assert f"]({rel})" in markdown, f"{rel} missing from index.md"


def test_report_page_holds_ratings_use_cases_comparison_and_run_times(report, small_store):
    folder, output = report
    text = (folder / "index.html").read_text()
    md = (folder / "index.md").read_text()
    assert "from 6 runs" in output
    # the rating table: rows run have a best mark, rows not run say so
    row = next(line for line in md.splitlines() if line.startswith("| no_motion.single |"))
    assert "★" in row
    assert "| *tangential.single* | *not run* |" in md
    for case in ("pouring", "shallow water", "resting water"):
        assert f"Use case: {case}" in md
    assert "Winner in akhunov2023: MLS+DFSPH" in md  # pouring, from the reference
    assert "ordering" in text and ("agrees" in text or "differs" in text)
    for path in small_store.rglob("*.nc"):
        if "_" in path.parent.name[:1]:
            continue
        with xr.open_dataset(path) as ds:
            assert ds.attrs["config_hash"][:12] in md
            assert f"{float(ds.attrs['steps_per_second']):.0f}" in md
    assert "Not run: no bench results" in md
    assert "_stress/dfsph-pm.nc" in md and "largest_stable_step" in md
    assert "figures/stress/dfsph-pm.png" in md
    not_run = re.search(r"no run in this selection \(not run\): ([^.]*)\.", md)
    listed = not_run.group(1).split(", ") if not_run else []
    assert not {"no_motion_single", "no_motion_sheet", "no_motion_bulk"} & set(listed)


def test_rerun_on_unchanged_store_draws_nothing_and_a_changed_run_redraws_only_its_figures(
    report, small_store, weights_file, tmp_path
):
    folder, _ = report
    store = tmp_path / "runs"
    shutil.copytree(small_store, store)
    out = tmp_path / "reports"
    shutil.copytree(folder, out / "small")
    before = {p: p.stat().st_mtime_ns for p in (out / "small" / "figures").rglob("*.png")}
    options = ["--runs", store, "--out", out, "--name", "small", "--compare", "reference", "--weights", weights_file]
    again = invoke("report", *options, "--weights", tmp_path / "missing.toml")
    assert again.exit_code == 2  # a bad option first: nothing written, the old report stays
    assert {p: p.stat().st_mtime_ns for p in before} == before
    again = invoke("report", *options)
    assert again.exit_code == 0, again.output
    counts = re.search(r"(\d+) figures \((\d+) drawn, (\d+) unchanged\)", again.output)
    manifest = json.loads((out / "small" / "manifest.json").read_text())
    assert counts and int(counts[2]) == 0 and int(counts[1]) == int(counts[3]) == len(manifest["figures"])
    after = {p: p.stat().st_mtime_ns for p in (out / "small" / "figures").rglob("*.png")}
    assert after == before
    # rewrite one run file's content (as `sphbench metrics` would): only the figures that show it change
    changed = next((store / "no_motion_sheet-ring1").glob("dfsph-pb-*.nc"))
    with netCDF4.Dataset(changed, "a") as nc:
        nc["E_avg_series"][0] = 1e-3
    third = invoke("report", *options)
    assert third.exit_code == 0, third.output
    redrawn = {
        str(p.relative_to(out / "small"))
        for p, t in ((p, p.stat().st_mtime_ns) for p in (out / "small" / "figures").rglob("*.png"))
        if t != before[p]
    }
    assert redrawn == {
        str(p.relative_to(out / "small")) for p in before if "no_motion_sheet-ring1" in str(p) or p.name == "speed.png"
    }
    assert "figures/no_motion_sheet-ring1/E_avg.png" in redrawn


def test_generic_fallback_draws_an_unknown_experiment(small_store, tmp_path):
    """A new experiment's *_series and hist_* metrics and frame-statistic histograms appear without code."""
    from sphbench.report.cache import Manifest
    from sphbench.report.figures import group_figures
    from sphbench.report.runs import load_store
    from sphbench.report.style import save_png
    from sphbench.results.selection import Selection

    store = tmp_path / "runs"
    for k, source in enumerate(sorted((small_store / "no_motion_sheet-ring1").glob("*.nc"))):
        with xr.open_dataset(source) as ds:
            ds = ds.load()
        frames = ds.sizes["frame_time"]
        ds = ds.assign(
            {
                "wobble_series": xr.DataArray(
                    np.linspace(0, 1, frames) * (k + 1),
                    dims="eval_frame",
                    attrs={
                        "role": "metric",
                        "units": "m",
                        "long_name": "wobble",
                        "ideal": "a straight line through zero",
                    },
                ),
                "hist_tilt": xr.DataArray(
                    np.full((frames, 5), 0.2),
                    dims=("eval_frame", "tilt_bin"),
                    attrs={"role": "metric", "units": "1", "long_name": "tilt histogram"},
                ),
                "spin_histogram": xr.DataArray(
                    np.full((frames, 1, 4), 0.25),
                    dims=("frame_time", "world", "spin_bin"),
                    attrs={"long_name": "spin fractions"},
                ),
            }
        ).assign_coords(tilt_bin_center=("tilt_bin", np.linspace(0, 1, 5)), spin_bin=np.arange(4.0))
        ds.attrs["experiment"] = "tangential_sheet"
        path = store / "tangential_sheet-ring1" / source.name
        path.parent.mkdir(parents=True, exist_ok=True)
        ds.to_netcdf(path)
    view = load_store(store, Selection(), Manifest(tmp_path / "rep").file_digest)
    try:
        (group,) = view.groups
        specs = {s.slug.split("/")[1]: s for s in group_figures(group)}
        assert {"wobble_series", "hist_tilt", "spin_histogram", "log_v_avg"} <= set(specs)
        assert "Ideal: a straight line through zero." in specs["wobble_series"].caption
        assert "Ideal: not declared" in specs["hist_tilt"].caption
        assert "mean over the run's worlds" in specs["spin_histogram"].caption
        for name in ("wobble_series", "hist_tilt", "spin_histogram"):
            save_png(specs[name].draw(), tmp_path / f"{name}.png", 60)
            assert (tmp_path / f"{name}.png").stat().st_size > 1000
    finally:
        view.close()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--weights", "nosuch"], "weights file 'nosuch' does not exist"),
        (["--name", "a/b"], "--name 'a/b'"),
        (["--compare", "nosuch.toml"], "ratings file 'nosuch.toml' does not exist"),
        (["--select", "zz"], "--select 'zz'"),
        (["--select", "abcdef"], "no stored run has a setup or config hash starting so"),
    ],
)
def test_bad_input_is_a_clear_error_and_writes_nothing(small_store, tmp_path, args, message):
    out = tmp_path / "reports"
    result = invoke("report", "--runs", small_store, "--out", out, *args)
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split())
    assert not out.exists()


def test_report_of_an_empty_store_is_an_error(tmp_path):
    (tmp_path / "runs").mkdir()
    result = invoke("report", "--runs", tmp_path / "runs", "--out", tmp_path / "reports")
    assert result.exit_code == 2 and "no run files in" in result.output
    assert not (tmp_path / "reports").exists()


def test_report_modules_do_not_import_warp():
    code = (
        "import sys; import sphbench.report.build, sphbench.report.makers, sphbench_experiments.figures, "
        "sphbench.report.overview, sphbench.report.sweeps, sphbench.report.html, sphbench.report.markdown, "
        "sphbench.cli.report, sphbench.results.export; assert 'warp' not in sys.modules, 'warp imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _copy_report(report, tmp_path) -> tuple[Path, Path]:
    folder, _ = report
    out = tmp_path / "reports"
    shutil.copytree(folder, out / "small")
    return out, out / "small"


def test_a_manifest_naming_files_outside_its_figures_deletes_nothing(report, small_store, tmp_path):
    out, folder = _copy_report(report, tmp_path)
    victim = tmp_path / "precious.txt"
    victim.write_text("not the report's")
    inside = folder / "notes.png"
    inside.write_bytes(b"the user's own file")
    manifest = json.loads((folder / "manifest.json").read_text())
    for rel in (str(victim), "../precious.txt", "figures/../../precious.txt", "notes.png"):
        manifest["figures"][rel] = {"key": "x", "shows": [], "sha256": "0" * 64}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    result = invoke("report", "--runs", small_store, "--out", out, "--name", "small", "--compare", "reference")
    assert result.exit_code == 0, result.output
    assert victim.read_text() == "not the report's" and inside.read_bytes() == b"the user's own file"


def test_a_figure_that_fails_keeps_its_old_copy_and_the_command_fails(report, small_store, tmp_path, monkeypatch):
    import sphbench.report.build as build

    out, folder = _copy_report(report, tmp_path)
    before = {p: p.read_bytes() for p in (folder / "figures").rglob("*.png")}
    monkeypatch.setattr(build, "_draw", lambda *a, **k: (_ for _ in ()).throw(OSError(28, "No space left on device")))
    result = invoke(
        "report", "--runs", small_store, "--out", out, "--name", "small", "--compare", "reference", "--force"
    )
    assert result.exit_code == 4, result.output
    assert "could not be drawn" in result.output and "No space left on device" in result.output
    assert {p: p.read_bytes() for p in (folder / "figures").rglob("*.png")} == before  # nothing deleted
    page = (folder / "index.html").read_text()
    assert "copy shown is from an earlier report" in page


def test_a_folder_with_someone_elses_index_is_refused_before_any_work(small_store, tmp_path):
    folder = tmp_path / "reports" / "site"
    folder.mkdir(parents=True)
    (folder / "index.html").write_text("<html>my homepage</html>")
    result = invoke("report", "--runs", small_store, "--out", tmp_path / "reports", "--name", "site")
    assert result.exit_code == 2, result.output
    assert "did not write" in " ".join(result.output.split())
    assert (folder / "index.html").read_text() == "<html>my homepage</html>"
    assert sorted(p.name for p in folder.iterdir()) == ["index.html"]


def test_a_corrupt_manifest_is_ignored(report, small_store, tmp_path):
    out, folder = _copy_report(report, tmp_path)
    for text in ("{not json", '{"version": 2, "figures": [1, 2], "files": {"a": 3}, "pages": 7}'):
        (folder / "manifest.json").write_text(text)
        result = invoke("report", "--runs", small_store, "--out", out, "--name", "small")
        assert result.exit_code == 0, result.output  # redrawn from scratch, the manifest rewritten
        assert json.loads((folder / "manifest.json").read_text())["version"] == 2


def test_runs_that_did_not_reach_a_phase_or_stopped_are_not_rated_and_the_papers_values_stand_beside(
    small_store, tmp_path
):
    # a copy of the store in which PB's settling column stopped at its relaxation cap ("did not reach")
    # and PB's sheet run raised (only its partial file is left); the report must score neither
    store = tmp_path / "runs"
    shutil.copytree(small_store, store, ignore=shutil.ignore_patterns("_stress"))
    runs = {}
    for path in store.rglob("*.nc"):
        if not any(p.startswith("_") for p in path.relative_to(store).parts[:-1]):
            with xr.open_dataset(path) as ds:
                runs[(ds.attrs["experiment"], ds.attrs["boundary"])] = path
    with netCDF4.Dataset(runs[("no_motion_bulk", "pb")], "a") as nc:
        nc.setncatts({"status": "capped", "unreached_phase": "settle", "unreached_reason": "v5 still falling"})
    sheet = runs[("no_motion_sheet", "pb")]
    sheet.rename(sheet.with_name(sheet.name + ".partial"))
    out = tmp_path / "reports"
    result = invoke("report", "--runs", store, "--out", out, "--name", "r", "--compare", "reference")
    assert result.exit_code == 0, result.output
    md = (out / "r" / "index.md").read_text()
    table = md.split("## Rating table")[1].split("\n## ")[0]  # no method has a score: the row is greyed
    bulk = next(line for line in table.splitlines() if line.startswith("| *no_motion.bulk* |"))
    assert "did not reach: settle" in bulk and "not rated: fewer than 2 methods" in bulk and "★" not in bulk
    sheet_row = next(line for line in table.splitlines() if line.startswith("| *no_motion.sheet* |"))
    assert "error" in sheet_row and "★" not in sheet_row and "not run" not in sheet_row
    assert "PB+DFSPH: capped (did not reach: settle; v5 still falling)" in md
    assert "| no_motion.bulk | - | PB+DFSPH > PM+DFSPH | *-* | *not compared: no method rated here (" in md
    assert "PB+DFSPH: error (the run stopped before it finished" in md
    # each experiment's metrics beside the paper's (Table 1: D_rel mean of PM 1.83 m, single particle)
    assert "/ 1.83 (x" in md


def test_the_page_says_which_preset_made_its_runs():
    from types import SimpleNamespace

    from sphbench.report.build import _preset_text

    def run(experiment: str, preset: str):
        return SimpleNamespace(record=SimpleNamespace(experiment=experiment, variant="", preset=preset))

    assert _preset_text(SimpleNamespace(runs=[run("normal_sheet", "")])).startswith("Preset: paper")
    text = _preset_text(
        SimpleNamespace(
            runs=[
                run("corner_bulk", "quick"),
                run("no_motion_bulk", "quick"),
                run("corner_bulk", "quick"),
                run("normal_sheet", ""),
            ]
        )
    )
    assert text == "Preset: quick (corner_bulk, no_motion_bulk); every other run at the paper's sizes."


# -- the page in a headless browser ----------------------------------------------------------------------
# The report as a person sees it: a headless Chromium loads the page of a small store and every figure must
# load, no in-page link may point nowhere and the browser's console must stay free of errors; a screenshot must
# not be blank. CI installs Chromium from Debian's packages (.ci/run) and sets SPHBENCH_REQUIRE_BROWSER=1, so
# there the test fails instead of skipping when no browser can be found.

#: a page that loads the report in a frame and writes what it found into its own DOM (read by --dump-dom)
HARNESS = """<!doctype html><html><body>
<iframe id="page" src="{url}" style="width:1280px;height:2400px"></iframe>
<pre id="result">pending</pre>
<script>
document.getElementById("page").addEventListener("load", () => {{
  const d = document.getElementById("page").contentDocument;
  const images = Array.from(d.images);
  const broken = images.filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.getAttribute("src"));
  const ids = new Set(Array.from(d.querySelectorAll("[id]")).map(e => e.id));
  const dead = Array.from(d.querySelectorAll('a[href^="#"]')).map(a => a.getAttribute("href").slice(1))
    .filter(target => !ids.has(decodeURIComponent(target)));
  document.getElementById("result").textContent = JSON.stringify({{images: images.length, broken, dead}});
}});
</script></body></html>
"""


def browser() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        if path := shutil.which(name):
            return path
    return None


@pytest.fixture
def chromium() -> str:
    path = browser()
    if path is None:
        if os.environ.get("SPHBENCH_REQUIRE_BROWSER") == "1":
            pytest.fail("SPHBENCH_REQUIRE_BROWSER=1 but no chromium/google-chrome on PATH")
        pytest.skip("no headless browser on PATH (chromium, google-chrome); install one to run the rendering check")
    return path


def look(chromium: str, page: Path, tmp_path: Path) -> tuple[dict, str]:
    """(what the harness found in the page, the browser's console lines)."""
    harness = tmp_path / "harness.html"
    harness.write_text(HARNESS.format(url=page.absolute().as_uri()), encoding="utf-8")
    common = [
        chromium,
        "--headless",
        "--disable-gpu",
        "--no-sandbox",
        "--allow-file-access-from-files",
        "--enable-logging=stderr",
        "--v=0",
        "--virtual-time-budget=20000",
    ]
    res = subprocess.run(
        [*common, "--dump-dom", harness.absolute().as_uri()], capture_output=True, text=True, timeout=180, check=True
    )
    found = re.search(r'<pre id="result">(.*?)</pre>', res.stdout, re.S)
    assert found and found.group(1) != "pending", res.stdout[-2000:]
    console = [line for line in res.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    return json.loads(found.group(1).replace("&quot;", '"')), "\n".join(console)


def test_the_report_loads_every_figure_has_no_dead_link_and_no_console_error(report, chromium, tmp_path):
    folder, _ = report
    found, console = look(chromium, folder / "index.html", tmp_path)
    assert found["images"] > 3 and found["broken"] == [] and found["dead"] == [], found
    assert "error" not in console.lower(), console
    shot = tmp_path / "page.png"
    subprocess.run(
        [
            chromium,
            "--headless",
            "--disable-gpu",
            "--no-sandbox",
            "--allow-file-access-from-files",
            f"--screenshot={shot}",
            "--window-size=1280,2400",
            (folder / "index.html").absolute().as_uri(),
        ],
        capture_output=True,
        timeout=120,
        check=True,
    )
    from matplotlib.image import imread

    pixels = imread(shot)
    assert pixels.shape[0] > 1000 and float(pixels[..., :3].std()) > 0.05  # not a blank page


def test_the_check_sees_a_missing_figure_and_a_dead_link(report, chromium, tmp_path):
    folder, _ = report
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    figure = next((copy / "figures").rglob("*.png"))
    figure.unlink()
    page = copy / "index.html"
    page.write_text(
        page.read_text(encoding="utf-8").replace("</body>", '<a href="#nowhere">x</a></body>'), encoding="utf-8"
    )
    found, _ = look(chromium, page, tmp_path)
    assert any(figure.name in src for src in found["broken"]) and found["dead"] == ["nowhere"], found
