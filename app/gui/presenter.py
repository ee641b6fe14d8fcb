"""The window's decisions, without Qt: the run state and its transitions, which controls each
state enables, and the texts the operator reads (guidance, the run's figures, a run's outcome,
the bench, the protocol, the results). The widgets show what this module says."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from html import escape
from pathlib import Path

import numpy as np

from analysis import Envelope, Parameters, cables, envelope
from app.gui.formats import MM, fmt, shown_path
from app.gui.review import Review, RunDescription
from app.protocol import Adjustable, Protocol, Release
from app.run_setup import BenchChoice, calibration_item
from app.runner import (
    COUNTING_RULE,
    Decision,
    RepetitionResult,
    RunnerStage,
    RunSummary,
    SettlingSpread,
    Verdict,
    counting_attempt,
)
from daq.acquisition import AcquisitionSettings, Phase
from daq.at_rest import AtRestLimits, RestCheck, RestJudge
from daq.backend import DeviceInfo
from daq.channels import ChannelMap
from daq.checklist import Checklist, ChecklistItem, ItemState
from daq.errors import DaqError
from daq.reader import VerdictKind

# -- the run state ----------------------------------------------------------------------------


class RunState(enum.Enum):
    IDLE = "idle"
    """No backend connected."""
    CONNECTED = "connected"
    """The idle monitor reads the bench; nothing is recorded."""
    ARMED = "armed"
    """A run started: zeroing, waiting for the displacement, holding before the release."""
    RECORDING = "recording"
    """Released: the free decay is being recorded."""
    ANALYSING = "analysing"
    ASKING = "waiting for your answer"
    """A device or DAQ error stopped a repetition: reconnect and repeat it, or stop the run."""
    DONE = "done"
    ABORTED = "aborted"
    FAILED = "failed"

    @property
    def running(self) -> bool:
        return self in (RunState.ARMED, RunState.RECORDING, RunState.ANALYSING,
                        RunState.ASKING)

    @property
    def connected(self) -> bool:
        return self is not RunState.IDLE


@dataclass(frozen=True)
class Controls:
    """Which controls are enabled."""

    choose_work: bool
    """The protocol, its fields, the operator, the note, the manual-release box."""
    connect: bool
    disconnect: bool
    zero: bool
    calibrate: bool
    start: bool
    release: bool
    abort: bool
    open_recording: bool
    repeat: bool
    """Repeat one test of the finished run (the test's number and its button)."""


def controls(state: RunState, *, manual_release: bool, holding: bool, protocol_ok: bool,
             backend: bool, calibrating: bool, aborting: bool, repeatable: bool) -> Controls:
    """The enabled controls in ``state``. ``holding``: the end effector is displaced and held
    (the Release button's moment); ``protocol_ok``: the chosen work is valid; ``backend``: the
    window has a bench to connect to; ``calibrating``: a calibration measurement has the
    hardware; ``aborting``: an abort was asked and the run is closing its files;
    ``repeatable``: a finished run of the chosen work can have one of its tests repeated."""
    idle_connected = state.connected and not state.running
    free = not calibrating
    return Controls(
        choose_work=not state.running and free,
        connect=state is RunState.IDLE and protocol_ok and backend,
        disconnect=idle_connected and free,
        zero=idle_connected and free,
        calibrate=idle_connected,
        start=idle_connected and protocol_ok and free,
        release=state is RunState.ARMED and manual_release and holding,
        abort=state.running and not aborting,
        open_recording=True,  # read-only and off the GUI thread: also during a run
        repeat=idle_connected and protocol_ok and free and repeatable,
    )


@dataclass(frozen=True)
class RunOutcome:
    """How a run ended, as the window says it."""

    state: RunState
    message: str
    report: Path | None
    """The run's report; None when the run failed before writing one."""

    @property
    def error(self) -> bool:
        return self.state is RunState.FAILED

    @property
    def title(self) -> str:
        """The status panel's title once the run is over."""
        return f"Run {self.state.value}"

    @property
    def guidance(self) -> str:
        """What next, under the title."""
        return "See Results; Start runs the protocol again."


def run_outcome(summary: RunSummary | None, error: BaseException | None,
                report: Path | None) -> RunOutcome:
    """The state a finished run leaves and its last message: what failed first and what to do
    next, not only "not all passed"."""
    if error is not None or summary is None:
        return RunOutcome(RunState.FAILED,
                          f"the run failed: {type(error).__name__}: {error}", None)
    verdicts = [r.verdict for p in summary.protocols for r in p.repetitions]
    errors = [r for p in summary.protocols for r in p.repetitions if r.verdict is Verdict.ERROR]
    if summary.aborted:
        state, said = RunState.ABORTED, "stopped by the operator; the recordings so far are kept"
    elif errors:
        state = RunState.FAILED
        said = (f"{len(errors)} of {len(verdicts)} repetitions ended in an error (first: "
                f"{'; '.join(errors[0].reasons)}); check the bench, then Start again")
    else:
        state = RunState.DONE
        said = "all passed" if summary.all_passed else "not all passed"
    return RunOutcome(state, f"run {state.value}: {said}; report {report}", report)


class Presenter:
    """The run state machine: ``state``, and whether an abort is under way."""

    def __init__(self) -> None:
        self.state = RunState.IDLE
        self.aborting = False

    def connected(self) -> None:
        self.state = RunState.CONNECTED

    def disconnected(self) -> None:
        """The operator disconnected, or the monitor lost the bench."""
        self.state = RunState.IDLE

    def run_started(self) -> None:
        self.state = RunState.ARMED
        self.aborting = False

    def abort_requested(self) -> None:
        self.aborting = True

    def run_progressed(self, stage: RunnerStage | None, phase: Phase | None, *,
                       asking: bool = False) -> None:
        """The worker's latest stage and the acquisition's phase (None: none yet), and whether
        the device-error question waits (``asking``, which comes first); the state stays while
        none says more."""
        if asking:
            self.state = RunState.ASKING
        elif stage is RunnerStage.ANALYSING:
            self.state = RunState.ANALYSING
        elif phase is not None and phase is not Phase.DONE:
            self.state = RunState.RECORDING if phase is Phase.DECAY else RunState.ARMED

    def run_finished(self, summary: RunSummary | None, error: BaseException | None,
                     report: Path | None) -> RunOutcome:
        outcome = run_outcome(summary, error, report)
        self.state = outcome.state
        self.aborting = False
        return outcome

    def controls(self, *, phase: Phase | None, manual_release: bool, protocol_ok: bool,
                 backend: bool, calibrating: bool, repeatable: bool) -> Controls:
        """``phase``: the current acquisition's (None: no acquisition); the Release button's
        moment is its hold (``Phase.ARMED``)."""
        return controls(self.state, manual_release=manual_release, holding=phase is Phase.ARMED,
                        protocol_ok=protocol_ok, backend=backend, calibrating=calibrating,
                        aborting=self.aborting, repeatable=repeatable)


def status_state(state: RunState) -> str:
    return f"state: {state.value}"


# -- the run, live ----------------------------------------------------------------------------

IDLE_GUIDANCE = "Choose a protocol, connect, then Start."
NO_RUN_TITLE = "No run yet"
NO_DECAY_YET = "decay recorded: 0 s of at most —"
ABORT_REQUESTED = "abort requested: the current recording is closed as aborted"


def guidance(phase: Phase, repetition: int, repetitions: int, displacement_m: float, *,
             manual_release: bool) -> str:
    """What the operator does now, in the acquisition's ``phase``."""
    hold = f"{displacement_m * MM:+.0f} mm"
    said = {
        Phase.STARTING: "Starting the acquisition…",
        Phase.WAITING_FOR_REST: "Waiting for the bench to come to rest: hands off.",
        Phase.ZEROING: "Zeroing: keep the end effector at rest.",
        Phase.WAITING: f"Displace the end effector (and the damper mass) to {hold} and hold.",
        Phase.ARMED: (f"Holding at {hold}: press Release to let go." if manual_release
                      else f"Holding at {hold}: release when steady."),
        Phase.DECAY: "Released: recording the free decay. Hands off the bench.",
        Phase.DONE: "Repetition recorded.",
    }[phase]
    return f"Repetition {repetition}/{repetitions}: {said}"


def stage_display(stage: RunnerStage | None, repetition: int, *,
                  asking: bool = False) -> tuple[str, str] | None:
    """The status panel's title and guidance over the acquisition's while the runner analyses
    (``stage``) or waits for the operator's answer after a device or DAQ error (``asking``,
    which comes first); None: the acquisition's own."""
    if asking:
        return (ASKING_TITLE, f"Repetition {repetition} stopped on a device or DAQ error: "
                              "reconnect and repeat it, or stop the run (below).")
    if stage is RunnerStage.ANALYSING:
        return ANALYSING_TITLE, f"Analysing repetition {repetition}…"
    return None


# -- the status panel: the phase, the countdowns, the verdicts ---------------------------------

PHASE_TITLES = {Phase.STARTING: "Starting", Phase.WAITING_FOR_REST: "Waiting for rest",
                Phase.ZEROING: "Zeroing", Phase.WAITING: "Displace",
                Phase.ARMED: "Holding", Phase.DECAY: "Free decay", Phase.DONE: "Recorded"}
ANALYSING_TITLE = "Analysing"
ASKING_TITLE = "Stopped: your answer"
URGENT_S = 5.0
"""The release countdown turns red with this little time left."""
IN_BAND_SHOWN_S = 1.0
"""z1 is said in the band once inside this long: at the band's edge an oscillation goes in and
out every cycle, and "in band for 0 s" would flicker."""


def release_countdown(since_zero_s: float, timeout_s: float) -> str:
    """The time left to release (the acquisition fails the repetition ``timeout_s`` after the
    zero when no release came), in whole seconds rounded up."""
    left = timeout_s - since_zero_s
    if left <= 0:
        return f"no release within {timeout_s:g} s: the repetition fails"
    return f"release within {math.ceil(left)} s (limit {timeout_s:g} s from the zero)"


@dataclass(frozen=True)
class BandState:
    """The decay against the acquisition's stop rule, as far as the display has read it."""

    band_m: float
    """The band's half-width about zero: the settling band of z1 at the release."""
    since_release_s: float
    in_band_s: float | None
    """How long z1 has stayed inside the band up to the newest sample; None: outside."""


class BandWatch:
    """Follows the acquisition's stop rule from the zeroed z1 a display reads: after the
    release, z1 inside ±settle_band × |z1 at the release|; the acquisition stops once z1 stayed
    inside for settle_margin_s, or max_duration_s after the release. Samples the display did not
    read (it fell behind the live buffer) count as outside."""

    KEEP_S = 2.0
    """z1 kept while the release is not known yet (the acquisition names it a little later)."""

    def __init__(self, settings: AcquisitionSettings, rate_hz: float):
        self._s = settings
        self._rate = rate_hz
        self._kept = np.zeros(0)
        self._kept_first = 0
        self._end = 0
        self._release: int | None = None
        self._band_m = 0.0
        self._last_outside = 0

    def add(self, first: int, z1: np.ndarray, release_index: int | None) -> None:
        """Samples ``first ..`` of z1 (zeroed, in order); ``release_index``: the acquisition's
        release sample (None: not yet)."""
        end = first + z1.size
        if self._release is None:
            if first != self._kept_first + self._kept.size:
                self._kept, self._kept_first = np.zeros(0), first
            kept, kept_first = np.concatenate([self._kept, z1]), self._kept_first
            self._end = end
            if release_index is None or release_index >= end:
                keep = int(self.KEEP_S * self._rate)
                self._kept_first += max(0, kept.size - keep)
                self._kept = kept[-keep:]
                return
            at = release_index - kept_first
            level = abs(float(kept[at])) if at >= 0 else self._s.release_displacement_m
            self._release, self._band_m = release_index, self._s.settle_band * level
            self._last_outside = max(release_index, kept_first - 1)  # older: not kept
            first = max(release_index, kept_first)
            z1 = kept[first - kept_first:]
            self._kept = np.zeros(0)
        elif first > self._end:  # not read: not known to be inside
            self._last_outside = first - 1
        outside = np.flatnonzero(np.abs(z1) > self._band_m)
        if outside.size:
            self._last_outside = max(self._last_outside, first + int(outside[-1]))
        self._end = max(self._end, end)

    @property
    def state(self) -> BandState | None:
        """None before the release."""
        if self._release is None:
            return None
        inside = self._end - 1 - self._last_outside
        return BandState(self._band_m, (self._end - self._release) / self._rate,
                         inside / self._rate if inside > 0 else None)


def decay_countdown(band: BandState, settle_margin_s: float, max_duration_s: float) -> str:
    """How long z1 stayed in the band and when the recording stops (whole seconds: the time in
    the band rounded down, the time to the stop rounded up); the longest record's end only
    when it comes first."""
    edge = f"±{band.band_m * MM:.2f} mm"
    latest = max(0.0, max_duration_s - band.since_release_s)
    if band.in_band_s is None or band.in_band_s < IN_BAND_SHOWN_S:
        said = f"not yet in the band ({edge}): stops {settle_margin_s:g} s after z1 stays inside"
        if latest < settle_margin_s:  # the longest record ends first
            said += f", at the latest in {math.ceil(latest)} s"
        return said
    stops = max(0.0, min(settle_margin_s - band.in_band_s, latest))
    return f"in band ({edge}) for {math.floor(band.in_band_s)} s, stops in {math.ceil(stops)} s"


@dataclass(frozen=True)
class Tile:
    """A verdict tile: its text, its background (None: the window's), its tooltip."""

    text: str
    colour: str | None
    tooltip: str = ""


PASS_COLOUR, WARN_COLOUR, ERROR_COLOUR, RUNNING_COLOUR = "#c8f0c8", "#ffe4a8", "#ffb3b3", "#dce9f7"
OVERALL_PENDING = Tile("overall verdict\nafter the last test", None)


def verdict_colour(verdict: Verdict) -> str | None:
    """A verdict's cell background: none for a pass, red for an error, amber otherwise."""
    if verdict is Verdict.PASS:
        return None
    return ERROR_COLOUR if verdict is Verdict.ERROR else WARN_COLOUR


def verdict_tile(k: int, rep: RepetitionResult | None, *, running: bool, final: bool) -> Tile:
    """Test ``k``'s tile: running (also when an earlier attempt of it finished: it is repeated),
    else the verdict and settling time (or why it has none) of the attempt that counts, named
    when it is not the first; waiting or (``final``: the run is over) not run before."""
    if running:
        return Tile(f"Test {k}\nrunning…", RUNNING_COLOUR)
    if rep is None:
        return Tile(f"Test {k}\n{'not run' if final else 'to come'}", None)
    if rep.settling_time_s is not None:
        detail = f"settling {fmt(rep.settling_time_s)} s"
        if rep.simulated_settling_time_s is not None:
            detail += f"\n(model {fmt(rep.simulated_settling_time_s)} s)"
    else:  # the first reason's head: "no release within 8 s of the zero"
        detail = rep.reasons[0].split(":")[0].split(";")[0] if rep.reasons else ""
    colour = PASS_COLOUR if rep.verdict is Verdict.PASS else verdict_colour(rep.verdict)
    name = f"Test {k}" if rep.attempt == 1 else f"Test {k} (attempt {rep.attempt})"
    return Tile(f"{name}\n{rep.verdict.value.upper()}\n{detail}", colour,
                "; ".join(rep.reasons))


def verdict_tiles(repetitions: int, results: list[RepetitionResult], current: int | None, *,
                  final: bool) -> list[Tile]:
    """One tile per test of the protocol, of the attempt that counts among ``results`` (every
    attempt so far); ``current``: the test in progress (None: none)."""
    return [verdict_tile(k, counting_attempt(results, k), running=k == current and not final,
                         final=final)
            for k in range(1, repetitions + 1)]


COUNTED = ((Verdict.PASS, "passed", "passed"), (Verdict.FAIL, "failed", "failed"),
           (Verdict.ERROR, "error", "errors"), (Verdict.ABORTED, "aborted", "aborted"))


def overall_tile(summary: RunSummary | None, error: BaseException | None) -> Tile:
    """The run's overall verdict: PASS when every test of every protocol passed, ABORTED when
    the operator stopped it, FAIL otherwise; and how many tests ended how."""
    if error is not None or summary is None:
        return Tile("FAIL\nthe run failed (see the messages)", ERROR_COLOUR, str(error))
    reps = [r for p in summary.protocols for r in p.repetitions]
    planned = sum(p.protocol.repetitions for p in summary.protocols)
    counts = [f"{n} {one if n == 1 else more}" for verdict, one, more in COUNTED
              if (n := sum(r.verdict is verdict for r in reps))]
    if len(reps) < planned:
        counts.append(f"{planned - len(reps)} not run")
    said = f"{', '.join(counts)} (of {planned} test{'' if planned == 1 else 's'})"
    if summary.all_passed:
        return Tile(f"PASS\n{said}", PASS_COLOUR)
    if summary.aborted:
        return Tile(f"ABORTED\n{said}", WARN_COLOUR)
    return Tile(f"FAIL\n{said}", ERROR_COLOUR)


# -- the run's figures ------------------------------------------------------------------------


@dataclass(frozen=True)
class RunDisplay:
    """Everything the run tab and the status bar say about the repetition in progress."""

    phase: str
    """The status panel's title: the acquisition's phase."""
    countdown: str
    """Before the release the time left to release, during the decay the time in the band and
    to the stop."""
    urgent: bool
    """The countdown is about to run out (shown red)."""
    guidance: str
    holding: bool
    """The operator should be at the hold target (the z1 gauge is coloured and labelled)."""
    labels: dict[str, str]
    """repetition, elapsed, since_release, amplitude, expected."""
    decay_permille: int
    """The duration bar: the decay recorded, in thousandths of the longest allowed."""
    decay_text: str
    status_time: str
    status_samples: str


def run_display(phase: Phase, repetition: int, repetitions: int, *, written: int,
                rate_hz: float, zero_index: int | None, release_index: int | None,
                amplitude_m: float, nominal_s: float | None, settings: AcquisitionSettings,
                band: BandState | None, rest: RestCheck | None,
                manual_release: bool) -> RunDisplay:
    """``written``: samples acquired so far; ``zero_index``: the sample that ends the zero
    (None: not zeroed yet), from which the release timeout counts; ``release_index``: the
    release's sample (None: not yet); ``amplitude_m``: the largest |z1| of the last second;
    ``nominal_s``: the model's settling time for the protocol (None: unknown); ``settings``:
    the acquisition's (the timeouts and the stop rule that apply); ``band``: the decay against
    the band (None: not released, or not read yet); ``rest``: the latest at-rest judgement
    (shown in the countdown's place while waiting for rest; None: none yet)."""
    since = None if release_index is None else (written - release_index) / rate_hz
    elapsed = written / rate_hz
    if nominal_s is None:
        expected = "expected settling: —"
    else:
        left = "" if since is None else f", about {max(0.0, nominal_s - since):.0f} s to go"
        expected = f"expected settling (model) {nominal_s:.0f} s{left}"
    labels = {
        "repetition": f"repetition {repetition}/{repetitions}",
        "elapsed": f"elapsed {elapsed:.1f} s",
        "since_release": "since release —" if since is None else f"since release {since:.1f} s",
        "amplitude": f"amplitude {amplitude_m * MM:.3f} mm (last 1 s)",
        "expected": expected,
    }
    decayed = since or 0.0
    longest = settings.max_duration_s
    timeout = settings.release_timeout_s
    before_release = release_index is None and phase is not Phase.DONE
    counting_down = before_release and zero_index is not None
    since_zero = 0.0 if zero_index is None else (written - zero_index) / rate_hz
    if before_release and zero_index is None:
        countdown = (rest.describe() if phase is Phase.WAITING_FOR_REST and rest is not None
                     else "")
        status_time = f"elapsed {elapsed:.0f} s, not zeroed yet"
    elif counting_down:
        countdown = release_countdown(since_zero, timeout)
        status_time = (f"elapsed {elapsed:.0f} s, release within "
                       f"{max(0, math.ceil(timeout - since_zero))} s")
    else:
        countdown = "" if band is None else decay_countdown(band, settings.settle_margin_s,
                                                            longest)
        status_time = f"elapsed {elapsed:.0f} s, remaining ≤ {longest - decayed:.0f} s"
    return RunDisplay(
        phase=PHASE_TITLES[phase],
        countdown=countdown,
        urgent=counting_down and timeout - since_zero <= URGENT_S,
        guidance=guidance(phase, repetition, repetitions, settings.release_displacement_m,
                          manual_release=manual_release),
        holding=phase in (Phase.WAITING, Phase.ARMED),
        labels=labels,
        decay_permille=int(min(1.0, decayed / longest) * 1000),
        decay_text=f"decay recorded: {decayed:.0f} s of at most {longest:g} s",
        status_time=status_time,
        status_samples=f"recorded: {written} samples",
    )


NO_LOST_SAMPLES = "lost samples: 0"


def lost_samples(error: DaqError | None) -> str | None:
    """The status bar's alarm when an acquisition ended on a gap or an overflow (it stops
    there: the samples after the fault are not recorded); None for any other ending."""
    if error is not None and error.kind in ("gap", "overflow"):
        return f"lost samples: from sample {error.sample_index} ({error.kind})"
    return None


def run_started_message(protocol: Protocol, out: Path) -> str:
    return f"run started: {protocol.name}, {protocol.repetitions} repetitions -> {out}"


def zeroing_message(repetition: int, repetitions: int) -> str:
    return f"repetition {repetition}/{repetitions}: zeroing"


def release_message(repetition: int, repetitions: int, at_s: float) -> str:
    return (f"repetition {repetition}/{repetitions}: release detected at {at_s:.2f} s "
            "(the decay is recorded)")


# -- a device or DAQ error, and a test repeated ---------------------------------------------------

STOP_AFTER_ERROR = "Stop the run"


def device_error_question(rep: RepetitionResult) -> str:
    """What the window asks after a test ended in a device or DAQ error."""
    return (f"Test {rep.index} ended in a device or DAQ error: {'; '.join(rep.reasons)}.\n"
            f"Reconnect the bench (cables, power, the chassis), then repeat test {rep.index} "
            "into a new file; or stop the run: the tests after it are reported not run.")


def repeat_after_error_label(rep: RepetitionResult) -> str:
    return f"Reconnect and repeat test {rep.index}"


def device_error_answered(rep: RepetitionResult, decision: Decision) -> str:
    if decision is Decision.REPEAT:
        return f"test {rep.index} is repeated into a new file (attempt {rep.attempt + 1})"
    return f"stopped after the error in test {rep.index}: the tests after it are not run"


def first_to_repeat(repetitions: int, attempts: list[RepetitionResult]) -> int:
    """The test the repeat box proposes: the first whose counting attempt did not pass (not
    run, aborted, an error, failed its criterion), else test 1."""
    for k in range(1, repetitions + 1):
        rep = counting_attempt(attempts, k)
        if rep is None or rep.verdict is not Verdict.PASS:
            return k
    return 1


def repeat_started_message(protocol: str, k: int, out: Path) -> str:
    return (f"repeating test {k} of {protocol} into a new file in {out}; the report is written "
            "anew with every attempt")


def changed_on_disk(protocol: Protocol) -> str:
    return (f"not started: {shown_path(protocol.path)} changed since it was chosen and is read "
            "again: check it, then Start")


def out_root_line(out_root: Path) -> str:
    return f"recordings go to a new folder in {out_root}"


NOTHING_RECORDED = "review only: nothing is recorded"


def out_folder_line(out: Path) -> str:
    return f"recordings: {out}"


# -- the bench --------------------------------------------------------------------------------

NOT_CONNECTED = "not connected"
CONNECTING = "connecting…"
IN_USE = "in use by the run (read again when it ends)"


def bench_line(choice: BenchChoice | None, channel_map: str | Path) -> str:
    """Which backend the window drives, and the channel map."""
    if choice is None:
        what = "none, review only (start with --simulated-hardware or --backend ni to run tests)"
    elif choice.simulated:
        speed = "max" if math.isinf(choice.speed) else f"x{choice.speed:g}"
        what = f"simulated bench (decay at speed {speed}; seed {choice.seed})"
    else:
        what = "NI-DAQmx" + (f" via gRPC {choice.ni_grpc}" if choice.ni_grpc
                             else " (local driver)")
    return f"backend: {what}; channel map {shown_path(channel_map)}"


def _devices(device: DeviceInfo) -> str:
    return ", ".join(f"{name}: {product}" for name, product in device.devices.items())


def devices_line(device: DeviceInfo) -> str:
    return f"{device.backend}: {_devices(device)}\n{device.synchronisation}"


def connected_message(device: DeviceInfo) -> str:
    return f"connected: {_devices(device)}"


def monitor_lost(error: DaqError | None) -> tuple[str, str]:
    """The message (with what to do next) and the devices line when the monitor stopped."""
    why = error or "the monitor stopped"
    return (f"bench: {why}. Check the bench and its connection, then press Connect again.",
            f"not connected: {why}")


def monitor_samples(samples: int) -> str:
    return f"monitor: {samples} samples"


def zeroed_message(offsets: dict[str, float]) -> str:
    lasers = ", ".join(f"{name} {value * MM:+.3f} mm" for name, value in offsets.items()
                       if name in ("z1", "z2"))
    return f"lasers zeroed (offsets {lasers}); each repetition zeroes again at rest"


def pretension_targets(parameters: Parameters) -> tuple[np.ndarray, str]:
    """The four corner tensions at rest, and how they follow from the parameters."""
    p = parameters
    targets = cables.corner_tensions(0.0, 0.0, p.k_c, p.b_c, p.T_w, p.l_o, p.f_pt)
    return targets, (
        f"targets at rest from the protocol's parameters: upper corners 2 (f_pt + T_w) = "
        f"{targets[0]:.2f} N, lower 2 f_pt = {targets[2]:.2f} N (each load cell carries two "
        "of the eight cable segments)")


def pretension_tolerance_line(tolerance: float) -> str:
    return (f"tolerance ±{tolerance:.1%} of each target (the protocol's [pretension] "
            "tolerance); amber within twice")


# -- the pre-run checklist ----------------------------------------------------------------------

CORNER_NAMES = ("corner 1", "corner 2", "corner 3", "corner 4")
NOT_READ = "not connected: Connect reads the bench"


def pretension_item(tensions: np.ndarray | None, targets: np.ndarray,
                    tolerance: float) -> ChecklistItem:
    """Each corner within ``tolerance`` (a fraction) of its target at rest; ``tensions``: the
    four load cells now (None: not read)."""
    if tensions is None or not np.all(np.isfinite(tensions)):
        return ChecklistItem("pretension", ItemState.NOT_OK, NOT_READ)
    errors = (np.asarray(tensions) - targets) / targets
    bad = [k for k in range(4) if abs(errors[k]) > tolerance]
    if not bad:
        worst = int(np.argmax(np.abs(errors)))
        return ChecklistItem("pretension", ItemState.OK,
                             f"all four within ±{tolerance:.1%} (farthest {CORNER_NAMES[worst]} "
                             f"{errors[worst]:+.1%})")
    said = "; ".join(f"{CORNER_NAMES[k]} {tensions[k]:.2f} N, {errors[k]:+.1%} of "
                     f"{targets[k]:.2f} N" for k in bad)
    return ChecklistItem("pretension", ItemState.NOT_OK,
                         f"{said} (at most ±{tolerance:.1%}): adjust the tensioners")


def zeroed_item(offsets: dict[str, float] | None) -> ChecklistItem:
    """The lasers zeroed on the monitor's connection (``offsets``: the Zero lasers' result,
    None: not since connecting)."""
    if offsets is None:
        return ChecklistItem("lasers zeroed", ItemState.NOT_OK,
                             "not since connecting: press Zero lasers at rest")
    lasers = ", ".join(f"{name} {value * MM:+.3f} mm" for name, value in offsets.items()
                       if name in ("z1", "z2"))
    return ChecklistItem("lasers zeroed", ItemState.OK, f"offsets {lasers}")


def rest_check(channels: ChannelMap, limits: AtRestLimits, raw: np.ndarray) -> RestCheck:
    """The at-rest judgement of the runner's gate over the monitor's newest raw samples
    (every channel of ``channels``; the window is ``limits.window_s``)."""
    judge = RestJudge(channels, limits)
    judge.feed(0, raw)
    return judge.check(waited_s=raw.shape[1] / channels.rate_hz)


def rest_item(check: RestCheck | None) -> ChecklistItem:
    if check is None:
        return ChecklistItem("at rest", ItemState.NOT_OK, NOT_READ)
    state = ItemState.OK if check.at_rest else ItemState.NOT_OK
    return ChecklistItem("at rest", state, check.describe())


def window_checklist(choice: BenchChoice, calibration_warning: str, *,
                     tensions: np.ndarray | None, targets: np.ndarray, tolerance: float,
                     zero_offsets: dict[str, float] | None,
                     rest: RestCheck | None) -> Checklist:
    """The checklist before Start, from the idle monitor's readings (not started anyway)."""
    return Checklist((pretension_item(tensions, targets, tolerance), zeroed_item(zero_offsets),
                      calibration_item(choice, calibration_warning), rest_item(rest)))


def checklist_text(item: ChecklistItem) -> str:
    """One item as the checklist shows it."""
    mark = "✔" if item.state is ItemState.OK else "✘"
    return f"{mark} {item.name}: {item.value}"


def checklist_colour(item: ChecklistItem) -> str:
    return PASS_COLOUR if item.state is ItemState.OK else ERROR_COLOUR


START_ANYWAY = "start anyway (recorded)"


def checklist_refused(checklist: Checklist) -> str:
    """Why Start did not start: the items not ok, and the way on."""
    names = ", ".join(i.name for i in checklist.failed)
    return (f"not started: the checklist has {len(checklist.failed)} item(s) not ok ({names}); "
            f"put them right, or tick \"start anyway\"")


def started_anyway_message(checklist: Checklist) -> str:
    return ("started anyway with the checklist not ok: "
            + "; ".join(i.describe() for i in checklist.failed))


def gauge_target(release: Release) -> tuple[float, float]:
    """The z1 gauge's hold target and tolerance (m): the protocol's ``[release]``."""
    return release.displacement_m, release.hold_tolerance_m


# -- the protocol -----------------------------------------------------------------------------


WINDOW_TITLE = "cdpr-bench: release tests"


def window_title(p: Protocol | None) -> str:
    """The window's title: the chosen protocol's heading, each change from its file marked."""
    return WINDOW_TITLE if p is None else f"{WINDOW_TITLE}: {p.heading}"


def no_checklist(*, backend: bool) -> str:
    """What "Before Start" says when there is no checklist to judge."""
    if not backend:
        return "review only (no backend): no run, nothing to check"
    return "choose a protocol: its tolerances make the checklist"


NOTE_PROMPT = "the parameters changed: write a note for this run (saved in every recording)"
NOTE_ASKED_AGAIN = ("the parameters changed: the note was cleared (it described other "
                    "parameters); write one for this run")
NOT_STARTED_NOTE_ASKED = ("not started: the parameters changed at Start and the note was "
                          "cleared; write one for this run (or leave it empty), then Start")


def report_of_other_parameters(path: Path) -> str:
    return f"report of the previous parameters (not these): {path}"


def protocol_html(p: Protocol) -> str:
    """The chosen protocol for a rich-text label: every text from the file escaped."""
    r = p.release
    return (f"<b>{escape(p.heading)}</b><br>{escape(p.description)}<br>"
            f"model <b>{escape(p.model.value)}</b>; {p.repetitions} repetitions; release from "
            f"{r.displacement_m * MM:+.1f} mm, band {r.band:.0%}, at most "
            f"{r.max_duration_s:g} s, stop {r.settle_margin_s:g} s after settling<br>"
            f"{escape(acceptance_line(p))}<br>"
            f"<span style='color:#666'>{escape(shown_path(p.path))}</span>")


def acceptance_line(p: Protocol) -> str:
    """The pass criterion in plain words."""
    return f"a repetition passes when: {p.acceptance.describe()}"


def protocol_chosen(p: Protocol) -> str:
    return f"protocol {p.name}: {shown_path(p.path)}"


def fixed_parameters(p: Protocol) -> str:
    adjustable = {a.name for a in p.adjustable}
    values = ", ".join(f"{name} = {value:g} {Parameters.unit(name)}"
                       for name, value in p.parameters.as_dict().items()
                       if name not in adjustable)
    return f"fixed parameters: {values}"


def invalid_protocol_html(error: str) -> str:
    return f"<b>invalid protocol</b>: {escape(error)}"


def invalid_protocol_message(path: Path, error: str) -> str:
    return f"protocol {path.name} is invalid: {error}"


def refused_protocol(error: Exception) -> str:
    return f"refused: {error}"


def refused_protocol_html(error: Exception) -> str:
    return f"<b>refused</b>: {escape(str(error))}"


def adjustable_label(adj: Adjustable) -> str:
    return f"{adj.name} ({Parameters.unit(adj.name)}), [{adj.minimum:g}, {adj.maximum:g}]"


def adjustable_tooltip(adj: Adjustable) -> str:
    return (f"{Parameters.description(adj.name)}; allowed [{adj.minimum:g}, {adj.maximum:g}] "
            f"{Parameters.unit(adj.name)}")


def adjustment_refused(name: str, text: str, reason: str) -> str:
    return f"{name} = {text!r} refused: {reason}"


def adjustment_set(name: str, value: float) -> str:
    return f"{name} set to {value:g} {Parameters.unit(name)}"


# -- the results ------------------------------------------------------------------------------

REPETITION_COLUMNS = ("test", "settling (s)", "simulated (s)", "RMS residual (mm)", "verdict",
                      "why", "recording")


def attempt_cell(rep: RepetitionResult, attempts: list[RepetitionResult]) -> str:
    """The test's number; when it was tried more than once (``attempts``: every attempt so
    far), which attempt this is and whether it counts."""
    tried = [a for a in attempts if a.index == rep.index]
    if len(tried) <= 1 and rep.attempt == 1:
        return str(rep.index)
    counts = counting_attempt(attempts, rep.index)
    said = ("counts" if counts is not None and counts.attempt == rep.attempt
            else "does not count")
    return f"{rep.index}, attempt {rep.attempt} ({said})"


def counting_note(attempts: list[RepetitionResult]) -> str:
    """Under the table once a test was tried more than once: which attempt counts."""
    indices = [a.index for a in attempts]
    if len(set(indices)) == len(indices) and all(a.attempt == 1 for a in attempts):
        return ""
    return f"several attempts of a test: {COUNTING_RULE}"


def repetition_cells(rep: RepetitionResult, attempts: list[RepetitionResult]) -> list[str]:
    """One row of the repetitions table, in the order of ``REPETITION_COLUMNS``; ``attempts``:
    every attempt so far (see ``attempt_cell``)."""
    rms = None if rep.rms_residual_m is None else rep.rms_residual_m * MM
    return [attempt_cell(rep, attempts), fmt(rep.settling_time_s),
            fmt(rep.simulated_settling_time_s),
            fmt(rms, 3), rep.verdict.value, "; ".join(rep.reasons), Path(rep.path).name]


def repetition_message(rep: RepetitionResult) -> str:
    attempt = "" if rep.attempt == 1 else f" (attempt {rep.attempt})"
    return (f"repetition {rep.index}{attempt}: {rep.verdict.value}: {'; '.join(rep.reasons)} -> "
            f"{rep.path}")


SPREAD_ROWS = ("Tests: mean ± SD", "Tests: min to max (range)")


def table2_rows(repetitions: int) -> list[str]:
    return ["Simulated", *[f"Test {k}" for k in range(1, repetitions + 1)], *SPREAD_ROWS]


def spread_cells(spread: SettlingSpread | None) -> list[str]:
    """The mean ± SD and the min to max of the tests that settled, as report.md writes them
    (no SD of a single test)."""
    if spread is None:
        return ["—", "—"]
    sd = fmt(spread.std_s if spread.n > 1 else None)
    return [f"{spread.mean_s:.2f} ± {sd} (n = {spread.n})",
            f"{spread.min_s:.2f} to {spread.max_s:.2f} ({spread.range_s:.2f})"]


def table2_column(simulated_s: float | None, repetitions: int,
                  results: list[RepetitionResult], spread: SettlingSpread | None, *,
                  final: bool) -> list[str]:
    """The Table 2-like column: simulated, then each test's attempt that counts among
    ``results`` (blank until it finishes; ``final``: the ones not run say so); a test without a
    settling time shows its verdict; then the ``spread`` of the tests that settled."""
    cells = [fmt(simulated_s)]
    for k in range(1, repetitions + 1):
        rep = counting_attempt(results, k)
        cells.append(("not run" if final else "") if rep is None else (
            rep.verdict.value if rep.settling_time_s is None else fmt(rep.settling_time_s)))
    return [*cells, *spread_cells(spread)]


def decay_title(rep: RepetitionResult) -> str:
    """The overlay plot's title for one repetition."""
    if rep.decay is None:
        return f"test {rep.index}: {rep.verdict.value}, no decay recorded"

    def seconds(value: float | None) -> str:
        return "none" if value is None else f"{fmt(value)} s"

    return (f"test {rep.index}: {rep.verdict.value}, settling {seconds(rep.settling_time_s)} "
            f"(simulated {seconds(rep.simulated_settling_time_s)})")


def settling_band_m(rep: RepetitionResult, band: float) -> float | None:
    """The settling band (m) about the equilibrium: ``band`` of the measured release."""
    if rep.release_displacement_m is None:
        return None
    return band * abs(rep.release_displacement_m)


def model_name(index: int) -> str:
    """The overlay's model: the simulation from test ``index``'s measured release."""
    return f"model (from test {index}'s release)"


def band_name(band_m: float) -> str:
    return f"band ±{band_m * MM:.2f} mm"


@dataclass(frozen=True)
class DecayCurves:
    """What the Results plots draw of one test (SI, about the equilibrium, ``t`` from the
    release): z1, z2, the model from its release, and the amplitude envelopes (one point per
    half cycle) where the band crossing shows."""

    index: int
    t: np.ndarray
    z1: np.ndarray
    z2: np.ndarray | None
    simulated: np.ndarray | None
    """The model's z1 at ``t[:simulated.size]``."""
    peaks: Envelope
    simulated_peaks: Envelope | None
    band_m: float | None
    settling_s: float | None


def decay_curves(rep: RepetitionResult, band: float) -> DecayCurves | None:
    """None when the test recorded no decay."""
    d = rep.decay
    if d is None:
        return None
    z1 = d.z1 - d.z_eq
    sim = rep.simulated_z1
    if sim is not None:
        sim = sim[:d.t.size]
    return DecayCurves(
        rep.index, d.t, z1, None if d.z2 is None else d.z2 - d.z_eq, sim, envelope(d.t, z1),
        None if sim is None else envelope(d.t[:sim.size], sim),
        settling_band_m(rep, band), rep.settling_time_s)


# -- the review -------------------------------------------------------------------------------

VERDICT_SENTENCES: dict[VerdictKind, str] = {
    VerdictKind.COMPLETE: "The run ended cleanly and the file passed every check.",
    VerdictKind.INTERRUPTED: (
        "The file was not closed: a run is still writing it (Reload reads what it added) or "
        "its writer stopped (a crash, a power cut); the data up to its last flush are shown. "
        "If no run is writing it, repeat this repetition."),
    VerdictKind.ABORTED: (
        "The run was stopped before its decay ended; the data up to the stop are kept. Repeat "
        "this repetition for a verdict."),
    VerdictKind.FAILED: (
        "The run ended on a fault (named below and in the events); the data up to it are "
        "kept. Put the fault right, then repeat this repetition."),
    VerdictKind.INVALID: (
        "The data read, but the run's model or parameters are not a set the models accept, so "
        "it is not analysed. Check the protocol or the import it came from and record it "
        "again."),
    VerdictKind.TRUNCATED: (
        "The file ends early (a copy cut short?). Copy it again from the bench PC."),
    VerdictKind.CORRUPT: (
        "The file is damaged: part of it no longer reads as it was written. Copy it again from "
        "the bench PC or a backup; if the original is damaged too, repeat the run."),
    VerdictKind.NEWER_FORMAT: (
        "A newer cdpr-bench wrote it. Update cdpr-bench on this computer to read it."),
    VerdictKind.NOT_A_RECORDING: (
        "It is not a cdpr-bench recording (another program's file, or no HDF5 file at all). "
        "Open a recording a run wrote (<protocol>_rep<k>.h5)."),
    VerdictKind.MISSING: (
        "The file is not there (moved or deleted?). Open it where it is now."),
}
"""Per verdict kind, what it means and what to do next, in one or two plain sentences."""
WITHOUT_DETAIL = frozenset({VerdictKind.CORRUPT})
"""Kinds whose validator line is not shown: a damaged file's is HDF5's own wording (it goes to
the log)."""


def verdict_kind_colour(kind: VerdictKind) -> str | None:
    """The verdict's background: none for a complete file, amber for a record that reads but
    ended early, red for one that cannot be analysed."""
    if kind is VerdictKind.COMPLETE:
        return None
    return "#ffe4a8" if kind in (VerdictKind.INTERRUPTED, VerdictKind.ABORTED,
                                 VerdictKind.FAILED) else "#ffb3b3"


def verdict_detail(review: Review) -> str:
    """The validator's line without its kind, as the review shows it ("" where hidden)."""
    if review.kind in WITHOUT_DETAIL:
        return ""
    return review.verdict.removeprefix(f"{review.kind.value}: ")


def _plain(text: str) -> str:
    """Text from a file shown as itself in rich text (a "<" is no tag)."""
    return escape(text, quote=False)


def _quantity(value: float, unit: str) -> str:
    return f"{value:g}" if unit in ("", "1") else f"{value:g} {unit}"


def review_parameters(run: RunDescription) -> list[str]:
    """The recorded parameters, each change from the protocol marked (in bold, with the
    protocol's value), and a line on the changes."""
    if run.parameters is None:
        return ["<b>parameters</b>: not a valid set (see the verdict)"]
    changed = {a.name: a for a in run.adjustments or ()}
    values = []
    for name, value in run.parameters.as_dict().items():
        if name in changed:
            values.append(f"<b>{_plain(changed[name].describe())}</b>")
        else:
            values.append(f"{name} = {_quantity(value, Parameters.unit(name))}")
    if run.adjustments is None:
        changes = "changes from the protocol: not listed in the file"
    elif not run.adjustments:
        changes = "no changes from the protocol"
    else:
        changes = f"{len(run.adjustments)} changed from the protocol (in bold)"
    return [f"<b>parameters</b> ({changes}): " + ", ".join(values)]


def review_html(review: Review) -> str:
    """Everything the Review tab says about one file: its verdict in the validator's kind with
    what to do next, then what the run was, its parameters and the analysis."""
    colour = verdict_kind_colour(review.kind)
    style = f" style='background:{colour}'" if colour else ""
    head = (f"<b>{_plain(review.path.name)}</b> &nbsp;<b{style}>&nbsp;{review.kind.value}"
            "&nbsp;</b>")
    if not review.readable:
        head += ": cannot open it"
    lines = [head, _plain(VERDICT_SENTENCES[review.kind])]
    detail = verdict_detail(review)
    if detail:
        lines.append(f"<span style='color:#555'>validate: {_plain(detail)}</span>")
    run = review.run
    if run is None:
        return "<br>".join(lines)
    protocol = _plain(run.protocol_name) if run.protocol_name else "none recorded"
    model = run.model.value if run.model else "not valid"
    seconds = review.n_samples / review.rate_hz if review.rate_hz > 0 else 0.0
    lines += [
        "",
        f"<b>protocol</b> {protocol}; <b>title</b> {_plain(run.title) or '—'}",
        f"model {model}; {review.n_samples} samples at {review.rate_hz:g} Hz "
        f"({seconds:.1f} s); started {_plain(run.start_time) or '—'}",
        f"<b>operator</b> {_plain(run.operator) or 'not given'}; <b>note</b> "
        f"{_plain(run.note) or 'none'}",
        *review_parameters(run),
        review_checklist(run.checklist),
        "",
        *review_analysis(review),
    ]
    return "<br>".join(lines)


def review_checklist(checklist: Checklist | None) -> str:
    """The pre-run checklist the recording's run started with: every item's state, what was
    read for those not ok, and whether the operator started anyway."""
    if checklist is None:
        return "<b>pre-run checklist</b> none in the file (a record outside a run, or older)"
    items = "; ".join(
        f"{_plain(i.name)} {i.state.value}"
        + (f" (<span style='background:{ERROR_COLOUR}'>{_plain(i.value)}</span>)"
           if i.state is ItemState.NOT_OK else "")
        for i in checklist.items)
    head = "all ok" if checklist.ok else f"{len(checklist.failed)} not ok"
    if checklist.started_anyway:
        head += ", <b>started anyway</b>"
    return f"<b>pre-run checklist</b> {head}: {items}"


def review_analysis(review: Review) -> list[str]:
    """The settling time and the model's from the measured release, or why there are none."""
    m, c = review.measured, review.comparison
    lines = []
    if m is not None:
        lines.append(f"<b>settling</b> ({review.band:.0%} band): "
                     + (f"{m.time_s:.2f} s" if m.settled else "not settled in the record"))
    if c is not None:
        sim = c.simulated
        lines.append(f"<b>model</b> from the measured release ({c.release_displacement_m * MM:+.2f}"
                     f" mm): settling {fmt(sim.time_s if sim.settled else None)} s; RMS "
                     f"residual {c.rms_residual_m * MM:.3f} mm")
    if review.analysis_note:
        lines.append(_plain(review.analysis_note))
    return lines


def review_message(review: Review) -> tuple[str, bool]:
    """The message-list line for a file read, and whether it is an error (one that cannot be
    opened)."""
    if review.readable:
        return f"opened {review.path}: {review.verdict}", False
    said = verdict_detail(review) or VERDICT_SENTENCES[review.kind]
    return f"cannot open {review.path}: {review.kind.value}: {said}", True


def review_item(review: Review, label: str) -> str:
    """One file in the Review tab's list."""
    return f"{label}: {review.kind.value}"


def nothing_to_plot(review: Review) -> str:
    """What the plot's place says when the file has no decay to draw."""
    if not review.readable:
        return f"nothing to plot: {review.path.name} cannot be opened ({review.kind.value})"
    return f"nothing to plot: {review.analysis_note}"


def overlay_title(count: int) -> str:
    return f"z1 of {count} recordings from their releases"


def review_plot_title(review: Review) -> str:
    """The title over one file's decay: with the model, or about the zero taken at rest."""
    if review.comparison is not None:
        return f"{review.path.name}: recorded decay and the model from its release"
    return f"{review.path.name}: recorded decay, not compared with the model"
