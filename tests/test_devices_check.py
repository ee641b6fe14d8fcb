"""``cdpr-bench devices --check``: the dry run against the NI test server, whose sensor faults
produce each flag, and the flags' rules on hand-made readings."""
# ruff: noqa: E402 (the imports follow need(): without those packages the file is skipped)

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.needs import need

need("grpc")
need("nidaqmx")

from analysis import Model
from app.cli.main import main
from daq.channels import load_channel_map
from daq.dry_run import channel_flags, dry_run
from daq.ni import NiBackend
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench
from daq.testing.ni_server.grpc_server import SimulatedDaqmxServer
from daq.testing.ni_server.sensor_faults import SensorFault

CHANNELS = load_channel_map()
ROOT = Path(__file__).resolve().parents[1]
FAULTS = {"tension_2": SensorFault.OPEN_BRIDGE, "tension_3": SensorFault.REVERSED,
          "tension_4": SensorFault.SATURATED, "z2": SensorFault.DEAD}


def served(**options) -> SimulatedDaqmxServer:
    return SimulatedDaqmxServer(
        lambda: SimulatedBench(Model.TMD, seed=3, speed=AS_FAST_AS_POSSIBLE), **options)


def spec(name):
    return CHANNELS.channels[CHANNELS.index(name)]


def test_each_sensor_fault_gives_its_flag_and_the_healthy_channels_none():
    with served() as healthy_server:
        healthy = dry_run(NiBackend(grpc_address=healthy_server.address), CHANNELS, 0.5)
    with served(sensor_faults=FAULTS) as faulty_server:
        faulty = dry_run(NiBackend(grpc_address=faulty_server.address), CHANNELS, 0.5)
    assert healthy.ok and healthy.samples == 250 and healthy.sample_rate_hz == 500.0
    checks = {c.name: c for c in faulty.channels}
    assert {n: c.flags[0].split(":")[0] for n, c in checks.items() if c.flags} == {
        "tension_2": "open bridge", "tension_3": "wrong sign", "tension_4": "saturated",
        "z2": "dead laser"}
    assert not checks["z1"].flags and not checks["tension_1"].flags and not faulty.ok
    # 25 mV/V on a 2 mV/V / 30 N cell; 2 % of the -10..60 N span beyond 60 N; 0 V
    assert checks["tension_2"].mean == pytest.approx(375.0, rel=1e-12)
    assert checks["tension_4"].maximum == pytest.approx(61.4, rel=1e-12)
    assert checks["z2"].sd == 0.0 and checks["z2"].mean == 0.0
    before = {c.name: c for c in healthy.channels}  # same seed: the same bench
    assert checks["tension_3"].mean == pytest.approx(-before["tension_3"].mean, rel=1e-12)
    assert before["tension_3"].mean > 5.0  # the pretension: a healthy cell pulls
    assert checks["tension_1"].mean == pytest.approx(before["tension_1"].mean, rel=1e-12)


def test_the_flag_rules_on_hand_made_readings():
    rng = np.random.default_rng(0)
    live = rng.normal(0.0, 5e-6, 500)
    assert channel_flags(spec("z1"), live) == ()
    assert channel_flags(spec("z1"), np.full(500, 0.012))[0].startswith("dead laser")
    assert channel_flags(spec("z1"), np.r_[live, 0.15])[0].startswith("saturated")
    assert channel_flags(spec("z1"), np.r_[live, -0.15])[0].startswith("saturated")
    pull = 12.0 + rng.normal(0.0, 0.01, 500)
    assert channel_flags(spec("tension_1"), pull) == ()
    assert channel_flags(spec("tension_1"), -pull)[0].startswith("wrong sign")
    assert channel_flags(spec("tension_1"), pull - 12.0) == ()  # slack cables: no sign
    assert channel_flags(spec("tension_1"), pull - 13.0) == ()  # within 5 % of 30 N
    assert channel_flags(spec("tension_1"), np.full(500, 91.0))[0].startswith("open bridge")
    assert channel_flags(spec("tension_1"), np.full(500, 60.0))[0].startswith("saturated")
    assert channel_flags(spec("tension_1"), np.full(500, 0.0))[0].startswith("flatline")
    assert channel_flags(spec("tension_1"), np.full(500, 12.0))[0].startswith("flatline")
    assert channel_flags(spec("tension_1"), 12.0 + 0.0004 * np.sign(live)) [0].startswith(
        "flatline")  # steps below the 0.001 N resolution


def test_a_flatlined_load_cell_and_a_saturated_laser_in_the_units_of_their_lines(capsys):
    """A disconnected bridge the server reports as a constant 0 N is flagged; a saturated
    laser's line says its range in mm, as its numbers."""
    faults = {"tension_1": SensorFault.DEAD, "z1": SensorFault.SATURATED}
    with served(sensor_faults=faults) as server:
        code = main(["devices", "--check", "--seconds", "0.2", "--ni-grpc", server.address])
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()
             if line.startswith("  ")}
    tension_1, z1 = lines["tension_1"], lines["z1"]
    assert code == 1 and "mean    +0.0000  SD    0.0000" in tension_1
    assert ("PROBLEM: flatline: a constant 0 N (it does not change by its 0.001 N "
            "resolution") in tension_1
    assert " mm " in z1
    low, high = spec("z1").minimum * 1e3, spec("z1").maximum * 1e3
    assert f"PROBLEM: saturated: readings at the range's limit ({low:g} mm to {high:g} mm)" in z1
    assert " m)" not in z1 and " m " not in z1
    assert all(lines[n].endswith("  ok") for n in ("tension_2", "tension_3", "tension_4", "z2"))


def test_the_command_prints_physical_units_and_json(capsys):
    with served(sensor_faults={"z2": SensorFault.DEAD}) as server:
        code = main(["devices", "--check", "--seconds", "0.2", "--ni-grpc", server.address])
        text = capsys.readouterr().out
        assert code == 1
        assert "tasks configured and committed, 100 samples per channel at 500 S/s" in text
        z2 = next(line for line in text.splitlines() if line.startswith("  z2 "))
        assert " mm " in z2 and "PROBLEM: dead laser" in z2
        assert "1 channel(s) flagged: z2" in text
        code = main(["devices", "--check", "--json", "--seconds", "0.2",
                     "--ni-grpc", server.address])
    report = json.loads(capsys.readouterr().out)
    assert code == 1 and report["ok"] is False and report["samples"] == 100
    by_name = {c["name"]: c for c in report["channels"]}
    assert by_name["z2"]["units"] == "m" and by_name["z2"]["flags"]
    assert by_name["tension_1"]["units"] == "N" and not by_name["tension_1"]["flags"]
    assert by_name["tension_1"]["minimum"] <= by_name["tension_1"]["mean"] <= by_name[
        "tension_1"]["maximum"]


@pytest.mark.parametrize("seconds", ["0.1", "11", "nan"])
def test_a_reading_time_out_of_bounds_is_refused(capsys, seconds):
    assert main(["devices", "--check", "--seconds", seconds, "--ni-grpc", "127.0.0.1:1"]) == 2
    err = capsys.readouterr().err
    assert "--seconds" in err and len(err.strip().splitlines()) == 1


def test_a_failing_self_test_on_request_stops_the_dry_run():
    """The server's command line makes a device's self-test fail; the check says so, no
    traceback, exit 1."""
    server = subprocess.Popen(
        [sys.executable, "-m", "daq.testing.ni_server", "--port", "0", "--speed", "max",
         "--failing-self-test", "PXI1Slot3", "--sensor-fault", "tension_1=reversed"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        address = server.stdout.readline().strip()
        check = subprocess.run(
            [sys.executable, "-m", "app.cli", "devices", "--check", "--self-test",
             "--seconds", "0.2", "--ni-grpc", address],
            cwd=ROOT, capture_output=True, text=True, check=False, timeout=120)
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(30)
    assert check.returncode == 1, check.stderr
    assert "failed its self-test" in check.stderr and "-200020" in check.stderr
    assert "Traceback" not in check.stdout + check.stderr
