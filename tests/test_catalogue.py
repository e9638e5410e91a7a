"""The catalogue: `sphbench matrix` without an experiment list (every experiment's rated variants), the
size presets, the device placement of --device auto, the plan of --dry-run and the time estimate, and a
catalogue killed mid-run that a second matrix completes."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import FAST_RELAXATION
from sphbench.cli import app
from sphbench.errors import ConfigError
from sphbench.presets import load_preset, with_preset
from sphbench.run.resolve import resolve
from sphbench.sweeps.matrix import Timings, estimate, is_bulk, place, plan, prepare, reuse_state, run_matrix

FAST = {"device": "cpu", "relaxation": dict(FAST_RELAXATION)}
#: a one-layer column: a second run that is killed soon after it starts, then computed again in seconds
SMALL_BULK = {"paper_count": 49, "measure_time": 1.0}
BULK = {"no_motion_bulk", "tangential_bulk", "normal_bulk", "corner_bulk"}


def test_placement_rule_on_a_faked_device_list():
    assert place(bulk=True, cuda_devices=["cuda:0", "cuda:1"]) == "cuda"  # spread over the cards
    assert place(bulk=False, cuda_devices=["cuda:0", "cuda:1"]) == "cpu"  # launch-bound: CPU workers
    assert place(bulk=True, cuda_devices=[]) == "cpu"  # no GPU: everything degrades to CPU workers
    assert place(bulk=False, cuda_devices=[]) == "cpu"


def test_bulk_scenes_are_the_bulk_rows(registry):
    exps = {name: registry.load("experiments", name) for name in registry.names("experiments")}
    assert {
        n for n, cls in exps.items() if n.startswith(("no_motion", "tangential", "normal", "corner")) and is_bulk(cls)
    } == BULK

    class Unrated:  # a third-party experiment that names no rows: nothing says it is small
        rating_rows = ()

    assert is_bulk(Unrated)


def test_auto_places_bulk_scenes_on_the_gpus_and_the_rest_on_cpu_workers(registry):
    entries = plan(registry, {}, None, ["dfsph"], ["pm"], devices=["cuda:0", "cuda:1"])
    placed = {e.experiment: e.raw["device"] for e in entries}
    assert {e for e, d in placed.items() if d == "cuda"} == BULK & set(placed)
    assert {d for e, d in placed.items() if e not in BULK} == {"cpu"}
    assert all(e.placed for e in entries)
    no_gpu = plan(registry, {}, None, ["dfsph"], ["pm"], devices=[])
    assert {e.raw["device"] for e in no_gpu} == {"cpu"}
    named = plan(registry, {"device": "cpu"}, None, ["dfsph"], ["pm"], devices=["cuda:0"])
    assert {e.raw["device"] for e in named} == {"cpu"} and not any(e.placed for e in named)  # a named device stays


def test_catalogue_is_every_experiments_rated_variants_controls_on_request(registry):
    entries = plan(registry, {}, None, ["dfsph"], ["pm"])
    got = {(e.experiment, e.variant) for e in entries}
    assert ("no_motion_single", "generic") in got and ("no_motion_single", "cell_centre") not in got
    assert {v for e, v in got if e == "no_motion_sheet"} == {"ring1", "ring2"}
    rated = {n for n in registry.names("experiments") if registry.load("experiments", n).rating_rows}
    assert {e for e, _ in got} == rated  # the unrated example scenes run only when named
    assert "usecase_pouring" not in rated and {"usecase_pouring"} == {
        e.experiment for e in plan(registry, {}, ["usecase_pouring"], ["dfsph"], ["pm"])
    }
    controls = plan(registry, {}, None, ["dfsph"], ["pm"], controls=True)
    assert {v for e, v in ((x.experiment, x.variant) for x in controls) if e == "no_motion_single"} == {
        "generic",
        "cell_centre",
        "on_sample",
    }
    picked = plan(registry, {}, ["no_motion_single"], ["dfsph"], ["pm"], ["on_sample"])
    assert [e.variant for e in picked] == ["on_sample"]  # --variants names them itself


def test_quick_preset_shrinks_the_bulk_scenes_only_and_the_hash_follows(registry, tmp_path):
    quick, paper = load_preset("quick", registry.all_names()), load_preset("paper", registry.all_names())
    assert paper.overrides == {} and quick.description
    assert set(quick.overrides) <= BULK and all(0 < t["scale"] < 1 for t in quick.overrides.values())
    entries = {(e.experiment, e.variant): e for e in plan(registry, dict(FAST), None, ["dfsph"], ["pm"], preset=quick)}
    prepare(list(entries.values()), registry, tmp_path)
    for (exp, variant), e in entries.items():
        plain = resolve(dict(FAST, experiment=exp, variant=variant, solver="dfsph", boundary="pm"), registry, tmp_path)
        if exp in quick.overrides:
            assert e.preset == "quick" and e.resolved.preset == "quick"
            assert e.resolved.config.experiment_params["scale"] == quick.overrides[exp]["scale"]
            assert e.resolved.config_hash != plain.config_hash
        else:  # the preset leaves it alone: the very same run (and file) as without a preset
            assert e.preset == "" and e.resolved.config_hash == plain.config_hash
    # the user's own values win over the preset's
    mine = with_preset({"corner_bulk": {"scale": 0.5}}, quick)
    assert mine["corner_bulk"]["scale"] == 0.5 and mine["no_motion_bulk"] == quick.overrides["no_motion_bulk"]


@pytest.mark.parametrize(
    "text, message",
    [
        ('solver = "dfsph"\n', "sets parameters, not the selection"),
        ("[corner_bulkk]\nscale = 0.5\n", "did you mean 'corner_bulk'"),
        ("corner_bulk = 0.5\n", "must be a table"),
        ("description = 3\n", "description must be a string"),
    ],
)
def test_bad_presets_are_refused_with_the_field(registry, tmp_path, text, message):
    path = tmp_path / "mine.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_preset(path, registry.all_names())
    with pytest.raises(ConfigError, match="not a shipped name; shipped: .*quick"):
        load_preset("quik")


def test_scaled_bulk_scenes_follow_the_froude_rule(registry, tmp_path):
    def built(exp: str, **params):
        run = resolve(
            {"experiment": exp, "solver": "dfsph", "boundary": "pm", "device": "cpu", exp: params}, registry, tmp_path
        )
        e = run.experiment()
        return run, e.build_scene(run.config.physics, run.config.variant), e.protocol(run.config.physics, "")

    full, scene, proto = built("no_motion_bulk")
    assert "scale" not in full.config.experiment_params  # full size: the hash of stored runs is unchanged
    assert scene.n_fluid == 1478 and proto.phases[1].duration == 10.0
    half, scene, proto = built("no_motion_bulk", scale=0.5)
    assert scene.n_fluid == round(1478 / 8) and math.isclose(proto.phases[1].duration, 10.0 * math.sqrt(0.5))
    assert scene.boundary_x[:, 2].max() == pytest.approx(10.0) and scene.info["time_factor"] == math.sqrt(0.5)
    # p_max = rho0 |g| V / A scales by k (V by k^3, A by k^2), up to the count rounded to whole particles
    p_full = full.experiment().reference_pressure(1478, full.config.physics)
    assert half.experiment().reference_pressure(round(1478 / 8), half.config.physics) == pytest.approx(
        0.5 * p_full, rel=2e-3
    )
    _, scene, proto = built("tangential_bulk", scale=0.5)
    assert scene.n_fluid == round(3876 / 8) and math.isclose(proto.phases[1].duration, 2.0 * math.sqrt(0.5))
    _, scene, proto = built("normal_bulk", scale=0.5, count_mode="paper")
    assert scene.n_fluid == round(359 / 8) and math.isclose(proto.phases[1].duration, math.sqrt(0.5))
    assert scene.fluid_v[0, 2] == pytest.approx(-10.0 * math.sqrt(0.5))
    with pytest.raises(ConfigError, match="scale"):
        built("tangential_bulk", scale=1.5)


def test_estimate_uses_measured_times_of_alike_runs(registry, tmp_path):
    entries = plan(registry, dict(FAST), ["no_motion_single", "no_motion_sheet"], ["dfsph"], ["pm", "mls"])
    prepare(entries, registry, tmp_path)
    timings = Timings()
    single_pm = next(e for e in entries if e.experiment == "no_motion_single" and e.boundary == "pm")
    timings.add_run(single_pm.resolved, "ok", 12.0)
    est = estimate(entries, range(len(entries)), timings, {"cpu": 2})
    by = {(e.experiment, e.variant, e.boundary): est.per_entry[k] for k, e in enumerate(entries)}
    assert by[("no_motion_single", "generic", "pm")] == 12.0
    assert by[("no_motion_single", "generic", "mls")] == 12.0  # the same scene with another method
    assert by[("no_motion_sheet", "ring1", "pm")] is None  # nothing like it timed: counted, not guessed
    q = est.queues["cpu"]
    assert q.runs == len(entries) and q.timed == 2 and q.wall_s == 12.0 and est.untimed == len(entries) - 2
    assert est.text().startswith("at least 12 s")


def test_dry_run_of_the_whole_catalogue_lists_the_plan_and_runs_nothing(tmp_path):
    out = tmp_path / "runs"
    res = CliRunner().invoke(
        app,
        [
            "matrix",
            "--dry-run",
            "--json",
            "--preset",
            "quick",
            "--solvers",
            "dfsph",
            "--boundaries",
            "pm",
            "--out",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output[res.output.index("{") :])
    assert doc["preset"] == "quick" and doc["to_compute"] == len(doc["runs"]) and doc["reused"] == 0
    runs = {(r["experiment"], r["variant"]): r for r in doc["runs"]}
    assert ("no_motion_sheet", "ring2") in runs and ("no_motion_single", "cell_centre") not in runs
    assert {r["device"] for r in doc["runs"]} == {"cpu"} and all(r["placed"] for r in doc["runs"])
    assert runs[("corner_bulk", "")]["preset"] == "quick" and runs[("no_motion_single", "generic")]["preset"] == ""
    assert doc["estimate_s"] is None and doc["untimed"] == len(doc["runs"])
    assert not out.exists()  # nothing was run or written
    table = CliRunner().invoke(app, ["matrix", "--dry-run", "--exp", "no_motion_single", "--out", str(out)])
    assert table.exit_code == 0 and "nothing is run" in table.output and "to compute" in table.output


def _matrix_cmd(out: Path) -> list[str]:
    fast = [f"--set=relaxation.{k}={v}" for k, v in FAST_RELAXATION.items()]
    return [
        sys.executable,
        "-m",
        "sphbench",
        "matrix",
        "--exp",
        "no_motion_single,no_motion_bulk",
        "--solvers",
        "dfsph",
        "--boundaries",
        "pm",
        "--device",
        "cpu",
        "--workers",
        "1",
        "--out",
        str(out),
        "--quiet",
        *[f"--set=no_motion_bulk.{k}={v}" for k, v in SMALL_BULK.items()],
        *fast,
    ]


def test_a_killed_catalogue_resumes_reusing_its_finished_runs(registry, tmp_path):
    out = tmp_path / "runs"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    proc = subprocess.Popen(_matrix_cmd(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        first = out / "no_motion_single-generic"
        # killed hard (no clean-up at all) once the first run is published and the second has begun
        while not (list(first.glob("*.nc")) and list((out / "no_motion_bulk").glob("*.partial"))):
            assert proc.poll() is None and time.monotonic() < deadline, "the matrix ended before it was killed"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    (done,) = list(first.glob("*.nc"))
    stamp = done.stat().st_mtime_ns
    base = {"device": "cpu", "relaxation": dict(FAST_RELAXATION), "no_motion_bulk": dict(SMALL_BULK)}
    entries = plan(registry, base, ["no_motion_single", "no_motion_bulk"], ["dfsph"], ["pm"])
    prepare(entries, registry, out)
    assert [reuse_state(e) for e in entries] == ["reuse", "compute"]  # the dry run's view of the store
    run_matrix(entries, registry, out, executor={"workers": 1})
    assert [e.status for e in entries] == ["skipped-ok", "ok"], [e.message for e in entries]
    assert done.stat().st_mtime_ns == stamp  # reused, not recomputed
    assert not list(out.rglob("*.lock")) and not list(out.rglob("*.partial"))  # the killed run's are replaced


def test_the_preset_is_recorded_in_the_run_files_it_changed(registry, tmp_path):
    from sphbench.store import read_run

    out = tmp_path / "runs"
    quick = load_preset("quick", registry.all_names())
    base = {"device": "cpu", "relaxation": dict(FAST_RELAXATION), "no_motion_bulk": {"measure_time": 0.05}}
    entries = plan(registry, base, ["no_motion_bulk", "no_motion_single"], ["dfsph"], ["pm"], preset=quick)
    prepare(entries, registry, out)
    run_matrix(entries, registry, out, executor={"workers": 1})
    assert [e.status for e in entries] == ["ok", "ok"], [e.message for e in entries]
    bulk, single = (read_run(e.path).attrs for e in entries)
    assert bulk["preset"] == "quick" and single["preset"] == ""
    scene = json.loads(bulk["scene_info"])
    assert scene["scale"] == quick.overrides["no_motion_bulk"]["scale"] and bulk["n_fluid"] == scene["generated_count"]
