"""Counting the device operations a step issues, at the launch point, on any device (Warp's CPU device included).

While a :class:`LaunchCounter` is installed (:func:`counting`), ``warp.launch`` and ``warp.launch_tiled`` (kernel
launches), ``warp.array.zero_`` / ``fill_`` (memsets), ``warp.copy`` (copies) and ``warp.HashGrid.build`` (a
native build, itself a few device kernels) go through thin wrappers that count each call, attributed to the
scopes open at that moment (:func:`scope`). Nothing is wrapped while no counter is installed, so the count costs
nothing when it is off; the code that marks scopes tests one module global (:func:`active`) first.

What is counted is what the host *issues*: inside a graph capture the loop bodies of ``wp.capture_while`` are
recorded once, however often the graph later runs them. :class:`LoopCount` keeps, per iterative solve, the
operations of one loop-body execution (a checked sweep) so that a captured step's count can be scaled to the
iterations it ran (:func:`per_step`).
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import warp as wp

#: the kinds of operation counted
KINDS = ("kernels", "memsets", "copies", "builds")
#: set to 1 to count every run's launches (sphbench bench sets it for its runs)
ENV = "SPHBENCH_COUNT_LAUNCHES"

_active: LaunchCounter | None = None


@dataclass
class LaunchCounter:
    """Counts by kind, by kernel name and by open scope (a scope's count includes its nested scopes')."""

    total: Counter = field(default_factory=Counter)
    by_kernel: Counter = field(default_factory=Counter)
    by_scope: dict[str, Counter] = field(default_factory=dict)
    #: per iterative solve (its ConvergenceLoop's name), the loop structure as counted
    loops: dict[str, LoopCount] = field(default_factory=dict)
    _open: list[str] = field(default_factory=list)

    def add(self, kind: str, name: str = "") -> None:
        self.total[kind] += 1
        if kind == "kernels":
            self.by_kernel[name] += 1
        for s in self._open:
            self.by_scope.setdefault(s, Counter())[kind] += 1

    def kernels(self, scope_name: str | None = None) -> int:
        """Kernel launches in all, or within one scope."""
        c = self.total if scope_name is None else self.by_scope.get(scope_name, Counter())
        return int(c["kernels"])

    def snapshot(self) -> dict[str, int]:
        return {k: int(self.total[k]) for k in KINDS}


def active() -> LaunchCounter | None:
    """The installed counter, or None (the usual case: then nothing is counted)."""
    return _active


def enabled_by_env() -> bool:
    return os.environ.get(ENV, "") not in ("", "0")


def _kernel_name(kernel) -> str:
    return getattr(kernel, "key", None) or getattr(kernel, "__name__", None) or type(kernel).__name__


def _patch_methods(zero_: Callable, fill_: Callable, build: Callable) -> None:
    """Set ``warp.array.zero_`` / ``fill_`` and ``warp.HashGrid.build`` (by setattr: deliberate patches of class
    methods, which the type checker refuses as plain assignments)."""
    for owner, name, method in ((wp.array, "zero_", zero_), (wp.array, "fill_", fill_), (wp.HashGrid, "build", build)):
        setattr(owner, name, method)


@contextmanager
def counting(counter: LaunchCounter | None = None) -> Iterator[LaunchCounter]:
    """Install ``counter`` (a new one by default) for the ``with`` block: the wrapped Warp entry points count
    into it. Nested use reuses the installed counter."""
    global _active
    if _active is not None:
        yield _active
        return
    c = counter if counter is not None else LaunchCounter()
    originals = {"launch": wp.launch, "launch_tiled": wp.launch_tiled, "copy": wp.copy}
    zero_, fill_, build = wp.array.zero_, wp.array.fill_, wp.HashGrid.build

    def launch(kernel, *args, **kwargs):
        c.add("kernels", _kernel_name(kernel))
        return originals["launch"](kernel, *args, **kwargs)

    def launch_tiled(kernel, *args, **kwargs):
        c.add("kernels", _kernel_name(kernel))
        return originals["launch_tiled"](kernel, *args, **kwargs)

    def copy(*args, **kwargs):
        c.add("copies")
        return originals["copy"](*args, **kwargs)

    def counted_zero(self):
        c.add("memsets")
        return zero_(self)

    def counted_fill(self, value):
        c.add("memsets")
        return fill_(self, value)

    def counted_build(self, *args, **kwargs):
        c.add("builds")
        return build(self, *args, **kwargs)

    wp.launch, wp.launch_tiled, wp.copy = launch, launch_tiled, copy
    _patch_methods(counted_zero, counted_fill, counted_build)
    _active = c
    try:
        yield c
    finally:
        _active = None
        wp.launch, wp.launch_tiled, wp.copy = originals["launch"], originals["launch_tiled"], originals["copy"]
        _patch_methods(zero_, fill_, build)


@contextmanager
def scope(name: str) -> Iterator[None]:
    """Attribute what is issued inside to ``name`` (callers test :func:`active` first where cost matters)."""
    c = _active
    if c is None:
        yield
        return
    c._open.append(name)
    try:
        yield
    finally:
        c._open.pop()


@dataclass
class LoopCount:
    """One iterative solve's loop structure as counted: ``prelude`` sweeps run before the loop's first
    condition test (no loop body), ``body`` operations per loop-body execution (one checked sweep), how many
    loop-body executions were issued (``issued``: once per capture, once per executed body eagerly), and
    ``sweep`` the operations of the last prelude sweep with its check where that sweep is a later one (the
    same work as a loop body: the per-sweep count where no body ran)."""

    prelude: int = 0
    body: dict[str, int] = field(default_factory=dict)
    issued: int = 0
    sweep: dict[str, int] = field(default_factory=dict)

    def per_sweep(self) -> dict[str, int]:
        return self.body or self.sweep

    def body_kernels(self) -> int:
        return int(self.per_sweep().get("kernels", 0))


def per_step(
    issued_per_step: dict[str, float], loops: dict[str, LoopCount], iterations: dict[str, float], steps_issued: float
) -> dict[str, float]:
    """Operations per step of a run whose steps issued ``issued_per_step`` (per kind, averaged over the
    issued steps), scaled from the loop bodies issued to the loop bodies a step ran: a solve with mean
    ``iterations[solve]`` sweeps runs ``iterations - prelude`` loop bodies per step. Eagerly the two agree."""
    out = dict(issued_per_step)
    for solve, loop in loops.items():
        if solve not in iterations:
            continue
        ran = max(0.0, iterations[solve] - loop.prelude)
        issued = loop.issued / max(steps_issued, 1.0)
        for kind, n in loop.per_sweep().items():
            out[kind] = out.get(kind, 0.0) + n * (ran - issued)
    return out


def summary(counter: LaunchCounter, steps_counted: int, iterations: dict[str, float], captured: bool) -> dict:
    """What a simulation's counted steps issued, per step: ``per_step`` operations by kind (scaled to the
    sweeps the steps ran, :func:`per_step`), ``kernels_per_sweep`` of each solve's loop body (one checked
    sweep: what every sweep beyond the minimum costs), the sweeps before each loop's first test and the
    kernels each part of the step issued (sphbench.core.regions; as issued, not scaled)."""
    steps = max(int(steps_counted), 1)
    issued = {k: v / steps for k, v in counter.snapshot().items()}
    return {
        "per_step": per_step(issued, counter.loops, iterations, steps),
        "kernels_per_sweep": {k: loop.body_kernels() for k, loop in counter.loops.items()},
        "prelude_sweeps": {k: loop.prelude for k, loop in counter.loops.items()},
        "issued_kernels_by_part": {name: c["kernels"] / steps for name, c in counter.by_scope.items()},
        "counted": "one captured step (loop bodies scaled to the sweeps run)"
        if captured
        else f"{steps_counted} eager step(s)",
    }


__all__ = [
    "ENV",
    "KINDS",
    "LaunchCounter",
    "LoopCount",
    "active",
    "counting",
    "enabled_by_env",
    "per_step",
    "scope",
    "summary",
]
