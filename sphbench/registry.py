"""Plugin discovery through entry points, lazy and failure-isolated (like xarray's backends).

- :func:`list_plugins` reads package metadata only: nothing is imported.
- :func:`load` imports only the selected plugin; an import failure is reported with the plugin's
  name, its package and the error, and does not affect other plugins.
- An unknown name is an error that lists the installed names; two packages registering the same name
  in one group is an error naming both, raised only when that name is loaded (runs that do not use
  it are not affected).
- A loaded class must subclass the group's interface, declare the name it is registered under, a
  non-empty citation and a pydantic ``Config`` model: checked at load time, before any work.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib.metadata import EntryPoint, entry_points
from typing import Literal, overload

from sphbench.api import Boundary, Experiment, Plugin, Solver
from sphbench.errors import RegistryError

GROUPS: dict[str, type[Plugin]] = {
    "solvers": Solver,
    "boundaries": Boundary,
    "experiments": Experiment,
}
KIND_OF_GROUP = {"solvers": "solver", "boundaries": "boundary", "experiments": "experiment"}


@dataclass(frozen=True)
class PluginEntry:
    """Metadata of one registered plugin (no import needed)."""

    group: str
    name: str
    target: str  # "module:attr"
    package: str
    version: str

    @property
    def module(self) -> str:
        return self.target.split(":")[0]


EntryPointSource = Callable[[str], Iterable[EntryPoint]]


def _default_source(group: str) -> Iterable[EntryPoint]:
    return entry_points(group=f"sphbench.{group}")


class Registry:
    """Plugins of the three groups. ``source`` maps a group to its entry points (tests inject fakes)."""

    def __init__(self, source: EntryPointSource = _default_source) -> None:
        self._source = source
        self._loaded: dict[tuple[str, str], type[Plugin]] = {}
        self._scanned: dict[str, tuple[dict[str, PluginEntry], dict[str, list[PluginEntry]]]] = {}

    def _scan(self, group: str) -> tuple[dict[str, PluginEntry], dict[str, list[PluginEntry]]]:
        """(first entry per name, name -> every conflicting entry for names registered twice)."""
        if group not in GROUPS:
            raise RegistryError(f"unknown plugin group {group!r}; groups: {', '.join(GROUPS)}")
        if group not in self._scanned:
            found: dict[str, PluginEntry] = {}
            duplicates: dict[str, list[PluginEntry]] = {}
            for ep in self._source(group):
                dist = getattr(ep, "dist", None)
                package = dist.metadata["Name"] if dist is not None else "<unknown package>"
                version = dist.version if dist is not None else "unknown"
                entry = PluginEntry(group, ep.name, ep.value, package, version)
                if ep.name in found and found[ep.name].target != entry.target:
                    duplicates.setdefault(ep.name, [found[ep.name]]).append(entry)
                    continue
                found.setdefault(ep.name, entry)
            self._scanned[group] = (dict(sorted(found.items())), duplicates)
        return self._scanned[group]

    def entries(self, group: str) -> dict[str, PluginEntry]:
        """Registered plugins of a group by name (for a name registered twice: the first one found)."""
        return self._scan(group)[0]

    def duplicates(self, group: str) -> dict[str, list[PluginEntry]]:
        """Names registered by more than one entry point (with different targets) in a group."""
        return self._scan(group)[1]

    def _duplicate_error(self, group: str, name: str) -> RegistryError:
        found = ", ".join(f"{e.package} ({e.target})" for e in self.duplicates(group)[name])
        return RegistryError(
            f"{KIND_OF_GROUP[group]} name {name!r} is registered twice: by {found}; uninstall one of them"
        )

    def names(self, group: str) -> list[str]:
        return list(self.entries(group))

    def all_names(self) -> set[str]:
        return {name for g in GROUPS for name in self.entries(g)}

    # the group names the interface the loaded class subclasses (checked by _check_class), so a literal group
    # gives callers that interface's attributes (an experiment's variants, a solver's stats_names)
    @overload
    def load(self, group: Literal["solvers"], name: str) -> type[Solver]: ...
    @overload
    def load(self, group: Literal["boundaries"], name: str) -> type[Boundary]: ...
    @overload
    def load(self, group: Literal["experiments"], name: str) -> type[Experiment]: ...
    @overload
    def load(self, group: str, name: str) -> type[Plugin]: ...
    def load(self, group: str, name: str) -> type[Plugin]:
        key = (group, name)
        if key in self._loaded:
            return self._loaded[key]
        entries = self.entries(group)
        kind = KIND_OF_GROUP[group]
        if name not in entries:
            installed = ", ".join(entries) or "none"
            raise RegistryError(f"unknown {kind} {name!r}; installed {group}: {installed}")
        if name in self.duplicates(group):
            raise self._duplicate_error(group, name)
        entry = entries[name]
        try:
            ep = EntryPoint(name=entry.name, value=entry.target, group=f"sphbench.{group}")
            cls = ep.load()
        except (Exception, SystemExit) as exc:  # any import-time failure of a plugin is that plugin's problem
            raise RegistryError(
                f"{kind} plugin {name!r} from package {entry.package} failed to import "
                f"({entry.target}): {type(exc).__name__}: {exc}"
            ) from None
        _check_class(cls, group, name, entry)
        self._loaded[key] = cls
        return cls

    def try_load(self, group: str, name: str) -> tuple[type[Plugin] | None, str | None]:
        """(class, None) or (None, error message): for listings that must not stop at a broken plugin."""
        try:
            return self.load(group, name), None
        except RegistryError as exc:
            return None, str(exc)

    def version_of(self, group: str, name: str) -> str:
        entry = self.entries(group).get(name)
        return f"{entry.package} {entry.version}" if entry else "unknown"


def _check_class(cls: object, group: str, name: str, entry: PluginEntry) -> None:
    """What every plugin class must declare, checked when it is loaded (before any work)."""
    from pydantic import BaseModel

    kind = KIND_OF_GROUP[group]
    base = GROUPS[group]
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise RegistryError(f"{kind} plugin {name!r} ({entry.target}) is not a subclass of {base.__name__}")
    if getattr(cls, "name", None) != name:
        raise RegistryError(
            f"{kind} plugin registered as {name!r} declares name {getattr(cls, 'name', None)!r}; they must match"
        )
    citation = getattr(cls, "citation", None)
    if not isinstance(citation, str) or not citation.strip():
        raise RegistryError(
            f"{kind} plugin {name!r} from package {entry.package} ({entry.target}) declares no "
            "citation; every method and experiment must cite its source (class attribute "
            "'citation')"
        )
    config = getattr(cls, "Config", None)
    if not (isinstance(config, type) and issubclass(config, BaseModel)):
        raise RegistryError(
            f"{kind} plugin {name!r} ({entry.target}): 'Config' must be a pydantic model class "
            f"(sphbench.api.PluginConfig), got {config!r}"
        )
