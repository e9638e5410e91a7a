"""Task functions for the executor tests that must be importable in spawned worker processes."""

from __future__ import annotations

import os

import sphbench.sweeps.executor as executor


def _die(*args):
    os._exit(3)


def crash_in_pm_runs(task_id: int, runs: list, redo: bool, batch: bool):
    """The executor's task, except that a worker computing a PM run dies in it (like a segfault)."""
    if any(r.boundary_cls.name == "pm" for r in runs):
        executor._run_task = _die  # this worker process dies inside the task, after marking it as its own
    return executor.run_task(task_id, runs, redo, batch)  # the real one: the parent patched only its own copy
