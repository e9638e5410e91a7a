"""Failure types are codes, never parsed from messages; an older run-file schema is read through an explicit
migration (sphbench.store.MIGRATIONS), and a migrated file is never reused as up to date."""

from __future__ import annotations

import json

import netCDF4
import pytest

from conftest import FAST_RELAXATION
from sphbench.errors import RunFileError
from sphbench.run.resolve import resolve
from sphbench.run.session import execute
from sphbench.run.stability import Bounds, classify
from sphbench.store import SCHEMA_VERSION, open_run, read_run, stored_run


@pytest.fixture(scope="module")
def too_fast(registry, tmp_path_factory):
    """tangential_single whose push (to 1 m/s) passes a max_speed of 0.5 m/s: an unstable run, code max_speed."""
    raw = {
        "solver": "dfsph",
        "boundary": "pm",
        "experiment": "tangential_single",
        "device": "cpu",
        "relaxation": dict(FAST_RELAXATION),
        "numerics": {"max_speed": 0.5},
    }
    res = execute(resolve(raw, registry, tmp_path_factory.mktemp("runs")))
    assert res.status == "unstable"
    return res.path


def set_attrs(path, drop=(), **attrs) -> None:
    with netCDF4.Dataset(path, "a") as nc:
        for key in drop:
            nc.delncattr(key)
        nc.setncatts(attrs)


def test_a_blow_up_is_recorded_as_a_code_and_classified_by_it(too_fast, tmp_path):
    a = read_run(too_fast).attrs
    assert a["unstable_code"] == "max_speed" and "numerics.max_speed" in a["unstable_reason"]
    assert classify(too_fast, Bounds()).detector == "max_speed"
    copy = tmp_path / too_fast.name
    copy.write_bytes(too_fast.read_bytes())
    set_attrs(copy, unstable_reason="something else entirely (non-finite, neighbour list overflow)")
    assert classify(copy, Bounds()).detector == "max_speed"  # the sentence is for people, the code decides


def test_a_version_2_file_is_migrated_in_memory_and_not_reused(too_fast, tmp_path):
    old = tmp_path / too_fast.name
    old.write_bytes(too_fast.read_bytes())
    set_attrs(old, drop=["unstable_code"], schema_version=2)
    with open_run(old) as ds:
        assert ds.attrs["schema_version"] == SCHEMA_VERSION and ds.attrs["migrated_from"] == 2
        assert ds.attrs["unstable_code"] == "max_speed"  # derived from version 2's sentence
    assert classify(old, Bounds()).detector == "max_speed"
    a = read_run(too_fast).attrs
    assert stored_run(too_fast, a["config_hash"], json.loads(a["versions"])) is not None
    assert stored_run(old, a["config_hash"], json.loads(a["versions"])) is None  # read, but never reused
    with netCDF4.Dataset(old) as nc:  # the file itself is not changed
        assert nc.getncattr("schema_version") == 2 and "unstable_code" not in nc.ncattrs()


def test_a_schema_without_a_migration_is_refused(too_fast, tmp_path):
    old = tmp_path / too_fast.name
    old.write_bytes(too_fast.read_bytes())
    set_attrs(old, schema_version=1)
    with pytest.raises(RunFileError, match="schema version 1"):
        open_run(old)
