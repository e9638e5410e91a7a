"""The package layout in numbers: modules per folder, the import drawing's floors and circles, the longest
file and function. Used for the closing notes of layout changes; reads the source only (nothing imported).

Usage: python benchmarks/layout_stats.py [--root sphbench] [--json]

"Rooms" are modules (a package's ``__init__`` counts as its package); an edge is a module-level or
function-level ``import`` of another module of the same tree; "floors" is the longest import chain after
the circles (strongly connected components of two or more modules) are drawn as one room each.
"""

from __future__ import annotations

import argparse
import ast
import json
from collections import Counter
from pathlib import Path


def module_name(path: Path, root: Path) -> str:
    rel = path.relative_to(root.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def type_only_nodes(tree: ast.AST) -> set[int]:
    """ids of the import nodes under ``if TYPE_CHECKING:`` (annotations only: no runtime dependency)."""
    out: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            out.update(id(n) for stmt in node.body for n in ast.walk(stmt))
    return out


def imported_modules(
    tree: ast.AST, this: str, is_package: bool, known: set[str], runtime_only: bool = False
) -> set[str]:
    """Modules of ``known`` that ``this`` imports, relative imports resolved, ``from x import y`` mapped to
    ``x.y`` when that is a module and to ``x`` otherwise."""
    found: set[str] = set()
    base = this.split(".") if is_package else this.split(".")[:-1]
    skip = type_only_nodes(tree) if runtime_only else set()
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                stem = base[: len(base) - node.level + 1]
                mod = ".".join(stem + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            names = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != this:
                found.add(name)
    return found


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """Tarjan's algorithm, iterative (components in reverse topological order)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, it = work[-1]
            nxt = next(it, None)
            if nxt is not None:
                if nxt not in index:
                    index[nxt] = low[nxt] = counter
                    counter += 1
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == node:
                        break
                out.append(sorted(comp))
    return out


def floors(graph: dict[str, set[str]], comps: list[list[str]]) -> int:
    """Longest chain of the condensed drawing, in rooms (a lone module is one floor)."""
    room = {m: i for i, c in enumerate(comps) for m in c}
    depth: dict[int, int] = {}
    for i, comp in enumerate(comps):  # reverse topological: dependencies come first
        below = [depth[room[d]] for m in comp for d in graph[m] if room[d] != i]
        depth[i] = 1 + max(below, default=0)
    return max(depth.values(), default=0)


def longest_function(trees: dict[str, ast.AST]) -> tuple[str, int]:
    best = ("", 0)
    for mod, tree in trees.items():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                if n > best[1]:
                    best = (f"{mod}.{node.name}", n)
    return best


def by_folder(graph: dict[str, set[str]], root: str) -> dict[str, set[str]]:
    """The drawing with each sub-package one room (``sphbench.run.session`` -> ``sphbench.run``); modules
    directly in the root stay rooms of their own."""

    def room(m: str) -> str:
        parts = m.split(".")
        return ".".join(parts[:2]) if len(parts) > 2 or (len(parts) == 2 and f"{m}." in joined) else m

    joined = " ".join(f"{m}." for m in graph)
    out: dict[str, set[str]] = {}
    for m, deps in graph.items():
        out.setdefault(room(m), set()).update(room(d) for d in deps if room(d) != room(m))
    for deps in list(out.values()):
        for d in deps:
            out.setdefault(d, set())
    return out


def stats(root: Path, runtime_only: bool = False) -> dict:
    files = sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)
    trees = {module_name(p, root): ast.parse(p.read_text(), str(p)) for p in files}
    lines = {module_name(p, root): len(p.read_text().splitlines()) for p in files}
    packages = {module_name(p, root) for p in files if p.name == "__init__.py"}
    known = set(trees)
    graph = {m: imported_modules(t, m, m in packages, known, runtime_only) for m, t in trees.items()}
    comps = strongly_connected(graph)
    circles = [c for c in comps if len(c) > 1]
    folders = by_folder(graph, root.name)
    folder_comps = strongly_connected(folders)
    per_folder = Counter(m.rpartition(".")[0] if m not in packages else m.rpartition(".")[0] or m for m in trees)
    longest_file = max(lines.items(), key=lambda kv: kv[1])
    fn, fn_lines = longest_function(trees)
    return {
        "modules": len(trees),
        "rooms": len(comps),
        "floors": floors(graph, comps),
        "circles": circles,
        "folder_rooms": len(folder_comps),
        "folder_floors": floors(folders, folder_comps),
        "folder_circles": [c for c in folder_comps if len(c) > 1],
        "modules_per_folder": dict(sorted(per_folder.items())),
        "longest_file": {"module": longest_file[0], "lines": longest_file[1]},
        "longest_function": {"name": fn, "lines": fn_lines},
        "total_lines": sum(lines.values()),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default="sphbench", help="package folder to draw (default: sphbench)")
    ap.add_argument("--json", action="store_true", help="print the numbers as JSON")
    ap.add_argument(
        "--runtime-only", action="store_true", help="leave out imports under `if TYPE_CHECKING:` (annotations only)"
    )
    args = ap.parse_args()
    s = stats(Path(args.root).resolve(), args.runtime_only)
    if args.json:
        print(json.dumps(s, indent=2))
        return
    print(
        f"{s['modules']} modules, {s['total_lines']} lines; drawing: {s['rooms']} rooms on {s['floors']} floors, "
        f"{len(s['circles'])} circles"
    )
    for c in s["circles"]:
        print("  circle: " + " <-> ".join(c))
    print(
        f"sub-packages as one room each: {s['folder_rooms']} rooms on {s['folder_floors']} floors, "
        f"{len(s['folder_circles'])} circles"
    )
    for c in s["folder_circles"]:
        print("  circle: " + " <-> ".join(c))
    print("modules per folder: " + ", ".join(f"{k} {v}" for k, v in s["modules_per_folder"].items()))
    print(
        f"longest file: {s['longest_file']['module']} ({s['longest_file']['lines']} lines); longest function: "
        f"{s['longest_function']['name']} ({s['longest_function']['lines']} lines)"
    )


if __name__ == "__main__":
    main()
