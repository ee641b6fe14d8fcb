"""`cdpr-bench record` from the outside: success, faults, refusals, signals."""

import json
import signal
import subprocess
import sys

import pytest

from app.errors import TERMINATION_SIGNALS
from daq.at_rest import AtRestLimits
from daq.reader import open_recording, validate_recording
from daq.recording import RunStatus
from tests.test_recording import wait_for_samples

CLI = [sys.executable, "-m", "app.cli", "record", "--simulated-hardware"]


def record(*argv, timeout=120):
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, timeout=timeout,
                          check=False)


def test_json_run_at_max_speed(tmp_path):
    out = tmp_path / "r.h5"
    run = record("--model", "etmd", "--set", "R_l=10", "--speed", "max", "--duration", "60",
                 "--seed", "4", "--out", str(out), "--json")
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["status"] == "complete" and summary["decay_samples"] == 30_000
    # the operator rests 3 s (the at-rest window and the zero), displaces for 1 s, holds 2 s
    assert summary["error"] is None and abs(summary["release_index"] - 3000) <= 1
    assert validate_recording(out).ok
    with open_recording(out) as rec:
        assert rec.parameters.R_l == 10.0 and rec.backend == "simulated"
        assert rec.settings["max_duration_s"] == 60.0
        assert rec.settings["at_rest"] == AtRestLimits().as_dict()  # the limits it judged by


@pytest.mark.parametrize(
    ("fault", "kind", "index"),
    [("device_lost@3", "device_lost", 1500), ("stall@2.5", "overflow", 1250),
     ("laser_range@7", "sensor_range", 3500), ("no_release@6", "timeout", None)],
)
def test_each_fault_is_one_clear_line_and_a_failed_file(tmp_path, fault, kind, index):
    out = tmp_path / "f.h5"
    run = record("--speed", "max", "--fault", fault, "--out", str(out), "--json")
    assert run.returncode == 1
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cdpr-bench record: failed")
    error = json.loads(run.stdout)["error"]
    assert error["kind"] == kind
    if index is not None:
        assert error["sample_index"] == index and f"at sample {index}" in lines[0]
    with open_recording(out) as rec:
        assert rec.status is RunStatus.FAILED
        assert any(e.kind == f"fault:{kind}" for e in rec.events)


def test_existing_output_is_refused_and_untouched(tmp_path):
    out = tmp_path / "r.h5"
    out.write_bytes(b"keep me")
    run = record("--speed", "max", "--out", str(out))
    assert run.returncode == 2 and "already exists" in run.stderr
    assert out.read_bytes() == b"keep me"


@pytest.mark.parametrize(
    ("argv", "message"),
    [(["--speed", "warp"], "speed 'warp'"), (["--fault", "melt@3"], "unknown kind 'melt'"),
     (["--set", "k_c=-1"], "'k_c'"), (["--duration", "0"], "--duration"),
     (["--bench", "/nonexistent.toml"], "no such file")],
)
def test_bad_arguments_exit_2(tmp_path, argv, message):
    run = record(*argv, "--out", str(tmp_path / "x.h5"))
    assert run.returncode == 2 and message in run.stderr and "Traceback" not in run.stderr
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize("signum", [*TERMINATION_SIGNALS, signal.SIGINT], ids=lambda s: s.name)
def test_signal_saves_the_run_as_aborted(tmp_path, signum):
    """Ctrl-C, SIGTERM and SIGHUP (the terminal closed over the run) stop it the same way."""
    out = tmp_path / "s.h5"
    proc = subprocess.Popen([*CLI, "--speed", "realtime", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = wait_for_samples(out, 300)
    proc.send_signal(signum)
    stdout, err = proc.communicate(timeout=20)
    assert proc.returncode == 130
    assert "aborted" in err and "Traceback" not in err
    assert "(aborted: stopped on request)" in stdout  # not "aborted (aborted: aborted)"
    verdict = validate_recording(out)
    assert verdict.verdict.startswith("aborted at sample") and verdict.n_samples >= seen
    assert verdict.verdict.endswith(": stopped on request")


def test_negative_seed_and_huge_duration_are_bad_input(tmp_path):
    for argv, message in ((["--seed", "-1"], "-1 is not from 0 to 4294967295"),
                          (["--duration", "1e9"], "--duration"),
                          (["--stop-when-settled", "5"], "at least 10 s")):
        run = record(*argv, "--out", str(tmp_path / "x.h5"))
        assert run.returncode == 2 and message in run.stderr and "Traceback" not in run.stderr
