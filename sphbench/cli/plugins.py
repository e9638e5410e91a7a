"""`sphbench list`: the installed plugins."""

from __future__ import annotations

from rich.table import Table

from sphbench.cli.common import _fail, _registry, app, console
from sphbench.errors import SphbenchError


@app.command("list")
def list_plugins() -> None:
    """List the registered solvers, boundary methods and experiments (reads metadata; imports nothing)."""
    from sphbench.registry import GROUPS

    reg = _registry()
    try:
        for group in GROUPS:
            table = Table(title=group, header_style="bold")
            table.add_column("name")
            table.add_column("package")
            table.add_column("version")
            table.add_column("entry point")
            for name, e in reg.entries(group).items():
                table.add_row(name, e.package, e.version, e.target)
            console.print(table)
    except SphbenchError as exc:
        _fail(str(exc))


