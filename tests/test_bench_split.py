"""The GPU time split of benchmarks/bench_step.py: markers cut Warp's activity timing into step parts.

Warp's activity timing records CUDA work only, so these tests feed the attribution recorded
timing results of a known shape; the markers and the host-side part sequence are the real ones."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_step  # noqa: E402


def _result(name: str, ms: float) -> types.SimpleNamespace:
    return types.SimpleNamespace(name=name, elapsed=ms)


MARK = "forward kernel phase_marker_kernel_1a2b"


def test_nested_parts_get_their_own_time_and_the_outer_part_resumes():
    tracker = bench_step.KernelPhaseTracker("cpu")
    inner = tracker.wrap("boundary", lambda: None)
    outer = tracker.wrap("solver", lambda: inner())
    outer()
    # markers: enter solver, enter boundary, leave boundary (solver again), leave solver (other)
    assert tracker.sequence == ["solver", "boundary", "solver", "other"]
    results = [
        _result("k0", 0.5),
        _result(MARK, 0.01),
        _result("s1", 1.0),
        _result(MARK, 0.01),
        _result("b1", 2.0),
        _result("b2", 3.0),
        _result(MARK, 0.01),
        _result("s2", 4.0),
        _result(MARK, 0.01),
        _result("integrate", 8.0),
    ]
    totals = bench_step.split_by_markers(results, tracker.sequence, marker="phase_marker_kernel")
    assert totals == {"other": 8.5, "solver": 5.0, "boundary": 5.0}


def test_a_lost_marker_is_an_error_not_a_silent_misattribution():
    with pytest.raises(ValueError, match="missing"):
        bench_step.split_by_markers([_result(MARK, 0.0)], ["solver", "other"])
    with pytest.raises(ValueError, match="more markers"):
        bench_step.split_by_markers([_result(MARK, 0.0), _result(MARK, 0.0)], ["solver"])


def test_marker_kernel_launches_on_the_cpu_device():
    tracker = bench_step.KernelPhaseTracker("cpu")
    tracker.wrap("neighbors", lambda: None)()
    wp.synchronize_device("cpu")
    assert int(tracker._tag.numpy()[0]) == 2
