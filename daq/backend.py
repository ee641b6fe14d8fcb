"""The hardware-abstraction interface every backend implements (simulated bench, NI-DAQmx)."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from daq.channels import ChannelMap
from daq.variability import BenchTruth


class SyncMode(enum.Enum):
    SAMPLE_CLOCK = "sample_clock"
    """The 6363 runs on the 4330's exported sample clock."""
    START_TRIGGER = "start_trigger"
    """Both on their own clocks at the same rate, the 6363 started by the 4330's start trigger."""


@dataclass(frozen=True)
class Block:
    """Consecutive samples of every channel: ``data`` has shape (n_channels, n), SI units.

    ``first_index`` is the index of the first sample since the acquisition started, so that a
    reader can prove that no sample is missing between blocks.
    """

    first_index: int
    data: np.ndarray

    @property
    def n_samples(self) -> int:
        return int(self.data.shape[1])

    @property
    def end_index(self) -> int:
        return self.first_index + self.n_samples


@dataclass(frozen=True)
class DeviceInfo:
    """What a backend tells about the hardware it drives, written into every recording."""

    backend: str
    devices: dict[str, str] = field(default_factory=dict)
    """Device name -> product type (``PXI1Slot2`` -> ``PXIe-4330``)."""
    synchronisation: str = ""
    """How the modules share one timebase, in words."""
    details: dict[str, str] = field(default_factory=dict)
    sample_rate_hz: float | None = None
    """The sample rate the hardware reports (read back); None: the channel map's."""
    hardware: dict[str, dict[str, object]] = field(default_factory=dict)
    """Device name -> what it reports about itself (serial number, chassis, slot, ...)."""
    truth: BenchTruth | None = None
    """A simulated bench's drawn variability for this run (``daq.variability``), else None."""


@runtime_checkable
class Backend(Protocol):
    """A source of sample blocks. Used from one thread, in the order open, start, read..., stop,
    close. Errors are the typed ``daq.errors`` exceptions."""

    def open(self, channels: ChannelMap) -> DeviceInfo:
        """Configure the channels and the sample clock; nothing is acquired yet."""
        ...

    def start(self) -> None:
        """Start continuous acquisition; sample 0 is the first one after this call."""
        ...

    def read(self, timeout: float) -> Block:
        """The next block, waiting at most ``timeout`` seconds (DaqTimeoutError otherwise)."""
        ...

    def stop(self) -> None:
        """Stop acquiring; safe to call more than once."""
        ...

    def close(self) -> None:
        """Release the hardware; safe to call more than once."""
        ...
