"""What a stored run was made by: digests of the source code that determines a run's result, so that a run
file (or a relaxed state, or a checkpoint) made by other code is never reused as if it were this code's.

A version number alone does not do it (sphbench was 0.1.0 for hundreds of commits). The digest covers:

- sphbench's own result-making code: ``core/`` (the kernels), ``run/`` (the chunk loop, recording, health
  checks, outcomes), ``metrics/`` and the plain-data modules a run reads (``api``, ``config``, ``scene``,
  ``protocol``, ``registry``, ``store``, ``strict_numbers``, ``ordering``, ``shipped``, ``presets``);
  the command line, reports, ratings and sweeps are left out: changing how results are shown or
  scheduled does not change them;
- each plugin's whole top-level package (the solver's, the boundary method's, the experiment's), found from
  its entry point's module: a plugin is small and every file of it may take part in a run.

A digest is the SHA-256 of the files' paths (relative to the package) and bytes, in sorted order, cut to 16
hex digits; ``__pycache__`` and non-Python files are left out (data files that change a result, such as
configs, enter the run identity through the config itself). Computed once per process and package.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from pathlib import Path

#: sphbench's modules and folders (relative to the package) whose code determines a run's result
CORE_SOURCES = (
    "core",
    "run",
    "metrics",
    "api.py",
    "config.py",
    "scene.py",
    "protocol.py",
    "registry.py",
    "store.py",
    "strict_numbers.py",
    "ordering.py",
    "shipped.py",
    "presets.py",
)


def digest_files(root: Path, files: list[Path]) -> str:
    """SHA-256 (16 hex digits) of ``files``' paths relative to ``root`` and their bytes, in sorted order."""
    h = hashlib.sha256()
    for path in sorted(files, key=lambda p: p.relative_to(root).as_posix()):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()[:16]


def python_files(path: Path) -> list[Path]:
    """``path`` itself if it is a Python file, else the Python files under it (``__pycache__`` left out)."""
    if path.is_file():
        return [path] if path.suffix == ".py" else []
    return [p for p in path.rglob("*.py") if "__pycache__" not in p.parts]


@functools.cache
def core_digest() -> str:
    """Digest of sphbench's result-making code (:data:`CORE_SOURCES`)."""
    root = Path(__file__).resolve().parent.parent
    files = [f for name in CORE_SOURCES for f in python_files(root / name)]
    return digest_files(root, files)


@functools.cache
def package_digest(module: str) -> str:
    """Digest of the top-level package that ``module`` (a dotted name) belongs to, or of the module file
    itself where it is a lone module; ``"unknown"`` where it cannot be found."""
    top = module.split(".")[0]
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return "unknown"
    if spec is None:
        return "unknown"
    if spec.submodule_search_locations:
        roots = [Path(p).resolve() for p in spec.submodule_search_locations]
        files = [f for r in roots for f in python_files(r)]
        return digest_files(roots[0].parent, files) if files else "unknown"
    if spec.origin and Path(spec.origin).is_file():
        origin = Path(spec.origin).resolve()
        return digest_files(origin.parent, [origin])
    return "unknown"


__all__ = ["CORE_SOURCES", "core_digest", "digest_files", "package_digest"]
