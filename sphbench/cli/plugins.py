"""`sphbench list` (installed plugins, experiment variants, shipped use cases, run configs and presets) and
`sphbench doctor` (imports and checks every plugin)."""

from __future__ import annotations

import ast
import json
from pathlib import Path
from typing import Any

import typer
from rich.table import Table
from rich.text import Text

from sphbench.cli.common import _registry, command, console, err_console

JSON_HELP = "one JSON document on stdout instead of the tables"


def _class_in(tree: ast.Module, name: str) -> ast.ClassDef | None:
    return next((n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == name), None)


def _literal_variants(tree: ast.Module, cls: ast.ClassDef, depth: int = 0) -> tuple[str, ...] | None:
    """The ``variants`` a class body assigns as a literal, looked up through base classes of the same
    module; () for a class whose bases end in sphbench's ``Experiment`` without assigning any; None where
    that cannot be told without running the code (a computed value, a base class from another module)."""
    for node in cls.body:
        if isinstance(node, ast.Assign):
            targets, assigned = node.targets, node.value
        elif isinstance(node, ast.AnnAssign) and node.value is not None:
            targets, assigned = [node.target], node.value
        else:
            continue
        if any(isinstance(t, ast.Name) and t.id == "variants" for t in targets):
            try:
                value = ast.literal_eval(assigned)
            except ValueError:
                return None
            ok = isinstance(value, tuple | list) and all(isinstance(v, str) for v in value)
            return tuple(value) if ok else None
    if depth > 20:
        return None
    found: tuple[str, ...] | None = None
    for base in cls.bases:
        if isinstance(base, ast.Subscript):  # a parametrised base, Experiment[XConfig]: the class it names
            base = base.value
        name = base.id if isinstance(base, ast.Name) else base.attr if isinstance(base, ast.Attribute) else None
        parent = _class_in(tree, name) if name else None
        if parent is not None:
            found = _literal_variants(tree, parent, depth + 1)
        elif name == "Experiment":
            found = ()
        else:
            return None
        if found:
            return found
    return found


def static_variants(target: str) -> tuple[str, ...] | None:
    """An experiment's variants read from its module's source (``module:Class``) without importing it, so
    that `sphbench list` does not load Warp and every experiment's dependencies (seconds); None where the
    source cannot tell (then the class is imported)."""
    import importlib.util

    module, _, attr = target.partition(":")
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.origin or not spec.origin.endswith(".py") or "." in attr:
        return None
    try:
        tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    except (OSError, SyntaxError, UnicodeDecodeError, ValueError):
        return None
    cls = _class_in(tree, attr)
    return _literal_variants(tree, cls) if cls is not None else None


def _variants(reg, name: str, target: str) -> tuple[list[str] | None, str | None]:
    """(variants, None), or (None, why not) for an experiment that cannot be loaded."""
    found = static_variants(target)
    if found is not None:
        return list(found), None
    cls, error = reg.try_load("experiments", name)
    return (list(cls.variants), None) if cls is not None else (None, error)


def _listing(reg) -> dict[str, Any]:
    """Everything `sphbench list` shows, as plain data (its --json document)."""
    from sphbench.config import read_toml
    from sphbench.errors import SphbenchError
    from sphbench.registry import GROUPS
    from sphbench.results.score import load_weights
    from sphbench.shipped import shipped_configs, shipped_weights

    doc: dict[str, Any] = {}
    for group in GROUPS:
        duplicates = reg.duplicates(group)
        rows = []
        for name, e in reg.entries(group).items():
            row: dict[str, Any] = {"name": name, "package": e.package, "version": e.version, "entry_point": e.target}
            if name in duplicates:
                row["registered_twice"] = [d.target for d in duplicates[name]]
            if group == "experiments":
                row["variants"], error = _variants(reg, name, e.target)
                if error:
                    row["error"] = error
            rows.append(row)
        doc[group] = rows
    doc["use_cases"] = []
    for name, path in shipped_weights().items():
        try:
            w = load_weights(path)
            doc["use_cases"].append(
                {"name": name, "description": w.description, "weights": dict(w.weights), "path": str(path)}
            )
        except SphbenchError as exc:
            doc["use_cases"].append({"name": name, "path": str(path), "error": str(exc)})
    doc["configs"] = []
    for name, path in shipped_configs().items():
        try:
            raw = read_toml(path)
            doc["configs"].append(
                {
                    "name": name,
                    "experiment": raw.get("experiment"),
                    "variant": raw.get("variant"),
                    "boundary": raw.get("boundary"),
                    "solver": raw.get("solver"),
                    "path": str(path),
                }
            )
        except SphbenchError as exc:
            doc["configs"].append({"name": name, "path": str(path), "error": str(exc)})
    doc["presets"] = _presets(reg)
    return doc


@command("list")
def list_plugins(as_json: bool = typer.Option(False, "--json", help=JSON_HELP)) -> None:
    """List the registered solvers, boundary methods and experiments (with their variants), and the shipped
    use cases, run configs and presets. Reads package metadata and the experiments' source (for their
    variants) without importing the plugins; `sphbench doctor` imports and checks them. With --json: one
    document with the keys solvers, boundaries, experiments, use_cases, configs and presets."""
    from sphbench.registry import GROUPS

    reg = _registry()
    doc = _listing(reg)
    if as_json:
        print(json.dumps(doc, indent=2))
        return
    for group in GROUPS:
        table = Table(title=group, header_style="bold")
        table.add_column("name")
        if group == "experiments":
            table.add_column("variants")
        table.add_column("package")
        table.add_column("version")
        table.add_column("entry point")
        for row in doc[group]:
            cells: list[str | Text] = [row["name"]]
            if group == "experiments":
                cells.append(
                    ", ".join(row["variants"]) or "-"
                    if row.get("variants") is not None
                    else Text("cannot load: see sphbench doctor", style="red")
                )
            target = (
                row["entry_point"]
                if "registered_twice" not in row
                else Text("registered twice: " + ", ".join(row["registered_twice"]), style="red")
            )
            table.add_row(*cells, row["package"], row["version"], target)
        console.print(table)
    cases = Table(title="shipped use cases (sphbench score --weights NAME)", header_style="bold")
    for col in ("name", "description", "weighted rows"):
        cases.add_column(col)
    for c in doc["use_cases"]:
        if "error" in c:
            cases.add_row(c["name"], Text(c["error"], style="red"), "")
        else:
            cases.add_row(c["name"], c["description"], ", ".join(f"{r} {v:.2f}" for r, v in c["weights"].items()))
    console.print(cases)
    configs = Table(title="shipped run configs (sphbench run --config NAME)", header_style="bold")
    for col in ("name", "experiment", "variant", "method"):
        configs.add_column(col)
    for c in doc["configs"]:
        if "error" in c:
            configs.add_row(c["name"], Text(c["error"], style="red"), "", "")
        else:
            configs.add_row(
                c["name"],
                str(c["experiment"] or "-"),
                str(c["variant"] or "-"),
                f"{str(c['boundary'] or '-').upper()}+{str(c['solver'] or '-').upper()}",
            )
    console.print(configs)
    _presets_table(doc["presets"])


def _presets(reg) -> list[dict[str, Any]]:
    """The shipped presets (sphbench matrix --preset NAME) with what each overrides."""
    from sphbench.errors import SphbenchError
    from sphbench.presets import load_preset
    from sphbench.shipped import DEFAULT_PRESET, shipped_presets

    out = []
    for name, path in shipped_presets().items():
        try:
            p = load_preset(path, reg.all_names())
            out.append(
                {
                    "name": name,
                    "default": name == DEFAULT_PRESET,
                    "description": p.description,
                    "overrides": p.overrides,
                    "path": str(path),
                }
            )
        except SphbenchError as exc:
            out.append({"name": name, "default": name == DEFAULT_PRESET, "path": str(path), "error": str(exc)})
    return out


def _presets_table(presets: list[dict[str, Any]]) -> None:
    table = Table(title="shipped presets (sphbench matrix --preset NAME)", header_style="bold")
    for col in ("name", "description", "overrides"):
        table.add_column(col)
    for p in presets:
        name = p["name"] + (" (default)" if p["default"] else "")
        if "error" in p:
            table.add_row(name, Text(p["error"], style="red"), "")
            continue
        changed = (
            ", ".join(
                f"{section}.{key} = {value}"
                for section, values in p["overrides"].items()
                for key, value in values.items()
            )
            or "nothing (full size)"
        )
        table.add_row(name, p["description"], changed)
    console.print(table)


@command()
def doctor(as_json: bool = typer.Option(False, "--json", help=JSON_HELP)) -> None:
    """Import and check every registered plugin and the shipped data files; report each one's state.
    Exit code 0: all ok; 1: something is broken or registered twice. With --json: one document
    {"checks": [{kind, name, source, state, detail}], "failed": N, "ok": true|false} (same exit codes)."""
    from sphbench.doctor import check_data, check_plugins

    checks = check_plugins(_registry()) + check_data()
    bad = [c for c in checks if c.state != "ok"]
    if as_json:
        print(
            json.dumps(
                {
                    "checks": [
                        {"kind": c.kind, "name": c.name, "source": c.source, "state": c.state, "detail": c.detail}
                        for c in checks
                    ],
                    "failed": len(bad),
                    "ok": not bad,
                },
                indent=2,
            )
        )
        if bad:
            raise typer.Exit(code=1)
        return
    table = Table(title="sphbench doctor", header_style="bold")
    for col in ("kind", "name", "from", "state"):
        table.add_column(col)
    for c in checks:
        table.add_row(c.kind, c.name, c.source, Text(c.state, style="green" if c.state == "ok" else "red"))
    console.print(table)
    for c in bad:  # the reasons in full, one paragraph each (a table column would cut them)
        err_console.print(Text.assemble((f"{c.kind} {c.name} ({c.state}): ", "red"), c.detail), soft_wrap=True)
    if bad:
        err_console.print(
            f"{len(bad)} of {len(checks)} checks failed: " + ", ".join(f"{c.kind} {c.name} ({c.state})" for c in bad)
        )
        raise typer.Exit(code=1)
    console.print(f"all {len(checks)} checks passed")
