"""Metrics on hand-made data with known answers."""

import numpy as np
import pytest
from scipy.stats import wasserstein_distance

from sphbench.metrics.bulk import percentile_std, time_histogram, wasserstein_to_uniform
from sphbench.metrics.planar import average_kinetic_energy, mean_std, relative_height, tangential_displacement


def test_planar_metrics():
    # two particles: one drifts 0.03 m in x per frame, one stays; heights 0.1 and 0.3 with a bob
    frames = 4
    pos = np.zeros((frames, 2, 3))
    pos[:, 0, 0] = 0.03 * np.arange(frames)
    pos[:, 0, 2] = 0.1
    pos[:, 1, 2] = 0.3 + np.array([0.0, 0.02, 0.0, -0.02])
    d = tangential_displacement(pos)
    np.testing.assert_allclose(d, 0.5 * 0.03 * np.arange(frames))
    h = relative_height(pos)
    np.testing.assert_allclose(h, [0.0, 0.01, 0.0, -0.01], atol=1e-12)
    vel = np.zeros((frames, 2, 3))
    vel[:, 0, 0] = 2.0
    np.testing.assert_allclose(average_kinetic_energy(vel, mass=1.0), 1.0)  # (0.5*1*4 + 0)/2
    mu, sd = mean_std(np.array([1.0, 3.0]))
    assert (mu, sd) == (2.0, 1.0)


def test_wasserstein_to_uniform_known_values():
    p_max = 1000.0
    # all mass at 0: W1 = int_0^1 u p_max du = p_max / 2, W2 = p_max / sqrt(3)
    assert wasserstein_to_uniform(np.zeros(50), p_max, 1) == pytest.approx(p_max / 2)
    assert wasserstein_to_uniform(np.zeros(50), p_max, 2) == pytest.approx(p_max / np.sqrt(3))
    # the exact quantile midpoints of the ideal distribution are close to it: W1 = p_max / (4 N)
    n = 200
    mid = (np.arange(n) + 0.5) / n * p_max
    assert wasserstein_to_uniform(mid, p_max, 1) == pytest.approx(p_max / (4 * n))


def test_wasserstein_matches_scipy_for_order_one():
    rng = np.random.default_rng(0)
    samples = rng.uniform(0, 1500.0, size=300) ** 1.1
    ideal = (np.arange(200000) + 0.5) / 200000 * 1200.0
    assert wasserstein_to_uniform(samples, 1200.0, 1) == pytest.approx(wasserstein_distance(samples, ideal), rel=1e-3)


def test_percentile_std_and_histograms():
    values = np.array([[0.0, 1.0, 2.0, 100.0], [0.0, 1.0, 2.0, 100.0], [5.0, 5.0, 5.0, 5.0]])
    mask = np.array([[True, True, True, False]] * 3)
    sigma, series = percentile_std(values, mask, q=100)
    np.testing.assert_allclose(series, [2.0, 2.0, 5.0])
    assert sigma == pytest.approx(np.std([2.0, 2.0, 5.0]))
    none = np.zeros_like(mask)
    s2, series2 = percentile_std(values, none)
    assert np.isnan(s2) and np.all(np.isnan(series2))
    hist = time_histogram(values, np.array([0.0, 1.5, 10.0]), mask)
    np.testing.assert_allclose(hist, [[2 / 3, 1 / 3], [2 / 3, 1 / 3], [0.0, 1.0]])
