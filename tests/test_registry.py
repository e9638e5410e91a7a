"""Plugin registry: listing without import, isolation of a broken plugin, unknown and duplicate names."""

import sys
from importlib.metadata import EntryPoint

import pytest

from sphbench.errors import RegistryError
from sphbench.registry import Registry


def fake_source(extra: dict[str, list[EntryPoint]]):
    real = Registry()

    def source(group: str):
        return list(real._source(group)) + extra.get(group, [])

    return source


def ep(name: str, value: str, group: str) -> EntryPoint:
    return EntryPoint(name=name, value=value, group=f"sphbench.{group}")


def test_builtin_plugins_are_registered(registry):
    assert {"dfsph"} <= set(registry.names("solvers"))
    assert {"pm"} <= set(registry.names("boundaries"))
    assert {"no_motion_single", "no_motion_sheet", "no_motion_bulk"} <= set(registry.names("experiments"))
    assert registry.entries("solvers")["dfsph"].package == "sphbench"


def test_listing_imports_nothing(tmp_path, monkeypatch):
    mod = tmp_path / "sphbench_tripwire.py"
    mod.write_text("raise RuntimeError('imported during listing')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry(fake_source({"solvers": [ep("tripwire", "sphbench_tripwire:Solver", "solvers")]}))
    assert "tripwire" in reg.names("solvers")
    assert "sphbench_tripwire" not in sys.modules


def test_broken_plugin_is_reported_by_name_and_does_not_break_others(tmp_path, monkeypatch):
    (tmp_path / "sphbench_broken.py").write_text("import a_module_that_does_not_exist\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry(fake_source({"boundaries": [ep("broken", "sphbench_broken:Boundary", "boundaries")]}))
    with pytest.raises(RegistryError, match=r"boundary plugin 'broken'.*failed to import.*ModuleNotFoundError"):
        reg.load("boundaries", "broken")
    assert reg.load("boundaries", "pm").name == "pm"
    cls, err = reg.try_load("boundaries", "broken")
    assert cls is None and "a_module_that_does_not_exist" in err


def test_unknown_name_lists_the_installed_ones(registry):
    with pytest.raises(RegistryError, match=r"unknown solver 'sph9'; installed solvers: .*dfsph"):
        registry.load("solvers", "sph9")


def test_duplicate_names_name_both_targets_and_affect_only_that_name():
    reg = Registry(fake_source({"solvers": [ep("dfsph", "somebody_else:DFSPH", "solvers")]}))
    with pytest.raises(RegistryError, match=r"registered twice.*sphbench_dfsph:DFSPHSolver.*somebody_else:DFSPH"):
        reg.load("solvers", "dfsph")
    assert "dfsph" in reg.names("solvers") and set(reg.duplicates("solvers")) == {"dfsph"}
    assert reg.load("solvers", "iisph").name == "iisph"  # runs that do not use the name are unaffected


def test_plugin_without_citation_is_rejected_at_load(tmp_path, monkeypatch):
    (tmp_path / "sphbench_nocite.py").write_text(
        "from sphbench_boundaries.pm import PressureMirroring\n"
        "class NoCite(PressureMirroring):\n    name = 'nocite'\n    citation = ''\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry(fake_source({"boundaries": [ep("nocite", "sphbench_nocite:NoCite", "boundaries")]}))
    with pytest.raises(RegistryError, match="declares no citation"):
        reg.load("boundaries", "nocite")


def test_plugin_must_subclass_the_interface(tmp_path, monkeypatch):
    (tmp_path / "sphbench_wrongtype.py").write_text("class Thing:\n    name = 'thing'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    reg = Registry(fake_source({"solvers": [ep("thing", "sphbench_wrongtype:Thing", "solvers")]}))
    with pytest.raises(RegistryError, match="not a subclass of Solver"):
        reg.load("solvers", "thing")


def test_each_plugin_declares_name_citation_and_config(registry):
    from sphbench.api import PluginConfig

    for group in ("solvers", "boundaries", "experiments"):
        for name in registry.names(group):
            cls = registry.load(group, name)
            assert cls.name == name and cls.citation
            assert issubclass(cls.Config, PluginConfig)
