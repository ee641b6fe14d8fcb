"""The bench lease against live processes: a record stopped with SIGSTOP (alive, not renewing)
is never taken over, whatever its lease's age, and completes after SIGCONT; a second client
is refused at once, before any prompt, by either spelling of the server's address."""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import ni_test_servers, record_holding_the_bench
from tests.needs import need

need("nidaqmx")
need("grpc")

from analysis import Model
from app.cli.main import main as cli_main
from daq import bench_lease
from daq.channels import load_channel_map
from daq.reader import validate_recording
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench

CHANNELS = load_channel_map()
ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="POSIX signals")


def cli(*args):
    return [sys.executable, "-m", "app.cli", *args]


def stop_outside_the_lease_lock(pid, lease):
    """SIGSTOP ``pid`` at a moment it does not hold the lock of its ``lease`` (renewing)."""
    import fcntl

    with Path(f"{lease}.lock").open("a+b") as lock:
        for _ in range(1000):
            os.kill(pid, signal.SIGSTOP)
            try:
                fcntl.flock(lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.kill(pid, signal.SIGCONT)
                time.sleep(0.01)
                continue
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)
            return
    raise AssertionError("the lease's lock stayed held")


def test_a_stopped_record_keeps_the_bench_and_completes_after_sigcont(tmp_path, capsys):
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(Path(CHANNELS.source).read_text())
    out = tmp_path / "run.h5"
    with (ni_test_servers() as start,
          record_holding_the_bench(lambda factory: start(factory, CHANNELS), out) as held):
        server, recorder = held.server, held.process
        port = server.address.rpartition(":")[2]
        path = bench_lease.lease_path(server.address)
        stop_outside_the_lease_lock(recorder.pid, path)
        lease = json.loads(path.read_text())
        lease["renewed"] -= 82.0  # as if stopped for 82 s: no waiting here
        path.write_text(json.dumps(lease))
        calibrate = subprocess.run(  # no --yes: it would prompt, if it got that far
            cli("calibrate", "tare", "--bench", str(bench_file), "--ni-grpc",
                f"127.0.0.1:{port}", "--seconds", "0.2"),
            cwd=ROOT, input="\n", capture_output=True, text=True, check=False,
            timeout=60)
        capsys.readouterr()
        assert cli_main(["devices", "--ni-grpc", f"localhost:{port}"]) == 1
        devices = capsys.readouterr()
        os.kill(recorder.pid, signal.SIGCONT)
        held.bench.release()
        _, stderr = recorder.communicate(timeout=120)
    holder = f"the bench is in use by record, pid {recorder.pid} on {socket.gethostname()}"
    assert devices.out == ""  # a refusal goes to stderr
    for refused in (calibrate.stderr, devices.err):
        assert holder in refused
        assert re.search(r"; it is alive but has not renewed its lease for 8\d s \(stopped",
                         refused), refused
    assert calibrate.returncode == 1 and "Slacken" not in calibrate.stdout
    assert bench_file.read_text() == Path(CHANNELS.source).read_text()
    assert recorder.returncode == 0, stderr
    assert "chttp2" not in stderr and "goaway" not in stderr.lower()
    report = validate_recording(out)
    assert report.ok and report.verdict.startswith("complete"), report.verdict


def test_grpc_core_logging_does_not_reach_the_terminal():
    """gRPC's C core logs to stderr by itself (after a SIGCONT: "Got goaway ..."); the NI
    backend's import silences it. Its tracer makes it log at once, here without the backend
    (seen) and with it (silent)."""
    script = ("import sys\nif sys.argv[1] == 'backend':\n    import daq.ni\nimport grpc\n"
              "channel = grpc.insecure_channel('127.0.0.1:1')\n"
              "try:\n    grpc.channel_ready_future(channel).result(timeout=0.2)\n"
              "except grpc.FutureTimeoutError:\n    print('not ready')\n")
    env = {k: v for k, v in os.environ.items() if k != "GRPC_VERBOSITY"}
    env["GRPC_TRACE"] = "connectivity_state"
    plain, backend = (subprocess.run([sys.executable, "-c", script, which], cwd=ROOT, env=env,
                                     capture_output=True, text=True, check=True, timeout=60)
                      for which in ("plain", "backend"))
    assert "connectivity_state" in plain.stderr  # what reaches a terminal without it
    assert plain.stdout == backend.stdout == "not ready\n"
    assert backend.stderr == ""


def never_prompted(text):
    raise AssertionError(f"prompted before the bench was checked: {text!r}")


@pytest.mark.parametrize("what", [["tare"], ["shunt"], ["laser", "z1", "--positions-mm", "-50",
                                                     "50"]])
def test_calibrate_checks_the_bench_before_it_asks_the_operator(tmp_path, capsys, monkeypatch,
                                                                what):
    """The lease and the identity check come before any prompt: a bench in use, or simulated
    devices, are refused at once, naming why; nothing written."""
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(Path(CHANNELS.source).read_text())
    monkeypatch.setattr("builtins.input", never_prompted)
    argv = ["calibrate", *what, "--bench", str(bench_file), "--seconds", "0.2"]
    with ni_test_servers() as start:
        server = start(lambda: SimulatedBench(Model.TMD, seed=3, speed=AS_FAST_AS_POSSIBLE),
                       CHANNELS, simulated_devices=True)
        assert cli_main([*argv, "--ni-grpc", server.address]) == 1
        simulated = capsys.readouterr()
        path = bench_lease.lease_path(server.address)
        path.write_text(json.dumps({  # a live holder: this very process, under another token
            "owner": "record", "host": socket.gethostname(), "pid": os.getpid(),
            "started": time.time(), "renewed": time.time(), "token": "other",
            "process_start": bench_lease.process_start(os.getpid())}))
        assert cli_main([*argv, "--ni-grpc", f"localhost:{server.address.split(':')[1]}"]) == 1
        in_use = capsys.readouterr()
        assert not server.requests("CreateAIBridgeChan")
    assert "is simulated in NI MAX" in simulated.err and "nothing written" in simulated.err
    assert f"the bench is in use by record, pid {os.getpid()} on " in in_use.err
    assert simulated.out == in_use.out == ""
    assert bench_file.read_text() == Path(CHANNELS.source).read_text()


def test_an_address_whose_host_cannot_be_resolved_is_one_line(capsys):
    assert cli_main(["devices", "--ni-grpc", "no-such-host.invalid:50051"]) == 1
    printed = capsys.readouterr()
    assert printed.out == ""
    assert printed.err.startswith("cdpr-bench devices: the NI gRPC Device Server at "
                                  "no-such-host.invalid:50051 does not answer: its host cannot "
                                  "be resolved (") and printed.err.count("\n") == 1
