"""Small measurement helpers for tests, independent of the code under test."""

import numpy as np


def upward_zero_crossings(t: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Times (s) where z crosses zero going up, by linear interpolation."""
    k = np.flatnonzero((z[:-1] < 0.0) & (z[1:] >= 0.0))
    return t[k] - z[k] * (t[k + 1] - t[k]) / (z[k + 1] - z[k])


def mean_period(t: np.ndarray, z: np.ndarray) -> float:
    crossings = upward_zero_crossings(t, z)
    return float(np.mean(np.diff(crossings)))
