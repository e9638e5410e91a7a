"""Shared pieces of the command line: the typer app, consoles, error exit and small renderers."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="sphbench: benchmark SPH pressure solvers and boundary handling methods.")
console = Console()
err_console = Console(stderr=True)


def _fail(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def _registry():
    from sphbench.registry import Registry

    return Registry()


def _raw_config(config: Path | None, solver: str | None, boundary: str | None, exp: str | None,
                variant: str | None, device: str | None, sets: list[str]) -> dict[str, Any]:
    from sphbench.config import apply_override, parse_override, read_toml

    raw: dict[str, Any] = read_toml(config) if config else {}
    for key, value in (("solver", solver), ("boundary", boundary), ("experiment", exp), ("variant", variant),
                       ("device", device)):
        if value is not None:
            raw[key] = value
    for item in sets:
        path, value = parse_override(item)
        apply_override(raw, path, value)
    return raw


def _print_summary(summary: dict[str, Any], path: Path, skipped: bool) -> None:
    title = f"{summary['experiment']} {summary['variant'] or ''} - {summary['boundary']}+{summary['solver']}"
    table = Table(title=title.replace("  ", " "), show_header=True, header_style="bold")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("units")
    for name, m in summary["metrics"].items():
        table.add_row(name, f"{m['value']:.6g}", m["units"])
    console.print(table)
    status = summary["status"]
    colour = "green" if status == "ok" else "red"
    line = (f"[{colour}]{status}[/]{': ' + summary['unstable_reason'] if summary.get('unstable_reason') else ''}  "
            f"{summary['steps']} steps, {summary['simulated_time_s']:.3f} s simulated, "
            f"{summary['steps_per_second']:.0f} steps/s on {summary['device']}")
    console.print(line)
    console.print(f"{'reused' if skipped else 'wrote'} {path}")


def _split(value: str | None) -> list[str] | None:
    return [v.strip() for v in value.split(",") if v.strip()] if value else None


def _fmt(v: float) -> str:
    import math

    return "missing" if not math.isfinite(v) else f"{v:.2f}"
