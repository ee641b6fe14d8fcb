"""What ``cdpr-bench run`` and the window share: the backend of each repetition, the idle
monitor's backend, and one run of protocols into recordings, ``summary.json`` and ``report.md``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from app.protocol import Protocol
from app.report import write_report
from app.runner import BackendFactory, ProtocolRunner, RunSummary
from daq.backend import Backend
from daq.ni import NiBackend
from daq.simulated import AS_FAST_AS_POSSIBLE, Fault, Operator, SimulatedBench
from daq.variability import BenchVariability


@dataclass(frozen=True)
class BenchChoice:
    """Which backend runs the repetitions, and how the simulated bench behaves."""

    backend: str = "simulated"
    """``simulated`` or ``ni``."""
    ni_grpc: str | None = None
    speed: float = AS_FAST_AS_POSSIBLE
    seed: int = 1
    """Repetition k uses seed + k."""
    manual_release: bool = False
    """Simulated bench: the operator holds until ``SimulatedBench.release()`` (a Release
    button) instead of letting go after the protocol's hold time."""
    faults: tuple[Fault, ...] = ()
    variability: Mapping[str, BenchVariability | None] = field(default_factory=dict)
    """Simulated bench: per protocol name, the scatter drawn per repetition (none if absent);
    see ``variability_of``."""
    allow_simulated_devices: bool = False
    """NI backend: accept devices simulated in NI MAX."""
    self_test: bool = False
    """NI backend: self-test each device before the run."""

    @property
    def simulated(self) -> bool:
        return self.backend == "simulated"


def backend_factory(choice: BenchChoice) -> BackendFactory:
    """(protocol, repetition) -> a fresh backend, for ``ProtocolRunner``."""

    def make(protocol: Protocol, k: int) -> Backend:
        if not choice.simulated:
            return ni_backend_for(choice)
        release = protocol.release
        operator = Operator(displacement_m=release.displacement_m, hold_s=release.hold_s,
                            release_after_hold=not choice.manual_release)
        scatter = choice.variability.get(protocol.name)
        truth = None if scatter is None else scatter.draw(
            protocol.parameters, release.displacement_m, release.hold_s, seed=choice.seed,
            repetition=k)
        return SimulatedBench(protocol.model, protocol.parameters, operator=operator,
                              speed=choice.speed, seed=choice.seed + k, faults=choice.faults,
                              truth=truth,
                              block_size=(1000 if math.isinf(choice.speed)
                                          and not choice.manual_release else 50),
                              decay_s=protocol.release.max_duration_s + 60.0)

    return make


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


def monitor_backend(choice: BenchChoice, protocol: Protocol) -> Backend:
    """The backend that the idle monitor reads: the bench at rest, in real time."""
    if not choice.simulated:
        return ni_backend_for(choice)
    at_rest = Operator(displacement_m=0.0, tremor_m=0.0, release_after_hold=False)
    return SimulatedBench(protocol.model, protocol.parameters, operator=at_rest,
                          speed=1.0, seed=choice.seed)


def ni_backend_for(choice: BenchChoice) -> NiBackend:
    """The NI backend of ``choice`` (also the raw source of the calibration)."""
    return NiBackend(grpc_address=choice.ni_grpc,
                     allow_simulated_devices=choice.allow_simulated_devices,
                     self_test=choice.self_test)


def run_and_report(runner: ProtocolRunner) -> tuple[RunSummary, Path]:
    """Run every protocol (one recording per repetition in ``runner.out_dir``), then write
    ``summary.json`` and ``report.md`` there, even when stopped. Returns both."""
    summary = runner.run()
    return summary, write_report(summary, runner.out_dir)
