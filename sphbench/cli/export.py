"""`sphbench export`: a run file's particles for ParaView (VTU + PVD, or XDMF + HDF5)."""

from __future__ import annotations

import json
import sys
from enum import Enum
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from sphbench.cli.common import _warn, command, console


class Format(str, Enum):
    vtu = "vtu"
    xdmf = "xdmf"


@command()
def export(
    run_file: Path = typer.Argument(..., help="a run file (.nc)"),
    fmt: Format = typer.Option(
        ...,
        "--format",
        help="vtu: one .vtu per frame and a .pvd collection; xdmf: one .xdmf temporal collection over HDF5 files",
    ),
    out: Path = typer.Option(
        None, "--out", help="output folder (default: exports/<experiment>[-<variant>]/<run file name>-<format>)"
    ),
    quiet: bool = typer.Option(False, "--quiet", help="no progress and no summary (errors still print)"),
    as_json: bool = typer.Option(False, "--json", help="one JSON document on stdout instead of the summary"),
) -> None:
    """Write the run's stored frames and snapshots (positions and every stored per-particle field) for
    ParaView; open the .pvd or .xdmf file it names: one item with the whole time series. Boundary samples
    are a second block where the run file stores them. Exit code 2: bad input, nothing written. With
    --json: one document {"folder", "collections", "files", "boundary", "series": [{"name", "count",
    "t_first", "t_last", "fields"}], "notes"} on stdout."""
    from sphbench.results.export import export_run

    view = Console(stderr=True, markup=False, emoji=False)
    with Progress(
        TextColumn("export", style="bold"),
        BarColumn(),
        TextColumn("{task.completed:.0f}/{task.total:.0f}"),
        TimeElapsedColumn(),
        console=view,
        disable=quiet or as_json or not sys.stderr.isatty(),
        transient=True,
    ) as bar:
        task = bar.add_task("", total=None)

        def on_file(k: int, total: int) -> None:
            bar.update(task, completed=k, total=total)

        result = export_run(run_file, fmt.value, out, on_file=on_file)
    from sphbench.results.export import NO_BOUNDARY

    for note in result.notes:
        if note != NO_BOUNDARY:
            _warn(note)
    if as_json:
        print(
            json.dumps(
                {
                    "folder": str(result.folder),
                    "collections": [str(c) for c in result.collections],
                    "files": result.files,
                    "boundary": result.boundary,
                    "series": [
                        {
                            "name": s.name,
                            "count": len(s.times),
                            "t_first": float(s.times[0]) if len(s.times) else None,
                            "t_last": float(s.times[-1]) if len(s.times) else None,
                            "fields": ["position", *s.fields, "particle_world"],
                        }
                        for s in result.series
                    ],
                    "notes": list(result.notes),
                },
                indent=2,
            )
        )
        return
    if quiet:
        return
    for s in result.series:
        fields = ", ".join(["position", *s.fields, "particle_world"])
        span = f"t = {s.times[0]:.4g} .. {s.times[-1]:.4g} s" if len(s.times) else "empty"
        console.print(f"{s.name}: {len(s.times)} ({span}); fields: {fields}", soft_wrap=True)
    console.print(
        "boundary samples: "
        + (
            "a second block" if result.boundary else "not in the run file (run files do not store them yet); fluid only"
        ),
        soft_wrap=True,
    )
    console.print(
        f"wrote {result.files} files to {result.folder}; open in ParaView: "
        + ", ".join(str(c) for c in result.collections),
        soft_wrap=True,
    )
