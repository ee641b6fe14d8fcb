"""Long work from a terminal: a progress line, and Ctrl-C / SIGTERM / SIGHUP as a clean,
cooperative stop."""

from __future__ import annotations

import logging
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, TextIO, TypeVar

from app.errors import TERMINATION_SIGNALS

if TYPE_CHECKING:
    from daq.acquisition import Progress

T = TypeVar("T")

log = logging.getLogger(__name__)


def warn(text: str) -> None:
    """``warning: text`` on stderr, and in the log (the run's log when one is open; with no log
    configured, not a second time on stderr by logging's last resort)."""
    print(f"warning: {text}", file=sys.stderr)
    if log.hasHandlers():
        log.warning(text)


class WarningsOnStderr(logging.Handler):
    """A logger's warnings as ``warning: text`` on the stderr of the moment (the run's log, if
    one is open, gets them too through the logger's parents)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)

    def emit(self, record: logging.LogRecord) -> None:
        print(f"warning: {record.getMessage()}", file=sys.stderr)


def show_warnings_of(name: str) -> None:
    """Show logger ``name``'s warnings on stderr (once however often called)."""
    logger = logging.getLogger(name)
    if not any(isinstance(h, WarningsOnStderr) for h in logger.handlers):
        logger.addHandler(WarningsOnStderr())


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
        rest = f"  {p.rest.describe()}" if p.rest is not None else ""
        self._show(f"{self.prefix}{p.phase.value:<24} {since}  {p.samples:>8} samples  "
                   f"amplitude {p.amplitude_m * 1e3:7.3f} mm{rest}")

    def _show(self, text: str) -> None:
        self.stream.write("\r" + text.ljust(self._width))
        self.stream.flush()
        self._width = len(text)

    def finish(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


class CountProgress(ProgressLine):
    """A progress bar of counted items with their rate and the time left, redrawn in place.

    Shown on a terminal, or always when ``force``; silent otherwise.
    """

    def __init__(self, what: str, stream: TextIO | None = None, force: bool = False):
        super().__init__(stream)
        self.enabled = force or self.enabled
        self.what = what
        self._first: tuple[int, float] | None = None

    def __call__(self, done: int, total: int, elapsed_s: float) -> None:  # type: ignore[override]
        if not self.enabled:
            return
        if self._first is None:
            self._first = (done, elapsed_s)
        new, seconds = done - self._first[0], elapsed_s - self._first[1]
        rate = new / seconds if seconds > 0 and new > 0 else 0.0
        left = f"{(total - done) / rate:6.0f} s left" if rate > 0 else "  ... s left"
        bar = "#" * (30 * done // max(total, 1))
        self._show(f"[{bar:<30}] {done}/{total} {self.what}  {rate:7.1f} {self.what}/s  {left}")


@contextmanager
def stop_on_signals(stop: Callable[[], None], *,
                    then_ignore: bool = False) -> Iterator[list[str]]:
    """While inside, SIGINT and TERMINATION_SIGNALS call ``stop`` (a cooperative stop); yields
    the signals seen. ``then_ignore``: when a signal was seen, they stay ignored after the block
    (the process is ending; a later Ctrl-C must not cut its exit with a traceback)."""
    seen: list[str] = []

    def handler(signum, _frame):
        seen.append(signal.Signals(signum).name)
        stop()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, *TERMINATION_SIGNALS)}
    try:
        yield seen
    finally:
        for s, h in previous.items():
            signal.signal(s, signal.SIG_IGN if then_ignore and seen else h)


@contextmanager
def termination_as_interrupt() -> Iterator[None]:
    """While inside, TERMINATION_SIGNALS raise KeyboardInterrupt as Ctrl-C does: the same stop,
    the same line, exit 130 (instead of dying at once with 143 or 129, the work's pool left
    behind)."""
    def handler(_signum, _frame):
        raise KeyboardInterrupt

    previous = {s: signal.signal(s, handler) for s in TERMINATION_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def run_with_signals(work: Callable[[], T], stop: Callable[[], None]) -> tuple[T, list[str]]:
    """Run ``work`` in a worker thread while the main thread waits and turns SIGINT /
    TERMINATION_SIGNALS into ``stop()``. Returns work's result and the names of the signals
    received."""
    outcome: list[T] = []
    failure: list[BaseException] = []

    def target() -> None:
        try:
            outcome.append(work())
        except BaseException as err:  # handed to the main thread below
            failure.append(err)

    with stop_on_signals(stop) as seen:
        worker = threading.Thread(target=target, name="cdpr-bench-worker", daemon=True)
        worker.start()
        while worker.is_alive():
            worker.join(timeout=0.2)
    if failure:
        raise failure[0]
    return outcome[0], seen
