"""The acquisition engine: one release test from the backend into the recording and the display.

The engine runs the backend in a plain worker thread (no Qt). Each block is checked (contiguous
sample indices, channel ranges), appended to the recording and to the live buffer, and drives the
run's phases::

    waiting for the bench to come to rest -> zeroing -> waiting for displacement -> armed (held)
    -> released -> decay -> stopped

Before the zero the bench must be at rest (``daq.at_rest``: the lasers' spread and drift and the
load cells' spread over a window within the settings' ``at_rest`` limits); the progress says
why it is not (``Progress.rest``), and a bench still not at rest after ``at_rest.max_wait_s``
fails the run (``NotAtRestError``) with nothing zeroed. The samples of the zero must be at rest
too: the window ending with them is judged again, and if the bench moved the engine waits for
rest again. The release timeout counts from the zero.

A gap, an overflow, a device error or a sensor out of range becomes an event in the file, the
status ``failed`` and an error for the caller; nothing is lost silently: the events a block
produced (a release) are written before its fault ends the run. ``request_stop`` (Ctrl-C,
SIGTERM, the GUI's Stop) ends the run as ``aborted`` with everything so far saved. A progress
callback that raises never stops a recording: its first error is logged with its traceback
(``logging``, see ``daq.run_log``), the later ones are counted.
"""

from __future__ import annotations

import dataclasses
import enum
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from daq.at_rest import AtRestLimits, RestCheck, RestJudge
from daq.backend import Backend, Block, DeviceInfo
from daq.channels import ChannelMap
from daq.errors import (
    DaqError,
    NotAtRestError,
    RecordingError,
    ReleaseTimeoutError,
    SampleGapError,
    SensorRangeError,
)
from daq.limits import MAX_DURATION_S
from daq.live import LiveBuffer
from daq.recording import Event, RecordingWriter, RunStatus

HOLD_WINDOW_S = 0.1
RELEASE_CONFIRM_S = 0.02
log = logging.getLogger(__name__)


class Phase(enum.Enum):
    STARTING = "starting"
    WAITING_FOR_REST = "waiting for the bench to come to rest"
    """Before the zero: ``Progress.rest`` says what moves, by how much, and how long so far."""
    ZEROING = "zeroing"
    WAITING = "waiting for displacement"
    ARMED = "armed"
    DECAY = "recording decay"
    DONE = "done"


class StopReason(enum.Enum):
    DURATION = "maximum duration reached"
    SETTLED = "settled"
    ABORTED = "stopped on request"
    """Ctrl-C, SIGTERM or a stop button: the run's status is then ``aborted``."""
    FAULT = "fault"


@dataclass(frozen=True)
class AcquisitionSettings:
    """How one release test is acquired (SI units)."""

    max_duration_s: float = 1200.0
    """Decay recorded after the release, at most."""
    release_displacement_m: float = 0.03
    """Expected hold displacement; arming needs half of it."""
    zero_s: float = 0.5
    """Time at rest averaged for the zero of the channels marked ``zero``."""
    at_rest: AtRestLimits = field(default_factory=AtRestLimits)
    """When the bench counts as at rest before the zero, and how long to wait for it."""
    release_timeout_s: float = 120.0
    """Time allowed from the zero for the operator to displace and release."""
    release_drop_m: float = 0.002
    """Fall from the hold level that detects the release."""
    stop_when_settled: bool = False
    settle_band: float = 0.05
    settle_margin_s: float = 30.0
    """With ``stop_when_settled``: stop once z1 stayed in the band this long after the release."""
    read_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"acquisition setting {f.name} = {value!r}: must be finite > 0")
        if not self.settle_band < 1.0:
            raise ValueError(f"settle_band = {self.settle_band!r}: must be in (0, 1)")
        if self.at_rest.window_s < self.zero_s:
            raise ValueError(f"at_rest.window_s = {self.at_rest.window_s!r}: shorter than "
                             f"zero_s = {self.zero_s!r}, the zero's samples would not be judged")
        if self.max_duration_s > MAX_DURATION_S:
            raise ValueError(
                f"max_duration_s = {self.max_duration_s!r}: at most {MAX_DURATION_S:g} s"
            )

    def as_dict(self) -> dict[str, object]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class Progress:
    """A snapshot for displays and progress lines."""

    phase: Phase
    samples: int
    elapsed_s: float
    """Acquisition time covered by the samples so far."""
    since_release_s: float | None
    amplitude_m: float
    """Largest |z1| (zeroed) over the last second."""
    rest: RestCheck | None = None
    """While ``phase`` is WAITING_FOR_REST: the latest judgement (what moves, by how much,
    the time waited and its bound); None in every other phase."""


@dataclass(frozen=True)
class AcquisitionResult:
    status: RunStatus
    stop_reason: StopReason
    samples: int
    release_index: int | None
    path: str
    error: DaqError | None = None

    @property
    def decay_samples(self) -> int:
        return 0 if self.release_index is None else self.samples - self.release_index


class Acquisition:
    """One release test: ``start()`` runs it in a thread, ``wait()`` returns the result.

    ``run()`` does the same in the calling thread.
    """

    def __init__(
        self,
        backend: Backend,
        channels: ChannelMap,
        writer_factory: Callable[[DeviceInfo], RecordingWriter],
        settings: AcquisitionSettings | None = None,
        *,
        on_progress: Callable[[Progress], None] | None = None,
        progress_interval_s: float = 0.25,
        live_seconds: float = 60.0,
        wall_clock: Callable[[], float] = time.time,
    ):
        self.backend = backend
        self.channels = channels
        self.settings = settings if settings is not None else AcquisitionSettings()
        self._writer_factory = writer_factory
        self._on_progress = on_progress
        self._progress_interval = progress_interval_s
        self._wall_clock = wall_clock
        """POSIX seconds (UTC) for the start time of the recording."""
        self.live = LiveBuffer(channels.names, int(live_seconds * channels.rate_hz),
                               channels.rate_hz)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._result: AcquisitionResult | None = None
        self._state: _RunState | None = None
        self._z1 = channels.index("z1")
        self.callback_errors = 0
        """Exceptions the progress callback raised (the first one is logged)."""
        self._ranges = np.array([[c.minimum, c.maximum] for c in channels.channels])
        self.phase = Phase.STARTING

    # -- control ------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run, name="acquisition", daemon=True)
        self._thread.start()

    def wait(self, timeout: float | None = None) -> AcquisitionResult | None:
        if self._thread is not None:
            self._thread.join(timeout)
        return self._result

    def request_stop(self) -> None:
        """Cooperative stop: the run ends as aborted after the current block."""
        self._stop.set()

    @property
    def result(self) -> AcquisitionResult | None:
        return self._result

    @property
    def zero_offsets(self) -> dict[str, float]:
        """The zero taken at the start (empty before), for displays of the live buffer."""
        return dict(self._state.zero_offsets) if self._state is not None else {}

    @property
    def zero_index(self) -> int | None:
        """The sample that ends the zero once taken (the release timeout counts from it), for
        displays."""
        return self._state.zero_index if self._state is not None else None

    @property
    def release_index(self) -> int | None:
        """The release sample once detected, for displays."""
        return self._state.release_index if self._state is not None else None

    # -- the run ------------------------------------------------------------------------------

    def run(self) -> AcquisitionResult:
        s = self.settings
        rate = self.channels.rate_hz
        writer: RecordingWriter | None = None
        state = self._state = _RunState(rate, s, self.channels)
        reason, error = StopReason.DURATION, None
        try:
            info = self.backend.open(self.channels)
            writer = self._writer_factory(info)
            before = self._wall_clock()
            self.backend.start()
            writer.set_start_time(before, self._wall_clock())
            last_progress = -math.inf
            while True:
                if self._stop.is_set():
                    reason = StopReason.ABORTED
                    break
                block = self.backend.read(s.read_timeout_s)
                self._check_contiguous(block, state.next_index)
                bad = self._out_of_range(block)
                if bad is not None:  # keep the good samples before the bad one, then fail
                    keep = int(bad.sample_index or 0) - block.first_index
                    block = Block(block.first_index, block.data[:, :keep])
                events = state.advance(block, self._z1) if block.n_samples else []
                keep = max(0, state.next_index - block.first_index)
                if keep < block.n_samples:  # the decay's last block is cut
                    block = Block(block.first_index, block.data[:, :keep])
                writer.append(block)
                self.live.append(block.first_index, block.data)
                for event in events:
                    if event.kind == "release":
                        writer.set_release(event.sample_index)
                    else:
                        if event.kind == "zeroed":
                            writer.set_zero_offsets(state.zero_offsets)
                        writer.add_event(event)
                if bad is not None and state.stop_reason is None:
                    state.next_index = block.end_index
                    raise bad
                self.phase = state.phase
                if state.rest_overdue:
                    raise NotAtRestError(
                        f"bench not at rest within {s.at_rest.max_wait_s:g} s: "
                        f"{state.rest_reason()}; nothing zeroed", sample_index=state.next_index)
                if state.release_overdue():
                    raise ReleaseTimeoutError(state.overdue_message(),
                                              sample_index=state.next_index)
                now = time.monotonic()
                if now - last_progress >= self._progress_interval:
                    last_progress = now
                    self._notify(state.progress())
                if state.stop_reason is not None:
                    reason = state.stop_reason
                    break
        except DaqError as err:
            reason, error = StopReason.FAULT, err
        except Exception as err:  # a bug must not leave the file open
            log.exception("internal error at sample %d", state.next_index)
            reason = StopReason.FAULT
            error = DaqError(f"internal error: {type(err).__name__}: {err}",
                             sample_index=state.next_index)
        finally:
            self._shutdown()
        status = {
            StopReason.DURATION: RunStatus.COMPLETE,
            StopReason.SETTLED: RunStatus.COMPLETE,
            StopReason.ABORTED: RunStatus.ABORTED,
            StopReason.FAULT: RunStatus.FAILED,
        }[reason]
        error = self._finish(writer, state, reason, status, error)
        if error is not None:
            status, reason = RunStatus.FAILED, StopReason.FAULT
        self.phase = state.phase = Phase.DONE
        self._result = AcquisitionResult(
            status, reason, state.next_index, state.release_index,
            str(writer.path) if writer is not None else "", error,
        )
        if error is not None:
            log.error("run ended %s at sample %s: %s (%s)", status.value, error.sample_index,
                      error, self._result.path or "no recording")
        else:
            log.info("run ended %s: %s, %d samples, %s", status.value, reason.value,
                     state.next_index, self._result.path)
        if self.callback_errors:
            log.warning("the progress callback failed %d times", self.callback_errors)
        self._notify(state.progress())
        return self._result

    def _notify(self, progress: Progress) -> None:
        """Call the progress callback; its errors never stop the recording."""
        if self._on_progress is None:
            return
        try:
            self._on_progress(progress)
        except Exception:  # a closed pipe, a display error: the recording goes on
            self.callback_errors += 1
            if self.callback_errors == 1:
                log.exception("the progress callback failed (later failures are only counted)")

    # -- internals ----------------------------------------------------------------------------

    @staticmethod
    def _check_contiguous(block: Block, expected: int) -> None:
        if block.first_index > expected:
            raise SampleGapError(
                f"samples {expected}..{block.first_index - 1} are missing: the backend delivered "
                f"a block starting at {block.first_index}", sample_index=expected,
            )
        if block.first_index < expected:
            raise SampleGapError(
                f"the backend delivered samples {block.first_index}..{expected - 1} twice",
                sample_index=expected,
            )

    def _out_of_range(self, block: Block) -> SensorRangeError | None:
        """The error for the first sample outside its channel's range, if any."""
        data = block.data
        outside = (data < self._ranges[:, :1]) | (data > self._ranges[:, 1:]) | ~np.isfinite(data)
        if not outside.any():
            return None
        col = int(np.flatnonzero(outside.any(axis=0))[0])
        row = int(np.flatnonzero(outside[:, col])[0])
        spec = self.channels.channels[row]
        return SensorRangeError(
            f"channel {spec.name} ({spec.physical_channel}) read {data[row, col]:g} "
            f"{spec.units}, outside its range [{spec.minimum:g}, {spec.maximum:g}]",
            sample_index=block.first_index + col,
        )

    def _shutdown(self) -> None:
        """Stop and close the backend; nothing it raises stops the recording being closed."""
        for action in (self.backend.stop, self.backend.close):
            try:
                action()
            except DaqError:
                pass
            except Exception as err:  # e.g. the bench lease's folder full: the file first
                log.error("closing the backend failed: %s: %s", type(err).__name__, err)

    def _finish(self, writer, state, reason, status, error) -> DaqError | None:
        """Write the final events and status; a write failure becomes the run's error."""
        if writer is None:
            return error
        try:
            saved = writer.samples_saved if isinstance(error, RecordingError) else (
                writer.samples_written)
            state.next_index = min(state.next_index, saved)
            if error is not None:
                index = error.sample_index if error.sample_index is not None else saved
                writer.add_event(Event(min(index, saved), f"fault:{error.kind}", str(error)))
            message = str(error) if error is not None else reason.value
            writer.close(status, message)
            return error
        except RecordingError as err:
            writer.abandon()
            return error if error is not None else err


class _RunState:
    """Phases of one release test, advanced block by block (no I/O)."""

    def __init__(self, rate: float, settings: AcquisitionSettings, channels: ChannelMap):
        self.rate = rate
        self.s = settings
        self.channels = channels
        self.phase = Phase.WAITING_FOR_REST
        self.next_index = 0
        self.zero_offsets: dict[str, float] = {}
        self.zero_index: int | None = None
        """The sample that ends the zero (None before)."""
        self.release_index: int | None = None
        self.stop_reason: StopReason | None = None
        self.rest_overdue = False
        """The bench was not at rest within ``at_rest.max_wait_s`` (``next_index`` is then that
        moment: the samples after it are not kept)."""
        self._judge = RestJudge(channels, settings.at_rest)
        wait = settings.at_rest.max_wait_s
        self._wait_limit = None if wait is None else math.ceil(wait * rate)
        self._rest_search = 0
        """The first window end that may count as at rest (after a zero the bench spoiled)."""
        self._zero_from = 0
        self._zero_n = math.ceil(settings.zero_s * rate)
        self._tail = np.zeros((len(channels.channels), 0))
        """The raw samples of the zero so far (at most ``_zero_n`` before the current block)."""
        self._sign = 1.0
        self._search_from = 0
        self._recent = np.zeros(0)
        self._release_threshold = 0.0
        self._last_outside = 0

    def advance(self, block: Block, z1_row: int) -> list[Event]:
        """Move through the phases; several may pass within one (large) block."""
        events: list[Event] = []
        first = block.first_index
        self.next_index = block.end_index
        raw = block.data[z1_row]
        z1 = raw - self.zero_offsets.get("z1", 0.0)
        # the current block and the second before it
        self._recent = np.concatenate([self._recent, z1])[-(z1.size + int(self.rate)):]
        begin = 0  # first sample of this block that belongs to the current phase
        if self.phase in (Phase.WAITING_FOR_REST, Phase.ZEROING):
            events += self._watch_rest(block)
            if self.phase is Phase.WAITING:
                offset = self.zero_offsets["z1"]
                self._recent = self._recent - offset
                z1 = raw - offset
                begin = self.zero_index - first
        if self.phase is Phase.WAITING:
            hold = np.flatnonzero(np.abs(z1[begin:]) >= 0.5 * self.s.release_displacement_m)
            if hold.size:
                begin += int(hold[0])
                self.phase = Phase.ARMED
                self._sign = 1.0 if z1[begin] > 0 else -1.0
                self._search_from = first + begin
                events.append(Event(first + begin, "armed", "end effector displaced and held"))
        if self.phase is Phase.ARMED:
            events += self._watch_release(first, z1)
        elif self.phase is Phase.DECAY:
            self._watch_decay(first, z1)
        return events

    @property
    def drop(self) -> float:
        """Fall that detects the release: release_drop_m, or a tenth of a small release."""
        return min(self.s.release_drop_m, 0.1 * self.s.release_displacement_m)

    def release_overdue(self) -> bool:
        return (self.release_index is None and self.zero_index is not None
                and (self.next_index - self.zero_index) / self.rate > self.s.release_timeout_s)

    def rest_reason(self) -> str:
        """What was not at rest in the window ending at ``next_index``."""
        check = self._judge.check(waited_s=self.next_index / self.rate, at=self.next_index)
        return check.reasons() or check.describe()

    def _watch_rest(self, block: Block) -> list[Event]:
        """Wait for rest, then zero over the next ``zero_s``, whose window is judged again:
        a bench that moved sends the engine back to waiting. Several steps may pass within one
        (large) block; at ``at_rest.max_wait_s`` without rest, ``rest_overdue``."""
        events: list[Event] = []
        first, end = block.first_index, block.end_index
        ends, calm = self._judge.feed(first, block.data)
        tail_from = first - self._tail.shape[1]
        self._tail = np.concatenate([self._tail, block.data], axis=1)
        while True:
            if self.phase is Phase.WAITING_FOR_REST:
                allowed = ends >= self._rest_search
                if self._wait_limit is not None:
                    allowed &= ends <= self._wait_limit
                hits = np.flatnonzero(calm & allowed)
                if not hits.size:
                    if self._wait_limit is not None and end >= self._wait_limit:
                        self.rest_overdue = True
                        self.next_index = min(end, max(self._wait_limit, self._rest_search))
                    break
                self._zero_from = int(ends[hits[0]])
                self.phase = Phase.ZEROING
                waited = self._zero_from / self.rate
                events.append(Event(self._zero_from, "at_rest",
                                    f"at rest after {waited:.2f} s: "
                                    f"{self._judge.summary(at=self._zero_from)}"))
            zero_end = self._zero_from + self._zero_n
            if zero_end > end:
                break
            if calm[zero_end - int(ends[0])]:
                rest = self._tail[:, self._zero_from - tail_from:zero_end - tail_from]
                self.zero_offsets = self.channels.zero_offsets(rest)
                self.zero_index = zero_end
                self.phase = Phase.WAITING
                events.append(Event(zero_end, "zeroed", f"zero from {self._zero_n} samples at "
                                                        "rest"))
                break
            check = self._judge.check(waited_s=zero_end / self.rate, at=zero_end)
            events.append(Event(zero_end, "not_at_rest",
                                f"moved during the zero: {check.reasons()}; waiting again"))
            self.phase = Phase.WAITING_FOR_REST
            self._rest_search = zero_end + 1
        keep = end - self._zero_from if self.phase is Phase.ZEROING else 0
        self._tail = self._tail[:, self._tail.shape[1] - keep:]
        return events

    def overdue_message(self) -> str:
        """Why no release came in time, for the operator (the timeout is noticed at the end of a
        block of samples: the recording ends there)."""
        if self.phase is Phase.ARMED:
            what = "the end effector was displaced and held but not let go"
        else:
            what = (f"the end effector was never displaced to "
                    f"{0.5 * self.s.release_displacement_m * 1e3:g} mm (half the release)")
        zero = (self.zero_index or 0) / self.rate
        return (f"no release within {self.s.release_timeout_s:g} s of the zero: {what}; zeroed "
                f"at {zero:g} s, recorded up to {self.next_index / self.rate:g} s. Release "
                "sooner, or allow more time with release_timeout_s in the protocol")

    def _watch_release(self, first: int, z1: np.ndarray) -> list[Event]:
        """Release: the first fall of more than ``drop`` below the highest position of the
        preceding 0.1 s (a slowly moving hand is followed) that RELEASE_CONFIRM_S later has
        doubled. The release sample is the first sample of the free decay: the first at or after
        the vertex of the parabola fitted to the start of the fall (the samples fallen by 10 % to
        100 % of ``drop``): the end effector leaves the hand at rest and falls with a nearly
        constant acceleration over those few milliseconds. (The fall slows a little as the
        spring force drops, which puts the vertex about half a sample early: the nearest sample
        to it was one sample early for a third of the simulated releases.)"""
        y = self._sign * self._recent
        window = max(1, int(HOLD_WINDOW_S * self.rate))
        confirm = max(1, round(RELEASE_CONFIRM_S * self.rate))
        drop = self.drop
        origin = first - (y.size - z1.size)  # absolute index of y[0]
        start = max(window, self._search_from - origin)
        if start >= y.size:
            return []
        level = sliding_window_view(y[:-1], window).max(axis=1)  # level[i] = max(y[i:i+window])
        positions = np.arange(start, y.size)
        hits = positions[level[positions - window] - y[positions] > drop]
        # A release keeps falling: RELEASE_CONFIRM_S later it is down by twice the drop. A
        # glitch, a short dip or a slow drift of the hand is not.
        known = hits[hits + confirm < y.size]
        confirmed = known[level[known - window] - y[known + confirm] >= 2 * drop]
        if not confirmed.size:
            waiting = hits[hits + confirm >= y.size]
            self._search_from = origin + int(waiting[0] if waiting.size else y.size)
            return []
        trigger = int(confirmed[0])
        hold = level[trigger - window]
        begin = trigger
        while begin > 0 and hold - y[begin - 1] > 0.1 * drop:
            begin -= 1
        local = begin
        if trigger - begin >= 2:
            fall = np.arange(begin, trigger + 1)
            curvature, slope, _ = np.polyfit(fall - begin, y[fall], 2)
            if curvature < 0:
                vertex = begin - slope / (2 * curvature)
                local = int(np.clip(math.ceil(vertex), begin - window, begin))
        self.release_index = origin + local
        self._release_threshold = self.s.settle_band * abs(float(self._recent[local]))
        self._last_outside = self.release_index
        self.phase = Phase.DECAY
        self._watch_decay(first, z1)
        return [Event(self.release_index, "release", "")]

    def _watch_decay(self, first: int, z1: np.ndarray) -> None:
        assert self.release_index is not None
        index = np.arange(first, first + z1.size)
        outside = index[(np.abs(z1) > self._release_threshold) & (index >= self.release_index)]
        if outside.size:
            self._last_outside = int(outside[-1])
        end = first + z1.size
        last = self.release_index + max(1, round(self.s.max_duration_s * self.rate))
        if end >= last:
            self.next_index = max(last, first)
            self.stop_reason = StopReason.DURATION
        elif (self.s.stop_when_settled
              and end - self._last_outside >= self.s.settle_margin_s * self.rate):
            self.stop_reason = StopReason.SETTLED

    def progress(self) -> Progress:
        since = None
        if self.release_index is not None:
            since = (self.next_index - self.release_index) / self.rate
        amplitude = float(np.max(np.abs(self._recent))) if self._recent.size else 0.0
        rest = None
        if self.phase is Phase.WAITING_FOR_REST:
            rest = self._judge.check(waited_s=self.next_index / self.rate)
        return Progress(self.phase, self.next_index, self.next_index / self.rate, since, amplitude,
                        rest)
