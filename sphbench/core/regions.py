"""Named parts of a step, for timing and for launch counts.

The step driver and the core solvers mark the parts of a step with ``with part(NAME):`` (names in
:data:`PARTS`). While nothing is installed, :func:`part` returns one shared no-op context (a function call,
no synchronisation; a step captured as a graph does not run this Python at all). While a
:class:`RegionTimer` is installed (:func:`timing`; any listener with ``enter``/``leave``: :func:`listening`),
entering and leaving a part synchronises the device and adds the wall time in between to the part,
*exclusive* of the parts nested in it (a boundary hook inside the pressure solve counts as boundary, not
twice); the time of the step outside every part is "other". While a launch counter is installed
(sphbench.core.launches), what a part issues is counted under its name as well.

Timing adds a synchronisation at every part boundary, so it measures a step run eagerly (graph capture
off): on Warp's CPU device every kernel runs synchronously anyway, on a GPU the split shows where the time
goes at the cost of the overlap between parts.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from typing import Literal

import warp as wp

from sphbench.core import launches

#: the parts the core marks, in step order
PARTS = ("neighbors", "density", "boundary", "forces", "pressure_solve", "integrate", "probes")

#: what is told of every part entered and left: an object with ``enter(name)`` and ``leave()``
_listener = None


class _NoPart:
    """The context of a part while nothing is installed: does nothing."""

    __slots__ = ()

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc) -> Literal[False]:
        return False


_NO_PART = _NoPart()


@dataclass
class RegionTimer:
    """Exclusive wall time per part [s] and how often each was entered, over every step run while installed."""

    device: wp.Device | str | None
    seconds: dict[str, float] = field(default_factory=dict)
    entries: dict[str, int] = field(default_factory=dict)
    _stack: list[list] = field(default_factory=list)  # [name, start, nested seconds]

    def enter(self, name: str) -> None:
        wp.synchronize_device(self.device)
        self._stack.append([name, time.perf_counter(), 0.0])

    def leave(self) -> None:
        wp.synchronize_device(self.device)
        name, start, nested = self._stack.pop()
        inclusive = time.perf_counter() - start
        self.seconds[name] = self.seconds.get(name, 0.0) + inclusive - nested
        self.entries[name] = self.entries.get(name, 0) + 1
        if self._stack:
            self._stack[-1][2] += inclusive

    def total(self) -> float:
        return sum(self.seconds.values())


class _Part:
    __slots__ = ("name", "timer", "scope")

    def __init__(self, name: str, timer) -> None:
        self.name, self.timer = name, timer
        self.scope: AbstractContextManager[None] | None = None

    def __enter__(self) -> None:
        if launches.active() is not None:
            self.scope = launches.scope(self.name)
            self.scope.__enter__()
        if self.timer is not None:
            self.timer.enter(self.name)

    def __exit__(self, *exc) -> Literal[False]:
        if self.timer is not None:
            self.timer.leave()
        if self.scope is not None:
            self.scope.__exit__(*exc)
        return False


def part(name: str):
    """The context of one part of the step (a shared no-op unless a timer or a launch counter is installed)."""
    if _listener is None and launches.active() is None:
        return _NO_PART
    return _Part(name, _listener)


@contextmanager
def listening(listener) -> Iterator:
    """Tell ``listener`` (``enter(name)``, ``leave()``) of every part entered and left in the ``with`` block."""
    global _listener
    if _listener is not None:
        raise RuntimeError("a step-part listener is already installed")
    _listener = listener
    try:
        yield listener
    finally:
        _listener = None


@contextmanager
def timing(device: wp.Device | str | None) -> Iterator[RegionTimer]:
    """Install a :class:`RegionTimer` for the ``with`` block (steps run inside it are timed by part)."""
    with listening(RegionTimer(device)) as timer:
        yield timer


__all__ = ["PARTS", "RegionTimer", "listening", "part", "timing"]
