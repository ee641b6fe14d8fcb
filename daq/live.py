"""The live buffer that displays poll: preallocated, channel-major, lock-guarded.

The acquisition thread appends blocks; a GUI timer calls ``latest`` at 20-30 Hz.
No Qt here and no signal per block (see ../shared/gui-notes.md for the measured reasons).
"""

from __future__ import annotations

import threading

import numpy as np


class LiveBuffer:
    """The most recent ``capacity`` samples of every channel, shape (n_channels, capacity)."""

    def __init__(self, channel_names: tuple[str, ...], capacity: int, rate_hz: float):
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.channel_names = channel_names
        self.rate_hz = rate_hz
        self._data = np.full((len(channel_names), capacity), np.nan)
        self._lock = threading.Lock()
        self._written = 0  # samples ever written; the newest is at (written - 1) % capacity

    @property
    def capacity(self) -> int:
        return self._data.shape[1]

    @property
    def samples_written(self) -> int:
        with self._lock:
            return self._written

    def append(self, first_index: int, data: np.ndarray) -> None:
        """Copy a block in (called by the acquisition thread)."""
        n = data.shape[1]
        cap = self.capacity
        if n > cap:
            data, first_index, n = data[:, -cap:], first_index + n - cap, cap
        with self._lock:
            start = first_index % cap
            head = min(n, cap - start)
            self._data[:, start:start + head] = data[:, :head]
            self._data[:, :n - head] = data[:, head:]
            self._written = first_index + n

    def since(self, index: int) -> tuple[int, np.ndarray]:
        """(index of the first returned sample, copy of every sample from ``index`` on); starts
        at the oldest sample kept when ``index`` is older (the caller sees the gap)."""
        with self._lock:
            end = self._written
            first = min(end, max(index, end - self.capacity, 0))
            idx = np.arange(first, end) % self.capacity
            return first, self._data[:, idx].copy()

    def latest(self, n: int) -> tuple[int, np.ndarray]:
        """(index of the first returned sample, copy of the newest ``n`` samples in time order)."""
        with self._lock:
            n = min(n, self._written, self.capacity)
            end = self._written
            cap = self.capacity
            idx = np.arange(end - n, end) % cap
            return end - n, self._data[:, idx].copy()
