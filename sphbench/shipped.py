"""Files shipped inside the package (installed by pip, so they work outside a checkout): use-case
weights, run configs and reference ratings, found by name or by path.

A value given on the command line is a path if such a file exists; otherwise a shipped name, with or
without ``.toml`` (``--weights shallow``, ``--config no_motion_bulk.toml``, ``--ratings reference``).
"""

from __future__ import annotations

from pathlib import Path

from sphbench.errors import ConfigError

DATA = Path(__file__).parent / "data"
WEIGHTS_DIR = DATA / "weights"
CONFIGS_DIR = DATA / "configs"
#: shipped ratings tables by name; "reference" is the paper's Table 8
RATINGS = {"reference": DATA / "akhunov2023.toml", "akhunov2023": DATA / "akhunov2023.toml"}


def _by_stem(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def shipped_weights() -> dict[str, Path]:
    """Use-case name -> weights file."""
    return _by_stem(WEIGHTS_DIR)


def shipped_configs() -> dict[str, Path]:
    """Run-config name -> file."""
    return _by_stem(CONFIGS_DIR)


def _find(value: Path | str, shipped: dict[str, Path], what: str) -> Path:
    path = Path(value)
    if path.is_dir():
        raise ConfigError(f"{what} {path} is a folder, not a TOML file")
    if path.exists():
        return path
    name = path.name[:-5] if path.name.endswith(".toml") else path.name
    if len(path.parts) == 1 and name in shipped:
        return shipped[name]
    names = ", ".join(shipped) or "none"
    raise ConfigError(f"{what} {str(value)!r} does not exist and is not a shipped name; shipped: {names}")


def find_weights(value: Path | str) -> Path:
    return _find(value, shipped_weights(), "weights file")


def find_config(value: Path | str) -> Path:
    return _find(value, shipped_configs(), "config file")


def find_ratings(value: Path | str) -> Path:
    return _find(value, RATINGS, "ratings file")
