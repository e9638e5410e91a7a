"""`sphbench list` (installed plugins, experiment variants, shipped use cases, run configs and presets) and
`sphbench doctor` (imports and checks every plugin)."""

from __future__ import annotations

import typer
from rich.table import Table
from rich.text import Text

from sphbench.cli.common import _registry, command, console, err_console


@command("list")
def list_plugins() -> None:
    """List the registered solvers, boundary methods and experiments (with their variants), and the shipped
    use cases, run configs and presets. Reads package metadata; imports only the experiments, for their
    variants."""
    from sphbench.config import read_toml
    from sphbench.errors import SphbenchError
    from sphbench.registry import GROUPS
    from sphbench.results.score import load_weights
    from sphbench.shipped import shipped_configs, shipped_presets, shipped_weights

    reg = _registry()
    for group in GROUPS:
        table = Table(title=group, header_style="bold")
        table.add_column("name")
        if group == "experiments":
            table.add_column("variants")
        table.add_column("package")
        table.add_column("version")
        table.add_column("entry point")
        duplicates = reg.duplicates(group)
        for name, e in reg.entries(group).items():
            cells: list[str | Text] = [name]
            if group == "experiments":
                cls, error = reg.try_load(group, name)
                cells.append(", ".join(cls.variants) or "-" if cls is not None
                             else Text("cannot load: see sphbench doctor", style="red"))
            target = e.target if name not in duplicates else Text(
                "registered twice: " + ", ".join(d.target for d in duplicates[name]), style="red")
            table.add_row(*cells, e.package, e.version, target)
        console.print(table)
    cases = Table(title="shipped use cases (sphbench score --weights NAME)", header_style="bold")
    for col in ("name", "description", "weighted rows"):
        cases.add_column(col)
    for name, path in shipped_weights().items():
        try:
            w = load_weights(path)
            cases.add_row(name, w.description, ", ".join(f"{r} {v:.2f}" for r, v in w.weights.items()))
        except SphbenchError as exc:
            cases.add_row(name, Text(str(exc), style="red"), "")
    console.print(cases)
    configs = Table(title="shipped run configs (sphbench run --config NAME)", header_style="bold")
    for col in ("name", "experiment", "variant", "method"):
        configs.add_column(col)
    for name, path in shipped_configs().items():
        try:
            raw = read_toml(path)
            configs.add_row(name, str(raw.get("experiment", "-")), str(raw.get("variant", "") or "-"),
                            f"{str(raw.get('boundary', '-')).upper()}+{str(raw.get('solver', '-')).upper()}")
        except SphbenchError as exc:
            configs.add_row(name, Text(str(exc), style="red"), "", "")
    console.print(configs)
    _presets_table(shipped_presets(), reg)


def _presets_table(presets, reg) -> None:
    """The shipped presets (sphbench matrix --preset NAME) with what each overrides."""
    from sphbench.errors import SphbenchError
    from sphbench.presets import load_preset
    from sphbench.shipped import DEFAULT_PRESET

    table = Table(title="shipped presets (sphbench matrix --preset NAME)", header_style="bold")
    for col in ("name", "description", "overrides"):
        table.add_column(col)
    for name, path in presets.items():
        try:
            p = load_preset(path, reg.all_names())
            changed = ", ".join(f"{section}.{key} = {value}" for section, values in p.overrides.items()
                                for key, value in values.items()) or "nothing (full size)"
            table.add_row(name + (" (default)" if name == DEFAULT_PRESET else ""), p.description, changed)
        except SphbenchError as exc:
            table.add_row(name, Text(str(exc), style="red"), "")
    console.print(table)


@command()
def doctor() -> None:
    """Import and check every registered plugin and the shipped data files; report each one's state.
    Exit code 0: all ok; 1: something is broken or registered twice."""
    from sphbench.doctor import check_data, check_plugins

    checks = check_plugins(_registry()) + check_data()
    table = Table(title="sphbench doctor", header_style="bold")
    for col in ("kind", "name", "from", "state"):
        table.add_column(col)
    for c in checks:
        table.add_row(c.kind, c.name, c.source, Text(c.state, style="green" if c.state == "ok" else "red"))
    console.print(table)
    bad = [c for c in checks if c.state != "ok"]
    for c in bad:  # the reasons in full, one paragraph each (a table column would cut them)
        err_console.print(Text.assemble((f"{c.kind} {c.name} ({c.state}): ", "red"), c.detail), soft_wrap=True)
    if bad:
        err_console.print(f"{len(bad)} of {len(checks)} checks failed: "
                          + ", ".join(f"{c.kind} {c.name} ({c.state})" for c in bad))
        raise typer.Exit(code=1)
    console.print(f"all {len(checks)} checks passed")
