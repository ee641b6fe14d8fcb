"""Running an acquisition from a terminal: progress line, Ctrl-C and SIGTERM as a clean abort."""

from __future__ import annotations

import signal
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TextIO

from daq.acquisition import Acquisition, AcquisitionResult, Progress


class ProgressLine:
    """A one-line progress display, redrawn in place on a terminal, silent otherwise."""

    def __init__(self, stream: TextIO | None = None, prefix: str = ""):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty()
        self.prefix = prefix
        self._width = 0

    def __call__(self, p: Progress) -> None:
        if not self.enabled:
            return
        since = f"{p.since_release_s:7.1f} s after release" if p.since_release_s is not None else (
            f"{p.elapsed_s:7.1f} s"
        )
        text = (f"{self.prefix}{p.phase.value:<24} {since}  {p.samples:>8} samples  "
                f"amplitude {p.amplitude_m * 1e3:7.3f} mm")
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)

    def finish(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


@contextmanager
def stop_on_signals(acquisition: Acquisition) -> Iterator[list[str]]:
    """While inside, SIGINT and SIGTERM ask the acquisition to stop; yields the signals seen."""
    seen: list[str] = []

    def handler(signum, _frame):
        seen.append(signal.Signals(signum).name)
        acquisition.request_stop()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield seen
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run_in_terminal(acquisition: Acquisition, progress: ProgressLine) -> tuple[
    AcquisitionResult, list[str]
]:
    """Run the acquisition in its worker thread; the main thread only waits and takes signals."""
    with stop_on_signals(acquisition) as seen:
        acquisition.start()
        while (result := acquisition.wait(timeout=0.2)) is None:
            time.sleep(0)
    progress.finish()
    return result, seen
