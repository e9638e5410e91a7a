"""A stored run is reused only by the code that made it: the run identity holds digests of the source that
makes results (sphbench.run.identity), so a change to a kernel or a plugin file invalidates stored runs as a
config change does, and a change to presentation code does not."""

from __future__ import annotations

from pathlib import Path

from conftest import FAST_RELAXATION
from sphbench.run import identity
from sphbench.run import resolve as resolve_module
from sphbench.run.resolve import resolve
from sphbench.run.session import execute


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_a_package_digest_follows_its_python_sources_only(tmp_path, monkeypatch):
    pkg = tmp_path / "site" / "toy_plugin"
    init = write(pkg / "__init__.py", "X = 1\n")
    write(pkg / "kernels.py", "def k():\n    return 2\n")
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    first = identity.package_digest.__wrapped__("toy_plugin.kernels")
    write(pkg / "__pycache__" / "kernels.cpython-311.pyc", "bytes")  # compiled copies and data do not count
    write(pkg / "notes.txt", "a note")
    assert identity.package_digest.__wrapped__("toy_plugin") == first
    init.write_text("X = 2\n")  # one byte of code changes the digest
    second = identity.package_digest.__wrapped__("toy_plugin")
    assert second != first
    (pkg / "kernels.py").rename(pkg / "kernels2.py")  # so does a renamed file with the same bytes
    assert identity.package_digest.__wrapped__("toy_plugin") not in (first, second)
    assert identity.package_digest.__wrapped__("no_such_package_anywhere") == "unknown"


def test_the_core_digest_covers_the_kernels_and_leaves_out_the_command_line():
    root = Path(identity.__file__).resolve().parent.parent
    files = {
        f.relative_to(root).as_posix() for name in identity.CORE_SOURCES for f in identity.python_files(root / name)
    }
    assert "core/simulation.py" in files and "run/session.py" in files and "metrics/bulk.py" in files
    assert not any(f.startswith(("cli/", "report/", "results/", "sweeps/")) for f in files)


def test_a_stored_run_made_by_other_code_is_computed_again(tmp_path, registry, monkeypatch):
    raw = {
        "solver": "dfsph",
        "boundary": "pm",
        "experiment": "no_motion_single",
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        "no_motion_single": {"run_length": 0.02},
    }
    first = execute(resolve(raw, registry, tmp_path))
    assert not first.skipped
    assert execute(resolve(raw, registry, tmp_path)).skipped  # the same code: reused
    # the same config and version numbers, other boundary code: the file is not this code's result
    real = resolve_module.package_digest
    monkeypatch.setattr(
        resolve_module,
        "package_digest",
        lambda module: "0" * 16 if module.startswith("sphbench_boundaries") else real(module),
    )
    changed = resolve(raw, registry, tmp_path)
    assert changed.config_hash == first.summary["config_hash"] and changed.path == first.path
    again = execute(changed)
    assert not again.skipped and again.status == first.status
