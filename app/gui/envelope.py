"""A min/max envelope of a whole run, built block by block, for drawing 20 minutes at once.

Each bin of ``bin_size`` samples keeps its minimum and its maximum and when they happened; the
curve goes through each bin's two extremes in time order (the M4 idea without first and last):
a line through it covers every sample's excursion with 2 points per bin, looks like the signal
while bins are wider than pixels and like a solid band when they are narrower. Preallocated for
the longest run; adding a block touches only its bins.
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
        shape = (n_channels, n_bins)
        self._lo, self._hi = np.full(shape, np.nan), np.full(shape, np.nan)
        self._lo_at, self._hi_at = np.zeros(shape, np.int64), np.zeros(shape, np.int64)
        self._bins = 0

    @property
    def nbytes(self) -> int:
        """Memory of the preallocated bins."""
        return sum(a.nbytes for a in (self._lo, self._hi, self._lo_at, self._hi_at))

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
        bs = self.bin_size
        b0, b1 = first_index // bs, (end - 1) // bs + 1
        padded = np.full((data.shape[0], (b1 - b0) * bs), np.nan)
        offset = first_index - b0 * bs
        padded[:, offset:offset + data.shape[1]] = data
        bins = padded.reshape(data.shape[0], b1 - b0, bs)
        starts = (b0 + np.arange(b1 - b0)) * bs
        empty = np.isnan(bins)
        lo_at = starts + np.where(empty, np.inf, bins).argmin(axis=2)
        hi_at = starts + np.where(empty, -np.inf, bins).argmax(axis=2)
        lo, hi = np.fmin.reduce(bins, axis=2), np.fmax.reduce(bins, axis=2)
        old_lo, old_hi = self._lo[:, b0:b1], self._hi[:, b0:b1]
        new_lo = ~(old_lo <= lo)  # also where the bin was empty (NaN)
        new_hi = ~(old_hi >= hi)
        self._lo_at[:, b0:b1] = np.where(new_lo, lo_at, self._lo_at[:, b0:b1])
        self._hi_at[:, b0:b1] = np.where(new_hi, hi_at, self._hi_at[:, b0:b1])
        old_lo[...] = np.where(new_lo, lo, old_lo)
        old_hi[...] = np.where(new_hi, hi, old_hi)
        self._bins = max(self._bins, b1)

    def curve(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """(time of each point in s from sample 0, value): each bin's two extremes in time
        order, 2 points per bin."""
        n = self._bins
        lo, hi = self._lo[row, :n], self._hi[row, :n]
        lo_at, hi_at = self._lo_at[row, :n], self._hi_at[row, :n]
        low_first = lo_at <= hi_at
        x = np.empty(2 * n)
        y = np.empty(2 * n)
        x[0::2] = np.where(low_first, lo_at, hi_at)
        x[1::2] = np.where(low_first, hi_at, lo_at)
        y[0::2] = np.where(low_first, lo, hi)
        y[1::2] = np.where(low_first, hi, lo)
        gap = np.repeat(np.isnan(lo), 2)  # an empty bin: no time either
        x = x / self.rate_hz
        x[gap] = np.nan
        return x, y
