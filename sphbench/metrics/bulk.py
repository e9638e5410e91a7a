"""Metrics of the bulk experiments (no_motion_bulk; Akhunov et al. 2023, section 5.1)."""

from __future__ import annotations

import numpy as np


def percentile_std(values: np.ndarray, mask: np.ndarray | None = None, q: float = 95.0) -> tuple[float, np.ndarray]:
    """Standard deviation over time of the per-frame q-th percentile of ``values`` (frame, particle),
    restricted per frame to ``mask``; frames where the mask selects nobody are skipped.
    Returns (sigma, per-frame percentile series with NaN for skipped frames)."""
    values = np.asarray(values, dtype=np.float64)
    series = np.full(values.shape[0], np.nan)
    for f in range(values.shape[0]):
        row = values[f] if mask is None else values[f][mask[f]]
        if row.size:
            series[f] = np.percentile(row, q)
    valid = series[np.isfinite(series)]
    return (float(valid.std()) if valid.size else float("nan")), series


def wasserstein_to_uniform(samples: np.ndarray, upper: float, order: int = 1) -> float:
    """Exact order-p Wasserstein distance between the empirical distribution of ``samples`` and the
    uniform distribution on [0, upper]:  W_p = (int_0^1 |Q_emp(u) - u upper|^p du)^(1/p).

    Q_emp is a step function (the k-th sorted sample on [k/N, (k+1)/N]), so every piece integrates in
    closed form. For p = 1 this is what ``scipy.stats.wasserstein_distance`` computes against a
    uniform sample in the limit of many samples.
    """
    x = np.sort(np.asarray(samples, dtype=np.float64).ravel())
    n = x.size
    if n == 0:
        return float("nan")
    c = float(upper)
    u0 = np.arange(n) / n
    u1 = (np.arange(n) + 1) / n

    # int_{u0}^{u1} |x - c u|^p du = (F(x - c u0) - F(x - c u1)) / c with F(s) = sign(s)|s|^(p+1)/(p+1)
    def antiderivative(s: np.ndarray) -> np.ndarray:
        return np.sign(s) * np.abs(s) ** (order + 1) / (order + 1)

    total = ((antiderivative(x - c * u0) - antiderivative(x - c * u1)) / c).sum()
    return float(total ** (1.0 / order))


def time_histogram(values: np.ndarray, edges: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Per-frame histograms (frame, bin) of ``values`` (frame, particle), as fractions of the selected
    particles of each frame (the data of a 2D time x value histogram)."""
    values = np.asarray(values, dtype=np.float64)
    out = np.zeros((values.shape[0], edges.size - 1))
    for f in range(values.shape[0]):
        row = values[f] if mask is None else values[f][mask[f]]
        if row.size:
            counts, _ = np.histogram(np.clip(row, edges[0], edges[-1]), bins=edges)
            out[f] = counts / row.size
    return out
