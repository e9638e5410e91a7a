"""`sphbench classify`: use-case weights measured from a simulation (sphbench run files or other codes' frames)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from sphbench.cli.common import _warn, command, console


@command()
def classify(
    inputs: list[Path] = typer.Argument(
        ...,
        help="sphbench run files (.nc), or the particle frames of one "
        "simulation of another code (.vtu, .vtk, .vtp, .ply; one file per frame)",
    ),
    out: Path = typer.Option(
        None,
        "--out",
        help="write the weights file here (TOML that `sphbench score "
        "--weights` reads) and the figure beside it (<out>.png); default: print only",
    ),
    figure: Path = typer.Option(None, "--figure", help="where the figure goes (default: beside --out)"),
    name: str = typer.Option(None, "--name", help="the use case's name in the weights file (default: the input's)"),
    reach: float = typer.Option(
        None,
        "--reach",
        help="classify particles within this distance of a boundary "
        "sample; also the neighbourhood radius [m] (default: the support radius)",
    ),
    rest_speed: float = typer.Option(None, "--rest-speed", help="no motion at or below this speed [m/s] (0.1)"),
    normal_angle: float = typer.Option(
        None, "--normal-angle", help="normal motion: velocity within this angle of the wall normal [deg] (45)"
    ),
    corner_angle: float = typer.Option(
        None,
        "--corner-angle",
        help="normals differing by more than this are "
        "distinct walls: a moving particle near two is corner motion [deg] (30)",
    ),
    single_max: int = typer.Option(
        None, "--single-max", help="single: at most this many fluid neighbours within reach (2)"
    ),
    sheet_spread: float = typer.Option(
        None,
        "--sheet-spread",
        help="sheet: the neighbours' offsets along the wall normal span less than this many fluid spacings (1.5)",
    ),
    boundary_particles: Path = typer.Option(
        None,
        "--boundary-particles",
        help="frames of other codes: the "
        "boundary samples (.vtu/.vtk/.ply; normals from point data "
        "'normal' or estimated)",
    ),
    boundary_mesh: Path = typer.Option(
        None,
        "--boundary-mesh",
        help="frames of other codes: the boundary as a triangle mesh (.obj/.stl/.ply/.vtk/.vtu), sampled",
    ),
    boundary_spacing: float = typer.Option(
        None, "--boundary-spacing", help="sample spacing of --boundary-mesh [m] (default 0.8 x particle radius)"
    ),
    particle_radius: float = typer.Option(
        None, "--particle-radius", help="frames of other codes: the fluid particle radius r [m] (spacing 2 r)"
    ),
    support_radius: float = typer.Option(
        None, "--support-radius", help="frames of other codes: the kernel support radius [m] (default 4 r)"
    ),
    time_step: float = typer.Option(
        None,
        "--time-step",
        help="frames of other codes: simulated time between two frames [s] (default: time in frames)",
    ),
    velocity_field: str = typer.Option(
        None,
        "--velocity-field",
        help="frames of other codes: the velocity point-data name (default: velocity, Vel, v, ... or vx/vy/vz)",
    ),
    start: float = typer.Option(
        None,
        "--start",
        help="only frames at or after this time (the input's time: simulated seconds, or frames without --time-step)",
    ),
    end: float = typer.Option(None, "--end", help="only frames at or before this time"),
    quiet: bool = typer.Option(False, "--quiet", help="no table (errors and warnings still print)"),
) -> None:
    """Measure a use case's weights: every fluid particle within reach of a boundary, in every frame, gets a
    motion class (no_motion, tangential, normal, corner) and a configuration class (single, sheet, bulk); the
    shares of particle-time over the 12 rows are the weights (docs/classify.md). Exit code 2: bad input,
    nothing written."""
    from sphbench.atomic import write_bytes, write_text
    from sphbench.classify import ROWS, classify_sequences, load_inputs, thresholds
    from sphbench.classify.result import figure_png, rounded_weights, weights_toml
    from sphbench.run.preflight import check_output_file

    for target, what in ((out, "weights file"), (figure, "figure file")):
        if target is not None:  # before any frame is read: a bad target is found at once, not at the end
            check_output_file(target, what)
    if out is not None and figure is None:
        check_output_file(out.with_suffix(".png"), "figure file")
    th = thresholds(
        reach=reach,
        rest_speed=rest_speed,
        normal_angle=normal_angle,
        corner_angle=corner_angle,
        single_max=single_max,
        sheet_spread=sheet_spread,
    )
    seqs = load_inputs(
        inputs,
        boundary_particles=boundary_particles,
        boundary_mesh=boundary_mesh,
        particle_radius=particle_radius,
        support_radius=support_radius,
        time_step=time_step,
        velocity_field=velocity_field,
        boundary_spacing=boundary_spacing,
    )
    result = classify_sequences(seqs, th, name, (start, end))
    text = weights_toml(result)  # everything is computed before anything is written
    fig_path = figure if figure is not None else (out.with_suffix(".png") if out is not None else None)
    png = figure_png(result) if fig_path is not None else None
    for note in result.notes:
        _warn(note)
    if out is not None:
        write_text(out, text)
    if fig_path is not None and png is not None:
        write_bytes(fig_path, png)
    if quiet:
        return
    weights = rounded_weights(result.shares)
    console.print(
        f"{result.name}: {len(result.times)} frames; {result.near_fraction:.1%} of the particle-time "
        "is within reach of a boundary (the classified part)",
        soft_wrap=True,
    )
    table = Table()
    for col in ("row", "share", "weight", "particle-time"):
        table.add_column(col, justify="left" if col == "row" else "right")
    for row, share, pt in zip(ROWS, result.shares, result.particle_time, strict=True):
        table.add_row(row, f"{share:.1%}", f"{weights.get(row, 0.0):.4f}", f"{pt:.4g}")
    console.print(table)
    console.print(
        "thresholds: " + ", ".join(f"{k} = {v:g}" for k, v in result.thresholds.as_dict().items()), soft_wrap=True
    )
    written = [str(p) for p in (out, fig_path) if p is not None]
    if written:
        console.print("wrote " + ", ".join(written), soft_wrap=True)
