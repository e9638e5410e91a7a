"""`--json` of list, doctor, ratings, report and export (one document on stdout, human text on stderr),
and `sphbench list` without importing Warp or the experiments (it reads their variants from source)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

import pytest
from typer.testing import CliRunner

import sphbench.cli.common as cli_common
from sphbench.cli import app
from sphbench.cli.plugins import static_variants

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_list_json_holds_every_group_and_the_shipped_files():
    result = invoke("list", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert set(doc) == {"solvers", "boundaries", "experiments", "use_cases", "configs", "presets"}
    exps = {e["name"]: e for e in doc["experiments"]}
    assert exps["no_motion_sheet"]["variants"] == ["ring1", "ring2", "ring1_cell_centre", "ring2_cell_centre"]
    assert exps["no_motion_bulk"]["variants"] == [] and exps["no_motion_bulk"]["package"] == "sphbench"
    assert {s["name"] for s in doc["solvers"]} >= {"dfsph", "iisph"}
    assert {c["name"] for c in doc["use_cases"]} >= {"shallow", "pouring"}
    shallow = next(c for c in doc["use_cases"] if c["name"] == "shallow")
    assert shallow["weights"] == {"tangential.sheet": 0.6, "corner.sheet": 0.4}
    assert any(p["default"] for p in doc["presets"])


def test_list_reads_variants_like_the_classes_declare_them(registry):
    for name, entry in registry.entries("experiments").items():
        assert static_variants(entry.target) == tuple(registry.load("experiments", name).variants), name


def test_list_does_not_import_warp_or_the_experiments():
    code = (
        "import sys; from typer.testing import CliRunner; from sphbench.cli import app; "
        "r = CliRunner().invoke(app, ['list']); assert r.exit_code == 0, r.output; "
        "bad = [m for m in ('warp', 'sphbench_experiments.no_motion', 'scipy.stats') if m in sys.modules]; "
        "print('imported:', bad)"
    )
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "plugins"), os.environ.get("PYTHONPATH", "")])
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "imported: []" in out.stdout, out.stdout


def test_an_experiment_whose_variants_need_its_code_is_imported_and_a_broken_one_says_so(monkeypatch, tmp_path):
    pkg = tmp_path / "fake_exps"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "computed.py").write_text(
        "from sphbench.api import Experiment\n\n\nclass Computed(Experiment):\n"
        "    name = 'computed'\n    citation = 'a paper'\n"
        "    variants = tuple(f'v{k}' for k in range(2))\n"
    )
    (pkg / "broken.py").write_text("raise ImportError('no such dependency')\nclass Broken:\n    variants = 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    eps = [
        EntryPoint("computed", "fake_exps.computed:Computed", "sphbench.experiments"),
        EntryPoint("broken", "fake_exps.broken:Broken", "sphbench.experiments"),
    ]

    def source(group: str):
        return eps if group == "experiments" else list(entry_points(group=f"sphbench.{group}"))

    monkeypatch.setattr(cli_common, "registry_source", source)
    assert static_variants("fake_exps.computed:Computed") is None  # computed: not readable from source
    doc = json.loads(invoke("list", "--json").stdout)
    exps = {e["name"]: e for e in doc["experiments"]}
    assert exps["computed"]["variants"] == ["v0", "v1"]
    assert exps["broken"]["variants"] is None and "no such dependency" in exps["broken"]["error"]
    text = invoke("list")
    assert text.exit_code == 0 and "cannot load: see sphbench doctor" in text.output


def test_doctor_json_reports_every_check_and_keeps_the_exit_code():
    result = invoke("doctor", "--json")
    doc = json.loads(result.stdout)
    assert doc["ok"] is (result.exit_code == 0) and doc["failed"] == sum(c["state"] != "ok" for c in doc["checks"])
    kinds = {c["kind"] for c in doc["checks"]}
    assert {"solvers", "boundaries", "experiments", "data"} <= kinds
    assert all(set(c) == {"kind", "name", "source", "state", "detail"} for c in doc["checks"])


@pytest.fixture
def rated_store(tmp_path) -> Path:
    from test_bad_input import SINGLE_METRICS, fake_run

    store = tmp_path / "store"
    fake_run(store, "no_motion_single", "dfsph", "pm", SINGLE_METRICS, variant="generic")
    fake_run(store, "no_motion_single", "iisph", "pm", dict(SINGLE_METRICS, D_rel_mean=3.0), variant="generic")
    return store


def test_ratings_json_names_the_files_and_holds_the_table(rated_store, tmp_path):
    out = tmp_path / "reports"
    result = invoke("ratings", "--runs", rated_store, "--out", out, "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["ratings_toml"] == str(out / "ratings.toml") and Path(doc["ratings_nc"]).is_file()
    assert sorted(doc["methods"]) == ["PM+DFSPH", "PM+IISPH"]
    single = doc["rows"]["no_motion.single"]
    assert single["PM+DFSPH"] > single["PM+IISPH"]  # the smaller drift rates higher
    assert doc["rows"]["corner.bulk"] == {"PM+DFSPH": None, "PM+IISPH": None}
    assert "wrote" not in result.stdout


def test_report_json_is_one_document_and_the_summary_line_is_left_out(rated_store, tmp_path):
    result = invoke("report", "--runs", rated_store, "--out", tmp_path / "reports", "--name", "j", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert Path(doc["html"]).is_file() and doc["runs"] == 2 and doc["figures"] == doc["drawn"] + doc["reused"] > 0
    assert doc["failed"] == [] and "wrote" not in result.stdout
    again = json.loads(
        invoke("report", "--runs", rated_store, "--out", tmp_path / "reports", "--name", "j", "--json").stdout
    )
    assert again["drawn"] == 0 and again["reused"] == doc["figures"]


def test_export_json_lists_the_collections_and_series(tmp_path):
    from conftest import FAST_RELAXATION

    made = invoke(
        "run",
        "--exp",
        "no_motion_single",
        "--solver",
        "dfsph",
        "--boundary",
        "pm",
        "--device",
        "cpu",
        "--out",
        tmp_path / "runs",
        "--json",
        *[f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()],
    )
    assert made.exit_code == 0, made.output
    run = json.loads(made.stdout)["path"]
    result = invoke("export", run, "--format", "vtu", "--out", tmp_path / "vtu", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["folder"] == str(tmp_path / "vtu") and all(Path(c).is_file() for c in doc["collections"])
    frames = next(s for s in doc["series"] if s["name"] == "frames")
    assert frames["count"] > 0 and frames["fields"][0] == "position" and frames["t_last"] >= frames["t_first"]
    assert doc["files"] == sum(1 for p in (tmp_path / "vtu").rglob("*") if p.is_file())


def test_sweep_commands_take_the_singular_method_options_of_run(tmp_path):
    def plan(*flags: str) -> list[tuple[str, str, str]]:
        result = invoke(
            "matrix",
            "--exp",
            "no_motion_single,no_motion_sheet",
            *flags,
            "--device",
            "cpu",
            "--dry-run",
            "--json",
            "--out",
            tmp_path / "runs",
        )
        assert result.exit_code == 0, result.output
        return sorted((r["solver"], r["boundary"], r["variant"]) for r in json.loads(result.stdout)["runs"])

    singular = plan("--solver", "dfsph", "--boundary", "pm", "--variant", "generic,ring1")
    assert singular == plan("--solvers", "dfsph", "--boundaries", "pm", "--variants", "generic,ring1")
    assert singular == [("dfsph", "pm", "generic"), ("dfsph", "pm", "ring1")]
    assert not (tmp_path / "runs").exists()
    for command in ("stress", "bench"):
        text = invoke(command, "--help").output
        assert "--solvers, --solver" in text and "--boundaries, --boundary" in text, command


@pytest.mark.parametrize("command", ["list", "doctor", "ratings", "report", "export"])
def test_json_is_in_every_commands_help(command):
    result = invoke(command, "--help")
    assert result.exit_code == 0 and "--json" in result.output and "JSON" in result.output, command
