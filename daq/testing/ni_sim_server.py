"""A simulated NI gRPC Device Server: the NiDAQmx service backed by the simulated bench.

The official ``nidaqmx`` client talks gRPC to this server exactly as it would to NI's gRPC Device
Server on a real PXIe chassis, so the NI backend runs end to end without a driver. The chassis
holds the devices of the channel map (``PXI1Slot2`` = PXIe-4330 for the load cells, ``PXI1Slot3``
= PXIe-6363 for the lasers); the samples come from a ``SimulatedBench`` built by ``bench_factory``
each time the acquisition starts.

What is simulated, in DAQmx terms:

* Tasks (by name), AI force-bridge two-point-linear channels and AI voltage channels (volts or a
  linear custom scale), the sample clock, a digital-edge start trigger, the overwrite mode.
* One acquisition for all tasks: it starts when a *clock master* starts (a task with the onboard
  sample clock and no start trigger). Tasks whose clock or start trigger comes from a terminal
  (``/PXI1Slot2/ai/SampleClock``, ``/PXI1Slot2/ai/StartTrigger``) and that were started before
  the master receive the master's samples from sample 0; a task started after the master joins
  at the samples the hardware acquired by then (at a finite bench speed: the elapsed time), as
  real hardware would, so a wrong start order shows as misaligned tasks.
* The bench's blocks are generated once and each task is served its own rows (in the order its
  channels were added), at its own read position; samples every running task has read are
  dropped. A task that lags more than its buffer (DAQmx rule: the larger of ``samps_per_chan``
  and 10 kS at 101-10 000 S/s) gets -200222 (acquisition stopped to prevent an overwrite) in
  the "do not overwrite unread samples" mode, -200279 (samples no longer available) in the
  overwrite mode.
* The configuration acts on the data: the bench's values are SI for the channel map's sensor
  calibration; a channel configured with other units (pounds: the nidaqmx defaults), another
  two-point calibration or another custom scale reads what the real hardware would then read.
  Each simulated load cell has a true zero balance (``bridge_zero_mv_per_v``, default 0): a
  two-point scale that starts from another zero reads the difference, as a real cell does.
  Raw bridge channels (``CreateAIBridgeChan``, mV/V or V/V) read the bridge itself; with
  ``slack_cables`` the cells carry no load; the internal shunt (switch A, built in) adds
  ``R / (2 R + 4 R_s)`` times the cell's ``shunt_gain`` (default 1) while it is enabled.
  Each laser outputs volts for its true scale (``laser_scale``, default the map's); a target
  on the calibration jig (``laser_target_m[name]``, changeable while serving) replaces the
  bench's position.
* The bridge setup is checked against the channel map (the simulated chassis knows its
  wiring): a full bridge, internal excitation of the map's voltage and the map's nominal
  resistance; anything else is refused with -200077 and a message naming the expected value.
  The setup of every bridge channel, its range, remote sense and shunt settings included, is
  kept in ``bridge_setups``.
* Devices answer product type, serial number, PXI chassis and slot (from the ``PXI<c>Slot<s>``
  name), whether they are simulated in NI MAX (``simulated_devices``) and the self-test
  (``self_test_failures`` fail it with -200020). ``rate_coercion(device, rate)`` gives the rate
  a task reads back (``samp_clk_rate``; default: the requested one); the reference clock
  (``ref_clk_src``, ``ref_clk_rate``) is recorded per task.
* Errors: a ``DaqError`` of the bench (device lost -201003, overflow -200279, ...) and the
  injected ``read_error`` fail the ``ReadAnalogF64`` of every task whose read reaches their sample,
  with the DAQmx code in the trailing metadata ``ni-error`` and ``ni-samps-per-chan-read`` 0, so
  the client raises ``nidaqmx.errors.DaqReadError``; a bench timeout is -200284 (not sticky).
  Configuration mistakes get the DAQmx error the driver would give (or -200077 / -200452 for what
  the simulation does not support).

Not simulated: the bridge offset nulling calibration is accepted and recorded but changes nothing
(the simulated bridges have no offset; on the real bench it zeroes the load present at the time,
the cable pretension included); ``ai_filter_delay`` is ``bridge_filter_delay_s`` for load-cell
channels (default 0: the simulated samples have no delay) and 0 for the lasers. Every RPC not
listed in ``IMPLEMENTED_RPCS`` answers UNIMPLEMENTED (and is recorded), so a client that needs
more fails loudly. RPCs are served one at a time (one lock): a read waiting for a paced bench
holds the others back for at most a block. Binds 127.0.0.1 only.
"""

# ruff: noqa: N802 - the RPC methods keep the service's names

from __future__ import annotations

import argparse
import functools
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from concurrent import futures
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
import numpy as np
from nidaqmx._stubs import nidaqmx_pb2 as pb
from nidaqmx._stubs import nidaqmx_pb2_grpc as pb_grpc
from nidaqmx.constants import (
    AcquisitionType,
    BridgeConfiguration,
    BridgeElectricalUnits,
    BridgePhysicalUnits,
    BridgeShuntCalSource,
    BridgeUnits,
    ExcitationSource,
    FillMode,
    ForceUnits,
    OverwriteMode,
    Sense,
    ShuntCalSelect,
    UnitsPreScaled,
    VoltageUnits,
)
from nidaqmx.error_codes import DAQmxErrors
from nidaqmx.utils import unflatten_channel_string
from session_pb2 import Session, SessionInitializationBehavior

from analysis import Model
from daq.backend import Backend
from daq.channels import (
    EXPECTED_PRODUCTS,
    ChannelKind,
    ChannelMap,
    ChannelSpec,
    LinearScale,
    load_channel_map,
)
from daq.errors import DaqError, DaqTimeoutError
from daq.simulated import Fault, SimulatedBench, parse_speed

PRODUCTS = EXPECTED_PRODUCTS
DRIVER_VERSION = (25, 5, 0)
"""What the server reports as the NI-DAQmx version (major, minor, update)."""

IMPLEMENTED_RPCS = (
    "GetSystemInfoAttributeUInt32", "GetSystemInfoAttributeString", "GetDeviceAttributeString",
    "GetDeviceAttributeUInt32", "GetDeviceAttributeBool", "SelfTestDevice",
    "CreateLinScale", "CreateTask", "ClearTask", "StartTask", "StopTask",
    "GetTaskAttributeString", "CreateAIForceBridgeTwoPointLinChan", "CreateAIBridgeChan",
    "CreateAIVoltageChan", "GetChanAttributeInt32", "GetChanAttributeDouble",
    "SetChanAttributeInt32", "SetChanAttributeDouble", "SetChanAttributeBool",
    "CfgSampClkTiming", "CfgDigEdgeStartTrig", "GetTimingAttributeDouble",
    "SetTimingAttributeDouble", "SetTimingAttributeString",
    "GetReadAttributeInt32", "SetReadAttributeInt32", "GetReadAttributeUInt32",
    "GetReadAttributeUInt64", "PerformBridgeOffsetNullingCalEx", "ReadAnalogF64",
)

# DAQmx attribute IDs the server answers (all others: -200452).
_SYS_MAJOR, _SYS_MINOR, _SYS_UPDATE, _SYS_DEV_NAMES = 0x1272, 0x1923, 0x2F22, 0x193B
_DEV_PRODUCT_TYPE, _DEV_SERIAL, _DEV_CHASSIS, _DEV_SLOT, _DEV_SIMULATED = (
    0x631, 0x632, 0x2329, 0x232A, 0x22CA)
_CHAN_EXCIT_SENSE, _CHAN_SHUNT_SELECT, _CHAN_SHUNT_SOURCE = 0x30FD, 0x21D5, 0x30CA
_CHAN_SHUNT_A_OHM, _CHAN_SHUNT_ENABLE = 0x2F78, 0x94
_TIMING_RATE, _TIMING_REF_RATE, _TIMING_REF_SRC = 0x1344, 0x1315, 0x1316
_SERIAL_BASE = 0x01F0_0000
"""Simulated serial numbers: this plus 16 * chassis + slot."""
_PXI_NAME = re.compile(r"PXI(\d+)Slot(\d+)$", re.IGNORECASE)
_TASK_NAME, _TASK_CHANNELS = 0x1276, 0x1273
_CHAN_TYPE, _CHAN_AI_FILTER_DELAY = 0x187F, 0x2FED
_READ_OVERWRITE, _READ_NUM_CHANS, _READ_TOTAL_ACQUIRED = 0x1211, 0x217B, 0x192A
_ANALOG_INPUT = 10100
_NOT_RUNNING = DAQmxErrors.CANNOT_READ_WHEN_AUTO_START_FALSE_AND_TASK_NOT_RUNNING_OR_COMMITTED

_NEWTONS_PER_UNIT = {
    ForceUnits.NEWTONS.value: 1.0,
    ForceUnits.POUNDS.value: 4.4482216152605,
    ForceUnits.KILOGRAM_FORCE.value: 9.80665,
}
_ELECTRICAL_PER_MV_PER_V = {
    BridgeElectricalUnits.MILLIVOLTS_PER_VOLT.value: 1.0,
    BridgeElectricalUnits.VOLTS_PER_VOLT.value: 1e-3,
}
# BridgePhysicalUnits N, lb and kgf have the ForceUnits values: one table for both.
assert BridgePhysicalUnits.POUNDS.value == ForceUnits.POUNDS.value
_INTERNAL_CLOCK = ("", "onboardclock")
_INIT_NEW = SessionInitializationBehavior.SESSION_INITIALIZATION_BEHAVIOR_INITIALIZE_NEW
_ATTACH = SessionInitializationBehavior.SESSION_INITIALIZATION_BEHAVIOR_ATTACH_TO_EXISTING


class _Error(Exception):
    """A DAQmx error (code, message) to send to the client (``samps_read`` only for reads)."""

    def __init__(self, code: int, message: str, samps_read: int | None = None):
        super().__init__(message)
        self.code = int(code)
        self.message = message
        self.samps_read = samps_read


def _enum(request: Any, name: str) -> int:
    """The value of an enum field sent either as ``name`` or as ``name_raw``."""
    if request.WhichOneof(f"{name}_enum") == name:
        return int(getattr(request, name))
    return int(getattr(request, f"{name}_raw"))


def _default_buffer(rate: float) -> int:
    """DAQmx's input buffer for a continuous acquisition without an explicit size."""
    for limit, size in ((100.0, 1_000), (10_000.0, 10_000), (1_000_000.0, 100_000)):
        if rate <= limit:
            return size
    return 1_000_000


@dataclass
class _Chan:
    name: str
    spec: ChannelSpec
    gain: float = 1.0
    """Served value = gain * bench value + offset (configuration versus the map's calibration)."""
    offset: float = 0.0
    per_mv_per_v: float = 0.0
    """Change of the served value per mV/V at the bridge (load cells; 0 for lasers)."""
    setup: dict[str, object] = field(default_factory=dict)
    """The bridge setup as the client configured it (load cells)."""
    shunt: bool = False


@dataclass
class _Task:
    name: str
    channels: list[_Chan] = field(default_factory=list)
    clock_source: str | None = None
    """None until CfgSampClkTiming; '' for the onboard clock."""
    start_trigger: str | None = None
    buffer_size: int = 0
    rate: float = 0.0
    """The sample rate the task reads back (after the server's coercion)."""
    ref_clk_src: str = ""
    ref_clk_rate: float = 0.0
    overwrite: int = OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value
    running: bool = False
    first_index: int | None = None
    """Acquisition index of this task's first sample; None while waiting for the clock master."""
    position: int = 0
    error: _Error | None = None

    @property
    def is_clock_master(self) -> bool:
        return (self.clock_source or "").casefold() in _INTERNAL_CLOCK and not self.start_trigger


class _Acquisition:
    """The running simulated hardware: one bench, its generated samples not yet read by all."""

    def __init__(self, bench: Backend, channels: ChannelMap, error: _Error | None,
                 error_index: int | None, speed: float):
        self.bench = bench
        self.channels = channels
        self.rows = {c.physical_channel.casefold(): i for i, c in enumerate(channels.channels)}
        self.data = np.empty((len(channels.channels), 0))
        self.base = 0
        self.error = error
        self.error_index = error_index
        self.speed = speed
        self.owner = ""
        """The clock master whose start started this acquisition."""
        self.started_at = _clock()

    @property
    def end(self) -> int:
        return self.base + self.data.shape[1]

    def hardware_index(self) -> int:
        """Samples the hardware has acquired by now (generated ones at an unpaced bench)."""
        if not math.isfinite(self.speed):
            return self.end
        elapsed = (_clock() - self.started_at) * self.speed
        return max(self.end, math.floor(elapsed * self.channels.rate_hz))

    def fail_at(self, index: int, fault: _Error) -> None:
        if self.error_index is None or index < self.error_index:
            self.error, self.error_index = fault, index


def _clock() -> float:
    """The simulated hardware's time (s; tests patch it to jump ahead)."""
    return time.monotonic()


def _requested_rate(device: str, rate: float) -> float:
    return rate


@dataclass
class _Chassis:
    """What the simulated hardware is beyond the channel map (see the module docstring)."""

    bridge_zero_mv_per_v: Mapping[str, float] = field(default_factory=dict)
    shunt_gain: Mapping[str, float] = field(default_factory=dict)
    simulated_devices: bool = False
    self_test_failures: Collection[str] = ()
    serials: Mapping[str, int] = field(default_factory=dict)
    rate_coercion: Callable[[str, float], float] = _requested_rate
    laser_scale: Mapping[str, LinearScale] = field(default_factory=dict)
    slack_cables: bool = False
    laser_target_m: dict[str, float] = field(default_factory=dict)


class _Servicer(pb_grpc.NiDAQmxServicer):
    """The NiDAQmx service (see the module docstring); state guarded by one condition."""

    def __init__(self, bench_factory: Callable[[], Backend], channels: ChannelMap,
                 read_error: tuple[int, int] | None, bridge_filter_delay_s: float,
                 chassis: _Chassis):
        self._factory = bench_factory
        self._map = channels
        self._read_error = read_error
        self._filter_delay = bridge_filter_delay_s
        self.chassis = chassis
        self._specs = {c.physical_channel.casefold(): c for c in channels.channels}
        self.devices = {c.device: PRODUCTS[c.kind] for c in channels.channels}
        self._devices = {d.casefold(): d for d in self.devices}
        self._cond = threading.Condition()
        self._tasks: dict[str, _Task] = {}
        self._scales: dict[str, pb.CreateLinScaleRequest] = {}
        self._acq: _Acquisition | None = None
        self._unnamed = 0
        self.calls: list[tuple[str, Any]] = []
        self._calls_lock = threading.Lock()
        for name in dir(pb_grpc.NiDAQmxServicer):
            if name.startswith("_"):
                continue
            implemented = name in IMPLEMENTED_RPCS
            setattr(self, name, _rpc(self, name) if implemented else self._unimplemented(name))

    # -- plumbing --------------------------------------------------------------------------------

    def record(self, name: str, request: Any) -> None:
        with self._calls_lock:
            self.calls.append((name, request))

    def _unimplemented(self, name: str) -> Callable[[Any, grpc.ServicerContext], Any]:
        def handler(request: Any, context: grpc.ServicerContext) -> Any:
            self.record(name, request)
            context.abort(grpc.StatusCode.UNIMPLEMENTED,
                          f"{name} is not implemented by the simulated NI-DAQmx server")

        return handler

    def shutdown(self) -> None:
        with self._cond:
            self._stop_acquisition()
            self._tasks.clear()
            self._cond.notify_all()

    def _task(self, session: Session) -> _Task:
        task = self._tasks.get(session.name)
        if task is None:
            raise _Error(DAQmxErrors.INVALID_TASK,
                         f"Task specified is invalid or does not exist: {session.name!r}")
        return task

    @staticmethod
    def _not_running(task: _Task) -> None:
        if task.running:
            raise _Error(DAQmxErrors.CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING,
                         f"Specified operation cannot be performed while the task is running. "
                         f"Task Name: {task.name}")

    @staticmethod
    def _unsupported_attribute(attribute: int, where: str) -> _Error:
        return _Error(DAQmxErrors.ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT,
                      f"{where} attribute 0x{attribute:X} is not supported by the simulated "
                      "NI-DAQmx server")

    def _terminal_device(self, terminal: str, what: str) -> None:
        device = terminal.lstrip("/").split("/", 1)[0].casefold()
        if device not in self._devices:
            raise _Error(DAQmxErrors.INVALID_ROUTING_SOURCE_TERMINAL_NAME_ROUTING,
                         f"{what} {terminal!r}: no device {device!r} in the simulated chassis "
                         f"(devices: {', '.join(sorted(self.devices))})")

    # -- system, devices, scales -----------------------------------------------------------------

    def GetSystemInfoAttributeUInt32(self, request, context):
        attribute = _enum(request, "attribute")
        versions = dict(zip((_SYS_MAJOR, _SYS_MINOR, _SYS_UPDATE), DRIVER_VERSION, strict=True))
        if attribute not in versions:
            raise self._unsupported_attribute(attribute, "system")
        return pb.GetSystemInfoAttributeUInt32Response(value=versions[attribute])

    def GetSystemInfoAttributeString(self, request, context):
        attribute = _enum(request, "attribute")
        if attribute != _SYS_DEV_NAMES:
            raise self._unsupported_attribute(attribute, "system")
        return pb.GetSystemInfoAttributeStringResponse(value=", ".join(sorted(self.devices)))

    def _device(self, name: str) -> str:
        device = self._devices.get(name.casefold())
        if device is None:
            raise _Error(DAQmxErrors.INVALID_DEVICE_ID,
                         f"Device identifier is invalid. Device Specified: {name}")
        return device

    def GetDeviceAttributeString(self, request, context):
        attribute = _enum(request, "attribute")
        device = self._device(request.device_name)
        if attribute != _DEV_PRODUCT_TYPE:
            raise self._unsupported_attribute(attribute, "device")
        return pb.GetDeviceAttributeStringResponse(value=self.devices[device])

    def GetDeviceAttributeUInt32(self, request, context):
        attribute = _enum(request, "attribute")
        device = self._device(request.device_name)
        found = _PXI_NAME.match(device)
        chassis, slot = (int(found[1]), int(found[2])) if found else (0, 0)
        values = {_DEV_SERIAL: self.chassis.serials.get(device, _SERIAL_BASE + 16 * chassis
                                                        + slot),
                  _DEV_CHASSIS: chassis, _DEV_SLOT: slot}
        if attribute not in values:
            raise self._unsupported_attribute(attribute, "device")
        return pb.GetDeviceAttributeUInt32Response(value=values[attribute])

    def GetDeviceAttributeBool(self, request, context):
        attribute = _enum(request, "attribute")
        self._device(request.device_name)
        if attribute != _DEV_SIMULATED:
            raise self._unsupported_attribute(attribute, "device")
        return pb.GetDeviceAttributeBoolResponse(value=self.chassis.simulated_devices)

    def SelfTestDevice(self, request, context):
        device = self._device(request.device_name)
        if device in self.chassis.self_test_failures:
            raise _Error(DAQmxErrors.SELF_TEST_FAILED,
                         f"Self-test of the device failed (simulated). Device: {device}")
        return pb.SelfTestDeviceResponse()

    def CreateLinScale(self, request, context):
        if not request.name:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, "a custom scale needs a name")
        self._scales[request.name.casefold()] = request
        return pb.CreateLinScaleResponse()

    # -- tasks -----------------------------------------------------------------------------------

    def CreateTask(self, request, context):
        name = request.session_name
        behaviour = request.initialization_behavior
        if name and name in self._tasks:
            if behaviour == _INIT_NEW:
                raise _Error(DAQmxErrors.DUPLICATE_TASK,
                             f"Task name specified conflicts with an existing task name: {name}")
            return pb.CreateTaskResponse(task=Session(name=name), new_session_initialized=False)
        if behaviour == _ATTACH:
            raise _Error(DAQmxErrors.INVALID_TASK, f"no task {name!r} to attach to")
        if not name:
            name = f"_unnamedTask<{self._unnamed}>"
            self._unnamed += 1
        self._tasks[name] = _Task(name)
        return pb.CreateTaskResponse(task=Session(name=name), new_session_initialized=True)

    def ClearTask(self, request, context):
        task = self._task(request.task)
        self._stop(task)
        del self._tasks[task.name]
        return pb.ClearTaskResponse()

    def GetTaskAttributeString(self, request, context):
        task = self._task(request.task)
        attribute = _enum(request, "attribute")
        if attribute == _TASK_NAME:
            return pb.GetTaskAttributeStringResponse(value=task.name)
        if attribute == _TASK_CHANNELS:
            return pb.GetTaskAttributeStringResponse(
                value=", ".join(c.name for c in task.channels))
        raise self._unsupported_attribute(attribute, "task")

    # -- channels --------------------------------------------------------------------------------

    def _new_channels(self, task: _Task, request: Any, kind: ChannelKind) -> list[_Chan]:
        self._not_running(task)
        if request.min_val >= request.max_val:
            raise _Error(DAQmxErrors.MIN_NOT_LESS_THAN_MAX,
                         f"Minimum is not less than maximum: min {request.min_val:g}, "
                         f"max {request.max_val:g}")
        physicals = unflatten_channel_string(request.physical_channel)
        if request.name_to_assign_to_channel and len(physicals) > 1:
            names = [f"{request.name_to_assign_to_channel}{i}" for i in range(len(physicals))]
        else:
            names = [request.name_to_assign_to_channel or p for p in physicals]
        used = {c.spec.physical_channel.casefold(): t.name
                for t in self._tasks.values() for c in t.channels}
        taken = {c.name.casefold() for c in task.channels}
        chans = []
        for physical, name in zip(physicals, names, strict=True):
            spec = self._specs.get(physical.lstrip("/").casefold())
            if spec is None:
                raise _Error(DAQmxErrors.PHYSICAL_CHAN_DOES_NOT_EXIST,
                             f"Physical channel specified does not exist on this device. "
                             f"Physical Channel Name: {physical}")
            if spec.kind is not kind:
                raise _Error(DAQmxErrors.INVALID_PHYS_CHAN_TYPE,
                             f"{physical} carries a {spec.kind.value} ({spec.name}) on a "
                             f"{PRODUCTS[spec.kind]}: not a {kind.value} channel")
            owner = used.get(spec.physical_channel.casefold())
            if owner is not None or name.casefold() in taken:
                raise _Error(
                    DAQmxErrors.CHAN_ALREADY_IN_TASK if owner in (None, task.name)
                    else DAQmxErrors.PAL_RESOURCE_RESERVED,
                    f"{physical} ({name}) is already in task {owner or task.name}",
                )
            taken.add(name.casefold())
            used[spec.physical_channel.casefold()] = task.name
            chans.append(_Chan(name, spec))
        return chans

    def CreateAIForceBridgeTwoPointLinChan(self, request, context):
        task = self._task(request.task)
        chans = self._new_channels(task, request, ChannelKind.LOAD_CELL)
        units = _enum(request, "units")
        physical = _enum(request, "physical_units")
        electrical = _enum(request, "electrical_units")
        if (units not in _NEWTONS_PER_UNIT or physical not in _NEWTONS_PER_UNIT
                or electrical not in _ELECTRICAL_PER_MV_PER_V):
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"force units {units}, physical units {physical}, electrical units "
                         f"{electrical}: the simulated server supports N, lb and kgf, mV/V and V/V")
        e1, e2 = request.first_electrical_val, request.second_electrical_val
        p1, p2 = request.first_physical_val, request.second_physical_val
        if e1 == e2:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         "the two electrical values of a two-point calibration are equal")
        ratio = _NEWTONS_PER_UNIT[physical] / _NEWTONS_PER_UNIT[units]
        per_unit = _ELECTRICAL_PER_MV_PER_V[electrical]  # electrical units per mV/V
        for chan in chans:
            cal = chan.spec.bridge
            assert cal is not None
            self._check_bridge(chan, request, units=units)
            # a force F (N) gives zero + F * rated_output / rated_force mV/V at the bridge
            per_mv_per_v = ratio * per_unit * (p2 - p1) / (e2 - e1)
            chan.per_mv_per_v = per_mv_per_v
            chan.gain = per_mv_per_v * cal.rated_output_mv_per_v / cal.rated_force_n
            chan.offset = ratio * (p1 + (self._true_zero(chan) * per_unit - e1) * (p2 - p1)
                                   / (e2 - e1))
            chan.setup.update(first_electrical_val=e1, second_electrical_val=e2,
                              first_physical_val=p1, second_physical_val=p2,
                              electrical_units=electrical, physical_units=physical)
        task.channels += chans
        return pb.CreateAIForceBridgeTwoPointLinChanResponse()

    def CreateAIBridgeChan(self, request, context):
        task = self._task(request.task)
        chans = self._new_channels(task, request, ChannelKind.LOAD_CELL)
        units = _enum(request, "units")
        per_unit = {BridgeUnits.MILLIVOLTS_PER_VOLT.value: 1.0,
                    BridgeUnits.VOLTS_PER_VOLT.value: 1e-3}.get(units)
        if per_unit is None:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"bridge units {units}: the simulated server supports mV/V and V/V")
        for chan in chans:
            cal = chan.spec.bridge
            assert cal is not None
            self._check_bridge(chan, request, units=units)
            chan.per_mv_per_v = per_unit
            chan.gain = per_unit * cal.rated_output_mv_per_v / cal.rated_force_n
            chan.offset = per_unit * self._true_zero(chan)
        task.channels += chans
        return pb.CreateAIBridgeChanResponse()

    def _true_zero(self, chan: _Chan) -> float:
        return float(self.chassis.bridge_zero_mv_per_v.get(chan.spec.name, 0.0))

    @staticmethod
    def _check_bridge(chan: _Chan, request: Any, *, units: int) -> None:
        """Refuse a bridge setup the chassis' wiring does not have; record the setup."""
        cal = chan.spec.bridge
        assert cal is not None
        config = _enum(request, "bridge_config")
        source = _enum(request, "voltage_excit_source")
        where = f"{chan.spec.physical_channel} ({chan.spec.name})"
        if config != BridgeConfiguration.FULL_BRIDGE.value:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"{where}: bridge configuration {config}; the load cell is a full "
                         f"bridge ({BridgeConfiguration.FULL_BRIDGE.value})")
        if source != ExcitationSource.INTERNAL.value:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"{where}: excitation source {source}; the simulated chassis wires "
                         f"the module's internal excitation ({ExcitationSource.INTERNAL.value})")
        if not math.isclose(request.voltage_excit_val, cal.excitation_v, rel_tol=1e-9):
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"{where}: excitation {request.voltage_excit_val:g} V; the load cell "
                         f"is calibrated at {cal.excitation_v:g} V (channel map)")
        if not math.isclose(request.nominal_bridge_resistance, cal.nominal_resistance_ohm,
                            rel_tol=1e-9):
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"{where}: nominal bridge resistance {request.nominal_bridge_resistance:g}"
                         f" ohm; the load cell is {cal.nominal_resistance_ohm:g} ohm "
                         "(channel map)")
        chan.setup = {
            "bridge_config": config, "voltage_excit_source": source,
            "voltage_excit_val": request.voltage_excit_val,
            "nominal_bridge_resistance": request.nominal_bridge_resistance,
            "units": units, "min_val": request.min_val, "max_val": request.max_val,
            "excit_sense": Sense.LOCAL.value, "shunt_select": ShuntCalSelect.A.value,
            "shunt_source": BridgeShuntCalSource.BUILT_IN.value,
            "shunt_resistance_ohm": 100e3,
        }

    def CreateAIVoltageChan(self, request, context):
        task = self._task(request.task)
        chans = self._new_channels(task, request, ChannelKind.LASER)
        units = _enum(request, "units")
        if units == VoltageUnits.VOLTS.value:
            slope, intercept = 1.0, 0.0
        elif units == VoltageUnits.FROM_CUSTOM_SCALE.value:
            scale = self._scales.get(request.custom_scale_name.casefold())
            if scale is None:
                raise _Error(DAQmxErrors.CUSTOM_SCALE_DOES_NOT_EXIST,
                             f"Custom scale specified does not exist: "
                             f"{request.custom_scale_name!r}")
            if _enum(scale, "pre_scaled_units") != UnitsPreScaled.VOLTS.value:
                raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                             f"custom scale {scale.name!r} does not take volts")
            slope, intercept = scale.slope, scale.y_intercept
        else:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"voltage units {units}: the simulated server supports volts and a "
                         "custom scale")
        for chan in chans:
            cal = self.chassis.laser_scale.get(chan.spec.name, chan.spec.scale)
            assert cal is not None
            # the sensor outputs (value - offset) / slope volts for its true calibration
            chan.gain = slope / cal.slope
            chan.offset = intercept - chan.gain * cal.offset
        task.channels += chans
        return pb.CreateAIVoltageChanResponse()

    def _channels_of(self, task: _Task, names: str) -> list[_Chan]:
        wanted = unflatten_channel_string(names)
        if not wanted:
            return list(task.channels)
        by_name = {c.name.casefold(): c for c in task.channels}
        missing = [n for n in wanted if n.casefold() not in by_name]
        if missing:
            raise _Error(DAQmxErrors.LAB_VIEW_INVALID_TASK_OR_CHANS,
                         f"channel {missing[0]!r} is not in task {task.name}")
        return [by_name[n.casefold()] for n in wanted]

    def GetChanAttributeInt32(self, request, context):
        task = self._task(request.task)
        self._channels_of(task, request.channel)
        attribute = _enum(request, "attribute")
        if attribute != _CHAN_TYPE:
            raise self._unsupported_attribute(attribute, "channel")
        return pb.GetChanAttributeInt32Response(value_raw=_ANALOG_INPUT)

    def GetChanAttributeDouble(self, request, context):
        task = self._task(request.task)
        chans = self._channels_of(task, request.channel)
        attribute = _enum(request, "attribute")
        if attribute != _CHAN_AI_FILTER_DELAY:
            raise self._unsupported_attribute(attribute, "channel")
        delays = [self._filter_delay if c.spec.kind is ChannelKind.LOAD_CELL else 0.0
                  for c in chans]
        return pb.GetChanAttributeDoubleResponse(value=max(delays, default=0.0))

    def _bridge_channels(self, request: Any) -> list[_Chan]:
        task = self._task(request.task)
        self._not_running(task)
        chans = self._channels_of(task, request.channel)
        attribute = _enum(request, "attribute")
        if any(c.spec.kind is not ChannelKind.LOAD_CELL for c in chans):
            raise self._unsupported_attribute(attribute, "voltage channel")
        return chans

    def SetChanAttributeInt32(self, request, context):
        chans = self._bridge_channels(request)
        attribute, value = _enum(request, "attribute"), _enum(request, "value")
        keys = {_CHAN_EXCIT_SENSE: ("excit_sense", {s.value for s in Sense}),
                _CHAN_SHUNT_SELECT: ("shunt_select", {s.value for s in ShuntCalSelect}),
                _CHAN_SHUNT_SOURCE: ("shunt_source", {s.value for s in BridgeShuntCalSource})}
        if attribute not in keys:
            raise self._unsupported_attribute(attribute, "channel")
        key, legal = keys[attribute]
        if value not in legal:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"{key} {value}")
        for chan in chans:
            chan.setup[key] = value
        return pb.SetChanAttributeInt32Response()

    def SetChanAttributeDouble(self, request, context):
        chans = self._bridge_channels(request)
        if _enum(request, "attribute") != _CHAN_SHUNT_A_OHM:
            raise self._unsupported_attribute(_enum(request, "attribute"), "channel")
        if not request.value > 0:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"shunt resistance {request.value:g} ohm")
        for chan in chans:
            chan.setup["shunt_resistance_ohm"] = request.value
        return pb.SetChanAttributeDoubleResponse()

    def SetChanAttributeBool(self, request, context):
        chans = self._bridge_channels(request)
        if _enum(request, "attribute") != _CHAN_SHUNT_ENABLE:
            raise self._unsupported_attribute(_enum(request, "attribute"), "channel")
        for chan in chans:
            chan.shunt = bool(request.value)
            chan.setup["shunt_enabled"] = chan.shunt
        return pb.SetChanAttributeBoolResponse()

    def _shunt_step(self, chan: _Chan) -> float:
        """What the enabled shunt adds to the served value (the simulated module's switch A
        shunts one arm of the bridge with its built-in resistor)."""
        cal = chan.spec.bridge
        assert cal is not None
        r = cal.nominal_resistance_ohm
        rs = float(chan.setup.get("shunt_resistance_ohm", 100e3))
        gain = float(self.chassis.shunt_gain.get(chan.spec.name, 1.0))
        return chan.per_mv_per_v * gain * 1e3 * r / (2.0 * r + 4.0 * rs)

    def PerformBridgeOffsetNullingCalEx(self, request, context):
        task = self._task(request.task)
        self._not_running(task)
        self._channels_of(task, request.channel)
        if not task.channels:
            raise _Error(DAQmxErrors.CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK,
                         f"task {task.name} has no channels")
        return pb.PerformBridgeOffsetNullingCalExResponse()

    # -- timing and triggers ---------------------------------------------------------------------

    def CfgSampClkTiming(self, request, context):
        task = self._task(request.task)
        self._not_running(task)
        mode = _enum(request, "sample_mode")
        if mode != AcquisitionType.CONTINUOUS.value:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"sample mode {mode}: the simulated server acquires continuously only")
        if not math.isclose(request.rate, self._map.rate_hz, rel_tol=1e-9):
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"sample rate {request.rate:g} S/s: the simulated bench runs at the "
                         f"channel map's {self._map.rate_hz:g} S/s")
        if request.source.casefold() not in _INTERNAL_CLOCK:
            self._terminal_device(request.source, "sample clock source")
        task.clock_source = request.source
        task.buffer_size = max(int(request.samps_per_chan), _default_buffer(request.rate))
        devices = {c.spec.device for c in task.channels}
        device = min(devices) if devices else ""
        task.rate = float(self.chassis.rate_coercion(device, request.rate))
        return pb.CfgSampClkTimingResponse()

    def GetTimingAttributeDouble(self, request, context):
        task = self._task(request.task)
        attribute = _enum(request, "attribute")
        if attribute == _TIMING_RATE:
            if task.clock_source is None:
                raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                             f"task {task.name}: no sample clock configured")
            return pb.GetTimingAttributeDoubleResponse(value=task.rate)
        if attribute == _TIMING_REF_RATE:
            return pb.GetTimingAttributeDoubleResponse(value=task.ref_clk_rate)
        raise self._unsupported_attribute(attribute, "timing")

    def SetTimingAttributeDouble(self, request, context):
        task = self._task(request.task)
        self._not_running(task)
        if _enum(request, "attribute") != _TIMING_REF_RATE:
            raise self._unsupported_attribute(_enum(request, "attribute"), "timing")
        if not request.value > 0:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"reference clock rate {request.value:g} Hz")
        task.ref_clk_rate = request.value
        return pb.SetTimingAttributeDoubleResponse()

    def SetTimingAttributeString(self, request, context):
        task = self._task(request.task)
        self._not_running(task)
        if _enum(request, "attribute") != _TIMING_REF_SRC:
            raise self._unsupported_attribute(_enum(request, "attribute"), "timing")
        task.ref_clk_src = request.value
        return pb.SetTimingAttributeStringResponse()

    def CfgDigEdgeStartTrig(self, request, context):
        task = self._task(request.task)
        self._not_running(task)
        self._terminal_device(request.trigger_source, "start trigger source")
        task.start_trigger = request.trigger_source
        return pb.CfgDigEdgeStartTrigResponse()

    # -- the read stream's attributes ------------------------------------------------------------

    def GetReadAttributeInt32(self, request, context):
        task = self._task(request.task)
        attribute = _enum(request, "attribute")
        if attribute != _READ_OVERWRITE:
            raise self._unsupported_attribute(attribute, "read")
        return pb.GetReadAttributeInt32Response(value_raw=task.overwrite)

    def SetReadAttributeInt32(self, request, context):
        task = self._task(request.task)
        attribute = _enum(request, "attribute")
        value = _enum(request, "value")
        if attribute != _READ_OVERWRITE:
            raise self._unsupported_attribute(attribute, "read")
        if value not in {m.value for m in OverwriteMode}:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE, f"overwrite mode {value}")
        task.overwrite = value
        return pb.SetReadAttributeInt32Response()

    def GetReadAttributeUInt32(self, request, context):
        task = self._task(request.task)
        attribute = _enum(request, "attribute")
        if attribute != _READ_NUM_CHANS:
            raise self._unsupported_attribute(attribute, "read")
        return pb.GetReadAttributeUInt32Response(value=len(task.channels))

    def GetReadAttributeUInt64(self, request, context):
        task = self._task(request.task)
        attribute = _enum(request, "attribute")
        if attribute != _READ_TOTAL_ACQUIRED:
            raise self._unsupported_attribute(attribute, "read")
        acquired = 0
        if self._acq is not None and task.running and task.first_index is not None:
            acquired = max(0, self._acq.end - task.first_index)
        return pb.GetReadAttributeUInt64Response(value=acquired)

    # -- start, stop, read -----------------------------------------------------------------------

    def StartTask(self, request, context):
        task = self._task(request.task)
        self._not_running(task)
        if not task.channels:
            raise _Error(DAQmxErrors.CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK,
                         f"task {task.name} has no channels")
        if task.clock_source is None:
            raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                         f"task {task.name}: configure the sample clock (CfgSampClkTiming); the "
                         "simulated server has no on-demand timing")
        acq = self._acq
        if acq is not None:
            missing = [c.name for c in task.channels
                       if c.spec.physical_channel.casefold() not in acq.rows]
            if missing:
                raise _Error(DAQmxErrors.INVALID_ATTRIBUTE_VALUE,
                             f"task {task.name}: channels {', '.join(missing)} were added after "
                             "the acquisition started; stop the clock master first")
            task.first_index = task.position = acq.hardware_index()
        elif task.is_clock_master:
            self._acq = self._start_acquisition()
            self._acq.owner = task.name
            task.first_index = task.position = 0
            for other in self._tasks.values():
                if other.running:
                    other.first_index = other.position = 0
            self._cond.notify_all()
        else:
            task.first_index = None
        task.running, task.error = True, None
        return pb.StartTaskResponse()

    def _start_acquisition(self) -> _Acquisition:
        configured = {c.spec.physical_channel.casefold()
                      for t in self._tasks.values() for c in t.channels}
        # SimulatedBench needs z1 in its map: kept even when no task reads it
        specs = tuple(c for c in self._map.channels
                      if c.physical_channel.casefold() in configured or c.name == "z1")
        channels = ChannelMap(specs, self._map.rate_hz, self._map.name, self._map.source)
        bench = self._factory()
        try:
            bench.open(channels)
            bench.start()
        except DaqError as err:
            bench.close()
            code = err.code or DAQmxErrors.INVALID_ATTRIBUTE_VALUE
            raise _Error(code, err.message) from None
        error = index = None
        if self._read_error is not None:
            code, index = self._read_error
            message = f"simulated DAQmx error {code}, injected at sample {index}"
            error = _Error(code, message, 0)
        return _Acquisition(bench, channels, error, index,
                            float(getattr(bench, "speed", math.inf)))

    def _stop_acquisition(self) -> None:
        acq, self._acq = self._acq, None
        if acq is None:
            return
        for task in self._tasks.values():
            task.first_index = None  # followers wait for the next start of a master
        acq.bench.stop()
        acq.bench.close()

    def _stop(self, task: _Task) -> None:
        was_master = self._acq is not None and self._acq.owner == task.name
        task.running, task.first_index = False, None
        if was_master or not any(t.running for t in self._tasks.values()):
            self._stop_acquisition()
        self._cond.notify_all()

    def StopTask(self, request, context):
        self._stop(self._task(request.task))
        return pb.StopTaskResponse()

    def ReadAnalogF64(self, request, context):
        task = self._task(request.task)
        if not task.running:
            raise _Error(_NOT_RUNNING, f"task {task.name} is not running (the simulated "
                         "server does not auto-start tasks)", 0)
        if task.error is not None:
            raise task.error
        timeout = math.inf if request.timeout < 0 else request.timeout
        deadline = time.monotonic() + timeout
        while task.running and task.first_index is None:  # waiting for the clock master
            left = deadline - time.monotonic()
            if left <= 0:
                raise _Error(DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE,
                             f"task {task.name}: no samples within {timeout:g} s: its sample "
                             "clock or start trigger never came (the clock master did not start)",
                             0)
            self._cond.wait(None if math.isinf(left) else left)
        acq = self._acq
        if not task.running or acq is None:
            raise _Error(DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE,
                         f"task {task.name} stopped while reading", 0)
        n = int(request.num_samps_per_chan)
        if n < 0:  # DAQmx_Val_Auto: all available
            n = max(0, acq.end - task.position)
        if request.array_size_in_samps < n * len(task.channels):
            raise _Error(DAQmxErrors.READ_BUFFER_TOO_SMALL,
                         f"read array of {request.array_size_in_samps} samples is too small "
                         f"for {n} samples of {len(task.channels)} channels", 0)
        lag = acq.hardware_index() - task.position
        if lag > task.buffer_size:
            if task.overwrite == OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES.value:
                task.error = _Error(
                    DAQmxErrors.ACQ_STOPPED_TO_PREVENT_INPUT_BUFFER_OVERWRITE,
                    f"Acquisition has stopped to prevent an input buffer overwrite: task "
                    f"{task.name} is {lag} samples behind, more than its buffer of "
                    f"{task.buffer_size} (simulated)", 0)
            else:
                task.error = _Error(
                    DAQmxErrors.SAMPLES_NO_LONGER_AVAILABLE,
                    f"Attempted to read samples that are no longer available: task {task.name} "
                    f"is {lag} samples behind, more than its buffer of {task.buffer_size} "
                    "(simulated)", 0)
            raise task.error
        end = task.position + n
        while acq.end < end or (acq.error_index is not None and acq.error_index < end):
            if acq.error is not None and acq.error_index is not None and acq.error_index < end:
                raise acq.error
            try:
                block = acq.bench.read(max(0.0, deadline - time.monotonic()))
            except DaqTimeoutError as err:
                raise _Error(err.code or DAQmxErrors.SAMPLES_NOT_YET_AVAILABLE, err.message,
                             0) from None
            except DaqError as err:
                code = err.code if err.code is not None else DAQmxErrors.UNKNOWN
                at = acq.end if err.sample_index is None else min(err.sample_index, acq.end)
                acq.fail_at(at, _Error(code, err.message, 0))
                continue
            if block.first_index != acq.end:
                raise RuntimeError(f"bench block starts at {block.first_index}, "
                                   f"expected {acq.end}")
            acq.data = np.concatenate([acq.data, block.data], axis=1)
        rows = [acq.rows[c.spec.physical_channel.casefold()] for c in task.channels]
        start = task.position - acq.base
        out = acq.data[rows, start:start + n]
        out = self._jig(task, out)
        gain = np.array([c.gain for c in task.channels])
        offset = np.array([c.offset + (self._shunt_step(c) if c.shunt else 0.0)
                           for c in task.channels])
        if np.any(gain != 1.0) or np.any(offset != 0.0):
            out = out * gain[:, None] + offset[:, None]
        task.position = end
        self._discard(acq)
        if _enum(request, "fill_mode") == FillMode.GROUP_BY_SCAN_NUMBER.value:
            out = out.T
        return pb.ReadAnalogF64Response(read_array=out.ravel().tolist(), samps_per_chan_read=n)

    def _jig(self, task: _Task, values: np.ndarray) -> np.ndarray:
        """The bench's values with the calibration set-up: slack cables read 0 N, a laser
        target on the jig reads its position."""
        targets = self.chassis.laser_target_m
        changed = [i for i, c in enumerate(task.channels)
                   if (c.spec.kind is ChannelKind.LOAD_CELL and self.chassis.slack_cables)
                   or c.spec.name in targets]
        if not changed:
            return values
        values = values.copy()
        for i in changed:
            values[i] = targets.get(task.channels[i].spec.name, 0.0)
        return values

    def _discard(self, acq: _Acquisition) -> None:
        """Drop the samples every running task has read."""
        readers = [t.position for t in self._tasks.values()
                   if t.running and t.first_index is not None and t.error is None]
        keep_from = min(min(readers, default=acq.end), acq.end)
        if keep_from > acq.base:
            acq.data = acq.data[:, keep_from - acq.base:]
            acq.base = keep_from


def _rpc(servicer: _Servicer, name: str) -> Callable[[Any, grpc.ServicerContext], Any]:
    """Wrap an implemented RPC: record it, hold the state lock, send DAQmx errors."""
    method = getattr(servicer, name)

    @functools.wraps(method)
    def handler(request: Any, context: grpc.ServicerContext) -> Any:
        servicer.record(name, request)
        try:
            with servicer._cond:
                return method(request, context)
        except _Error as fault:
            metadata = [("ni-error", str(fault.code))]
            if fault.samps_read is not None:
                metadata.append(("ni-samps-per-chan-read", str(fault.samps_read)))
            context.set_trailing_metadata(tuple(metadata))
            context.abort(grpc.StatusCode.UNKNOWN, fault.message)

    return handler


class SimulatedDaqmxServer:
    """The simulated NI gRPC Device Server (see the module docstring).

    ``bench_factory`` builds a fresh bench (normally a ``SimulatedBench``) each time a clock
    master starts; ``channels`` is the chassis' channel map (``daq/bench.toml`` by default);
    ``read_error=(code, sample)`` makes every read that reaches ``sample`` fail with ``code``;
    ``bridge_filter_delay_s`` is what ``ai_filter_delay`` reports for load-cell channels.
    The hardware beyond the map (load-cell zero balances and shunt gains by channel name,
    whether the devices are NI MAX simulations, failing self-tests, serial numbers by device,
    the rate coercion) is described in the module docstring; ``slack_cables`` can be changed
    while serving.

    ``calls`` records every RPC received, ``(name, request)``, in order, unimplemented ones
    included; ``requests(name, task=...)`` filters it.
    """

    def __init__(
        self,
        bench_factory: Callable[[], Backend],
        channels: ChannelMap | None = None,
        *,
        read_error: tuple[int, int] | None = None,
        bridge_filter_delay_s: float = 0.0,
        max_workers: int = 8,
        bridge_zero_mv_per_v: Mapping[str, float] | None = None,
        shunt_gain: Mapping[str, float] | None = None,
        simulated_devices: bool = False,
        self_test_failures: Collection[str] = (),
        serials: Mapping[str, int] | None = None,
        rate_coercion: Callable[[str, float], float] = _requested_rate,
        laser_scale: Mapping[str, LinearScale] | None = None,
    ):
        self.channels = channels if channels is not None else load_channel_map()
        chassis = _Chassis(dict(bridge_zero_mv_per_v or {}), dict(shunt_gain or {}),
                           simulated_devices, tuple(self_test_failures), dict(serials or {}),
                           rate_coercion, dict(laser_scale or {}))
        self._servicer = _Servicer(bench_factory, self.channels, read_error,
                                   bridge_filter_delay_s, chassis)
        self._max_workers = max_workers
        self._server: grpc.Server | None = None
        self.port: int | None = None

    @property
    def calls(self) -> list[tuple[str, Any]]:
        return self._servicer.calls

    @property
    def slack_cables(self) -> bool:
        """Whether the load cells carry no load (the operator slackened the cables)."""
        return self._servicer.chassis.slack_cables

    @slack_cables.setter
    def slack_cables(self, value: bool) -> None:
        with self._servicer._cond:
            self._servicer.chassis.slack_cables = bool(value)

    def set_laser_target(self, name: str, position_m: float | None) -> None:
        """Put laser ``name``'s target on the calibration jig at ``position_m`` (None: off)."""
        with self._servicer._cond:
            targets = self._servicer.chassis.laser_target_m
            if position_m is None:
                targets.pop(name, None)
            else:
                targets[name] = float(position_m)

    def bridge_setups(self, task: str) -> dict[str, dict[str, object]]:
        """Channel name -> the bridge setup the client configured, of one task."""
        with self._servicer._cond:
            found = self._servicer._tasks.get(task)
            chans = found.channels if found is not None else []
            return {c.name: dict(c.setup) for c in chans if c.setup}

    def timing(self, task: str) -> dict[str, object]:
        """A task's sample clock source, read-back rate and reference clock."""
        with self._servicer._cond:
            t = self._servicer._tasks[task]
            return {"source": t.clock_source, "rate": t.rate, "ref_clk_src": t.ref_clk_src,
                    "ref_clk_rate": t.ref_clk_rate, "start_trigger": t.start_trigger}

    def task_names(self) -> list[str]:
        """Names of the tasks the server holds."""
        with self._servicer._cond:
            return sorted(self._servicer._tasks)

    @property
    def devices(self) -> dict[str, str]:
        """Device name -> product type of the simulated chassis."""
        return dict(self._servicer.devices)

    @property
    def address(self) -> str:
        if self.port is None:
            raise RuntimeError("the server is not started")
        return f"127.0.0.1:{self.port}"

    def requests(self, name: str, *, task: str | None = None) -> list[Any]:
        """The requests of RPC ``name`` (e.g. ``"CfgSampClkTiming"``), optionally of one task."""
        with self._servicer._calls_lock:
            found = [r for n, r in self.calls if n == name]
        if task is not None:
            found = [r for r in found if r.task.name == task]
        return found

    def rpc_names(self) -> list[str]:
        """Names of the RPCs received, in order."""
        with self._servicer._calls_lock:
            return [n for n, _ in self.calls]

    def unimplemented_calls(self) -> list[str]:
        return [n for n in self.rpc_names() if n not in IMPLEMENTED_RPCS]

    def task_first_index(self, task: str) -> int | None:
        """Acquisition index of the first sample a running task received (None: waiting)."""
        with self._servicer._cond:
            found = self._servicer._tasks.get(task)
            return None if found is None else found.first_index

    def start(self, port: int = 0) -> int:
        """Serve on 127.0.0.1:``port`` (0: a free port); returns the port."""
        if self._server is not None:
            raise RuntimeError("the server is already started")
        server = grpc.server(futures.ThreadPoolExecutor(max_workers=self._max_workers),
                             options=[("grpc.so_reuseport", 0)])
        pb_grpc.add_NiDAQmxServicer_to_server(self._servicer, server)
        try:
            bound = server.add_insecure_port(f"127.0.0.1:{port}")
        except RuntimeError as err:
            raise OSError(f"cannot listen on 127.0.0.1:{port}: {err}") from None
        if bound == 0:
            raise OSError(f"cannot listen on 127.0.0.1:{port}")
        server.start()
        self._server, self.port = server, bound
        return bound

    def stop(self, grace: float | None = 0.5) -> None:
        """Stop serving and close the bench; safe to call more than once."""
        server, self._server = self._server, None
        if server is not None:
            server.stop(grace).wait()
        self._servicer.shutdown()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the server stops (True) or ``timeout`` passes (False)."""
        if self._server is None:
            return True
        return self._server.wait_for_termination(timeout)

    def __enter__(self) -> SimulatedDaqmxServer:
        if self._server is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _read_error(text: str) -> tuple[int, int]:
    code, sep, sample = text.partition("@")
    try:
        parsed = (int(code), int(sample))
    except ValueError:
        parsed = None
    if not sep or parsed is None or parsed[0] >= 0 or parsed[1] < 0:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected CODE@SAMPLE, e.g. -200279@1000")
    return parsed


def _assignment(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=NUMBER, e.g. tension_1=0.05")
    return name, number


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m daq.testing.ni_sim_server``: serve the simulated chassis until Ctrl-C or
    SIGTERM."""
    parser = argparse.ArgumentParser(
        prog="python -m daq.testing.ni_sim_server",
        description="Simulated NI gRPC Device Server (NiDAQmx service) backed by the simulated "
                    "bench; prints its address (127.0.0.1:PORT) on the first line of stdout.")
    parser.add_argument("--port", type=int, default=31763, help="TCP port, 0 for a free one")
    parser.add_argument("--model", choices=[m.value for m in Model], default=Model.TMD.value)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--speed", type=parse_speed, default="realtime",
                        help="realtime, max or a factor such as 20")
    parser.add_argument("--fault", type=Fault.parse, action="append", default=[],
                        metavar="KIND@S", help="bench fault, e.g. device_lost@12.5 (repeatable)")
    parser.add_argument("--read-error", type=_read_error, default=None, metavar="CODE@SAMPLE",
                        help="fail every read reaching SAMPLE with DAQmx error CODE")
    parser.add_argument("--bench", type=Path, default=None, help="channel map (bench.toml)")
    parser.add_argument("--bridge-zero", type=_assignment, action="append", default=[],
                        metavar="CELL=MV_PER_V",
                        help="a load cell's zero balance, e.g. tension_1=0.05 (repeatable)")
    parser.add_argument("--slack-cables", action="store_true",
                        help="the load cells carry no load (for calibrate tare)")
    parser.add_argument("--simulated-devices", action="store_true",
                        help="report the devices as simulated in NI MAX")
    args = parser.parse_args(argv)

    model = Model(args.model)

    def factory() -> SimulatedBench:
        return SimulatedBench(model, seed=args.seed, speed=args.speed, faults=args.fault)

    try:
        channels = load_channel_map(args.bench)
        server = SimulatedDaqmxServer(factory, channels, read_error=args.read_error,
                                      bridge_zero_mv_per_v=dict(args.bridge_zero),
                                      simulated_devices=args.simulated_devices)
        server.slack_cables = args.slack_cables
        server.start(args.port)
    except (DaqError, OSError) as err:
        print(f"ni_sim_server: {err}", file=sys.stderr)
        return 2
    stopping = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stopping.set())
    print(server.address, flush=True)
    print(f"simulated chassis: {', '.join(f'{d} {p}' for d, p in sorted(server.devices.items()))}; "
          f"model {model.value}, seed {args.seed}, speed {args.speed:g}; Ctrl-C to stop",
          file=sys.stderr, flush=True)
    try:
        while not stopping.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
