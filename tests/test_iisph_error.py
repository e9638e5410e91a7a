"""IISPH's stopping errors. SPlisHSPlasH's IISPH evaluates the predicted density with the updated
pressure in the diagonal term and the previous iterate elsewhere, which reads (1 - omega) times the
iterate's signed residual: ``error = "splishsplash"`` must be exactly that, at any omega."""

import numpy as np
import pytest
from sphbench_iisph import IISPHSolver

from conftest import filled_column, make_sim
from sphbench.config import PhysicsConfig
from sphbench_boundaries.pm import PressureMirroring

STEPS = 20


def _errors_of_one_sweep(error: str, omega: float) -> np.ndarray:
    """The per-step error of a single sweep per step: the update does not depend on the stopping error, so
    runs that differ only in ``error`` follow the same trajectory."""
    scene, _ = filled_column(4, 8, PhysicsConfig())
    solver = IISPHSolver(IISPHSolver.Config(error=error, omega=omega, min_iterations=1, max_iterations=1))
    sim = make_sim(scene, solver, PressureMirroring(), graph="off", log_interval=STEPS)
    sim.step(STEPS)
    log = dict(zip(sim.log_names, sim.read_log(STEPS)[:, 0, :].T, strict=True))
    np.testing.assert_array_equal(log["density_iterations"], 1)
    return log["density_error"]


@pytest.mark.parametrize("omega", [0.5, 0.7])
def test_splishsplash_error_is_the_signed_error_times_one_minus_omega(omega):
    signed = _errors_of_one_sweep("signed_pressurized", omega)
    spl = _errors_of_one_sweep("splishsplash", omega)
    assert np.abs(signed).max() > 1e-5  # the column is compressed: the sweeps see a real residual
    np.testing.assert_allclose(spl, (1.0 - omega) * signed, rtol=1e-5, atol=1e-12)
