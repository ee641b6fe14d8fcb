"""A min/max envelope of a whole run, built block by block, for drawing 20 minutes at once.

Each bin of ``bin_size`` samples keeps its minimum and maximum; the curve is the bins' min and
max interleaved, so a line through it covers every sample's excursion with 2 points per bin.
Preallocated for the longest run; adding a block touches only its bins.
"""

from __future__ import annotations

import math

import numpy as np

MAX_BINS = 20_000
"""Bins per curve at most: the bin size grows with the run's length to stay under it."""


class MinMaxEnvelope:
    """Envelope of ``n_channels`` rows over at most ``max_samples`` samples at ``rate_hz``."""

    def __init__(self, n_channels: int, max_samples: int, rate_hz: float, bin_size: int = 50):
        if n_channels < 1 or max_samples < 1 or bin_size < 1 or not rate_hz > 0:
            raise ValueError("envelope: channels, samples, bin size and rate must be positive")
        self.bin_size = max(bin_size, math.ceil(max_samples / MAX_BINS))
        self.rate_hz = rate_hz
        self.max_samples = max_samples
        n_bins = math.ceil(max_samples / self.bin_size)
        centres = (np.arange(n_bins) + 0.5) * self.bin_size / rate_hz
        self._x = np.repeat(centres, 2)
        self._y = np.full((n_channels, 2 * n_bins), np.nan)  # min, max, min, max, ...
        self._bins = 0

    @property
    def samples_covered(self) -> int:
        return min(self._bins * self.bin_size, self.max_samples)

    def add(self, first_index: int, data: np.ndarray) -> None:
        """Fold in samples ``first_index ..`` (shape (n_channels, n)); a skipped range stays a
        gap (NaN); samples beyond ``max_samples`` are dropped."""
        end = min(first_index + data.shape[1], self.max_samples)
        if end <= first_index:
            return
        data = data[:, : end - first_index]
        b0, b1 = first_index // self.bin_size, (end - 1) // self.bin_size + 1
        padded = np.full((data.shape[0], (b1 - b0) * self.bin_size), np.nan)
        offset = first_index - b0 * self.bin_size
        padded[:, offset:offset + data.shape[1]] = data
        bins = padded.reshape(data.shape[0], b1 - b0, self.bin_size)
        lo = self._y[:, 2 * b0:2 * b1:2]
        hi = self._y[:, 2 * b0 + 1:2 * b1:2]
        lo[...] = np.fmin(lo, np.fmin.reduce(bins, axis=2))
        hi[...] = np.fmax(hi, np.fmax.reduce(bins, axis=2))
        self._bins = max(self._bins, b1)

    def bounds(self, row: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bin centre times in s from sample 0, bin minima, bin maxima); views."""
        n = 2 * self._bins
        return self._x[:n:2], self._y[row, :n:2], self._y[row, 1:n:2]

    def curve(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """(time of each point in s from sample 0, value); views, valid until the next add."""
        n = 2 * self._bins
        return self._x[:n], self._y[row, :n]
