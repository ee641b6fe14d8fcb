"""The protocol runner: the one sequence of release tests that the GUI and the command line use.

Per protocol: per repetition, a backend from the factory, one acquisition (zero, wait for the
release, record until settled plus a margin or the maximum duration) into its own recording, then
the analysis (measured settling time about the equilibrium of the settled tail; the simulation of
the protocol's parameters from the measured release; RMS residual) and the verdict. Progress goes
to one callback; ``request_stop`` aborts the current recording and skips the rest.
"""

from __future__ import annotations

import datetime as dt
import enum
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from analysis import Settling, simulated_settling_time
from app import __version__
from app.decay import Decay, compare_with_model, measured_settling, recorded_decay
from app.limits import MAX_NOTE_CHARS, MAX_OPERATOR_CHARS
from app.protocol import Protocol
from daq.acquisition import Acquisition, AcquisitionSettings, Progress, StopReason
from daq.backend import Backend
from daq.channels import ChannelMap
from daq.reader import open_recording
from daq.recording import RecordingWriter, RunMetadata, RunStatus
from daq.variability import BenchTruth

BackendFactory = Callable[[Protocol, int], Backend]
"""(protocol, repetition number from 1) -> a fresh backend for that repetition."""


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
    decay: Decay | None = field(default=None, repr=False, compare=False)
    simulated_z1: np.ndarray | None = field(default=None, repr=False, compare=False)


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
    repetitions: tuple[RepetitionResult, ...]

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
class RunSummary:
    protocols: tuple[ProtocolResult, ...]
    started: str
    finished: str
    aborted: bool
    software_version: str = __version__
    operator: str = ""
    note: str = ""

    @property
    def all_passed(self) -> bool:
        return not self.aborted and all(p.verdict is Verdict.PASS for p in self.protocols)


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
    result: RepetitionResult | None = None


class ProtocolRunner:
    """Runs protocols one after the other; safe to drive from a GUI thread via callbacks."""

    def __init__(
        self,
        protocols: Sequence[Protocol],
        backend_factory: BackendFactory,
        channels: ChannelMap,
        out_dir: Path,
        *,
        on_progress: Callable[[RunnerProgress], None] | None = None,
        progress_interval_s: float = 0.25,
        operator: str = "",
        note: str = "",
        run_id: str = "",
        shunt_check: dict[str, object] | None = None,
    ):
        self.protocols = tuple(protocols)
        self.backend_factory = backend_factory
        self.channels = channels
        self.out_dir = Path(out_dir)
        self._on_progress = on_progress or (lambda _p: None)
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
        self._stop = threading.Event()
        self._current: Acquisition | None = None
        self._lock = threading.Lock()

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

    def recording_path(self, protocol: Protocol, repetition: int) -> Path:
        return self.out_dir / f"{protocol.name}_rep{repetition}.h5"

    def run(self) -> RunSummary:
        self._stop.clear()
        started = _now()
        results = []
        for protocol in self.protocols:
            if self._stop.is_set():
                break
            results.append(self._run_protocol(protocol))
        incomplete = len(results) < len(self.protocols) or any(
            len(r.repetitions) < r.protocol.repetitions
            or any(rep.verdict is Verdict.ABORTED for rep in r.repetitions) for r in results)
        summary = RunSummary(tuple(results), started, _now(),
                             aborted=self._stop.is_set() and incomplete,
                             operator=self.operator, note=self.note)
        self._on_progress(RunnerProgress(RunnerStage.FINISHED, "", 0, 0))
        return summary

    # -- one protocol -------------------------------------------------------------------------

    def _run_protocol(self, protocol: Protocol) -> ProtocolResult:
        nominal = simulated_settling_time(
            protocol.model, protocol.parameters, z1_0=protocol.release.displacement_m,
            band=protocol.release.band, duration=protocol.release.max_duration_s,
        )
        self.nominal_settling_time_s[protocol.name] = nominal.time_s if nominal.settled else None
        reps = []
        for k in range(1, protocol.repetitions + 1):
            if self._stop.is_set():
                break
            reps.append(self._run_repetition(protocol, k))
        return ProtocolResult(protocol, nominal.time_s if nominal.settled else None, tuple(reps))

    def _run_repetition(self, protocol: Protocol, k: int) -> RepetitionResult:
        n = protocol.repetitions
        name = protocol.name
        self._on_progress(RunnerProgress(RunnerStage.REPETITION_STARTED, name, k, n))
        channels = self.channels.without(
            *[c for c in self.channels.names if c not in protocol.required_sensors]
        )
        missing = [s for s in protocol.required_sensors if s not in channels]
        path = self.recording_path(protocol, k)
        if missing:
            return self._error(protocol, k, f"bench has no channel {', '.join(missing)}")
        settings = AcquisitionSettings(
            max_duration_s=protocol.release.max_duration_s,
            release_displacement_m=protocol.release.displacement_m,
            release_timeout_s=protocol.release.release_timeout_s,
            stop_when_settled=True,
            settle_band=protocol.release.band,
            settle_margin_s=protocol.release.settle_margin_s,
        )

        def writer(device):
            meta = RunMetadata(
                software_version=__version__, device=device, model=protocol.model,
                parameters=protocol.parameters, adjustments=protocol.changes,
                title=f"{protocol.heading}, repetition {k}/{n}",
                protocol_name=name, protocol_text=protocol.text,
                settings={**settings.as_dict(), "repetition": k, "repetitions": n},
                operator=self.operator, note=self.note,
                run_id=self.run_id, shunt_check=self.shunt_check,
            )
            return RecordingWriter.create(path, channels, meta)

        def forward(progress: Progress) -> None:
            self._on_progress(RunnerProgress(RunnerStage.ACQUIRING, name, k, n, progress))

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
            return self._error(protocol, k, str(result.error))
        self._on_progress(RunnerProgress(RunnerStage.ANALYSING, name, k, n))
        rep = self._analyse(protocol, k, Path(result.path), result.status,
                            str(result.error) if result.error else "")
        self._on_progress(RunnerProgress(RunnerStage.REPETITION_DONE, name, k, n, result=rep))
        return rep

    def _error(self, protocol: Protocol, k: int, why: str) -> RepetitionResult:
        """A repetition that made no recording (its path is empty)."""
        rep = RepetitionResult(protocol.name, k, "", RunStatus.FAILED, Verdict.ERROR, (why,))
        self._on_progress(RunnerProgress(RunnerStage.REPETITION_DONE, protocol.name, k,
                                         protocol.repetitions, result=rep))
        return rep

    # -- analysis -----------------------------------------------------------------------------

    def _analyse(self, protocol: Protocol, k: int, path: Path, status: RunStatus,
                 error: str) -> RepetitionResult:
        with open_recording(path) as rec:
            decay = recorded_decay(rec)
            truth = rec.bench_truth
        base = dict(protocol=protocol.name, index=k, path=str(path), status=status, truth=truth)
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
