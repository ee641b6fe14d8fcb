"""The NI backend: PXIe-4330 load cells and PXIe-6363 lasers through the official ``nidaqmx``.

Two tasks, because a delta-sigma module (4330) and a SAR module (6363) cannot share one task:

* the bridge task (load cells, force-bridge channels in newtons from each cell's two-point
  calibration, full bridge, internal excitation) is the clock master;
* the laser task (differential voltage channels through a linear custom scale to metres) takes
  the 4330's sample clock (``SyncMode.SAMPLE_CLOCK``, NI's recommendation) or its start trigger
  (``SyncMode.START_TRIGGER``) and is started first.

Reads go into preallocated arrays, the same number of samples from each task in turn; every read
checks each task's acquired-sample counter against the samples read (lost samples). DAQmx errors
become the typed errors of ``daq.errors`` with the DAQmx code kept. With ``grpc_address`` the same
code drives a remote NI gRPC Device Server (or the simulated one in ``daq.ni_sim_server``).
"""

from __future__ import annotations

import contextlib
import enum
from dataclasses import dataclass
from typing import Any

import numpy as np

try:  # the NI extra: pip install 'cdpr-bench[ni]'
    import grpc
    import nidaqmx
    import nidaqmx.constants as ni_const
    import nidaqmx.errors as ni_errors
    import nidaqmx.scale
    import nidaqmx.system
    from nidaqmx.stream_readers import AnalogMultiChannelReader
except ImportError:  # pragma: no cover - exercised only where the extra is missing
    nidaqmx = None

from daq.backend import Block, DeviceInfo
from daq.channels import ChannelKind, ChannelMap, ChannelSpec
from daq.errors import (
    BufferOverflowError,
    ConfigurationError,
    DaqError,
    DaqTimeoutError,
    DeviceLostError,
)

DRIVER_MISSING = (
    "NI-DAQmx is not installed on this computer: install the NI-DAQmx driver (Windows or Linux), "
    "or point --ni-grpc at an NI gRPC Device Server"
)

OVERFLOW_CODES = {-200279, -200222, -200010, -200361, -200019}
TIMEOUT_CODES = {-200284}
DEVICE_LOST_CODES = {-201003, -88705, -88709, -50405, -200170, -201401}
CONFIGURATION_CODES = {-200331, -200077, -200220, -201237}


class SyncMode(enum.Enum):
    SAMPLE_CLOCK = "sample_clock"
    """The 6363 runs on the 4330's exported sample clock."""
    START_TRIGGER = "start_trigger"
    """Both on their own clocks at the same rate, the 6363 started by the 4330's start trigger."""


def map_daqmx_error(err: Exception, *, sample_index: int | None = None) -> DaqError:
    """The typed error for a DAQmx error, keeping its code and message."""
    code = getattr(err, "error_code", None)
    message = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    kinds: list[tuple[set[int], type[DaqError]]] = [
        (OVERFLOW_CODES, BufferOverflowError),
        (TIMEOUT_CODES, DaqTimeoutError),
        (DEVICE_LOST_CODES, DeviceLostError),
        (CONFIGURATION_CODES, ConfigurationError),
    ]
    for codes, kind in kinds:
        if code in codes:
            return kind(message, code=code, sample_index=sample_index)
    return DaqError(message, code=code, sample_index=sample_index)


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
    ):
        self.grpc_address = grpc_address
        self.sync = sync
        self.read_interval_s = read_interval_s
        self.buffer_s = buffer_s
        self.null_bridge_offsets = null_bridge_offsets
        self._tasks: list[Any] = []
        self._plans: list[_TaskPlan] = []
        self._readers: list[Any] = []
        self._buffers: list[np.ndarray] = []
        self._channel: Any = None
        self._next = 0
        self._n = 0

    # -- the nidaqmx session ------------------------------------------------------------------

    def _grpc_options(self, session: str) -> Any:
        if self.grpc_address is None:
            return None
        if self._channel is None:
            self._channel = grpc.insecure_channel(self.grpc_address)
        return nidaqmx.GrpcSessionOptions(self._channel, session)

    def _call(self, action, *, configuring: bool = False):
        """Run an nidaqmx call and translate its errors."""
        if nidaqmx is None:
            raise ConfigurationError("the nidaqmx package is missing: pip install 'cdpr-bench[ni]'")
        try:
            return action()
        except ni_errors.DaqNotFoundError:
            raise ConfigurationError(DRIVER_MISSING) from None
        except ni_errors.RpcError as err:
            if err.rpc_code == grpc.StatusCode.UNIMPLEMENTED:
                raise ConfigurationError(
                    f"the NI gRPC Device Server at {self.grpc_address} does not implement a "
                    f"call this backend needs: {_first_line(err.description)}"
                ) from err
            raise DeviceLostError(
                f"NI gRPC Device Server at {self.grpc_address} does not answer: "
                f"{_first_line(str(err))}"
            ) from err
        except ni_errors.DaqError as err:
            mapped = map_daqmx_error(err, sample_index=self._next)
            if configuring and type(mapped) is DaqError:
                mapped = ConfigurationError(mapped.message, code=mapped.code)
            raise mapped from err

    def device_products(self) -> dict[str, str]:
        """Device name -> product type of every device the driver knows."""

        def query():
            system = nidaqmx.system.System(grpc_options=self._grpc_options("cdpr-bench-system"))
            return {d.name: d.product_type for d in system.devices}

        return self._call(query, configuring=True)

    # -- Backend interface --------------------------------------------------------------------

    def open(self, channels: ChannelMap) -> DeviceInfo:
        self._n = len(channels.channels)
        bridge = [(i, c) for i, c in enumerate(channels.channels)
                  if c.kind is ChannelKind.LOAD_CELL]
        lasers = [(i, c) for i, c in enumerate(channels.channels) if c.kind is ChannelKind.LASER]
        products = self.device_products()
        needed = {c.device for c in channels.channels}
        missing = sorted(needed - set(products))
        if missing:
            raise ConfigurationError(
                f"device {missing[0]} of the channel map is not present "
                f"(present: {', '.join(sorted(products)) or 'none'})"
            )
        rate = channels.rate_hz
        per_read = max(1, round(self.read_interval_s * rate))
        buffer = max(per_read * 4, round(self.buffer_s * rate))
        master = bridge[0][1].device if bridge else None
        details: dict[str, str] = {}
        try:
            if bridge:
                task = self._new_task("cdpr-bench-bridge", [i for i, _ in bridge],
                                      [c for _, c in bridge])
                for _, spec in bridge:
                    self._add_bridge_channel(task, spec)
                self._call(lambda t=task: t.timing.cfg_samp_clk_timing(
                    rate, sample_mode=_const().AcquisitionType.CONTINUOUS,
                    samps_per_chan=buffer), configuring=True)
                self._configure_stream(task)
                if self.null_bridge_offsets:
                    self._call(lambda t=task: t.perform_bridge_offset_nulling_cal(),
                               configuring=True)
                delay = self._call(lambda t=task: t.ai_channels[0].ai_filter_delay,
                                   configuring=True)
                details["bridge_filter_delay_s"] = f"{delay:g}"
                details["bridge_offset_nulling"] = str(self.null_bridge_offsets).lower()
            if lasers:
                task = self._new_task("cdpr-bench-laser", [i for i, _ in lasers],
                                      [c for _, c in lasers])
                for _, spec in lasers:
                    self._add_laser_channel(task, spec)
                self._configure_laser_timing(task, rate, buffer, master)
                self._configure_stream(task)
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
        details["sync_mode"] = self.sync.value
        details["grpc"] = self.grpc_address or "local driver"
        return DeviceInfo(
            backend="ni",
            devices={d: products[d] for d in sorted(needed)},
            synchronisation=sync,
            details=details,
        )

    def start(self) -> None:
        self._next = 0
        # The clock follower (laser task, added last) starts first and waits for the master.
        for task in reversed(self._tasks):
            self._call(task.start)

    def read(self, timeout: float) -> Block:
        block = np.empty((self._n, self._per_read))
        for task, reader, plan, buf in zip(self._tasks, self._readers, self._plans,
                                           self._buffers, strict=True):
            got = self._call(lambda r=reader, b=buf: r.read_many_sample(
                b, number_of_samples_per_channel=self._per_read, timeout=timeout))
            if got != self._per_read:
                raise DaqTimeoutError(
                    f"task {plan.name} returned {got} of {self._per_read} samples",
                    sample_index=self._next,
                )
            block[list(plan.rows)] = buf
            acquired = self._call(lambda t=task: t.in_stream.total_samp_per_chan_acquired)
            if acquired < self._next + self._per_read:
                raise BufferOverflowError(
                    f"task {plan.name}: the driver counts {acquired} samples acquired but "
                    f"{self._next + self._per_read} were read: samples are missing",
                    sample_index=self._next,
                )
        first = self._next
        self._next += self._per_read
        return Block(first, block)

    def stop(self) -> None:
        for task in self._tasks:
            with contextlib.suppress(DaqError):
                self._call(task.stop)

    def close(self) -> None:
        for task in self._tasks:
            with contextlib.suppress(DaqError):
                self._call(task.close)
        self._tasks, self._plans, self._readers = [], [], []
        if self._channel is not None:
            self._channel.close()
            self._channel = None

    # -- channel configuration ----------------------------------------------------------------

    def _new_task(self, name: str, rows: list[int], specs: list[ChannelSpec]) -> Any:
        task = self._call(lambda: nidaqmx.Task(name, grpc_options=self._grpc_options(name)),
                          configuring=True)
        self._tasks.append(task)
        self._plans.append(_TaskPlan(name, tuple(specs), tuple(rows)))
        return task

    def _add_bridge_channel(self, task: Any, spec: ChannelSpec) -> None:
        c = _const()
        cal = spec.bridge
        assert cal is not None
        self._call(lambda: task.ai_channels.add_ai_force_bridge_two_point_lin_chan(
            spec.physical_channel, name_to_assign_to_channel=spec.name,
            min_val=spec.minimum, max_val=spec.maximum, units=c.ForceUnits.NEWTONS,
            bridge_config=c.BridgeConfiguration.FULL_BRIDGE,
            voltage_excit_source=c.ExcitationSource.INTERNAL,
            voltage_excit_val=cal.excitation_v,
            nominal_bridge_resistance=cal.nominal_resistance_ohm,
            first_electrical_val=0.0, second_electrical_val=cal.rated_output_mv_per_v,
            electrical_units=c.BridgeElectricalUnits.MILLIVOLTS_PER_VOLT,
            first_physical_val=0.0, second_physical_val=cal.rated_force_n,
            physical_units=c.BridgePhysicalUnits.NEWTONS,
        ), configuring=True)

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
            self._call(lambda: task.triggers.start_trigger.cfg_dig_edge_start_trig(
                f"/{master}/ai/StartTrigger"), configuring=True)

    def _configure_stream(self, task: Any) -> None:
        c = _const()

        def keep_unread():
            task.in_stream.overwrite = c.OverwriteMode.DO_NOT_OVERWRITE_UNREAD_SAMPLES

        self._call(keep_unread, configuring=True)


def _first_line(text: str) -> str:
    return text.strip().splitlines()[0] if text.strip() else ""


def _const() -> Any:
    return ni_const
