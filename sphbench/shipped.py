"""Files shipped with sphbench (installed by pip, so they work outside a checkout): run configs, use-case
weights, presets, the rating rule's measures and the published reference tables, found by name or by path.

The one source of these files is the checkout's top-level ``configs/`` folder::

    configs/experiments/*.toml run configs, one per experiment (sphbench run --config NAME)
    configs/weights/*.toml     use-case weights    (sphbench score --weights NAME)
    configs/presets/*.toml     size presets        (sphbench matrix --preset NAME)
    configs/measures.toml      the rating rule's measures (sphbench ratings --measures replaces it)
    configs/reference/*.toml   published reference tables (the paper's Table 8: --ratings reference)

A wheel carries a copy of every ``configs/**/*.toml`` as ``sphbench/data/`` (made by ``setup.py``'s
build step; never kept in the source tree). A checkout on the path has no ``sphbench/data/`` and reads
``configs/`` itself; an installed package reads its own copy.

A value given on the command line is a path if such a file exists; otherwise a shipped name, with or
without ``.toml`` (``--weights shallow``, ``--config no_motion_bulk.toml``, ``--ratings reference``).
"""

from __future__ import annotations

from pathlib import Path

from sphbench.errors import ConfigError

#: the file that marks a complete shipped-data folder
_MARKER = "measures.toml"


def data_dir() -> Path:
    """The shipped-data folder: the package's built copy if installed, else the checkout's ``configs/``."""
    package = Path(__file__).resolve().parent / "data"
    if (package / _MARKER).is_file():
        return package
    checkout = Path(__file__).resolve().parent.parent / "configs"
    if (checkout / _MARKER).is_file():
        return checkout
    raise ConfigError(
        f"sphbench's shipped data files are missing: neither {package} (an installed package) nor "
        f"{checkout} (a checkout) holds {_MARKER}; reinstall sphbench"
    )


DATA = data_dir()
WEIGHTS_DIR = DATA / "weights"
CONFIGS_DIR = DATA / "experiments"
PRESETS_DIR = DATA / "presets"
REFERENCE_DIR = DATA / "reference"
MEASURES_FILE = DATA / "measures.toml"
#: shipped ratings tables by name; "reference" is the paper's Table 8
RATINGS = {"reference": REFERENCE_DIR / "akhunov2023.toml", "akhunov2023": REFERENCE_DIR / "akhunov2023.toml"}
#: the paper's per-experiment results (Tables 1-7), under this project's experiment and metric names
PAPER_TABLES_FILE = REFERENCE_DIR / "akhunov2023-tables.toml"
#: the preset a run has when none is named: the paper's sizes (no overrides)
DEFAULT_PRESET = "paper"


def _by_stem(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def shipped_weights() -> dict[str, Path]:
    """Use-case name -> weights file."""
    return _by_stem(WEIGHTS_DIR)


def shipped_configs() -> dict[str, Path]:
    """Run-config name -> file."""
    return _by_stem(CONFIGS_DIR)


def shipped_presets() -> dict[str, Path]:
    """Preset name -> file."""
    return _by_stem(PRESETS_DIR)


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


def find_preset(value: Path | str) -> Path:
    return _find(value, shipped_presets(), "preset")
