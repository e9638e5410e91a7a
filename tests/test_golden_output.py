"""Golden output: ``score`` and ``report`` on a fixed store, compared with files kept in tests/golden/.

The store is the paper's own per-experiment results (configs/reference/akhunov2023-tables.toml) written as
run files, one per experiment, variant and method, with no simulation: the input is fixed, so any change in
what these commands print is a change in the rating rule, the measure map, the selection or the page, and
must be looked at. After an intended change, regenerate with ``SPHBENCH_UPDATE_GOLDEN=1 python -m pytest
tests/test_golden_output.py`` and review the diff of tests/golden/ in the commit."""

from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path

import pytest
import xarray as xr
from typer.testing import CliRunner

from sphbench.cli import app
from sphbench.results.ratings import paper_records
from sphbench.store import SCHEMA_VERSION

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("SPHBENCH_UPDATE_GOLDEN") == "1"


def write_paper_store(store: Path) -> int:
    """The paper's tables as run files; returns how many. Each file holds its metrics as scalar variables
    with role metric and the attributes a stored run has (fixed values where a real run has times)."""
    n = 0
    for rec in paper_records():
        boundary, _, solver = rec.method.lower().partition("+")
        config = {"solver": solver, "boundary": boundary, "experiment": rec.experiment, "variant": rec.variant}
        digest = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()[:12]
        data = {
            name: ((), value, {"role": "metric", "units": "1", "long_name": name})
            for name, value in sorted(rec.metrics.items())
        }
        attrs = {
            "schema_version": SCHEMA_VERSION,
            "experiment": rec.experiment,
            "variant": rec.variant,
            "solver": solver,
            "boundary": boundary,
            "status": "ok",
            "config": json.dumps(config),
            "config_hash": digest,
            "versions": "{}",
            "created": "2023-01-01T00:00:00",
            "method": rec.method,
            "wall_time_s": 1.0,
            "steps": 1,
            "device_name": "paper",
            "phases": "[]",
        }
        folder = store / (f"{rec.experiment}-{rec.variant}" if rec.variant else rec.experiment)
        folder.mkdir(parents=True, exist_ok=True)
        xr.Dataset(data, attrs=attrs).to_netcdf(folder / f"{solver}-{boundary}-{digest}.nc", engine="netcdf4")
        n += 1
    return n


@pytest.fixture(scope="module")
def paper_store(tmp_path_factory) -> Path:
    store = tmp_path_factory.mktemp("paper") / "runs"
    assert write_paper_store(store) >= 60
    return store


def normalized(text: str, *paths: Path) -> str:
    """The output with machine-dependent parts replaced: temporary paths, dates, library versions, and the
    run files' byte digests (the bytes of a NetCDF file hold the HDF5 library's version)."""
    for p in paths:
        text = text.replace(str(p), "<" + p.name + ">")
    text = re.sub(r"\d{4}-\d\d-\d\d[T ]\d\d:\d\d(:\d\d)?(\.\d+)?([+-]\d{4}|Z)?", "<time>", text)
    text = re.sub(r"(sphbench|matplotlib) \d+\.\d+(\.\d+)?\S*", r"\1 <version>", text)
    # the runs table's content column (experiment | method | setup | run config | content | file | created)
    return re.sub(r"^(\|(?:[^|]*\|){4}) [0-9a-f]{12} \|", r"\1 <content> |", text, flags=re.M)


def check(name: str, text: str) -> None:
    path = GOLDEN / name
    if UPDATE:
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"{path} missing: run with SPHBENCH_UPDATE_GOLDEN=1 once and commit it"
    assert text == path.read_text(encoding="utf-8"), (
        f"{name} differs from tests/golden/{name}; if the change is intended, regenerate (module docstring)"
    )


@pytest.mark.parametrize("weights", ["shallow", "pouring"])
def test_score_of_the_papers_numbers_is_the_golden_one(paper_store, weights):
    res = CliRunner().invoke(app, ["score", "--runs", str(paper_store), "--weights", weights, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    check(f"score-{weights}.json", normalized(json.dumps(doc, indent=2, sort_keys=True), paper_store) + "\n")


def test_report_of_the_papers_numbers_is_the_golden_one(paper_store, tmp_path):
    out = tmp_path / "reports"
    res = CliRunner().invoke(
        app,
        [
            "report",
            "--runs",
            str(paper_store),
            "--out",
            str(out),
            "--name",
            "paper",
            "--weights",
            "shallow",
            "--compare",
            "reference",
        ],
    )
    assert res.exit_code == 0, res.output
    page = (out / "paper" / "index.md").read_text(encoding="utf-8")
    check("report-index.md", normalized(page, paper_store, out))
