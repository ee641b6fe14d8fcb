"""The protocol runner: the one sequence of release tests that the GUI and the command line use.

Per protocol: per repetition, a backend from the factory, one acquisition (wait for the bench to
come to rest, zero, wait for the release, record until settled plus a margin or the maximum
duration) into its own recording, then the analysis (measured settling time about the
equilibrium of the settled tail; the simulation of the protocol's parameters from the measured
release; RMS residual) and the verdict. Progress goes to one callback; ``request_stop`` aborts
the current recording and skips the rest.

Between repetitions the runner is a gate, not a loop. A repetition that failed with a device or
DAQ error (``daq.errors.DaqError.device_error``: device lost, overflow, gap, no samples in time,
a sensor out of range, the recording not written, the backend not opened) asks
``on_device_error`` what to do: STOP (the default: every remaining repetition of the run is
"not run", with the reason) or REPEAT (the operator reconnected: the same repetition again, as a
new attempt). A release timeout, a bench not at rest or a failed verdict are not device errors:
the protocol goes on. After ``run``, ``repeat`` runs one repetition again into a new file
(``NAME_repK_attemptA.h5``); each repetition counts its last complete attempt (its last attempt
when none completed), and ``summary()`` lists every attempt.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import enum
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis import Settling, simulated_settling_time
from app import __version__
from app.catalogue.hook import CatalogueWriter
from app.decay import Decay, compare_with_model, measured_settling, recorded_decay
from app.limits import MAX_NOTE_CHARS, MAX_OPERATOR_CHARS
from app.protocol import Protocol
from daq.acquisition import Acquisition, AcquisitionSettings, Progress, StopReason
from daq.backend import Backend
from daq.channels import ChannelMap
from daq.checklist import Checklist
from daq.errors import DaqError
from daq.reader import open_recording
from daq.recording import RecordingWriter, RunMetadata, RunStatus
from daq.variability import BenchTruth

BackendFactory = Callable[[Protocol, int], Backend]
"""(protocol, repetition number from 1) -> the backend for that repetition (called again for
each attempt of it)."""

MAX_ATTEMPTS = 20
"""Attempts of one repetition at most (the first run and its repeats)."""

COUNTING_RULE = ("each repetition counts its last complete attempt (its last attempt when none "
                 "completed)")


class Decision(enum.Enum):
    """What ``on_device_error`` decides after a repetition failed with a device or DAQ error."""

    STOP = "stop"
    """Stop: the remaining repetitions (of this protocol and of the later ones) are not run."""
    REPEAT = "repeat"
    """Run the same repetition again (a new attempt), then go on."""


def stop_after_device_error(_failed: RepetitionResult) -> Decision:
    """The headless policy: a device or DAQ error stops the run."""
    return Decision.STOP


def check_operator(operator: str, note: str) -> None:
    """The operator's name (one line) and note within their bounds, or ValueError."""
    if len(operator) > MAX_OPERATOR_CHARS or "\n" in operator:
        raise ValueError(f"operator name: one line of at most {MAX_OPERATOR_CHARS} characters")
    if len(note) > MAX_NOTE_CHARS:
        raise ValueError(f"note: at most {MAX_NOTE_CHARS} characters ({len(note)} given)")


class Verdict(enum.Enum):
    PASS = "pass"
    FAIL = "fail"
    ABORTED = "aborted"
    ERROR = "error"
    """The recording failed (a fault): no verdict on the physics."""


@dataclass(frozen=True)
class RepetitionResult:
    protocol: str
    index: int
    path: str
    """The recording; "" when none was made (the backend did not open)."""
    status: RunStatus
    verdict: Verdict
    reasons: tuple[str, ...]
    settling_time_s: float | None = None
    simulated_settling_time_s: float | None = None
    rms_residual_m: float | None = None
    release_displacement_m: float | None = None
    truth: BenchTruth | None = None
    """What the simulated bench did (its drawn variability), when it recorded that."""
    attempt: int = 1
    """1 for the repetition's first run, 2... for each repeat of it."""
    device_error: bool = False
    """The recording failed with a device or DAQ error (see the module docstring): the run stops
    after it unless ``on_device_error`` says REPEAT."""
    decay: Decay | None = field(default=None, repr=False, compare=False)
    simulated_z1: np.ndarray | None = field(default=None, repr=False, compare=False)


def counting_attempt(attempts: Sequence[RepetitionResult], index: int) -> RepetitionResult | None:
    """Of ``attempts`` (in the order they ran), the one that counts for repetition ``index``
    (``COUNTING_RULE``); None when it has none."""
    tried = [a for a in attempts if a.index == index]
    complete = [a for a in tried if a.status is RunStatus.COMPLETE]
    return (complete or tried or [None])[-1]


@dataclass(frozen=True)
class SettlingSpread:
    """How the repetitions' measured settling times scatter (s)."""

    n: int
    mean_s: float
    std_s: float
    """Sample standard deviation (n - 1 in the denominator); NaN for a single repetition."""
    min_s: float
    max_s: float

    @property
    def range_s(self) -> float:
        return self.max_s - self.min_s

    @classmethod
    def of(cls, times: Sequence[float]) -> SettlingSpread | None:
        """The spread of ``times``; None when there are none."""
        values = np.asarray(times, dtype=float)
        if not values.size:
            return None
        std = float(np.std(values, ddof=1)) if values.size > 1 else float("nan")
        return cls(int(values.size), float(values.mean()), std, float(values.min()),
                   float(values.max()))


@dataclass(frozen=True)
class ProtocolResult:
    protocol: Protocol
    simulated_settling_time_s: float | None
    """The protocol's nominal release, simulated (the 'Simulated' row of Table 2)."""
    attempts: tuple[RepetitionResult, ...]
    """Every attempt of every repetition, in the order they ran."""
    not_run_reason: str = ""
    """Why the repetitions in ``not_run`` did not run ('' when every one ran)."""

    @property
    def repetitions(self) -> tuple[RepetitionResult, ...]:
        """The attempt that counts for each repetition that ran, by index (``counting``)."""
        indices = sorted({a.index for a in self.attempts})
        return tuple(self.counting(k) for k in indices)

    def counting(self, index: int) -> RepetitionResult | None:
        """Repetition ``index``'s last complete attempt, else its last attempt; None: not run."""
        return counting_attempt(self.attempts, index)

    def attempts_of(self, index: int) -> tuple[RepetitionResult, ...]:
        return tuple(a for a in self.attempts if a.index == index)

    @property
    def not_run(self) -> tuple[int, ...]:
        """The repetitions (from 1) with no attempt."""
        ran = {a.index for a in self.attempts}
        return tuple(k for k in range(1, self.protocol.repetitions + 1) if k not in ran)

    @property
    def spread(self) -> SettlingSpread | None:
        """Of the repetitions that settled."""
        return SettlingSpread.of([r.settling_time_s for r in self.repetitions
                                  if r.settling_time_s is not None])

    @property
    def verdict(self) -> Verdict:
        verdicts = {r.verdict for r in self.repetitions}
        for worst in (Verdict.ERROR, Verdict.ABORTED, Verdict.FAIL):
            if worst in verdicts:
                return worst
        if len(self.repetitions) < self.protocol.repetitions:
            return Verdict.ABORTED
        return Verdict.PASS


@dataclass(frozen=True)
class RepeatChecklist:
    """The pre-run checklist as it stood before a repeat of ``protocol``'s test
    ``repetition`` (its ``attempt``) after the run."""

    protocol: str
    repetition: int
    attempt: int
    checklist: Checklist


@dataclass(frozen=True)
class RunSummary:
    protocols: tuple[ProtocolResult, ...]
    """Every protocol of the run, also those that never started (no attempt)."""
    started: str
    finished: str
    aborted: bool
    """The operator stopped the run (``request_stop``) before its end."""
    software_version: str = __version__
    operator: str = ""
    note: str = ""
    stopped_by: str = ""
    """The device or DAQ error that stopped the run ('' when none did)."""
    checklist: Checklist | None = None
    """The pre-run checklist as it stood at Start (None: the run had none)."""
    repeat_checklists: tuple[RepeatChecklist, ...] = ()
    """The checklist judged again before each repeat after the run, in order."""

    @property
    def all_passed(self) -> bool:
        return (not self.aborted and not self.stopped_by
                and all(p.verdict is Verdict.PASS for p in self.protocols))

    @property
    def status(self) -> str:
        """``aborted`` (by the operator), ``stopped`` (by a device or DAQ error) or
        ``complete``."""
        return "aborted" if self.aborted else "stopped" if self.stopped_by else "complete"


class RunnerStage(enum.Enum):
    REPETITION_STARTED = "repetition started"
    ACQUIRING = "acquiring"
    ANALYSING = "analysing"
    REPETITION_DONE = "repetition done"
    FINISHED = "finished"


@dataclass(frozen=True)
class RunnerProgress:
    stage: RunnerStage
    protocol: str
    repetition: int
    repetitions: int
    acquisition: Progress | None = None
    """While ACQUIRING: the acquisition's progress (its ``rest`` says why it waits for the
    bench to come to rest)."""
    result: RepetitionResult | None = None
    attempt: int = 1


class ProtocolRunner:
    """Runs protocols one after the other; safe to drive from a GUI thread via callbacks.

    ``on_progress`` and ``on_device_error`` run in the runner's thread. ``on_device_error``
    (default: ``stop_after_device_error``) may block, e.g. until the operator answered
    "reconnect and repeat repetition k, or stop"; ``request_stop`` does not interrupt it, so a
    window's hook returns STOP when its operator stops. ``bounded_rest_wait`` False (a window,
    whose operator sees why and can abort) waits for the bench to come to rest without the
    protocol's ``at_rest.max_wait_s`` (the recordings then say ``max_wait_s: null``).
    """

    def __init__(
        self,
        protocols: Sequence[Protocol],
        backend_factory: BackendFactory,
        channels: ChannelMap,
        out_dir: Path,
        *,
        on_progress: Callable[[RunnerProgress], None] | None = None,
        on_device_error: Callable[[RepetitionResult], Decision] = stop_after_device_error,
        progress_interval_s: float = 0.25,
        operator: str = "",
        note: str = "",
        run_id: str = "",
        shunt_check: dict[str, object] | None = None,
        bounded_rest_wait: bool = True,
        checklist: Checklist | None = None,
        catalogue: CatalogueWriter | None = None,
    ):
        self.protocols = tuple(protocols)
        self.backend_factory = backend_factory
        self.channels = channels
        self.out_dir = Path(out_dir)
        self._on_progress = on_progress or (lambda _p: None)
        self._on_device_error = on_device_error
        self._progress_interval = progress_interval_s
        check_operator(operator, note)
        self.operator = operator
        self.note = note
        self.nominal_settling_time_s: dict[str, float | None] = {}
        """Per protocol name, its nominal release simulated (known before its repetitions)."""
        self.run_id = run_id
        """Written into every recording (and the run log's lines)."""
        self.shunt_check = shunt_check
        """The shunt check made before the run, written into every recording."""
        self.bounded_rest_wait = bounded_rest_wait
        self.checklist = checklist
        """The pre-run checklist at Start, written into every recording and the summary."""
        self._repeat_checklists: list[RepeatChecklist] = []
        self.catalogue = catalogue
        """Where each closed recording is indexed (None: nowhere)."""
        self._stop = threading.Event()
        self._current: Acquisition | None = None
        self._lock = threading.Lock()
        self._attempts: dict[str, list[RepetitionResult]] = {p.name: [] for p in self.protocols}
        self._not_run_reason: dict[str, str] = {}
        self._stopped_by = ""
        self._stop_seen = False
        """The operator stopped the run, or a repeat, at least once."""
        self._started = ""
        self._finished = ""

    def request_stop(self) -> None:
        """Abort the current recording (saved as aborted) and skip what remains."""
        self._stop.set()
        with self._lock:
            if self._current is not None:
                self._current.request_stop()

    @property
    def current_acquisition(self) -> Acquisition | None:
        """The running acquisition, for displays that poll its live buffer."""
        return self._current

    def recording_path(self, protocol: Protocol, repetition: int, attempt: int = 1) -> Path:
        """``NAME_repK.h5`` for the first attempt, ``NAME_repK_attemptA.h5`` for the others."""
        tail = "" if attempt == 1 else f"_attempt{attempt}"
        return self.out_dir / f"{protocol.name}_rep{repetition}{tail}.h5"

    def run(self) -> RunSummary:
        """Every repetition of every protocol, stopping after a device or DAQ error unless
        ``on_device_error`` says REPEAT; the summary of the run."""
        self._stop.clear()
        self._started = _now()
        for protocol in self.protocols:
            if self._stop.is_set() or self._stopped_by:
                self._not_run_reason.setdefault(protocol.name, self._why_not_run())
                continue
            self._run_protocol(protocol)
        self._stop_seen |= self._stop.is_set()
        self._finished = _now()
        self._on_progress(RunnerProgress(RunnerStage.FINISHED, "", 0, 0))
        return self.summary()

    def repeat(self, protocol: str, k: int, checklist: Checklist | None = None
               ) -> RepetitionResult:
        """Run repetition ``k`` of the protocol named ``protocol`` again, after ``run`` (an
        abort, a release timeout, a failed verdict, a device error the operator fixed), into a
        new file; ``summary()`` then lists it as the repetition's next attempt. ``checklist``:
        the pre-run checklist judged again for it (its recording holds that one; None: the one
        at Start). ValueError for an unknown protocol or repetition, or beyond MAX_ATTEMPTS."""
        chosen = next((p for p in self.protocols if p.name == protocol), None)
        if chosen is None:
            raise ValueError(f"no protocol {protocol!r} in this run")
        if not 1 <= k <= chosen.repetitions:
            raise ValueError(f"{protocol} has repetitions 1 to {chosen.repetitions}, not {k}")
        if len([a for a in self._attempts[protocol] if a.index == k]) >= MAX_ATTEMPTS:
            raise ValueError(f"{protocol} repetition {k}: {MAX_ATTEMPTS} attempts already")
        self._stop.clear()
        if protocol not in self.nominal_settling_time_s:
            self._simulate_nominal(chosen)
        rep = self._attempt(chosen, k, checklist)
        self._stop_seen |= self._stop.is_set()
        self._finished = _now()
        return rep

    def summary(self) -> RunSummary:
        """The run so far: every protocol with every attempt and what was not run. It is
        aborted while a repetition the operator stopped is not run or counts an aborted
        attempt, stopped (``stopped_by``) while one a device error stopped is not run."""
        results = self._results()
        missing = any(p.not_run for p in results)
        aborted = self._stop_seen and (missing or any(
            r.verdict is Verdict.ABORTED for p in results for r in p.repetitions))
        return RunSummary(results, self._started, self._finished, aborted=aborted,
                          operator=self.operator, note=self.note,
                          stopped_by=self._stopped_by if missing else "",
                          checklist=self.checklist,
                          repeat_checklists=tuple(self._repeat_checklists))

    def _results(self) -> tuple[ProtocolResult, ...]:
        out = []
        for p in self.protocols:
            result = ProtocolResult(p, self.nominal_settling_time_s.get(p.name),
                                    tuple(self._attempts[p.name]))
            reason = self._not_run_reason.get(p.name, "") if result.not_run else ""
            out.append(dataclasses.replace(result, not_run_reason=reason))
        return tuple(out)

    def _why_not_run(self) -> str:
        return self._stopped_by or "the run was stopped"

    # -- one protocol -------------------------------------------------------------------------

    def _simulate_nominal(self, protocol: Protocol) -> None:
        nominal = simulated_settling_time(
            protocol.model, protocol.parameters, z1_0=protocol.release.displacement_m,
            band=protocol.release.band, duration=protocol.release.max_duration_s,
        )
        self.nominal_settling_time_s[protocol.name] = nominal.time_s if nominal.settled else None

    def _run_protocol(self, protocol: Protocol) -> None:
        self._simulate_nominal(protocol)
        for k in range(1, protocol.repetitions + 1):
            if self._stop.is_set() or self._stopped_by:
                self._not_run_reason[protocol.name] = self._why_not_run()
                return
            rep = self._attempt(protocol, k)
            while rep.device_error:
                decision = self._on_device_error(rep)
                if (decision is not Decision.REPEAT or self._stop.is_set()
                        or rep.attempt >= MAX_ATTEMPTS):
                    self._stopped_by = (f"stopped after a device or DAQ error in {protocol.name} "
                                        f"repetition {k}: {'; '.join(rep.reasons)}")
                    break
                rep = self._attempt(protocol, k)

    def _attempt(self, protocol: Protocol, k: int, checklist: Checklist | None = None
                 ) -> RepetitionResult:
        """One attempt of repetition ``k`` into a new file; recorded in ``_attempts``
        (``checklist``: judged for this attempt, None: the one at Start)."""
        attempt = 1 + len([a for a in self._attempts[protocol.name] if a.index == k])
        while self.recording_path(protocol, k, attempt).exists():  # never overwrite
            attempt += 1
        if checklist is not None:
            self._repeat_checklists.append(RepeatChecklist(protocol.name, k, attempt, checklist))
        rep = self._run_repetition(protocol, k, attempt,
                                  checklist if checklist is not None else self.checklist)
        self._attempts[protocol.name].append(rep)
        return rep

    def _run_repetition(self, protocol: Protocol, k: int, attempt: int,
                        checklist: Checklist | None) -> RepetitionResult:
        n = protocol.repetitions
        name = protocol.name
        self._on_progress(RunnerProgress(RunnerStage.REPETITION_STARTED, name, k, n,
                                         attempt=attempt))
        channels = self.channels.without(
            *[c for c in self.channels.names if c not in protocol.required_sensors]
        )
        missing = [s for s in protocol.required_sensors if s not in channels]
        path = self.recording_path(protocol, k, attempt)
        if missing:
            return self._error(protocol, k, attempt,
                               f"bench has no channel {', '.join(missing)}")
        at_rest = (protocol.at_rest if self.bounded_rest_wait
                   else dataclasses.replace(protocol.at_rest, max_wait_s=None))
        settings = AcquisitionSettings(
            max_duration_s=protocol.release.max_duration_s,
            release_displacement_m=protocol.release.displacement_m,
            release_timeout_s=protocol.release.release_timeout_s,
            stop_when_settled=True,
            settle_band=protocol.release.band,
            settle_margin_s=protocol.release.settle_margin_s,
            at_rest=at_rest,
        )
        title = f"{protocol.heading}, repetition {k}/{n}" + (
            "" if attempt == 1 else f", attempt {attempt}")

        def writer(device):
            meta = RunMetadata(
                software_version=__version__, device=device, model=protocol.model,
                parameters=protocol.parameters, adjustments=protocol.changes,
                title=title,
                protocol_name=name, protocol_text=protocol.text,
                settings={**settings.as_dict(), "repetition": k, "repetitions": n,
                          "attempt": attempt,
                          "pretension_tolerance": protocol.pretension_tolerance},
                operator=self.operator, note=self.note,
                run_id=self.run_id, shunt_check=self.shunt_check, checklist=checklist,
            )
            return RecordingWriter.create(path, channels, meta)

        def forward(progress: Progress) -> None:
            self._on_progress(RunnerProgress(RunnerStage.ACQUIRING, name, k, n, progress,
                                             attempt=attempt))

        acquisition = Acquisition(self.backend_factory(protocol, k), channels, writer, settings,
                                  on_progress=forward,
                                  progress_interval_s=self._progress_interval)
        with self._lock:
            self._current = acquisition
            if self._stop.is_set():
                acquisition.request_stop()
        result = acquisition.run()
        with self._lock:
            self._current = None
        if not result.path:  # the backend did not open: no recording was made
            return self._error(protocol, k, attempt, str(result.error))
        self._on_progress(RunnerProgress(RunnerStage.ANALYSING, name, k, n, attempt=attempt))
        rep = self._analyse(protocol, k, attempt, Path(result.path), result.status, result.error)
        if self.catalogue is not None:
            self.catalogue.add_recording(result.path, rep.verdict.value)
        self._on_progress(RunnerProgress(RunnerStage.REPETITION_DONE, name, k, n, result=rep,
                                         attempt=attempt))
        return rep

    def _error(self, protocol: Protocol, k: int, attempt: int, why: str) -> RepetitionResult:
        """A repetition that made no recording (its path is empty): the backend did not open
        or lacks a channel, a device or DAQ error."""
        rep = RepetitionResult(protocol.name, k, "", RunStatus.FAILED, Verdict.ERROR, (why,),
                               attempt=attempt, device_error=True)
        self._on_progress(RunnerProgress(RunnerStage.REPETITION_DONE, protocol.name, k,
                                         protocol.repetitions, result=rep, attempt=attempt))
        return rep

    # -- analysis -----------------------------------------------------------------------------

    def _analyse(self, protocol: Protocol, k: int, attempt: int, path: Path, status: RunStatus,
                 failure: DaqError | None) -> RepetitionResult:
        with open_recording(path) as rec:
            decay = recorded_decay(rec)
            truth = rec.bench_truth
        error = str(failure) if failure is not None else ""
        base = dict(protocol=protocol.name, index=k, path=str(path), status=status, truth=truth,
                    attempt=attempt,
                    device_error=status is RunStatus.FAILED and failure is not None
                    and failure.device_error)
        if status is RunStatus.ABORTED:
            return RepetitionResult(**base, verdict=Verdict.ABORTED,
                                    reasons=(error or StopReason.ABORTED.value,),
                                    decay=decay)
        if status is RunStatus.FAILED or decay is None:
            return RepetitionResult(**base, verdict=Verdict.ERROR,
                                    reasons=(error or "no release recorded",), decay=decay)
        measured = measured_settling(decay, protocol.release.band)
        comparison = compare_with_model(decay, protocol.model, protocol.parameters,
                                        protocol.release.band,
                                        2 * protocol.release.max_duration_s)
        simulated = comparison.simulated
        verdict, reasons = judge(protocol, measured, simulated)
        return RepetitionResult(
            **base, verdict=verdict, reasons=reasons,
            settling_time_s=measured.time_s if measured.settled else None,
            simulated_settling_time_s=simulated.time_s if simulated.settled else None,
            rms_residual_m=comparison.rms_residual_m,
            release_displacement_m=comparison.release_displacement_m, decay=decay,
            simulated_z1=comparison.simulated_z1,
        )


def judge(protocol: Protocol, measured: Settling, simulated: Settling) -> tuple[
    Verdict, tuple[str, ...]
]:
    """Apply the protocol's acceptance criteria; returns the verdict and one line per criterion."""
    a = protocol.acceptance
    if not measured.settled:
        return Verdict.FAIL, (
            f"did not settle within the record ({protocol.release.max_duration_s:g} s)",
        )
    ts = measured.time_s
    reasons, ok = [], True
    if a.max_settling_time_s is not None:
        good = ts < a.max_settling_time_s
        ok &= good
        reasons.append(f"settling {ts:.2f} s {'<' if good else '>='} {a.max_settling_time_s:g} s")
    if a.simulated_tolerance is not None:
        if not simulated.settled:
            ok = False
            reasons.append("the simulation did not settle: no comparison")
        else:
            deviation = abs(ts - simulated.time_s) / simulated.time_s
            good = deviation <= a.simulated_tolerance
            ok &= good
            reasons.append(f"{deviation:.1%} from the simulated {simulated.time_s:.2f} s "
                           f"({'within' if good else 'beyond'} {a.simulated_tolerance:.0%})")
    if a.min_reduction is not None and a.reference_settling_time_s is not None:
        reduction = 1.0 - ts / a.reference_settling_time_s
        good = reduction >= a.min_reduction
        ok &= good
        reasons.append(f"{reduction:.1%} shorter than {a.reference_settling_time_s:g} s "
                       f"({'>=' if good else '<'} {a.min_reduction:.0%})")
    return (Verdict.PASS if ok else Verdict.FAIL), tuple(reasons)


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
