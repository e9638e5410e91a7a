"""Metrics of the planar experiments (no_motion_single / no_motion_sheet; Akhunov et al. 2023, section 5.1)."""

from __future__ import annotations

import numpy as np


def tangential_displacement(positions: np.ndarray) -> np.ndarray:
    """D_rel(t) = mean_i |p_i^xy(t) - p_i^xy(0)| [m]; positions (frame, particle, 3), frame 0 = reference."""
    d = positions[:, :, :2] - positions[:1, :, :2]
    return np.linalg.norm(d, axis=2).mean(axis=1)


def relative_height(positions: np.ndarray) -> np.ndarray:
    """H_rel(t) = mean_i p_i^z(t) - z0, z0 = mean height over all particles and frames [m]."""
    z = positions[:, :, 2]
    return z.mean(axis=1) - z.mean()


def average_kinetic_energy(velocities: np.ndarray, mass: float) -> np.ndarray:
    """E_avg(t) = mean_i m |v_i(t)|^2 / 2 [J]; velocities (frame, particle, 3)."""
    return 0.5 * mass * (velocities**2).sum(axis=2).mean(axis=1)


def mean_std(series: np.ndarray) -> tuple[float, float]:
    """Mean and (population) standard deviation over time."""
    s = np.asarray(series, dtype=np.float64)
    return float(s.mean()), float(s.std())
