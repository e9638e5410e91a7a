"""sphbench classify: every motion and configuration class on small synthetic frames, every input format,
the weights file the score loader reads, and bad input as a one-line exit-2 error that writes nothing."""

from __future__ import annotations

from pathlib import Path

import meshio
import numpy as np
import pytest
from typer.testing import CliRunner

from sphbench.classify import ROWS, Thresholds, classify_sequences, read_provenance, weights_toml
from sphbench.classify.core import UNCLASSIFIED, Wall, classify_frame, frame_weights
from sphbench.classify.inputs import Frame, Sequence, estimate_normals, sample_triangles
from sphbench.classify.result import rounded_weights
from sphbench.cli import app
from sphbench.results.ratings import ALL_ROWS
from sphbench.results.score import load_weights

R = 0.05  # particle radius [m]
DX = 2 * R  # fluid spacing [m]
H = 4 * R  # support radius [m]
TH = Thresholds(reach=H)


def plane(normal_axis: int = 2, at: float = 0.0, half: float = 1.0, spacing: float = 0.08) -> Wall:
    k = spacing * np.arange(-int(half / spacing), int(half / spacing) + 1)
    a, b = np.meshgrid(k, k, indexing="ij")
    pts = np.zeros((a.size, 3))
    others = [i for i in range(3) if i != normal_axis]
    pts[:, others[0]], pts[:, others[1]], pts[:, normal_axis] = a.ravel(), b.ravel(), at
    n = np.zeros_like(pts)
    n[:, normal_axis] = 1.0
    return Wall(pts, n, np.zeros(len(pts), np.int64))


def both(*walls: Wall) -> Wall:
    return Wall(*(np.concatenate([getattr(w, f) for w in walls]) for f in ("x", "n", "world")))


def rows_of(x, v, wall=None, th=TH) -> list[str]:
    x = np.atleast_2d(np.asarray(x, float))
    v = np.broadcast_to(np.asarray(v, float), x.shape).copy()
    codes = classify_frame(x, v, np.zeros(len(x), np.int64), wall or plane(), DX, th)
    return [ROWS[c] if c != UNCLASSIFIED else "-" for c in codes]


def sheet(n: int = 5, z: float = R) -> np.ndarray:
    k = DX * np.arange(n)
    a, b = np.meshgrid(k, k, indexing="ij")
    return np.column_stack([a.ravel() - 0.2, b.ravel() - 0.2, np.full(a.size, z)])


def block(n: int = 5, layers: int = 4) -> np.ndarray:
    return np.concatenate([sheet(n, R + DX * k) for k in range(layers)])


def test_the_rows_are_the_rating_table_rows():
    assert ROWS == ALL_ROWS


@pytest.mark.parametrize(
    "v,motion",
    [
        ((0.0, 0.0, 0.0), "no_motion"),
        ((0.03, 0.0, -0.05), "no_motion"),
        ((1.0, 0.0, 0.0), "tangential"),
        ((0.7, 0.0, -0.5), "tangential"),
        ((0.0, 0.0, -1.0), "normal"),
        ((0.5, 0.2, -0.7), "normal"),
    ],
)
def test_a_lone_particle_on_a_floor_is_single_with_its_motion(v, motion):
    assert rows_of([0.013, 0.021, R], v) == [f"{motion}.single"]


def test_a_monolayer_is_a_sheet_and_a_block_is_bulk_near_the_wall_only():
    assert set(rows_of(sheet(), (1.0, 0.0, 0.0))) == {"tangential.sheet"}
    got = rows_of(block(), (0.0, 0.0, 0.0))
    z = block()[:, 2]
    near = z <= H
    assert {g for g, ok in zip(got, near, strict=True) if ok} == {"no_motion.bulk"}
    assert {g for g, ok in zip(got, near, strict=True) if not ok} == {"-"}  # beyond reach: not classified


def test_two_layers_are_a_sheet_by_default_and_bulk_with_a_tighter_spread():
    two = block(layers=2)
    assert set(rows_of(two, (0, 0, -1.0))) == {"normal.sheet"}
    assert set(rows_of(two, (0, 0, -1.0), th=Thresholds(reach=H, sheet_spread=0.5))) == {"normal.bulk"}


def test_a_moving_particle_near_two_walls_is_corner_and_at_rest_no_motion():
    corner = both(plane(2, 0.0), plane(0, 0.0))
    assert rows_of([R, 0.0, R], (1.0, 0.0, 0.0), corner) == ["corner.single"]
    assert rows_of([R, 0.0, R], (0.0, 0.0, 0.0), corner) == ["no_motion.single"]
    # far from the side wall the same particle sees one wall only
    assert rows_of([0.6, 0.0, R], (1.0, 0.0, 0.0), corner) == ["tangential.single"]


def test_normals_of_either_sign_are_one_wall():
    flipped = plane()
    flipped.n[::2] *= -1.0
    assert rows_of([0.0, 0.0, R], (1.0, 0.0, 0.0), flipped) == ["tangential.single"]


def test_worlds_do_not_see_each_other():
    x = np.array([[0.0, 0.0, R], [0.05, 0.0, R], [0.0, 0.05, R]])
    w = np.array([0, 1, 1])
    wall = plane()
    wall2 = Wall(np.concatenate([wall.x, wall.x]), np.concatenate([wall.n, wall.n]), np.repeat([0, 1], len(wall.x)))
    codes = classify_frame(x, np.zeros_like(x), w, wall2, DX, TH)
    assert [ROWS[c] for c in codes] == ["no_motion.single"] * 3  # two neighbours at most: single


def test_nan_particles_are_neither_classified_nor_neighbours():
    x = sheet(3)
    x[1:] = np.nan
    assert rows_of(x, (1.0, 0, 0))[0] == "tangential.single"
    assert set(rows_of(x, (1.0, 0, 0))[1:]) == {"-"}


def test_estimated_normals_of_a_plane_point_along_its_normal():
    n = estimate_normals(plane().x)
    assert np.allclose(np.abs(n[:, 2]), 1.0, atol=1e-9)


def test_sampled_triangles_cover_the_mesh_at_the_spacing_with_its_normal():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    wall = sample_triangles(v, np.array([[0, 1, 2]]), 0.1)
    assert np.allclose(wall.n, [0, 0, 1])
    assert wall.x[:, :2].min() >= -1e-12 and wall.x[:, :2].sum(axis=1).max() <= 1 + 1e-12
    from scipy.spatial import cKDTree

    probe = np.random.default_rng(0).uniform(0, 1, (200, 2))
    probe = probe[probe.sum(axis=1) < 1]
    d, _ = cKDTree(wall.x[:, :2]).query(probe)
    assert d.max() <= 0.1 / np.sqrt(2) + 1e-9


def test_frame_weights_cap_gaps_and_sum_to_the_time_covered():
    w = frame_weights(np.array([0.0, 0.1, 0.2, 5.0, 5.1]))
    assert np.isclose(w.sum(), 5 * 0.1)
    assert np.allclose(frame_weights(np.array([0.0])), [1.0])


def test_rounded_weights_sum_to_one_and_drop_empty_rows():
    w = rounded_weights(np.array([1 / 3, 1 / 3, 1 / 3] + [0.0] * 9))
    assert sum(w.values()) == pytest.approx(1.0, abs=1e-12) and len(w) == 3


def _sequence(frames) -> Sequence:
    return Sequence("synthetic", DX, H, "s", frames=frames)


def test_shares_are_particle_time_and_the_file_loads_as_weights(tmp_path):
    wall = plane()
    one = np.array([[0.0, 0.0, R]])
    frames = [
        Frame(
            0.1 * k,
            np.concatenate([sheet(), one + [0.6, 0, 0]]),
            np.concatenate([np.tile([1.0, 0, 0], (25, 1)), [[0, 0, -1.0 if k < 3 else 0.0]]]),
            np.zeros(26, np.int64),
            wall,
        )
        for k in range(4)
    ]
    c = classify_sequences([_sequence(frames)], Thresholds())
    shares = dict(zip(ROWS, c.shares, strict=True))
    assert shares["tangential.sheet"] == pytest.approx(100 / 104)
    assert shares["normal.single"] == pytest.approx(3 / 104)
    assert shares["no_motion.single"] == pytest.approx(1 / 104)
    path = tmp_path / "w.toml"
    path.write_text(weights_toml(c))
    w = load_weights(path)
    assert not w.warnings  # the written weights sum to 1 exactly
    assert w.weights["tangential.sheet"] == pytest.approx(100 / 104, abs=1e-4)
    prov = read_provenance(path)
    assert prov["thresholds"]["reach"] == H and prov["thresholds"]["rest_speed"] == 0.1
    assert prov["shares"]["normal.single"] == pytest.approx(3 / 104)


# -- input formats and the command line -------------------------------------------------------------------
runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def _write_frames(folder: Path, fmt: str, velocity: str | None = "velocity", n: int = 3) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    x = sheet()
    paths = []
    for k in range(n):
        p = folder / f"frame_{k}.{fmt}"
        data = {}
        if velocity == "vxyz":
            data = {"vx": np.ones(len(x)), "vy": np.zeros(len(x)), "vz": np.zeros(len(x))}
        elif velocity:
            data = {velocity: np.tile([1.0, 0.0, 0.0], (len(x), 1))}
        meshio.write_points_cells(p, x + [0.01 * k, 0, 0], [("vertex", np.arange(len(x))[:, None])], point_data=data)
        paths.append(p)
    return paths


def _floor_mesh(path: Path) -> Path:
    v = np.array([[-1.0, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    meshio.write_points_cells(path, v, [("triangle", np.array([[0, 1, 2], [0, 2, 3]]))])
    return path


def _floor_particles(path: Path, with_normals: bool) -> Path:
    w = plane()
    meshio.write_points_cells(
        path, w.x, [("vertex", np.arange(len(w.x))[:, None])], point_data={"normal": w.n} if with_normals else {}
    )
    return path


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # meshio probing an ASCII STL
@pytest.mark.parametrize(
    "fmt,velocity,boundary",
    [
        ("vtu", "velocity", "mesh-obj"),
        ("vtk", "Vel", "mesh-stl"),
        ("ply", "vxyz", "particles"),
        ("vtu", "velocity", "particles-no-normals"),
    ],
)
def test_frames_of_other_codes_classify_into_a_weights_file(tmp_path, fmt, velocity, boundary):
    frames = _write_frames(tmp_path / "frames", fmt, velocity)
    if boundary.startswith("mesh"):
        opt = ["--boundary-mesh", _floor_mesh(tmp_path / f"floor.{boundary[5:]}")]
    else:
        opt = ["--boundary-particles", _floor_particles(tmp_path / "floor.vtu", boundary == "particles")]
    out = tmp_path / "w.toml"
    r = invoke(
        "classify", *reversed(frames), "--particle-radius", R, "--time-step", 0.01, *opt, "--out", out, "--quiet"
    )
    assert r.exit_code == 0, r.output
    w = load_weights(out)
    assert w.weights == {"tangential.sheet": 1.0}
    assert (tmp_path / "w.png").stat().st_size > 1000
    assert read_provenance(out)["frames"] == 3


def _one_line_error(r, tmp_path, *needles):
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), r.output
    for n in needles:
        assert n in r.output, r.output
    assert not list(tmp_path.glob("out*")), "an error must write nothing"


def test_no_boundary_within_reach_is_a_clear_error(tmp_path):
    frames = _write_frames(tmp_path / "frames", "vtu")
    far = tmp_path / "far.obj"
    v = np.array([[-1.0, -1, 5], [1, -1, 5], [1, 1, 5]])
    meshio.write_points_cells(far, v, [("triangle", np.array([[0, 1, 2]]))])
    r = invoke("classify", *frames, "--particle-radius", R, "--boundary-mesh", far, "--out", tmp_path / "out.toml")
    _one_line_error(r, tmp_path, "within reach")


def test_frames_without_velocities_are_a_clear_error(tmp_path):
    frames = _write_frames(tmp_path / "frames", "vtu", velocity=None)
    r = invoke(
        "classify",
        *frames,
        "--particle-radius",
        R,
        "--boundary-mesh",
        _floor_mesh(tmp_path / "f.obj"),
        "--out",
        tmp_path / "out.toml",
    )
    _one_line_error(r, tmp_path, "no velocity", "--velocity-field")


def test_a_mesh_without_triangles_is_a_clear_error(tmp_path):
    frames = _write_frames(tmp_path / "frames", "vtu")
    lines = tmp_path / "lines.vtu"
    meshio.write_points_cells(lines, np.eye(3), [("line", np.array([[0, 1], [1, 2]]))])
    r = invoke("classify", *frames, "--particle-radius", R, "--boundary-mesh", lines, "--out", tmp_path / "out.toml")
    _one_line_error(r, tmp_path, "no triangles")


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--rest-speed", "-1"], "rest_speed"),
        (["--normal-angle", "90"], "normal_angle"),
        (["--time-step", "0"], "--time-step"),
        ([], "--boundary-particles"),
    ],
)
def test_bad_options_are_clear_errors(tmp_path, args, needle):
    frames = _write_frames(tmp_path / "frames", "vtu")
    extra = [] if not args else ["--boundary-mesh", _floor_mesh(tmp_path / "f.obj")]
    r = invoke("classify", *frames, "--particle-radius", R, *extra, *args, "--out", tmp_path / "out.toml")
    _one_line_error(r, tmp_path, needle)


def test_a_file_that_is_not_a_frame_is_a_clear_error(tmp_path):
    bad = tmp_path / "frame.vtu"
    bad.write_text("not a vtu file")
    r = invoke(
        "classify",
        bad,
        "--particle-radius",
        R,
        "--boundary-mesh",
        _floor_mesh(tmp_path / "f.obj"),
        "--out",
        tmp_path / "out.toml",
    )
    _one_line_error(r, tmp_path, "cannot read particle frame")


# -- sphbench run files: the boundary rebuilt from the stored config, removed walls left out ---------------
def _fake_run(
    exp_name: str,
    params: dict,
    position: np.ndarray,
    velocity: np.ndarray,
    frame_phase: np.ndarray,
    stored=("position", "velocity"),
):
    import json

    import xarray as xr

    from sphbench.config import PhysicsConfig
    from sphbench.registry import Registry

    cls = Registry().load("experiments", exp_name)
    physics = PhysicsConfig()
    exp = cls(cls.Config(**params))
    protocol = exp.protocol(physics, exp.default_variant())
    f = position.shape[0]
    data = {
        "particle_world": ("particle", np.zeros(position.shape[1], np.int32)),
        "frame_phase": (("frame_time", "world"), frame_phase.reshape(f, 1)),
    }
    for name, arr in (("position", position), ("velocity", velocity)):
        if name in stored:
            data[name] = (("frame_time", "particle", "component"), arr)
    return xr.Dataset(
        data,
        coords={"frame_time": 0.1 * np.arange(f)},
        attrs={
            "experiment": exp_name,
            "variant": exp.default_variant(),
            "status": "ok",
            "n_worlds": 1,
            "support_radius": physics.support_radius,
            "config": json.dumps({"physics": physics.model_dump(mode="json"), exp_name: params}),
            "protocol": json.dumps(protocol.model_dump(mode="json")),
        },
    )


def test_a_run_file_s_boundary_is_rebuilt_and_a_removed_barrel_stops_counting(monkeypatch, tmp_path):
    """tangential_bulk's barrel (radius 0.3 + one spacing) is removed when the release phase starts: a particle
    moving along the floor beside it is corner motion while the barrel stands and tangential after."""
    from sphbench.classify import inputs

    params = {"radius": 0.3, "paper_count": 60, "plane_size": 1.6}
    cls_scene = _fake_run("tangential_bulk", params, np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), np.zeros(1))
    import json

    axis = np.asarray(inputs._scene_of(cls_scene, tmp_path / "x.nc")[0].info["axis_xy_m"])
    x = np.array([[[axis[0] + 0.35, axis[1], R]]] * 2)
    v = np.array([[[0.0, 1.0, 0.0]]] * 2)
    ds = _fake_run("tangential_bulk", params, x, v, np.array([0, 1]))
    monkeypatch.setattr("sphbench.store.read_run", lambda path: ds)
    seq = inputs.read_run_file(tmp_path / "run.nc")
    assert len(seq.frames[0].wall.x) > len(seq.frames[1].wall.x)
    c = classify_sequences([seq], Thresholds())
    assert [ROWS[int(np.argmax(k))] for k in c.counts] == ["corner.single", "tangential.single"]
    assert json.loads(ds.attrs["protocol"])["phases"][1]["actions"][0]["group"] == "barrel"


def test_a_run_file_without_velocity_frames_is_a_clear_error(monkeypatch, tmp_path):
    ds = _fake_run("no_motion_single", {}, np.zeros((2, 1, 3)), np.zeros((2, 1, 3)), np.zeros(2), stored=("position",))
    monkeypatch.setattr("sphbench.store.read_run", lambda path: ds)
    path = tmp_path / "run.nc"
    path.write_bytes(b"")
    r = invoke("classify", path, "--out", tmp_path / "out.toml")
    _one_line_error(r, tmp_path, "both positions and velocities", "position (frame_time)")


def test_a_time_window_keeps_only_its_frames(tmp_path):
    frames = _write_frames(tmp_path / "frames", "vtu", n=4)
    mesh = _floor_mesh(tmp_path / "f.obj")
    r = invoke(
        "classify",
        *frames,
        "--particle-radius",
        R,
        "--boundary-mesh",
        mesh,
        "--time-step",
        0.1,
        "--start",
        0.15,
        "--out",
        tmp_path / "w.toml",
        "--quiet",
    )
    assert r.exit_code == 0, r.output
    assert read_provenance(tmp_path / "w.toml")["frames"] == 2
    r = invoke(
        "classify",
        *frames,
        "--particle-radius",
        R,
        "--boundary-mesh",
        mesh,
        "--time-step",
        0.1,
        "--start",
        5,
        "--out",
        tmp_path / "out.toml",
    )
    _one_line_error(r, tmp_path, "no frame between")


@pytest.mark.parametrize("name", ["shallow-measured", "pouring-measured"])
def test_the_shipped_measured_weights_load_and_say_how_they_were_measured(name):
    from sphbench.shipped import find_weights

    path = find_weights(name)
    w = load_weights(path)
    assert not w.warnings and sum(w.weights.values()) == pytest.approx(1.0)
    prov = read_provenance(path)
    assert set(prov["thresholds"]) == {
        "reach",
        "rest_speed",
        "normal_angle",
        "corner_angle",
        "single_max",
        "sheet_spread",
    }
    for row, share in prov["shares"].items():
        assert w.weights.get(row, 0.0) == pytest.approx(share, abs=1e-4)
