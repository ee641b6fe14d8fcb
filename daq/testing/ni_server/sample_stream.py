"""The running simulated hardware: one bench for all tasks, its generated samples kept until
every running task has read them, each task served its own rows at its own position."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection, Iterable

import numpy as np
from nidaqmx.constants import OverwriteMode
from nidaqmx.error_codes import DAQmxErrors

from daq.backend import Backend
from daq.channels import ChannelMap
from daq.errors import DaqError, DaqTimeoutError
from daq.testing.ni_server.tasks import DaqmxError, TaskState


def _clock() -> float:
    """The simulated hardware's time (s; tests patch it to jump ahead)."""
    return time.monotonic()


class SampleStream:
    """One acquisition: the bench, its samples not yet read by all, the first fault."""

    def __init__(self, bench: Backend, channels: ChannelMap, error: DaqmxError | None,
                 error_index: int | None, speed: float, owner: str):
        self.bench = bench
        self.channels = channels
        self.rows = {c.physical_channel.casefold(): i for i, c in enumerate(channels.channels)}
        self.data = np.empty((len(channels.channels), 0))
        self.base = 0
        self.error = error
        self.error_index = error_index
        self.speed = speed
        self.owner = owner
        """The clock master whose start started this acquisition."""
        self.started_at = _clock()

    @classmethod
    def start(cls, bench_factory: Callable[[], Backend], channel_map: ChannelMap,
              configured: Collection[str], read_error: tuple[int, int] | None,
              owner: str) -> SampleStream:
        """Open and start a fresh bench on the channels some task configured (casefolded
        physical names); ``read_error=(code, sample)`` fails every read reaching ``sample``."""
        # SimulatedBench needs z1 in its map: kept even when no task reads it
        specs = tuple(c for c in channel_map.channels
                      if c.physical_channel.casefold() in configured or c.name == "z1")
        channels = ChannelMap(specs, channel_map.rate_hz, channel_map.name, channel_map.source)
        bench = bench_factory()
        try:
            bench.open(channels)
            bench.start()
        except DaqError as err:
            bench.close()
            code = err.code or DAQmxErrors.INVALID_ATTRIBUTE_VALUE
            raise DaqmxError(code, err.message) from None
        error = index = None
        if read_error is not None:
            code, index = read_error
            message = f"simulated DAQmx error {code}, injected at sample {index}"
            error = DaqmxError(code, message, 0)
        return cls(bench, channels, error, index, float(getattr(bench, "speed", math.inf)),
                   owner)

    def close(self) -> None:
        self.bench.stop()
        self.bench.close()

    @property
    def end(self) -> int:
        return self.base + self.data.shape[1]

    def hardware_index(self) -> int:
        """Samples the hardware has acquired by now (generated ones at an unpaced bench)."""
        if not math.isfinite(self.speed):
            return self.end
        elapsed = (_clock() - self.started_at) * self.speed
        return max(self.end, math.floor(elapsed * self.channels.rate_hz))

    def check_lag(self, task: TaskState) -> None:
        """Fail a task that lags more than its buffer, the way its overwrite mode says."""
        lag = self.hardware_index() - task.position
        if lag <= task.buffer_size:
            return
        if task.overwrite == OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value:
            task.error = DaqmxError(
                DAQmxErrors.ACQ_STOPPED_TO_PREVENT_INPUT_BUFFER_OVERWRITE,
                f"Acquisition has stopped to prevent an input buffer overwrite: task "
                f"{task.name} is {lag} samples behind, more than its buffer of "
                f"{task.buffer_size} (simulated)", 0)
        else:
            task.error = DaqmxError(
                DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE,
                f"Attempted to read samples that are no longer available: task {task.name} "
                f"is {lag} samples behind, more than its buffer of {task.buffer_size} "
                "(simulated)", 0)
        raise task.error

    def take(self, task: TaskState, n: int, deadline: float) -> np.ndarray:
        """The bench's next ``n`` samples of ``task``'s channels (one row each), generating
        blocks until ``deadline`` (monotonic s); advances the task's position."""
        end = task.position + n
        while self.end < end or (self.error_index is not None and self.error_index < end):
            if self.error is not None and self.error_index is not None and self.error_index < end:
                raise self.error
            try:
                block = self.bench.read(max(0.0, deadline - time.monotonic()))
            except DaqTimeoutError as err:
                raise DaqmxError(err.code or DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE, err.message,
                                 0) from None
            except DaqError as err:
                code = err.code if err.code is not None else DAQmxErrors.UNKNOWN
                at = self.end if err.sample_index is None else min(err.sample_index, self.end)
                self._fail_at(at, DaqmxError(code, err.message, 0))
                continue
            if block.first_index != self.end:
                raise RuntimeError(f"bench block starts at {block.first_index}, "
                                   f"expected {self.end}")
            self.data = np.concatenate([self.data, block.data], axis=1)
        rows = [self.rows[c.spec.physical_channel.casefold()] for c in task.channels]
        start = task.position - self.base
        task.position = end
        return self.data[rows, start:start + n]

    def discard(self, positions: Iterable[int]) -> None:
        """Drop the samples every running task has read (``positions``: their read
        positions)."""
        keep_from = min(min(positions, default=self.end), self.end)
        if keep_from > self.base:
            self.data = self.data[:, keep_from - self.base:]
            self.base = keep_from

    def _fail_at(self, index: int, fault: DaqmxError) -> None:
        if self.error_index is None or index < self.error_index:
            self.error, self.error_index = fault, index
