"""Helpers the experiments' metrics share: which frames and steps of a run file belong to a phase."""

from __future__ import annotations

import json

import numpy as np
import xarray as xr


def phases_of(run: xr.Dataset, world: int = 0) -> list[dict]:
    """The phase records of a world (start/end step and time, flags), from the run file's attributes."""
    per_world = json.loads(run.attrs.get("world_phases") or "[]")
    return per_world[world] if per_world else json.loads(run.attrs["phases"])


def phase_window(run: xr.Dataset, name: str, world: int = 0) -> tuple[float, float]:
    """Start and end time of a phase [s] (end: the run's end if the phase did not end)."""
    for ph in phases_of(run, world):
        if ph["name"] == name:
            end = ph.get("end_time", float(run["time"].values[-1]) if run.sizes.get("time") else ph["start_time"])
            return float(ph["start_time"]), float(end)
    raise KeyError(f"the run has no phase {name!r}")


def phase_frames(run: xr.Dataset, phase: int, world: int = 0, upto: float | None = None) -> xr.Dataset:
    """The frames taken while ``world`` was in ``phase`` (up to time ``upto`` [s] if given)."""
    fp = run["frame_phase"].values[:, world]
    keep = fp == phase
    if upto is not None:
        keep &= run["frame_time"].values <= upto + 1e-9
    return run.isel(frame_time=np.nonzero(keep)[0])


def frames_between(run: xr.Dataset, start: float, end: float) -> xr.Dataset:
    """Frames with start <= frame_time <= end [s]."""
    t = run["frame_time"].values
    return run.isel(frame_time=np.nonzero((t >= start - 1e-9) & (t <= end + 1e-9))[0])


def steps_between(run: xr.Dataset, start: float, end: float) -> np.ndarray:
    """Indices of the steps whose end time lies in (start, end] [s]."""
    t = run["time"].values
    return np.nonzero((t > start + 1e-12) & (t <= end + 1e-9))[0]


def described(var: xr.DataArray, **attrs: str | float | int) -> xr.DataArray:
    """A metric variable with extra attributes (e.g. ``depends_on``: what besides the method its value depends
    on, which the run file then says beside it)."""
    var.attrs.update(attrs)
    return var


def check_in_cell(name: str, offset: tuple[float, float]) -> tuple[float, float]:
    """An offset in lattice units (a boundary cell, or a grid step) must lie in one cell: each component in
    [0, 1); a config error naming the field otherwise."""
    if not all(0.0 <= c < 1.0 for c in offset):
        raise ValueError(f"{name} = {list(offset)}: each component must be in [0, 1) (one cell)")
    return offset


def check_push_reachable(speed_tolerance: float, target_speed: float) -> None:
    """A push that stops at target_speed - speed_tolerance [m/s] must start below it: with the tolerance at or
    above the target the trigger holds at rest and the push ends on its first step (a config error)."""
    if speed_tolerance >= target_speed:
        raise ValueError(
            f"speed_tolerance = {speed_tolerance!r} m/s is not below target_speed = {target_speed!r} m/s, "
            "so the push's trigger (mean x velocity >= target_speed - speed_tolerance) holds at rest; "
            "allowed: 0 <= speed_tolerance < target_speed"
        )
