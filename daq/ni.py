"""The NI backend: PXIe-4330 load cells and PXIe-6363 lasers through the official ``nidaqmx``.

Two tasks, because a delta-sigma module (4330) and a SAR module (6363) cannot share one task:

* the bridge task (load cells, force-bridge channels in newtons from each cell's two-point
  calibration from its zero to zero + rated output, full bridge, internal excitation, remote
  sense where the bench file says so) is the clock master;
* the laser task (differential voltage channels through a linear custom scale to metres) takes
  the 4330's sample clock (``SyncMode.SAMPLE_CLOCK``, NI's recommendation) or its start trigger
  (``SyncMode.START_TRIGGER``, both tasks then locked to the chassis' 100 MHz reference clock
  ``PXIe_Clk100``) and is started first.

Before configuring, ``open`` and ``measure_raw`` (calibration) check the hardware the same
way (``check_identity``: product type, PXI chassis and slot, serial number, NI MAX simulation;
optionally the self-test) against the bench file; after configuring
it reads each task's sample rate back and refuses one the driver coerced. The overwrite mode is
"do not overwrite unread samples", read back after setting it, so that a reader that falls
behind gets DAQmx error -200222 instead of losing samples silently. Both tasks are then
committed (``TaskMode.TASK_COMMIT``: routes and devices reserved), so that a routing or
reservation error comes from ``open``, before any recording exists. DAQmx errors become the
typed errors of ``daq.errors`` with the DAQmx code kept (by their names in
``nidaqmx.error_codes.DAQmxErrors``); errors of the gRPC session by their status.

One owner of the bench at a time: a backend holds the bench's lease (``daq.bench_lease``) from
its first call to the hardware until ``close``, and refuses a bench another process holds. Its
task names are its own (``cdpr-bench-<role>-<pid>-<token>``); tasks that the holder of a stale
lease left on an NI gRPC Device Server (``grpc_address``; or the test double
``daq.testing.ni_server``) are cleared first. A local driver ends a process' tasks with it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import secrets
import socket
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

# gRPC's C core logs to stderr on its own (e.g. "Got goaway" after a client was stopped and
# resumed): the operator's terminal is not its place, its errors reach us as RpcError. Set
# GRPC_VERBOSITY (ERROR, INFO, DEBUG) to see it when debugging the gRPC path.
os.environ.setdefault("GRPC_VERBOSITY", "NONE")
try:  # the NI extra: pip install 'cdpr-bench[ni]'
    import grpc
    import nidaqmx
    import nidaqmx.constants as ni_const
    import nidaqmx.errors as ni_errors
    import nidaqmx.scale
    import nidaqmx.system
    from nidaqmx.error_codes import DAQmxErrors
    from nidaqmx.stream_readers import AnalogMultiChannelReader
except ImportError:  # pragma: no cover - exercised only where the extra is missing
    nidaqmx = None

from daq import bench_lease
from daq.backend import Block, DeviceInfo, SyncMode
from daq.calibration import RawChannel
from daq.channels import EXPECTED_PRODUCTS, ChannelKind, ChannelMap, ChannelSpec
from daq.errors import (
    BufferOverflowError,
    ConfigurationError,
    DaqError,
    DaqTimeoutError,
    DeviceLostError,
    configuration_advice,
)

DRIVER_MISSING = (
    "NI-DAQmx is not installed on this computer: install the NI-DAQmx driver (Windows or Linux), "
    "or point --ni-grpc at an NI gRPC Device Server"
)

OVERFLOW_ERRORS = ("SAMPLES_NO_LONGER_AVAILABLE", "ACQ_STOPPED_TO_PREVENT_INPUT_BUFFER_OVERWRITE",
                   "INPUT_FIFO_OVERFLOW", "INPUT_FIFO_OVERFLOW_2", "ADC_OVERRUN")
TIMEOUT_ERRORS = ("SAMPLES_NOT_YET_AVAILABLE", "OPERATION_TIMED_OUT")
DEVICE_LOST_ERRORS = ("DEV_CANNOT_BE_ACCESSED", "DRIVER_DEVICE_GUID_NOT_FOUND_ROUTING",
                      "RUNTIME_ABORTED_ROUTING", "PAL_TRANSFER_ABORTED")
CONFIGURATION_ERRORS = ("SAMP_RATE_TOO_LOW", "INVALID_ATTRIBUTE_VALUE", "INVALID_DEVICE_ID",
                        "INVALID_PHYS_CHAN_NAME", "PHYSICAL_CHAN_DOES_NOT_EXIST",
                        "CHAN_ALREADY_IN_TASK", "DUPLICATE_TASK")
"""DAQmx errors by their names in ``nidaqmx.error_codes.DAQmxErrors``, per kind of
``daq.errors``; the routing and reservation errors (``daq.errors.CONFIGURATION_ADVICE``) are
configuration errors too, with advice. Any other DAQmx error is a plain DaqError (a
ConfigurationError while configuring)."""
UNREACHABLE_STATUSES = ("UNAVAILABLE", "DEADLINE_EXCEEDED")
"""gRPC statuses that mean the NI gRPC Device Server cannot be reached."""
REFERENCE_CLOCK = "PXIe_Clk100"
REFERENCE_CLOCK_HZ = 100e6
RATE_TOLERANCE = 1e-6
"""Largest relative difference between the read-back and the channel map's rate."""
BRIDGE, LASER = "bridge", "laser"
CALIBRATION_ROLES = ("calibration-bridge", "calibration-laser")
"""The roles of this program's tasks (``NiBackend.task_name``)."""
_PXI_NAME = re.compile(r"PXI(\d+)Slot(\d+)$", re.IGNORECASE)
FILTER_DELAY_COMPENSATION = (
    "compensated in hardware: the PXIe-4330 aligns its samples with their sample clock "
    "(NI PXIe-4330/4331 User Manual, Triggering and Filter Delay); the value is recorded for "
    "reference, do not shift the samples by it")
"""What the recordings say about the 4330's ``ai_filter_delay``."""
log = logging.getLogger(__name__)


def map_daqmx_error(err: Exception, *, sample_index: int | None = None) -> DaqError:
    """The typed error for a DAQmx error, keeping its code and message (with advice for a
    routing or reservation error)."""
    code = getattr(err, "error_code", None)
    message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    name = _daqmx_name(code)
    advice = configuration_advice(name)
    if advice is not None:
        return ConfigurationError(f"{advice} (DAQmx: {message})", code=code)
    kinds: list[tuple[tuple[str, ...], type[DaqError]]] = [
        (OVERFLOW_ERRORS, BufferOverflowError),
        (TIMEOUT_ERRORS, DaqTimeoutError),
        (DEVICE_LOST_ERRORS, DeviceLostError),
        (CONFIGURATION_ERRORS, ConfigurationError),
    ]
    for names, kind in kinds:
        if name in names:
            return kind(message, code=code, sample_index=sample_index)
    return DaqError(message, code=code, sample_index=sample_index)


def _daqmx_name(code: object) -> str | None:
    """The name of DAQmx error ``code`` in ``nidaqmx.error_codes.DAQmxErrors``, if any."""
    if not isinstance(code, int) or nidaqmx is None:
        return None
    try:
        return DAQmxErrors(code).name
    except ValueError:
        return None


@dataclass(frozen=True)
class DeviceReport:
    """What a device says about itself, and how it compares with the bench file."""

    name: str
    product: str
    serial: str
    """Hexadecimal, as NI MAX shows it."""
    chassis: int
    slot: int
    simulated: bool
    self_test: str
    """``passed``, ``failed: ...`` or ``not run``."""
    expected_product: str = ""
    problems: tuple[str, ...] = ()
    external_calibration: str = ""
    """ISO date of the module's last external calibration ('' when the driver cannot say)."""

    def as_dict(self) -> dict[str, object]:
        return {**asdict(self), "problems": list(self.problems)}


@dataclass(frozen=True)
class _TaskPlan:
    name: str
    channels: tuple[ChannelSpec, ...]
    rows: tuple[int, ...]
    """Rows of these channels in the channel map (block order)."""


class NiBackend:
    """Backend for the bench's NI PXIe chassis (see the module docstring)."""

    def __init__(
        self,
        *,
        grpc_address: str | None = None,
        sync: SyncMode = SyncMode.SAMPLE_CLOCK,
        read_interval_s: float = 0.1,
        buffer_s: float = 10.0,
        null_bridge_offsets: bool = False,
        allow_simulated_devices: bool = False,
        self_test: bool = False,
    ):
        self.grpc_address = grpc_address
        self.sync = sync
        self.read_interval_s = read_interval_s
        self.buffer_s = buffer_s
        self.null_bridge_offsets = null_bridge_offsets
        self.allow_simulated_devices = allow_simulated_devices
        self.self_test = self_test
        self._tasks: list[Any] = []
        self._plans: list[_TaskPlan] = []
        self._readers: list[Any] = []
        self._buffers: list[np.ndarray] = []
        self._channel: Any = None
        self._next = 0
        self._n = 0
        self._token = f"{os.getpid()}-{secrets.token_hex(2)}"
        self._lease: bench_lease.Claim | None = None

    def task_name(self, role: str) -> str:
        """This backend's name for its task of ``role`` (``BRIDGE``, ``LASER``,
        ``CALIBRATION_ROLES``): its own, so that no other client's task has it."""
        return f"cdpr-bench-{role}-{self._token}"

    @property
    def bench(self) -> str:
        """The bench whose lease this backend holds: the gRPC server's address, or the local
        driver."""
        return self.grpc_address or bench_lease.LOCAL_DRIVER

    # -- the nidaqmx session ------------------------------------------------------------------

    def _grpc_options(self, session: str, *, attach: bool = False) -> Any:
        if self.grpc_address is None:
            return None
        if self._channel is None:
            self._channel = grpc.insecure_channel(self.grpc_address)
        if attach:
            behaviour = nidaqmx.grpc_session_options.SessionInitializationBehavior
            return nidaqmx.GrpcSessionOptions(
                self._channel, session,
                initialization_behavior=behaviour.ATTACH_TO_SERVER_SESSION)
        # a new session, never one a dead client left (that one is cleared first)
        return nidaqmx.GrpcSessionOptions(
            self._channel, session, initialization_behavior=(
                nidaqmx.grpc_session_options.SessionInitializationBehavior
                .INITIALIZE_SERVER_SESSION))

    def _hold_bench(self) -> None:
        """Take the bench's lease (once; BenchInUseError when another process holds it) and
        clear the tasks the holder of a stale lease left (each one cleared, or not on the
        server, leaves the lease; one the server does not answer for stays named in it)."""
        if self._lease is not None:
            return
        try:
            self._lease = bench_lease.claim(self.bench)
        except socket.gaierror as err:
            raise DeviceLostError(
                f"the NI gRPC Device Server at {self.grpc_address} does not answer: its host "
                f"cannot be resolved ({err.strerror}); check the address") from None
        except OSError as err:
            raise ConfigurationError(
                f"cannot write the bench lease in {bench_lease.lease_dir()}: {err}; set "
                f"{bench_lease.LEASE_DIR_ENV} to a writable folder") from None
        stale, self._lease.stale = self._lease.stale, None
        if stale is None:
            return
        for name in stale.tasks:  # each one settled leaves the lease; the rest stay named
            self._call(lambda name=name: self.clear_stale_tasks([name], stale.describe()),
                       configuring=True)
            self._lease.forget_tasks([name])

    def clear_stale_tasks(self, names: Sequence[str], holder: str) -> list[str]:
        """Clear the tasks ``names`` that the stale lease's ``holder`` left on the gRPC server;
        returns those it cleared (a name the server does not have is skipped). A local
        driver ends a process' tasks with it: nothing to do."""
        if self.grpc_address is None:
            return []
        cleared = []
        for name in names:
            try:
                task = nidaqmx.Task(name, grpc_options=self._grpc_options(name, attach=True))
            except ni_errors.RpcError as err:
                if err.rpc_code.name in UNREACHABLE_STATUSES:
                    raise
                continue  # FAILED_PRECONDITION: no such session, nothing to clear
            except ni_errors.DaqError:
                continue
            with contextlib.suppress(ni_errors.DaqError, ni_errors.RpcError):
                task.close()
            cleared.append(name)
            log.warning("cleared the task %s that %s left on %s", name, holder,
                        self.grpc_address)
        return cleared

    def _call(self, action, *, configuring: bool = False):
        """Run an nidaqmx call and translate its errors."""
        if nidaqmx is None:
            raise ConfigurationError("the nidaqmx package is missing: pip install 'cdpr-bench[ni]'")
        try:
            return action()
        except ni_errors.DaqNotFoundError:
            raise ConfigurationError(DRIVER_MISSING) from None
        except ni_errors.RpcError as err:
            raise self._rpc_error(err, configuring) from err
        except ni_errors.DaqError as err:
            mapped = map_daqmx_error(err, sample_index=self._next)
            if configuring and type(mapped) is DaqError:
                mapped = ConfigurationError(mapped.message, code=mapped.code)
            raise mapped from err

    def _rpc_error(self, err: Any, configuring: bool) -> DaqError:
        """The typed error for a gRPC status without a DAQmx code: the server unreachable
        (UNAVAILABLE, DEADLINE_EXCEEDED), a call it does not implement, or any other status
        with its message (the session calls: ALREADY_EXISTS, FAILED_PRECONDITION, ...)."""
        status = getattr(err.rpc_code, "name", str(err.rpc_code))
        where = f"the NI gRPC Device Server at {self.grpc_address}"
        if status in UNREACHABLE_STATUSES:
            return DeviceLostError(f"{where} does not answer ({status}): "
                                   f"{_first_line(err.description)}")
        if status == "UNIMPLEMENTED":
            return ConfigurationError(f"{where} does not implement a call this backend needs: "
                                      f"{_first_line(err.description)}")
        kind = ConfigurationError if configuring else DaqError
        return kind(f"{where} answered {status}: {_first_line(err.description)}")

    def device_products(self) -> dict[str, str]:
        """Device name -> product type of every device the driver knows."""
        self._hold_bench()

        def query():
            system = nidaqmx.system.System(grpc_options=self._grpc_options(""))
            return {d.name: d.product_type for d in system.devices}

        return self._call(query, configuring=True)

    def device_reports(self, channels: ChannelMap, *, self_test: bool = False
                       ) -> dict[str, DeviceReport]:
        """Each device the channel map needs, as it reports itself, with its problems.

        A problem: missing, another product type, another chassis or slot than its
        ``PXI<c>Slot<s>`` name or the bench file's ``[devices]`` says, another serial number
        than the bench file's, simulated in NI MAX (unless ``allow_simulated_devices``), a
        failed self-test."""
        present = self.device_products()
        reports = {}
        for name in sorted({c.device for c in channels.channels}):
            kinds = {c.kind for c in channels.channels if c.device == name}
            expected = " or ".join(sorted(EXPECTED_PRODUCTS[k] for k in kinds))
            if name not in present:
                reports[name] = DeviceReport(name, "", "", 0, 0, False, "not run", expected,
                                             ("not present",))
                continue
            reports[name] = self._device_report(name, present[name], expected, channels,
                                                self_test)
        return reports

    def _device_report(self, name: str, product: str, expected: str, channels: ChannelMap,
                       self_test: bool) -> DeviceReport:
        device = nidaqmx.system.Device(name, grpc_options=self._grpc_options(""))
        serial = self._call(lambda: device.serial_num, configuring=True)
        chassis = self._call(lambda: device.pxi_chassis_num, configuring=True)
        slot = self._call(lambda: device.pxi_slot_num, configuring=True)
        simulated = self._call(lambda: device.is_simulated, configuring=True)
        external = self._external_calibration(device)
        test = "not run"
        if self_test:
            try:
                self._call(device.self_test_device, configuring=True)
                test = "passed"
            except DaqError as err:
                test = f"failed: {err}"
        problems = []
        if not any(product.startswith(p) for p in expected.split(" or ")):
            problems.append(f"is a {product}, expected {expected}")
        wanted = channels.devices.get(name)
        named = _PXI_NAME.match(name)
        where = (wanted.chassis, wanted.slot) if wanted is not None and wanted.slot else (
            (int(named[1]), int(named[2])) if named else None)
        if where is not None and where != (chassis, slot):
            problems.append(f"sits in chassis {chassis} slot {slot}, expected chassis "
                            f"{where[0]} slot {where[1]}")
        serial_text = f"0x{serial:X}"
        if wanted is not None and wanted.serial and int(wanted.serial, 16) != serial:
            problems.append(f"has serial number {serial_text}, the bench file says "
                            f"{wanted.serial} (another module: check its calibration)")
        if simulated and not self.allow_simulated_devices:
            problems.append("is simulated in NI MAX (use --allow-simulated-devices to accept)")
        if test.startswith("failed"):
            problems.append(f"failed its self-test ({test.removeprefix('failed: ')})")
        return DeviceReport(name, product, serial_text, chassis, slot, simulated, test,
                            expected, tuple(problems), external)

    def _external_calibration(self, device: Any) -> str:
        """The device's last external calibration date, ISO ('' when the driver cannot say)."""
        try:
            when = self._call(lambda: device.ext_cal_last_date_and_time, configuring=True)
        except DaqError:
            return ""
        return when.replace(tzinfo=None).isoformat(timespec="minutes")

    def check_identity(self, channels: ChannelMap) -> dict[str, DeviceReport]:
        """The one hardware identity check of every path that touches the hardware (``open``
        for record, run and the window; ``measure_raw`` for calibrate; ``check_devices`` shows
        the same reports): each device ``channels`` needs, as ``device_reports`` gives it; a
        ConfigurationError naming the first device with a problem."""
        reports = self.device_reports(channels, self_test=self.self_test)
        for report in reports.values():
            if report.problems == ("not present",):
                present = self.device_products()
                raise ConfigurationError(
                    f"device {report.name} of the channel map is not present "
                    f"(present: {', '.join(sorted(present)) or 'none'})")
            if report.problems:
                raise ConfigurationError(f"device {report.name} {'; '.join(report.problems)}")
        return reports

    # -- Backend interface --------------------------------------------------------------------

    def open(self, channels: ChannelMap) -> DeviceInfo:
        self._n = len(channels.channels)
        bridge = [(i, c) for i, c in enumerate(channels.channels)
                  if c.kind is ChannelKind.LOAD_CELL]
        lasers = [(i, c) for i, c in enumerate(channels.channels) if c.kind is ChannelKind.LASER]
        self._hold_bench()
        reports = self.check_identity(channels)
        needed = set(reports)
        products = {name: r.product for name, r in reports.items()}
        rate = channels.rate_hz
        per_read = max(1, round(self.read_interval_s * rate))
        buffer = max(per_read * 4, round(self.buffer_s * rate))
        master = bridge[0][1].device if bridge else None
        details: dict[str, str] = {}
        try:
            if bridge:
                task = self._new_task(BRIDGE, [i for i, _ in bridge],
                                      [c for _, c in bridge])
                for _, spec in bridge:
                    self._add_bridge_channel(task, spec)
                self._call(lambda t=task: t.timing.cfg_samp_clk_timing(
                    rate, sample_mode=_const().AcquisitionType.CONTINUOUS,
                    samps_per_chan=buffer), configuring=True)
                if lasers and self.sync is SyncMode.START_TRIGGER:
                    self._lock_to_reference_clock(task)
                self._configure_stream(task)
                if self.null_bridge_offsets:
                    self._call(lambda t=task: t.perform_bridge_offset_nulling_cal(),
                               configuring=True)
                delay = self._call(lambda t=task: t.ai_channels[0].ai_filter_delay,
                                   configuring=True)
                details["bridge_filter_delay_s"] = f"{delay:g}"
                details["bridge_filter_delay_compensation"] = FILTER_DELAY_COMPENSATION
                details["bridge_offset_nulling"] = str(self.null_bridge_offsets).lower()
            if lasers:
                task = self._new_task(LASER, [i for i, _ in lasers],
                                      [c for _, c in lasers])
                for _, spec in lasers:
                    self._add_laser_channel(task, spec)
                self._configure_laser_timing(task, rate, buffer, master)
                self._configure_stream(task)
            self._commit()
            rates = self._read_back_rates(rate)
        except DaqError:
            self.close()
            raise
        self._readers = [AnalogMultiChannelReader(t.in_stream) for t in self._tasks]
        self._buffers = [np.empty((len(p.channels), per_read)) for p in self._plans]
        self._per_read = per_read
        sync = "single module" if master is None or not lasers else (
            f"6363 sample clock from /{master}/ai/SampleClock (4330 clock master), laser task "
            "started first" if self.sync is SyncMode.SAMPLE_CLOCK else
            f"6363 started by /{master}/ai/StartTrigger, both modules at {rate:g} Hz"
        )
        if lasers and self.sync is SyncMode.START_TRIGGER and master is not None:
            sync += (f", both locked to the {REFERENCE_CLOCK} reference clock "
                     f"({REFERENCE_CLOCK_HZ:g} Hz)")
        details["sync_mode"] = self.sync.value
        details["grpc"] = self.grpc_address or "local driver"
        for name, value in rates.items():
            details[f"{name}_sample_rate_hz"] = repr(value)
        return DeviceInfo(
            backend="ni",
            devices={d: products[d] for d in sorted(needed)},
            synchronisation=sync,
            details=details,
            sample_rate_hz=next(iter(rates.values())) if rates else None,
            hardware={name: r.as_dict() for name, r in reports.items()},
        )

    def _read_back_rates(self, requested: float) -> dict[str, float]:
        """Each task's sample rate as the driver set it; a coerced rate is refused."""
        rates = {}
        for task, plan in zip(self._tasks, self._plans, strict=True):
            actual = float(self._call(lambda t=task: t.timing.samp_clk_rate, configuring=True))
            if not math.isclose(actual, requested, rel_tol=RATE_TOLERANCE):
                raise ConfigurationError(
                    f"task {plan.name}: the driver set the sample rate to {actual!r} S/s, not "
                    f"the channel map's {requested:g} S/s: choose a rate the module supports")
            rates[plan.name] = actual
        return rates

    def _commit(self) -> None:
        """Commit every task: routes and devices reserved now, so that a routing or
        reservation error (no trigger line, a device another task holds) comes before any
        recording exists."""
        mode = _const().TaskMode.TASK_COMMIT
        for task in self._tasks:
            self._call(lambda t=task: t.control(mode), configuring=True)

    def _lock_to_reference_clock(self, task: Any) -> None:
        def lock():
            task.timing.ref_clk_src = REFERENCE_CLOCK
            task.timing.ref_clk_rate = REFERENCE_CLOCK_HZ

        self._call(lock, configuring=True)

    def start(self) -> None:
        self._next = 0
        # The clock follower (laser task, added last) starts first and waits for the master.
        for task in reversed(self._tasks):
            self._call(task.start)

    def read(self, timeout: float) -> Block:
        block = np.empty((self._n, self._per_read))
        for reader, plan, buf in zip(self._readers, self._plans, self._buffers, strict=True):
            got = self._call(lambda r=reader, b=buf: r.read_many_sample(
                b, number_of_samples_per_channel=self._per_read, timeout=timeout))
            if got != self._per_read:
                raise DaqTimeoutError(
                    f"task {plan.name} returned {got} of {self._per_read} samples",
                    sample_index=self._next,
                )
            block[list(plan.rows)] = buf
        first = self._next
        self._next += self._per_read
        return Block(first, block)

    def stop(self) -> None:
        for task in self._tasks:
            with contextlib.suppress(DaqError):
                self._call(task.stop)

    def close(self) -> None:
        """Clear the tasks, close the gRPC channel, end the hold on the bench's lease."""
        for task in self._tasks:
            with contextlib.suppress(DaqError):
                self._call(task.close)
        names = [p.name for p in self._plans]
        self._tasks, self._plans, self._readers = [], [], []
        if self._channel is not None:
            self._channel.close()
            self._channel = None
        lease, self._lease = self._lease, None
        if lease is not None:
            if names:
                lease.forget_tasks(names)
            bench_lease.release(lease)

    # -- channel configuration ----------------------------------------------------------------

    def _new_task(self, role: str, rows: list[int], specs: list[ChannelSpec]) -> Any:
        name = self.task_name(role)
        assert self._lease is not None
        self._lease.add_tasks([name])  # before the server has it: a successor clears it
        task = self._call(lambda: nidaqmx.Task(name, grpc_options=self._grpc_options(name)),
                          configuring=True)
        self._tasks.append(task)
        self._plans.append(_TaskPlan(name, tuple(specs), tuple(rows)))
        return task

    def _add_bridge_channel(self, task: Any, spec: ChannelSpec) -> None:
        c = _const()
        cal = spec.bridge
        assert cal is not None
        # Offset nulling makes DAQmx subtract the bridge's output at the nulling (its zero
        # balance included) before scaling: the scale then starts at 0 mV/V, not at the zero.
        zero = 0.0 if self.null_bridge_offsets else cal.zero_mv_per_v
        channel = self._call(lambda: task.ai_channels.add_ai_force_bridge_two_point_lin_chan(
            spec.physical_channel, name_to_assign_to_channel=spec.name,
            min_val=spec.minimum, max_val=spec.maximum, units=c.ForceUnits.NEWTONS,
            bridge_config=c.BridgeConfiguration.FULL_BRIDGE,
            voltage_excit_source=c.ExcitationSource.INTERNAL,
            voltage_excit_val=cal.excitation_v,
            nominal_bridge_resistance=cal.nominal_resistance_ohm,
            first_electrical_val=zero,
            second_electrical_val=zero + cal.rated_output_mv_per_v,
            electrical_units=c.BridgeElectricalUnits.MILLIVOLTS_PER_VOLT,
            first_physical_val=0.0, second_physical_val=cal.rated_force_n,
            physical_units=c.BridgePhysicalUnits.NEWTONS,
        ), configuring=True)
        self._set_sense(channel, spec)

    def _set_sense(self, channel: Any, spec: ChannelSpec) -> None:
        assert spec.bridge is not None
        if spec.bridge.remote_sense:
            def remote():
                channel.ai_excit_sense = _const().Sense.REMOTE

            self._call(remote, configuring=True)

    def _add_laser_channel(self, task: Any, spec: ChannelSpec) -> None:
        c = _const()
        scale = spec.scale
        assert scale is not None
        scale_name = f"cdpr_bench_{spec.name}_m"
        self._call(lambda: nidaqmx.scale.Scale.create_lin_scale(
            scale_name, scale.slope, y_intercept=scale.offset,
            pre_scaled_units=c.UnitsPreScaled.VOLTS, scaled_units="m",
            grpc_options=self._grpc_options(scale_name),
        ), configuring=True)
        self._call(lambda: task.ai_channels.add_ai_voltage_chan(
            spec.physical_channel, name_to_assign_to_channel=spec.name,
            terminal_config=c.TerminalConfiguration.DIFF, min_val=spec.minimum,
            max_val=spec.maximum, units=c.VoltageUnits.FROM_CUSTOM_SCALE,
            custom_scale_name=scale_name,
        ), configuring=True)

    def _configure_laser_timing(self, task: Any, rate: float, buffer: int,
                                master: str | None) -> None:
        c = _const()
        if master is not None and self.sync is SyncMode.SAMPLE_CLOCK:
            source = f"/{master}/ai/SampleClock"
            self._call(lambda: task.timing.cfg_samp_clk_timing(
                rate, source=source, sample_mode=c.AcquisitionType.CONTINUOUS,
                samps_per_chan=buffer), configuring=True)
            return
        self._call(lambda: task.timing.cfg_samp_clk_timing(
            rate, sample_mode=c.AcquisitionType.CONTINUOUS, samps_per_chan=buffer),
            configuring=True)
        if master is not None:
            self._lock_to_reference_clock(task)
            self._call(lambda: task.triggers.start_trigger.cfg_dig_edge_start_trig(
                f"/{master}/ai/StartTrigger"), configuring=True)

    def _configure_stream(self, task: Any) -> None:
        keep = _const().OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES

        def keep_unread():
            task.in_stream.overwrite = keep
            return task.in_stream.overwrite

        mode = self._call(keep_unread, configuring=True)
        if mode != keep:
            raise ConfigurationError(
                f"task {task.name}: the driver kept the overwrite mode {mode}: a reader that "
                "falls behind would lose samples silently")

    # -- raw readings for calibration (daq.calibration.RawSource) -----------------------------

    def measure_raw(self, channels: ChannelMap, names: Sequence[str], seconds: float, *,
                    shunt: bool = False) -> dict[str, RawChannel]:
        """``seconds`` of raw samples per channel: load cells in mV/V, lasers in V, each with
        the input range the driver set, its module's external calibration date and, with
        ``shunt`` (each load cell's internal shunt resistor switched in: switch A, built in),
        the resistor's actual value as the driver reports it. The hardware is checked first
        (``check_identity``, as ``open`` does). Used between runs, never during one."""
        if self._tasks:
            raise ConfigurationError("measure_raw: the backend is acquiring; close it first")
        specs = [channels[n] for n in names]
        groups = [[s for s in specs if s.kind is ChannelKind.LOAD_CELL],
                  [s for s in specs if s.kind is ChannelKind.LASER]]
        n = max(1, round(seconds * channels.rate_hz))
        out: dict[str, RawChannel] = {}
        self._hold_bench()
        try:
            reports = self.check_identity(channels)
            for role, group in zip(CALIBRATION_ROLES, groups, strict=True):
                if not group:
                    continue
                task = self._new_task(role, list(range(len(group))), group)
                for spec in group:
                    if spec.kind is ChannelKind.LOAD_CELL:
                        self._add_raw_bridge_channel(task, spec, shunt)
                    else:
                        self._add_raw_laser_channel(task, spec)
                about = {spec.name: self._raw_channel_facts(task, spec, shunt)
                         for spec in group}
                self._call(lambda t=task: t.timing.cfg_samp_clk_timing(
                    channels.rate_hz, sample_mode=_const().AcquisitionType.CONTINUOUS,
                    samps_per_chan=max(n, round(self.buffer_s * channels.rate_hz))),
                    configuring=True)
                self._call(task.start)
                data = np.empty((len(group), n))
                reader = AnalogMultiChannelReader(task.in_stream)
                self._call(lambda r=reader, d=data: r.read_many_sample(
                    d, number_of_samples_per_channel=n, timeout=seconds + 10.0))
                for spec, row in zip(group, data, strict=True):
                    input_range, resistor = about[spec.name]
                    out[spec.name] = RawChannel(row, input_range, resistor,
                                                reports[spec.device].external_calibration)
                self._call(task.stop)
        finally:
            self.close()
        return out

    def _add_raw_bridge_channel(self, task: Any, spec: ChannelSpec, shunt: bool) -> None:
        c = _const()
        cal = spec.bridge
        assert cal is not None
        per_newton = cal.rated_output_mv_per_v / cal.rated_force_n
        low = cal.zero_mv_per_v + spec.minimum * per_newton
        high = cal.zero_mv_per_v + spec.maximum * per_newton
        channel = self._call(lambda: task.ai_channels.add_ai_bridge_chan(
            spec.physical_channel, name_to_assign_to_channel=spec.name,
            min_val=min(low, high), max_val=max(low, high),
            units=c.BridgeUnits.MILLIVOLTS_PER_VOLT,
            bridge_config=c.BridgeConfiguration.FULL_BRIDGE,
            voltage_excit_source=c.ExcitationSource.INTERNAL,
            voltage_excit_val=cal.excitation_v,
            nominal_bridge_resistance=cal.nominal_resistance_ohm,
        ), configuring=True)
        self._set_sense(channel, spec)
        if shunt:
            def switch_in():
                channel.ai_bridge_shunt_cal_select = c.ShuntCalSelect.A
                channel.ai_bridge_shunt_cal_shunt_cal_a_src = c.BridgeShuntCalSource.BUILT_IN
                channel.ai_bridge_shunt_cal_enable = True

            self._call(switch_in, configuring=True)

    def _raw_channel_facts(self, task: Any, spec: ChannelSpec, shunt: bool
                           ) -> tuple[tuple[float, float], float | None]:
        """A laser's input range as the driver set it (its rails, V; unbounded for a bridge)
        and, with the shunt on, a bridge module's actual shunt resistor (ohm)."""
        channel = task.ai_channels[spec.name]
        if spec.kind is ChannelKind.LASER:
            low = self._call(lambda: channel.ai_rng_low, configuring=True)
            high = self._call(lambda: channel.ai_rng_high, configuring=True)
            return (float(low), float(high)), None
        resistor = None
        if shunt:
            resistor = float(self._call(
                lambda: channel.ai_bridge_shunt_cal_shunt_cal_a_actual_resistance,
                configuring=True))
        return (-math.inf, math.inf), resistor

    def _add_raw_laser_channel(self, task: Any, spec: ChannelSpec) -> None:
        c = _const()
        scale = spec.scale
        assert scale is not None
        volts = sorted(((spec.minimum - scale.offset) / scale.slope,
                        (spec.maximum - scale.offset) / scale.slope))
        self._call(lambda: task.ai_channels.add_ai_voltage_chan(
            spec.physical_channel, name_to_assign_to_channel=spec.name,
            terminal_config=c.TerminalConfiguration.DIFF, min_val=volts[0], max_val=volts[1],
            units=c.VoltageUnits.VOLTS,
        ), configuring=True)



@dataclass(frozen=True)
class DeviceCheck:
    """The devices the driver knows, and each one a channel map needs with its problems."""

    present: dict[str, str]
    """Device name -> product type of every device the driver knows."""
    needed: dict[str, DeviceReport]
    error: str | None
    """Why the driver could not be asked (no driver, a server that does not answer), or None."""

    @property
    def ok(self) -> bool:
        """The driver answered and every device the map needs is there and matches."""
        return self.error is None and all(not r.problems for r in self.needed.values())


def check_devices(channels: ChannelMap, *, grpc_address: str | None = None,
                  allow_simulated_devices: bool = False, self_test: bool = False
                  ) -> DeviceCheck:
    """Ask the local driver (or the NI gRPC Device Server at ``grpc_address``) for its devices
    and compare those ``channels`` needs with the bench file (``NiBackend.device_reports``);
    a DAQmx error is the check's ``error``, not raised."""
    backend = NiBackend(grpc_address=grpc_address,
                        allow_simulated_devices=allow_simulated_devices)
    try:
        return DeviceCheck(backend.device_products(),
                           backend.device_reports(channels, self_test=self_test), None)
    except DaqError as err:
        return DeviceCheck({}, {}, str(err))
    finally:
        backend.close()

def _first_line(text: str) -> str:
    return text.strip().splitlines()[0] if text.strip() else ""


def _const() -> Any:
    return ni_const
