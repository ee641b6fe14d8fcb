"""Small measurement helpers for tests, independent of the code under test."""

import numpy as np


def upward_zero_crossings(t: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Times (s) where z crosses zero going up, by linear interpolation."""
    k = np.flatnonzero((z[:-1] < 0.0) & (z[1:] >= 0.0))
    return t[k] - z[k] * (t[k + 1] - t[k]) / (z[k + 1] - z[k])


def mean_period(t: np.ndarray, z: np.ndarray) -> float:
    crossings = upward_zero_crossings(t, z)
    return float(np.mean(np.diff(crossings)))


def ready_to_start(qtbot, window, timeout: int = 15000) -> None:
    """Once the idle monitor reads, zero the lasers (Zero lasers) and wait until the window's
    pre-run checklist is green but for the calibration (the bench judged at rest), as an
    operator does before Start. A stale calibration (an NI bench file never calibrated) stays
    red: such a test ticks "start anyway" itself."""
    bench = window.bench
    qtbot.waitUntil(lambda: bench.monitor is not None and bench.monitor.device is not None
                    and bench.monitor.live.samples_written > 300, timeout=timeout)
    bench.zero_button.click()
    qtbot.waitUntil(lambda: all(i.name == "calibration" for i in window.checklist().failed),
                    timeout=timeout)
