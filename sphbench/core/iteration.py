"""Device-resident convergence control for iterative pressure solvers.

One solve is: predict (kernel writing per-particle errors) -> reduce -> check, then
``while flag: body -> predict -> reduce -> check``. The loop runs through ``wp.capture_while``:
inside a CUDA graph the condition stays on the device (no host sync per iteration); outside a graph
Warp reads the one-int flag on the host, which is the only sync a convergence check needs.

Error sums accumulate in float64 (physics.md 3.4) from strided per-thread partial sums, so a few
thousand atomics replace one per particle.
"""

from __future__ import annotations

from collections.abc import Callable

import warp as wp

REDUCE_THREADS = 1024


@wp.kernel
def sum_strided_kernel(values: wp.array(dtype=float), n: int, stride: int, out: wp.array(dtype=wp.float64)):
    t = wp.tid()
    s = wp.float64(0.0)
    i = t
    while i < n:
        s += wp.float64(values[i])
        i += stride
    wp.atomic_add(out, 0, s)


@wp.kernel
def check_convergence_kernel(
    err_sum: wp.array(dtype=wp.float64),
    inv_n: wp.float64,
    tolerance: wp.float64,
    min_iterations: int,
    max_iterations: int,
    iterations: wp.array(dtype=wp.int32),
    flag: wp.array(dtype=wp.int32),
    final_error: wp.array(dtype=wp.float64),
):
    """flag = 0 once (l >= l_min and err <= eta) or l >= l_max; otherwise count one more iteration."""
    err = err_sum[0] * inv_n
    final_error[0] = err
    it = iterations[0]
    if (it >= min_iterations and err <= tolerance) or it >= max_iterations:
        flag[0] = 0
    else:
        flag[0] = 1
        iterations[0] = it + 1


@wp.kernel
def count_and_check_kernel(
    err_sum: wp.array(dtype=wp.float64),
    inv_n: wp.float64,
    tolerance: wp.float64,
    min_iterations: int,
    max_iterations: int,
    iterations: wp.array(dtype=wp.int32),
    flag: wp.array(dtype=wp.int32),
    final_error: wp.array(dtype=wp.float64),
):
    """After a sweep: count it, then flag = 0 once (l >= l_min and err <= eta) or l >= l_max."""
    err = err_sum[0] * inv_n
    final_error[0] = err
    it = iterations[0] + 1
    iterations[0] = it
    if (it >= min_iterations and err <= tolerance) or it >= max_iterations:
        flag[0] = 0
    else:
        flag[0] = 1


def launch_sum(values: wp.array, n: int, out: wp.array, device) -> None:
    """out[0] += sum(values[:n]) in float64 (out must be zeroed by the caller)."""
    threads = max(1, min(n, REDUCE_THREADS))
    wp.launch(sum_strided_kernel, threads, inputs=[values, n, threads], outputs=[out], device=device)


class ConvergenceLoop:
    """Scratch arrays and the loop of one iterative solve (density or divergence).

    Attributes:
        error: per-particle error contributions written by the predict kernel [-].
        iterations: iterations done in the last solve (device int).
        final_error: mean error after the last solve [-].
    """

    def __init__(self, n: int, tolerance: float, min_iterations: int, max_iterations: int, device) -> None:
        self.n = n
        self.device = device
        self.tolerance = float(tolerance)
        self.min_iterations = int(min_iterations)
        self.max_iterations = int(max_iterations)
        self.error = wp.zeros(n, dtype=float, device=device)
        self.err_sum = wp.zeros(1, dtype=wp.float64, device=device)
        self.iterations = wp.zeros(1, dtype=wp.int32, device=device)
        self.flag = wp.zeros(1, dtype=wp.int32, device=device)
        self.final_error = wp.zeros(1, dtype=wp.float64, device=device)

    def _measure(self, predict: Callable[[], None]) -> None:
        predict()
        self.err_sum.zero_()
        launch_sum(self.error, self.n, self.err_sum, self.device)
        wp.launch(
            check_convergence_kernel,
            1,
            inputs=[self.err_sum, wp.float64(1.0 / self.n), wp.float64(self.tolerance),
                    self.min_iterations, self.max_iterations, self.iterations],
            outputs=[self.flag, self.final_error],
            device=self.device,
        )

    def run(self, predict: Callable[[], None], correct: Callable[[], None]) -> None:
        """Predict-correct form (DFSPH's kappa formulation, Bender & Koschier 2017, Alg. 2 and 3):
        ``predict`` writes ``error`` and the unknowns of the current state, ``correct`` applies them. The
        count is the number of corrections."""
        self.iterations.zero_()
        self._measure(predict)

        def body() -> None:
            correct()
            self._measure(predict)

        wp.capture_while(self.flag, body)

    def run_sweeps(self, first: Callable[[], None], later: Callable[[], None]) -> None:
        """Do-while form of a Jacobi solve: every sweep updates the unknowns and writes the error of the
        iterate it started from; the loop stops after at least ``min_iterations`` sweeps once that error
        is within the tolerance, or after ``max_iterations`` sweeps. The count is the number of sweeps.
        ``first`` is the first sweep, ``later`` every further one."""
        self.iterations.zero_()
        first()
        self._measure_sweep()
        wp.capture_while(self.flag, self._later_body, later=later)

    def _later_body(self, later: Callable[[], None]) -> None:
        later()
        self._measure_sweep()

    def _measure_sweep(self) -> None:
        self.err_sum.zero_()
        launch_sum(self.error, self.n, self.err_sum, self.device)
        wp.launch(
            count_and_check_kernel,
            1,
            inputs=[self.err_sum, wp.float64(1.0 / self.n), wp.float64(self.tolerance),
                    self.min_iterations, self.max_iterations, self.iterations],
            outputs=[self.flag, self.final_error],
            device=self.device,
        )


@wp.kernel
def record_solve_kernel(
    iterations: wp.array(dtype=wp.int32),
    final_error: wp.array(dtype=wp.float64),
    offset: int,
    stats: wp.array(dtype=wp.float64),
):
    """Copy one solve's iteration count and final error into a solver's per-step stats row."""
    stats[offset] = wp.float64(iterations[0])
    stats[offset + 1] = final_error[0]


def record_solve(loop: ConvergenceLoop, stats: wp.array, offset: int) -> None:
    wp.launch(record_solve_kernel, 1, inputs=[loop.iterations, loop.final_error, offset], outputs=[stats],
              device=loop.device)
