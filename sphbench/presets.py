"""Size presets: named sets of config overrides for a whole catalogue (``sphbench matrix --preset NAME``).

A preset is a TOML file in the run-config layout (``configs/presets/``, shipped as package data; or any
file given by path) with a ``description`` and the tables it overrides: plugin tables
(``[corner_bulk] scale = 0.25``) and core sections (``[relaxation]``, ``[numerics]``, ...). It never
selects anything (no solver, boundary, experiment, variant or device). Its values go under the user's own
config file and ``--set`` overrides, so those still win.

A preset is only config: the overrides change the parameters a run's hash is taken from, and nothing
else does, so a run that a preset leaves unchanged (the planar scenes under ``quick``) is the same run,
and the same file, under every preset. The name is recorded in the run file (attribute ``preset``) where
the preset changed the run: it names a table of the run's experiment, solver or boundary, or a core
section; elsewhere the attribute is empty. ``paper`` (the default) overrides nothing: the paper's sizes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sphbench.errors import ConfigError

#: keys a preset may not set: it changes parameters, never the selection
SELECTION_KEYS = ("solver", "boundary", "experiment", "variant", "device")
#: core sections a preset may override
CORE_SECTIONS = ("physics", "relaxation", "recording", "numerics")


@dataclass(frozen=True)
class Preset:
    """A loaded preset: its name (the file's stem), description, overrides (TOML layout) and file."""

    name: str
    description: str
    overrides: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None

    def applies_to(self, raw: dict[str, Any]) -> bool:
        """Whether the overrides change a run of this raw config: they name a core section, or a table of
        its experiment, solver or boundary."""
        own = {raw.get("experiment"), raw.get("solver"), raw.get("boundary")}
        return any(key in CORE_SECTIONS or key in own for key in self.overrides)


def load_preset(value: str | Path, known_plugins: set[str] | None = None) -> Preset:
    """A preset by shipped name (``quick``, ``paper``) or path. With ``known_plugins``, a table named after
    no installed plugin is an error (a misspelt experiment would otherwise change nothing, silently)."""
    import difflib

    from sphbench.config import read_toml_file
    from sphbench.shipped import find_preset

    path = find_preset(value)
    raw = read_toml_file(path, "preset")
    description = raw.pop("description", "")
    if not isinstance(description, str):
        raise ConfigError(f"preset {path}: description must be a string, got {description!r}")
    for key, table in raw.items():
        if key in SELECTION_KEYS:
            raise ConfigError(
                f"preset {path}: {key} = {table!r}: a preset sets parameters, not the selection; "
                f"allowed: description, the sections {', '.join(CORE_SECTIONS)} and plugin tables"
            )
        if not isinstance(table, dict):
            raise ConfigError(f"preset {path}: {key} = {table!r} must be a table ([{key}] ...)")
        if known_plugins is not None and key not in CORE_SECTIONS and key not in known_plugins:
            allowed = list(CORE_SECTIONS) + sorted(known_plugins)
            close = difflib.get_close_matches(key, allowed, n=2, cutoff=0.6)
            hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise ConfigError(f"preset {path}: unknown table [{key}]{hint} allowed: {', '.join(allowed)}")
    return Preset(path.stem, description, raw, path)


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``, tables merged key by key (a copy; neither is changed)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


def with_preset(raw: dict[str, Any], preset: Preset | None) -> dict[str, Any]:
    """The raw config with the preset's overrides under it (the raw config's own values win)."""
    return raw if preset is None else merge(preset.overrides, raw)
