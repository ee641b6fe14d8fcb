"""One owner of the bench, and tasks committed before a file exists, through nidaqmx's gRPC
path: a live record refuses a concurrent calibrate, a dead client's tasks are cleared, NI's
session statuses, routing and reservation errors leave no recording, DAQmx codes by name."""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.helpers import ni_test_servers, record_holding_the_bench, small_tmpfs
from tests.needs import need

need("nidaqmx")
need("grpc")

import grpc
import nidaqmx
import nidaqmx.errors
from nidaqmx.error_codes import DAQmxErrors

from analysis import Model
from app.cli.main import main as cli_main
from daq import bench_lease
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.errors import (
    CONFIGURATION_ADVICE,
    BufferOverflowError,
    ConfigurationError,
    DaqError,
    DaqTimeoutError,
    DeviceLostError,
)
from daq.ni import (
    BRIDGE,
    CONFIGURATION_ERRORS,
    DEVICE_LOST_ERRORS,
    OVERFLOW_ERRORS,
    TIMEOUT_ERRORS,
    NiBackend,
    map_daqmx_error,
)
from daq.reader import validate_recording
from daq.recording import RunStatus
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench
from daq.testing.ni_server.__main__ import main as ni_server_main
from daq.testing.ni_server.chassis import TaskCreation

CHANNELS = load_channel_map()
ROOT = Path(__file__).resolve().parents[1]
ROUTING_CODES = [-89125, -89137, -50103, -200324]


@pytest.fixture
def serve():
    with ni_test_servers() as start:
        yield lambda factory=None, **options: start(factory or (lambda: SimulatedBench(
            Model.TMD, seed=3, speed=AS_FAST_AS_POSSIBLE, block_size=50)), CHANNELS, **options)


def record(backend, factory, seconds=2.0):
    return Acquisition(backend, CHANNELS, factory, AcquisitionSettings(max_duration_s=seconds)
                       ).run()


def cli(*args):
    return [sys.executable, "-m", "app.cli", *args]


# -- one owner of the bench -------------------------------------------------------------------


def test_a_live_record_refuses_a_concurrent_calibrate_and_validates_complete(serve, tmp_path):
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(Path(CHANNELS.source).read_text())
    out = tmp_path / "run.h5"
    with record_holding_the_bench(serve, out) as held:
        server, recorder = held.server, held.process
        calibrate = subprocess.run(
            cli("calibrate", "tare", "--bench", str(bench_file), "--ni-grpc", server.address,
                "--yes", "--seconds", "0.2"),
            cwd=ROOT, capture_output=True, text=True, check=False, timeout=60)
        held.bench.release()  # the operator lets go when the test says (after calibrate)
        _, stderr = recorder.communicate(timeout=120)
    assert calibrate.returncode == 1
    assert (f"the bench is in use by record, pid {recorder.pid} on {socket.gethostname()}, "
            "since ") in calibrate.stderr
    assert calibrate.stderr.strip().endswith("nothing written")
    assert bench_file.read_text() == Path(CHANNELS.source).read_text()
    assert recorder.returncode == 0, stderr
    report = validate_recording(out)
    assert report.ok and report.verdict.startswith("complete"), report.verdict
    assert bench_lease.holder_of(server.address) is None  # the record's lease ended with it


def test_the_tasks_of_a_stale_lease_are_cleared_past_one_the_server_no_longer_has(
        serve, writer_factory, caplog):
    server = serve()
    with server._chassis.lock:
        server._chassis.create_task("left-behind", TaskCreation.NEW)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    path = bench_lease.lease_path(server.address)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({
        "owner": "record", "host": socket.gethostname(), "pid": int(dead.stdout), "started": 0,
        "renewed": 0, "token": "t", "tasks": ["gone-already", "left-behind"]}))
    factory = writer_factory("after.h5", CHANNELS)
    result = record(NiBackend(grpc_address=server.address), factory)
    assert result.status is RunStatus.COMPLETE, result.error
    assert "cleared the task left-behind that record, pid" in caplog.text
    assert "gone-already" not in caplog.text
    assert server.task_names() == []


def test_a_command_says_on_stderr_that_it_cleared_a_stale_lease(serve, capsys):
    server = serve()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    path = bench_lease.lease_path(server.address)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"owner": "record", "host": socket.gethostname(),
                                "pid": int(dead.stdout), "started": 0, "renewed": 0,
                                "token": "t", "tasks": []}))
    assert cli_main(["devices", "--ni-grpc", server.address]) == 0
    err = capsys.readouterr().err
    assert f"warning: cleared the stale bench lease of record, pid {int(dead.stdout)} on " in err
    assert "(its process is gone)" in err and not path.exists()


@pytest.mark.parametrize("spoiled", ["full", "read-only"])
def test_a_lease_folder_spoiled_mid_record_never_costs_the_recording(
        serve, writer_factory, tmp_path, monkeypatch, caplog, spoiled):
    server = serve()
    with small_tmpfs(tmp_path / "leases", "64k") as folder:
        monkeypatch.setenv(bench_lease.LEASE_DIR_ENV, str(folder))
        made = writer_factory("run.h5", CHANNELS)

        def spoil_then_write(device):  # the lease is held and names its tasks by now
            if spoiled == "full":
                with (folder / "filler").open("wb", buffering=0) as filler, pytest.raises(OSError):
                    while True:
                        filler.write(b"x" * 4096)
            else:
                subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)
            return made(device)

        result = record(NiBackend(grpc_address=server.address), spoil_then_write, seconds=1.0)
    assert result.status is RunStatus.COMPLETE, result.error
    report = validate_recording(made.path)
    assert report.ok and report.verdict.startswith("complete"), report.verdict
    assert "cannot note the cleared tasks in the bench lease" in caplog.text
    assert ("cannot end the bench lease" if spoiled == "read-only" else  # else it is left,
            "the next command clears those") in caplog.text  # naming the tasks it could not drop


def test_the_tasks_of_a_stale_lease_stay_named_until_a_reachable_server_clears_them(serve):
    server = serve()
    with server._chassis.lock:
        server._chassis.create_task("left-behind", TaskCreation.NEW)
    with socket.socket() as probe:  # a port where no server answers
        probe.bind(("127.0.0.1", 0))
        nobody = f"127.0.0.1:{probe.getsockname()[1]}"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    for address in (nobody, server.address):
        bench_lease.lease_path(address).parent.mkdir(parents=True, exist_ok=True)
        bench_lease.lease_path(address).write_text(json.dumps({
            "owner": "record", "host": socket.gethostname(), "pid": int(dead.stdout),
            "started": 0, "renewed": 0, "token": "t", "tasks": ["left-behind"]}))
    unreachable = NiBackend(grpc_address=nobody)
    with pytest.raises(DeviceLostError):
        unreachable.open(CHANNELS)
    unreachable.close()
    assert bench_lease.holder_of(nobody).tasks == ("left-behind",)  # not lost
    again = NiBackend(grpc_address=nobody)  # this process' leftover lease: taken again
    with pytest.raises(DeviceLostError):
        again.open(CHANNELS)
    again.close()
    assert bench_lease.holder_of(nobody).tasks == ("left-behind",)
    reachable = NiBackend(grpc_address=server.address)
    reachable.open(CHANNELS)
    assert "left-behind" not in bench_lease.holder_of(server.address).tasks
    reachable.close()
    assert server.task_names() == [] and bench_lease.holder_of(server.address) is None


@pytest.mark.parametrize("as_json", [False, True])
def test_devices_check_refused_by_the_identity_check_leaves_no_lease_and_uses_stderr(
        capsys, as_json):
    with ni_test_servers() as start:
        server = start(lambda: SimulatedBench(Model.TMD, seed=3, speed=AS_FAST_AS_POSSIBLE),
                       CHANNELS, simulated_devices=True)
        argv = ["devices", "--check", "--seconds", "0.2", "--ni-grpc", server.address]
        assert cli_main(argv + ["--json"] * as_json) == 1
        printed = capsys.readouterr()
        assert not bench_lease.lease_path(server.address).exists()
    assert printed.err.startswith("cdpr-bench devices --check: ")
    assert "is simulated in NI MAX" in printed.err and printed.err.count("\n") == 1
    if as_json:
        assert json.loads(printed.out)["ok"] is False
    else:
        assert printed.out == ""


# -- the gRPC session statuses, as NI's server answers them ------------------------------------


def session(channel, name, behaviour):
    return nidaqmx.GrpcSessionOptions(channel, name, initialization_behavior=getattr(
        nidaqmx.grpc_session_options.SessionInitializationBehavior, behaviour))


def test_the_server_answers_session_mistakes_with_plain_grpc_statuses(serve):
    server = serve()
    with grpc.insecure_channel(server.address) as channel:
        with pytest.raises(nidaqmx.errors.RpcError) as missing:
            nidaqmx.Task("nobody", grpc_options=session(channel, "nobody",
                                                        "ATTACH_TO_SERVER_SESSION"))
        assert missing.value.rpc_code == grpc.StatusCode.FAILED_PRECONDITION
        assert "Cannot attach to 'nobody'" in missing.value.description
        new = "INITIALIZE_SERVER_SESSION"
        with nidaqmx.Task("mine", grpc_options=session(channel, "mine", new)), pytest.raises(
                nidaqmx.errors.RpcError) as twice:
            nidaqmx.Task("mine", grpc_options=session(channel, "mine", new))
    assert twice.value.rpc_code == grpc.StatusCode.ALREADY_EXISTS
    assert not isinstance(twice.value, nidaqmx.errors.DaqError)  # no DAQmx code


def test_a_grpc_status_is_reported_as_itself(serve, writer_factory):
    server = serve()
    backend = NiBackend(grpc_address=server.address)
    with server._chassis.lock:  # another client took this backend's name
        server._chassis.create_task(backend.task_name(BRIDGE), TaskCreation.NEW)
    result = record(backend, writer_factory("x.h5", CHANNELS))
    assert isinstance(result.error, ConfigurationError) and not result.path
    assert f"the NI gRPC Device Server at {server.address} answered ALREADY_EXISTS: Cannot " \
           "initialize" in str(result.error)
    server.stop()
    gone = record(NiBackend(grpc_address=server.address), writer_factory("y.h5", CHANNELS))
    assert isinstance(gone.error, DeviceLostError)
    assert "does not answer (UNAVAILABLE)" in str(gone.error)


# -- routing and reservation errors at the commit ---------------------------------------------


@pytest.mark.parametrize("code", ROUTING_CODES)
def test_a_routing_or_reservation_error_leaves_no_recording_and_advice(serve, writer_factory,
                                                                       code):
    server = serve(commit_errors={"PXI1Slot3": code})
    factory = writer_factory("r.h5", CHANNELS)
    result = record(NiBackend(grpc_address=server.address), factory)
    assert isinstance(result.error, ConfigurationError) and result.error.code == code
    assert not result.path and not factory.path.exists()
    advice = CONFIGURATION_ADVICE[DAQmxErrors(code).name]
    assert str(result.error).startswith(advice) and "\n" not in str(result.error)
    assert server.requests("TaskControl") and not server.requests("StartTask")


def test_record_with_an_unidentified_chassis_says_what_to_do_and_writes_nothing(serve,
                                                                                tmp_path):
    server = serve(commit_errors={"PXI1Slot3": -89125})
    out = tmp_path / "r.h5"
    done = subprocess.run(cli("record", "--backend", "ni", "--ni-grpc", server.address,
                              "--out", str(out)),
                          cwd=ROOT, capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 1
    lines = [line for line in done.stderr.splitlines() if line.startswith("cdpr-bench")]
    assert len(lines) == 1 and "identify the chassis in NI MAX" in lines[0]
    assert "(code -89125); no recording was made" in lines[0]
    assert not out.exists() and not list(tmp_path.glob("*.h5"))


def test_the_server_refuses_a_commit_error_it_does_not_simulate(capsys):
    assert ni_server_main(["--port", "0", "--commit-error=-200279@PXI1Slot3"]) == 2
    assert "not a routing or reservation error" in capsys.readouterr().err


# -- DAQmx codes by their names -------------------------------------------------------------


KINDS = [(OVERFLOW_ERRORS, BufferOverflowError), (TIMEOUT_ERRORS, DaqTimeoutError),
         (DEVICE_LOST_ERRORS, DeviceLostError), (CONFIGURATION_ERRORS, ConfigurationError),
         (tuple(CONFIGURATION_ADVICE), ConfigurationError)]


class FakeError(Exception):
    def __init__(self, code):
        super().__init__("DAQmx says so")
        self.error_code = code


@pytest.mark.parametrize(("name", "kind"), [(n, k) for names, k in KINDS for n in names])
def test_each_daqmx_name_maps_to_its_kind(name, kind):
    code = DAQmxErrors[name].value
    assert type(map_daqmx_error(FakeError(code))) is kind


@pytest.mark.parametrize(("code", "name"), [
    (-89125, "TRIG_LINE_NOT_FOUND_ROUTING"), (-89137, "RESOURCES_IN_USE_FOR_ROUTE_ROUTING"),
    (-50103, "PAL_RESOURCE_RESERVED"), (-200324, "DEV_ABSENT_OR_UNAVAILABLE"),
    (-201003, "DEV_CANNOT_BE_ACCESSED"), (-200279, "SAMPLES_NO_LONGER_AVAILABLE")])
def test_the_codes_of_the_review_are_those_names(code, name):
    assert DAQmxErrors(code).name == name


def test_retrieving_network_device_properties_is_not_a_lost_device():
    assert DAQmxErrors(-201401).name == "RETRIEVING_NETWORK_DEVICE_PROPERTIES"
    error = map_daqmx_error(FakeError(-201401))
    assert type(error) is DaqError and error.code == -201401
