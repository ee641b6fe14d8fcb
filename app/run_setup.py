"""The one set-up of a run of release tests, whoever starts it (``cdpr-bench run`` or the window).

``prepare_run(request)`` loads the protocols and the operator's changes, reads the channel map,
resolves each protocol's bench variability, checks every bound and every flag against the chosen
backend, reads the calibration's age and probes the hardware; a ``RunSetupError`` says what is
wrong with the request, ``BenchUnavailableError`` that the hardware cannot be opened. Either way
nothing has been written. The ``PreparedRun`` it returns builds the runner and runs it: the NI
shunt check first (a failed check records nothing), then every repetition, then the report;
``repeat_and_report`` runs one repetition again afterwards and writes the report anew.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from app.catalogue.hook import CatalogueWriter
from app.limits import MAX_PROTOCOLS
from app.protocol import Protocol, ProtocolError, load_protocol
from app.report import write_report
from app.runner import (
    BackendFactory,
    Decision,
    ProtocolRunner,
    RepetitionResult,
    RunnerProgress,
    RunSummary,
    check_operator,
    stop_after_device_error,
)
from daq import calibration
from daq.backend import Backend, SyncMode
from daq.calibration_age import calibration_status
from daq.channels import ChannelMap
from daq.checklist import ITEMS, Checklist, ChecklistItem, ItemState
from daq.errors import ConfigurationError, DaqError
from daq.ni import NiBackend
from daq.simulated import (
    AS_FAST_AS_POSSIBLE,
    BenchMotion,
    Fault,
    Operator,
    SimulatedBench,
    operator_rest_s,
)
from daq.variability import BenchVariability, VariabilityError, parse_variability

log = logging.getLogger(__name__)


class RunSetupError(ValueError):
    """The request cannot be run (a bad protocol, change, bound or flag); nothing was written."""


class BenchUnavailableError(Exception):
    """The chosen hardware cannot be opened; nothing was written."""


class ShuntCheckError(Exception):
    """The shunt check before a run did not pass (or could not be made); nothing recorded."""


@dataclass(frozen=True)
class BenchChoice:
    """Which backend runs the repetitions, and how the simulated bench behaves."""

    backend: str | None = "simulated"
    """``simulated`` or ``ni``; None: no bench (the window's review only)."""
    ni_grpc: str | None = None
    speed: float = AS_FAST_AS_POSSIBLE
    seed: int = 1
    """Repetition k uses seed + k."""
    manual_release: bool = False
    """Simulated bench: the operator holds until ``SimulatedBench.release()`` (a Release
    button) instead of letting go after the protocol's hold time."""
    faults: tuple[Fault, ...] = ()
    """Simulated bench: faults of the run's first acquisition only (a device lost, a stall, a
    target lost, an operator who does not let go: after it, a repeat or the next repetition
    runs clean)."""
    variability: Mapping[str, BenchVariability | None] = field(default_factory=dict)
    """Simulated bench: per protocol name, the scatter drawn per repetition (none if absent);
    ``prepare_run`` fills it."""
    allow_simulated_devices: bool = False
    """NI backend: accept devices simulated in NI MAX."""
    self_test: bool = False
    """NI backend: self-test each device before the run."""

    @property
    def simulated(self) -> bool:
        return self.backend == "simulated"


@dataclass(frozen=True)
class RunRequest:
    """What the operator asked for: the same fields from the command line or the window."""

    protocols: Sequence[Path]
    choice: BenchChoice
    assignments: Sequence[str] = ()
    """``NAME=VALUE`` changes of adjustable parameters (``--set``, the window's fields)."""
    bench: Path | None = None
    """Channel map file; None: the repository's ``daq/bench.toml``."""
    bench_variability: str | None = None
    """``default``, ``none`` or a file (``--bench-variability``); None: each protocol's own."""
    shunt_check: bool = False
    """NI backend: check each bridge with its shunt before the run."""
    operator: str = ""
    note: str = ""
    checklist: Checklist | None = None
    """The window's pre-run checklist at Start (with whether the operator started anyway);
    None (headless ``run``: no idle monitor): ``prepare_run`` records what it can check."""


@dataclass(frozen=True)
class PreparedRun:
    """A request checked against everything that can be known before the first recording."""

    protocols: tuple[Protocol, ...]
    channels: ChannelMap
    choice: BenchChoice
    """With each protocol's variability resolved."""
    shunt_check: bool
    operator: str
    note: str
    calibration_warning: str
    """NI backend: a stale calibration ('' when none, and always on the simulated bench)."""
    checklist: Checklist
    """The pre-run checklist, written into every recording, report.md and summary.json."""

    def runner(self, out_dir: Path, *, run_id: str = "",
               on_progress: Callable[[RunnerProgress], None] | None = None,
               on_device_error: Callable[[RepetitionResult], Decision] = (
                   stop_after_device_error),
               bounded_rest_wait: bool = True,
               catalogue: CatalogueWriter | None = None) -> ProtocolRunner:
        """The runner of this run, writing into ``out_dir`` (claimed by the caller), with one
        simulated bench for the whole run (``backend_factory``). ``on_device_error`` and
        ``bounded_rest_wait``: see ``ProtocolRunner`` (headless: the defaults); ``catalogue``
        indexes each recording and the run."""
        return ProtocolRunner(self.protocols, backend_factory(self.choice), self.channels,
                              out_dir, on_progress=on_progress, run_id=run_id,
                              operator=self.operator, note=self.note,
                              on_device_error=on_device_error,
                              bounded_rest_wait=bounded_rest_wait, checklist=self.checklist,
                              catalogue=catalogue)

    def run_and_report(self, runner: ProtocolRunner) -> tuple[RunSummary, Path]:
        """The shunt check (ShuntCheckError before any recording), every repetition (one
        recording each in ``runner.out_dir``), then ``summary.json`` and ``report.md`` there,
        even when stopped. Returns the summary and the report's path."""
        if self.shunt_check:
            runner.shunt_check = shunt_check(ni_backend_for(self.choice), self.channels)
        summary = runner.run()
        report = write_report(summary, runner.out_dir)
        if runner.catalogue is not None:
            runner.catalogue.add_run(runner.out_dir)
        return summary, report

    def repeat_and_report(self, runner: ProtocolRunner, protocol: str, repetition: int,
                          checklist: Checklist | None = None) -> tuple[RunSummary, Path]:
        """After ``run_and_report``: repetition ``repetition`` of ``protocol`` again into a new
        file of ``runner.out_dir`` (``ProtocolRunner.repeat``, with the ``checklist`` judged
        for it; ValueError for one it cannot repeat), then ``summary.json`` and ``report.md``
        written anew, listing every attempt. Returns the summary and the report's path."""
        runner.repeat(protocol, repetition, checklist)
        summary = runner.summary()
        report = write_report(summary, runner.out_dir, replace=True)
        if runner.catalogue is not None:
            runner.catalogue.add_run(runner.out_dir)
        return summary, report


def _refuse_names_alike_in_case(names: list[str]) -> None:
    """Refuse protocol names that differ from each other only in case: their files would be
    one on a case-insensitive disk (Windows, macOS). The report's own chart name is refused in
    any case at load (``app.protocol``)."""
    seen: dict[str, str] = {}
    for name in names:
        other = seen.setdefault(name.casefold(), f"protocol {name!r}")
        if other != f"protocol {name!r}":
            raise RunSetupError(f"protocol {name!r} and {other} differ only in case: their "
                                "files would collide on a case-insensitive disk (Windows, "
                                "macOS); rename the protocol")


def prepare_run(request: RunRequest) -> PreparedRun:
    """Check and resolve ``request`` (RunSetupError), then probe its hardware
    (BenchUnavailableError); see the module docstring."""
    choice = request.choice
    if len(request.protocols) > MAX_PROTOCOLS:
        raise RunSetupError(f"{len(request.protocols)} protocols: at most {MAX_PROTOCOLS} per "
                            "run")
    check_choice(choice, shunt_check=request.shunt_check)
    try:
        protocols = tuple(load_protocol(path).with_adjustments(list(request.assignments))
                          for path in request.protocols)
        channels = calibration.load_bench(request.bench)
        check_operator(request.operator, request.note)
        variability = _variabilities(request, protocols)
    except (ProtocolError, ValueError, ConfigurationError) as err:
        raise RunSetupError(str(err)) from err
    names = [p.name for p in protocols]
    if len(set(names)) != len(names):
        raise RunSetupError("the same protocol name appears twice; its recordings would "
                            "collide")
    _refuse_names_alike_in_case(names)
    choice = dataclasses.replace(choice, variability=variability)
    if not choice.simulated:
        probe_ni(choice, channels)
    warning = calibration_warning(choice, channels)
    checklist = (request.checklist if request.checklist is not None
                 else headless_checklist(choice, warning))
    return PreparedRun(protocols, channels, choice, request.shunt_check, request.operator,
                       request.note, warning, checklist)


NO_MONITOR = ("no idle monitor in a headless run (each repetition still waits for rest "
              "before its zero)")


def calibration_item(choice: BenchChoice, warning: str) -> ChecklistItem:
    """The checklist's calibration item: ``warning`` is the channel map's stale calibration
    (``CalibrationStatus.warning``, '' when current); the simulated bench needs none."""
    if choice.simulated:
        return ChecklistItem("calibration", ItemState.OK, "simulated bench: not needed")
    if warning:
        return ChecklistItem("calibration", ItemState.NOT_OK, warning)
    return ChecklistItem("calibration", ItemState.OK, "current (every channel within its "
                         "maximum age)")


def headless_checklist(choice: BenchChoice, warning: str) -> Checklist:
    """What a headless run can check before its start: the calibration only. A stale one is
    warned about and the run goes on, as ``run`` always did: recorded as started anyway."""
    calibration = calibration_item(choice, warning)
    items = tuple(calibration if name == "calibration"
                  else ChecklistItem(name, ItemState.NOT_CHECKED, NO_MONITOR) for name in ITEMS)
    return Checklist(items, started_anyway=calibration.state is ItemState.NOT_OK)


def check_choice(choice: BenchChoice, *, shunt_check: bool = False) -> None:
    """Each flag of ``choice`` fits its backend (RunSetupError)."""
    if choice.faults and not choice.simulated:
        raise RunSetupError("--fault needs the simulated bench (--simulated-hardware)")
    if choice.backend != "ni" and (shunt_check or choice.self_test
                                   or choice.allow_simulated_devices):
        raise RunSetupError("--shunt-check, --self-test and --allow-simulated-devices are for "
                            "the NI backend (--backend ni)")


def _variabilities(request: RunRequest, protocols: Sequence[Protocol]
                   ) -> dict[str, BenchVariability | None]:
    """Each protocol's bench variability: the request's, else its own table; None for none.
    Checked against each protocol's release (ValueError)."""
    chosen = (None if request.bench_variability is None
              else parse_variability(request.bench_variability))
    if not request.choice.simulated:
        if chosen is not None and not chosen.is_none:
            raise RunSetupError("--bench-variability is for the simulated bench only (the real "
                                "bench scatters by itself)")
        return dict.fromkeys((p.name for p in protocols), None)
    out: dict[str, BenchVariability | None] = {}
    for protocol in protocols:
        try:
            out[protocol.name] = variability_of(protocol, chosen)
        except VariabilityError as err:
            raise RunSetupError(f"{protocol.path}: {err}") from err
    return out


def variability_of(protocol: Protocol,
                   chosen: BenchVariability | None = None) -> BenchVariability | None:
    """The bench variability of a protocol's simulated repetitions: ``chosen`` (a command's
    --bench-variability), else the protocol's own table; None for none. VariabilityError when
    it does not fit the protocol's release."""
    scatter = chosen if chosen is not None else protocol.variability
    if scatter is None or scatter.is_none:
        return None
    scatter.check_release(protocol.release.displacement_m)
    return scatter


def calibration_warning(choice: BenchChoice, channels: ChannelMap) -> str:
    """NI backend: the channels whose calibration is not current, each channel's certificate
    and its module's last external calibration (as the driver reports it) counted ('' when
    all are current, and on the simulated bench)."""
    if choice.simulated:
        return ""
    from daq.ni import check_devices

    found = check_devices(channels, grpc_address=choice.ni_grpc, allow_simulated_devices=True)
    dates = {name: r.external_calibration for name, r in found.needed.items()
             if r.external_calibration}
    return calibration_status(channels, module_dates=dates).warning()


def probe_ni(choice: BenchChoice, channels: ChannelMap) -> None:
    """Open and close the NI backend once, so that a missing driver or device is said once,
    before any folder or recording exists (BenchUnavailableError)."""
    probe = ni_backend_for(choice)
    try:
        probe.open(channels)
    except DaqError as err:
        raise BenchUnavailableError(str(err)) from err
    finally:
        probe.close()


def backend_factory(choice: BenchChoice) -> BackendFactory:
    """(protocol, repetition) -> its backend, for ``ProtocolRunner``: the NI backend, or the
    simulated bench of this run. Each repetition draws its own noise (seed + k) and variability
    (``bench_truth``) as before, but the motion is one per protocol of the run
    (``BenchMotion``): what a repetition leaves, the next one (or a repeat) finds. A new
    protocol re-rigs the bench, which starts at rest. The simulated operator rests for the
    protocol's at-rest window and zero before displacing (``operator_rest_s``)."""
    motions: dict[str, BenchMotion] = {}
    made = 0

    def make(protocol: Protocol, k: int) -> Backend:
        nonlocal made
        made += 1
        if not choice.simulated:
            return ni_backend_for(choice)
        release = protocol.release
        operator = Operator(displacement_m=release.displacement_m, hold_s=release.hold_s,
                            release_after_hold=not choice.manual_release,
                            rest_s=operator_rest_s(protocol.at_rest.window_s))
        scatter = choice.variability.get(protocol.name)
        truth = None if scatter is None else scatter.draw(
            protocol.parameters, release.displacement_m, release.hold_s, seed=choice.seed,
            repetition=k)
        return SimulatedBench(protocol.model, protocol.parameters, operator=operator,
                              speed=choice.speed, seed=choice.seed + k,
                              faults=choice.faults if made == 1 else (), truth=truth,
                              motion=motions.setdefault(protocol.name, BenchMotion()),
                              block_size=(1000 if math.isinf(choice.speed)
                                          and not choice.manual_release else 50),
                              decay_s=protocol.release.max_duration_s + 60.0)

    return make


def monitor_backend(choice: BenchChoice, protocol: Protocol) -> Backend:
    """The backend that the idle monitor reads: the bench at rest, in real time."""
    if not choice.simulated:
        return ni_backend_for(choice)
    at_rest = Operator(displacement_m=0.0, tremor_m=0.0, release_after_hold=False)
    return SimulatedBench(protocol.model, protocol.parameters, operator=at_rest,
                          speed=1.0, seed=choice.seed)


def ni_backend_for(choice: BenchChoice, *, sync: SyncMode = SyncMode.SAMPLE_CLOCK,
                   null_bridge_offsets: bool = False) -> NiBackend:
    """The NI backend of ``choice`` (also the raw source of the calibration)."""
    return NiBackend(grpc_address=choice.ni_grpc, sync=sync,
                     null_bridge_offsets=null_bridge_offsets,
                     allow_simulated_devices=choice.allow_simulated_devices,
                     self_test=choice.self_test)


def shunt_check(backend: NiBackend, channels: ChannelMap) -> dict[str, object]:
    """Check every bridge with its shunt through ``backend`` (closed after); the check's record
    for the recordings. ShuntCheckError when it fails or cannot be made."""
    try:
        result = calibration.shunt_check(backend, channels)
    except DaqError as err:
        raise ShuntCheckError(f"the shunt check could not be made: {err}") from err
    finally:
        backend.close()
    record = dataclasses.asdict(result)
    record["passed"] = result.passed
    for check, row in zip(result.checks, record["checks"], strict=True):
        row.update(error=check.error, passed=check.passed, reversed=check.reversed)
        for reading in (row["off"], row["on"]):
            del reading["input_range"]  # a bridge's: unbounded, and not JSON
    if not result.passed:
        bad = ", ".join(f"{c.channel} {c.error:+.2%} (expected {c.expected_mv_per_v:.5f} mV/V, "
                        f"measured {c.measured_mv_per_v:+.5f}"
                        + ("; reversed bridge: signal leads swapped?" if c.reversed else "")
                        + ")" for c in result.failures())
        tolerance = result.checks[0].tolerance
        raise ShuntCheckError(f"shunt check failed: {bad}; beyond ±{tolerance:.0%}")
    log.info("shunt check passed: %s", ", ".join(f"{c.channel} {c.error:+.2%}"
                                                 for c in result.checks))
    return record
