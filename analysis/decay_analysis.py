"""What a decay record shows by itself: its amplitude envelope and its backbone curve.

Arrays in SI: ``t`` in s, ``z`` in m about the equilibrium (subtract ``z_eq`` first).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Envelope:
    """Amplitude at each extremum: ``t`` (s) of the peak, ``amplitude`` (m, positive)."""

    t: np.ndarray
    amplitude: np.ndarray


@dataclass(frozen=True)
class Backbone:
    """Oscillation frequency against amplitude, one point per cycle (Hz against m)."""

    amplitude: np.ndarray
    frequency: np.ndarray
    t: np.ndarray
    """Start of each cycle (s)."""


def envelope(t: np.ndarray, z: np.ndarray) -> Envelope:
    """Peaks and troughs of an oscillating record (three-point extrema, noise-tolerant enough for
    a decay sampled far above its frequency: each half cycle contributes its largest sample)."""
    t, z = np.asarray(t, float), np.asarray(z, float)
    sign = np.signbit(z)
    change = np.flatnonzero(sign[1:] != sign[:-1]) + 1  # starts of half cycles
    bounds = np.concatenate([[0], change, [z.size]])
    times, amps = [], []
    for a, b in itertools.pairwise(bounds):
        if b - a < 3:  # a noise crossing, not a half cycle
            continue
        k = a + int(np.argmax(np.abs(z[a:b])))
        times.append(t[k])
        amps.append(abs(z[k]))
    return Envelope(np.array(times), np.array(amps))


def backbone(t: np.ndarray, z: np.ndarray, min_amplitude: float = 0.0) -> Backbone:
    """Frequency of each full cycle (between upward zero crossings, interpolated) against its
    amplitude (the mean of its largest positive and negative excursion)."""
    t, z = np.asarray(t, float), np.asarray(z, float)
    k = np.flatnonzero((z[:-1] < 0.0) & (z[1:] >= 0.0))
    crossings = t[k] - z[k] * (t[k + 1] - t[k]) / (z[k + 1] - z[k])
    amps, freqs, starts = [], [], []
    for i in range(len(k) - 1):
        segment = z[k[i] + 1: k[i + 1] + 1]
        amplitude = 0.5 * (segment.max() - segment.min())
        period = crossings[i + 1] - crossings[i]
        if amplitude >= min_amplitude and period > 0:
            amps.append(amplitude)
            freqs.append(1.0 / period)
            starts.append(crossings[i])
    return Backbone(np.array(amps), np.array(freqs), np.array(starts))
