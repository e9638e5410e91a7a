"""Everything downstream of the run file works where Warp cannot even be imported (a laptop that reads a
GPU machine's runs): ratings, score, report, export of stored frames and recomputing the experiments'
metrics. ruff's TID253 keeps Warp out of these modules' imports; this test proves the whole path."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

#: run the CLI with an import hook that refuses warp (and anything under it) before anything else loads
BLOCKED_MAIN = """
import sys

class NoWarp:
    def find_spec(self, name, path=None, target=None):
        if name == "warp" or name.startswith("warp."):
            raise ImportError("warp cannot be imported on this machine (blocked by the test)")
        return None

sys.meta_path.insert(0, NoWarp())
from sphbench.cli import main

sys.argv = ["sphbench", *sys.argv[1:]]
main()
"""


def sphbench_without_warp(*args: str | Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", BLOCKED_MAIN, *map(str, args)], capture_output=True, text=True, timeout=600
    )


def test_the_blocker_blocks():
    res = subprocess.run(
        [sys.executable, "-c", BLOCKED_MAIN.replace("from sphbench.cli import main", "import warp")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode != 0 and "blocked by the test" in res.stderr


def test_ratings_score_report_export_and_metrics_run_without_warp(small_store, tmp_path):
    store = tmp_path / "runs"
    shutil.copytree(small_store, store)
    weights = tmp_path / "still.toml"
    weights.write_text('name = "still"\n[weights]\n"no_motion.bulk" = 0.5\n"no_motion.sheet" = 0.5\n')
    runs = sorted(p for p in store.rglob("*.nc") if not p.relative_to(store).parts[0].startswith("_"))
    steps = [
        ("ratings", "--runs", store, "--out", tmp_path / "ratings"),
        ("score", "--runs", store, "--weights", weights, "--json"),
        ("report", "--runs", store, "--out", tmp_path / "reports", "--name", "nowarp", "--weights", weights),
        ("metrics", "--check", *runs),
    ]
    for args in steps:
        res = sphbench_without_warp(*args)
        assert res.returncode == 0, (args[0], res.stdout[-2000:], res.stderr[-4000:])
    assert (tmp_path / "ratings" / "ratings.nc").is_file()
    page = tmp_path / "reports" / "nowarp" / "index.html"
    assert page.is_file() and "Rating table" in page.read_text(encoding="utf-8")
    frames = next(p for p in runs if "no_motion_single" in p.parts[-2])
    res = sphbench_without_warp("export", frames, "--format", "vtu", "--out", tmp_path / "vtk")
    assert res.returncode == 0, res.stderr[-4000:]
    assert any(Path(tmp_path / "vtk").rglob("*.vtu"))
