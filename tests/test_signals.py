"""A Ctrl-C (or SIGHUP: a terminal closed) at any moment of a local pool's start ends a command
with its one line and exit 130: never lost, never a hang. Real processes; the signal is sent by
the process to itself at a named step of the pool's start (no timing, no clock)."""

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
DRIVER = """
import concurrent.futures.process as pool, os, signal, sys

phase, signum, argv = sys.argv[1], getattr(signal, sys.argv[2]), sys.argv[3:]
owner, name = {
    "pool created": (pool.ProcessPoolExecutor, "__init__"),
    "first worker forked": (os, "fork"),
    "workers forked": (pool.ProcessPoolExecutor, "_launch_processes"),
    "pool thread started": (pool._ExecutorManagerThread, "start"),
}[phase]
real, fired = getattr(owner, name), []

def then_interrupted(*args, **kwargs):
    value = real(*args, **kwargs)
    if not fired and os.getpid() == parent:  # the parent, after the step
        fired.append(phase)
        print("signalled after: " + phase, file=sys.stderr, flush=True)
        os.kill(os.getpid(), signum)
    return value

parent = os.getpid()
setattr(owner, name, then_interrupted)
from app.cli.main import main
sys.exit(main(argv))
"""
PHASES = ["pool created", "first worker forked", "workers forked", "pool thread started"]
TUNE = ["tune", "tmd", "--vary", "k_a,m_a", "--band", "0.3", "--duration", "60",
        "--max-evaluations", "200", "--workers", "2"]


def interrupted_at(phase: str, argv: list[str], signame: str = "SIGINT") -> tuple[int, list[str]]:
    """Run the CLI with ``signame`` after ``phase``; its exit code and stderr lines (the marker
    apart). A hang fails (the process group is killed)."""
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, phase, signame, *argv], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    lines = err.decode(errors="replace").strip().splitlines()
    assert lines and lines[0] == f"signalled after: {phase}", lines
    return proc.returncode, lines[1:]


@pytest.mark.parametrize("phase", PHASES)
def test_tune_interrupted_while_its_pool_starts_ends_in_one_line(phase):
    code, lines = interrupted_at(phase, TUNE)
    assert (code, lines) == (130, ["cdpr-bench tune: interrupted"])


def test_a_hang_up_while_tunes_pool_starts_is_held_and_ends_in_one_line():
    """SIGHUP is held while the pool starts, then stops the command as SIGTERM does."""
    code, lines = interrupted_at("workers forked", TUNE, "SIGHUP")
    assert (code, lines) == (130, ["cdpr-bench tune: interrupted"])


def test_a_sweep_interrupted_while_its_pool_starts_saves_and_says_so(tmp_path):
    out = tmp_path / "early.h5"
    code, lines = interrupted_at("workers forked", [
        "sweep", "tmd", "--grid", "k_a=4:30:12", "--band", "0.3", "--duration", "60",
        "--workers", "2", "--points-per-task", "1", "--out", str(out)])
    assert code == 130 and len(lines) == 1, lines
    assert lines[0].startswith("cdpr-bench sweep: interrupted after ")
    assert lines[0].endswith(f"complete it with: cdpr-bench sweep --resume {out}")
    assert out.is_file()


def test_analyze_interrupted_while_its_pool_starts_ends_in_one_line(tmp_path):
    for k in range(3):
        shutil.copy(ROOT / "fixtures" / "recordings" / "tmd.h5", tmp_path / f"run{k}.h5")
    code, lines = interrupted_at("workers forked", ["analyze", str(tmp_path), "--workers", "2"])
    assert code == 130 and len(lines) == 1, lines
    assert lines[0].startswith("cdpr-bench analyze: interrupted (SIGINT) after ")
