"""The NI backend through the real nidaqmx client, over gRPC, against the simulated server."""

import json
import subprocess
import sys

import nidaqmx.task
import numpy as np
import pytest

from analysis import Model
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.backend import SyncMode
from daq.channels import load_channel_map
from daq.errors import BufferOverflowError, ConfigurationError, DeviceLostError
from daq.ni import DRIVER_MISSING, NiBackend
from daq.reader import open_recording, validate_recording
from daq.recording import RunStatus
from daq.simulated import AS_FAST_AS_POSSIBLE, Fault, FaultKind, SimulatedBench
from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer

CHANNELS = load_channel_map()
NI_NEWTONS = 15875  # nidaqmx.constants.ForceUnits.NEWTONS.value


def bench(faults=()):
    return SimulatedBench(Model.TMD, seed=3, speed=AS_FAST_AS_POSSIBLE, block_size=50,
                          faults=faults)


@pytest.fixture
def server():
    with SimulatedDaqmxServer(bench, CHANNELS) as s:  # started by the with block
        yield s


def record(backend, factory, seconds=20.0):
    acquisition = Acquisition(backend, CHANNELS, factory,
                              AcquisitionSettings(max_duration_s=seconds))
    return acquisition.run()


def requests(server, rpc):
    return [request for name, request in server.calls if name == rpc]


def test_missing_driver_is_one_sentence():
    with pytest.raises(ConfigurationError) as err:
        NiBackend().open(CHANNELS)
    assert str(err.value) == DRIVER_MISSING


def test_channels_reach_the_server_as_intended(server, writer_factory):
    result = record(NiBackend(grpc_address=server.address), writer_factory("ni.h5", CHANNELS),
                    seconds=2.0)
    assert result.status is RunStatus.COMPLETE
    bridges = requests(server, "CreateAIForceBridgeTwoPointLinChan")
    assert [b.physical_channel for b in bridges] == [f"PXI1Slot2/ai{i}" for i in range(4)]
    for b in bridges:
        assert b.units_raw == NI_NEWTONS and b.physical_units_raw != 0
        assert b.second_electrical_val == 2.0 and b.second_physical_val == 30.0
    scales = requests(server, "CreateLinScale")
    assert [s.slope for s in scales] == [0.03, 0.03] and scales[0].scaled_units == "m"
    voltages = requests(server, "CreateAIVoltageChan")
    assert [v.custom_scale_name for v in voltages] == [s.name for s in scales]
    sources = [t.source for t in requests(server, "CfgSampClkTiming")]
    assert "/PXI1Slot2/ai/SampleClock" in sources
    with open_recording(writer_factory("ni.h5", CHANNELS).path) as rec:
        assert "SampleClock" in rec.synchronisation and rec.backend == "ni"
        assert rec.devices == {"PXI1Slot2": "PXIe-4330", "PXI1Slot3": "PXIe-6363"}


def test_start_trigger_mode(server, writer_factory):
    backend = NiBackend(grpc_address=server.address, sync=SyncMode.START_TRIGGER)
    assert record(backend, writer_factory("st.h5", CHANNELS), seconds=1.0).status is (
        RunStatus.COMPLETE)
    triggers = requests(server, "CfgDigEdgeStartTrig")
    assert [t.trigger_source for t in triggers] == ["/PXI1Slot2/ai/StartTrigger"]


def test_ni_recording_equals_the_simulated_one(server, writer_factory):
    ni = record(NiBackend(grpc_address=server.address), writer_factory("ni.h5", CHANNELS))
    sim = record(bench(), writer_factory("sim.h5", CHANNELS))
    assert ni.status is sim.status is RunStatus.COMPLETE
    assert ni.samples == sim.samples and ni.release_index == sim.release_index
    paths = (writer_factory("ni.h5", CHANNELS).path, writer_factory("sim.h5", CHANNELS).path)
    assert all(validate_recording(p).ok for p in paths)
    with open_recording(paths[0]) as a, open_recording(paths[1]) as b:
        for name in CHANNELS.names:
            assert np.array_equal(a.signal(name, zeroed=False), b.signal(name, zeroed=False))


def test_daqmx_overflow_ends_as_overflow_with_samples_saved(writer_factory):
    with SimulatedDaqmxServer(bench, CHANNELS, read_error=(-200279, 3000)) as s:
        factory = writer_factory("o.h5", CHANNELS)
        result = record(NiBackend(grpc_address=s.address), factory)
    assert isinstance(result.error, BufferOverflowError) and result.error.code == -200279
    assert result.status is RunStatus.FAILED and result.samples == 3000
    with open_recording(factory.path) as rec:
        assert rec.n_samples == 3000 and rec.events[-2].kind == "fault:overflow"


def test_device_lost_mid_run_fails_the_run(writer_factory):
    lost = [Fault(FaultKind.DEVICE_LOST, 5.0)]
    with SimulatedDaqmxServer(lambda: bench(lost), CHANNELS) as s:
        factory = writer_factory("lost.h5", CHANNELS)
        result = record(NiBackend(grpc_address=s.address), factory)
    assert isinstance(result.error, DeviceLostError) and result.error.code == -201003
    assert result.status is RunStatus.FAILED and result.samples == 2500
    assert validate_recording(factory.path).verdict.startswith("failed at sample 2500")


def test_command_line_through_the_server(server, tmp_path):
    cli = [sys.executable, "-m", "app.cli"]
    devices = subprocess.run([*cli, "devices", "--ni-grpc", server.address, "--json"],
                             capture_output=True, text=True, check=False)
    assert devices.returncode == 0, devices.stderr
    assert json.loads(devices.stdout)["devices"]["PXI1Slot2"] == "PXIe-4330"
    out = tmp_path / "cli.h5"
    run = subprocess.run([*cli, "record", "--backend", "ni", "--ni-grpc", server.address,
                          "--duration", "10", "--out", str(out), "--json"],
                         capture_output=True, text=True, check=False, timeout=120)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["decay_samples"] == 5000
    assert validate_recording(out).ok


def test_a_call_the_server_lacks_fails_clearly(server, writer_factory, monkeypatch):
    """A backend call the server does not implement fails the run, with a clear message."""
    def not_served(self):
        return self.is_task_done()  # IsTaskDone is not implemented by the simulated server

    monkeypatch.setattr(nidaqmx.task.Task, "start", not_served)
    result = record(NiBackend(grpc_address=server.address), writer_factory("u.h5", CHANNELS))
    assert result.status is RunStatus.FAILED
    assert isinstance(result.error, ConfigurationError)
    assert "does not implement a call" in str(result.error)


def test_bridge_offset_nulling_is_requested_only_when_asked(server, writer_factory):
    record(NiBackend(grpc_address=server.address), writer_factory("a.h5", CHANNELS), 1.0)
    assert not requests(server, "PerformBridgeOffsetNullingCalEx")
    record(NiBackend(grpc_address=server.address, null_bridge_offsets=True),
           writer_factory("b.h5", CHANNELS), 1.0)
    assert len(requests(server, "PerformBridgeOffsetNullingCalEx")) == 1
