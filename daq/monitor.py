"""The idle monitor: a backend read into a live buffer without recording.

Between runs the operator watches every channel (live values, the pretension of the four corners)
and zeroes the lasers; the monitor reads the backend in a plain worker thread (no Qt) into the
same ``LiveBuffer`` that displays poll during a run. Nothing is written to disk.
"""

from __future__ import annotations

import contextlib
import math
import threading

import numpy as np

from daq.backend import Backend, DeviceInfo
from daq.channels import ChannelMap
from daq.errors import DaqError
from daq.live import LiveBuffer

MAX_MONITOR_SECONDS = 600.0


class Monitor:
    """``start()`` opens the backend and reads it in a thread until ``stop()``.

    ``device`` is set once the backend is open, ``error`` when it failed (the thread then ends);
    ``zero()`` takes the zero of the channels marked ``zero`` from the newest samples.
    """

    def __init__(self, backend: Backend, channels: ChannelMap, *, seconds: float = 10.0,
                 read_timeout_s: float = 5.0):
        if not 0.0 < seconds <= MAX_MONITOR_SECONDS:
            raise ValueError(
                f"monitor seconds {seconds!r}: must be in (0, {MAX_MONITOR_SECONDS:g}]")
        self.backend = backend
        self.channels = channels
        self.live = LiveBuffer(channels.names, max(1, math.ceil(seconds * channels.rate_hz)),
                               channels.rate_hz)
        self.read_timeout_s = read_timeout_s
        self.device: DeviceInfo | None = None
        self.error: DaqError | None = None
        self.zero_offsets: dict[str, float] = dict.fromkeys(channels.names, 0.0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="monitor", daemon=True)
        self._thread.start()

    def stop(self, timeout: float | None = 10.0) -> None:
        """Stop reading and release the hardware (waits for the thread at most ``timeout``)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def zero(self, seconds: float = 0.5) -> dict[str, float]:
        """Zero from the newest ``seconds`` of samples (the bench at rest); returns the offsets."""
        n = max(1, math.ceil(seconds * self.channels.rate_hz))
        _, data = self.live.latest(n)
        if data.shape[1] < n:
            raise ValueError(f"zero: {data.shape[1]} samples read so far, {n} needed "
                             f"({seconds:g} s at rest)")
        self.zero_offsets = self.channels.zero_offsets(data)
        return self.zero_offsets

    def latest(self, n: int) -> tuple[int, np.ndarray]:
        """Like ``LiveBuffer.latest``, minus the zero offsets."""
        first, data = self.live.latest(n)
        offsets = np.array([self.zero_offsets[name] for name in self.channels.names])
        return first, data - offsets[:, None]

    def _run(self) -> None:
        try:
            self.device = self.backend.open(self.channels)
            self.backend.start()
            while not self._stop.is_set():
                block = self.backend.read(self.read_timeout_s)
                self.live.append(block.first_index, block.data)
        except DaqError as err:
            self.error = err
        except Exception as err:  # a bug must end the monitor with a message, not silently
            self.error = DaqError(f"internal error: {type(err).__name__}: {err}")
        finally:
            for action in (self.backend.stop, self.backend.close):
                with contextlib.suppress(DaqError):
                    action()
