"""A SIGTERM or SIGINT sent to a command's whole process group (as ``timeout``, systemd or a
hang-up do) while its local pool works: the command's usual one line, no traceback, no false
'worker process died'. Real processes in a session of their own; the process marks the moment
(its pool's n-th finished task) and the test then signals the group (no clock)."""

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
DRIVER = """
import concurrent.futures as cf, os, sys, threading

after, argv, parent, seen = int(sys.argv[1]), sys.argv[2:], os.getpid(), []
real = cf.Future.set_result

def marked(future, result):
    real(future, result)
    if os.getpid() == parent and threading.current_thread() is not threading.main_thread():
        seen.append(1)
        if len(seen) == after + 1:  # the pool's warm-up task apart
            print("tasks done: " + str(after), file=sys.stderr, flush=True)

cf.Future.set_result = marked
from app.cli.main import main
sys.exit(main(argv))
"""
SWEEP = ["sweep", "tmd", "--grid", "k_a=4:30:8", "--band", "0.3", "--duration", "60",
         "--workers", "2", "--points-per-task", "1"]
OVER = ["--grid", "m_a=0.02:0.1:2", "--over", "z0=0.028:0.032:3"]


def each_process(pid: int, signum: int) -> None:
    """Signal ``pid`` and its children, one by one (as systemd ends a service's processes)."""
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    for process in [pid, *map(int, children)]:
        os.kill(process, signum)


def group_signalled(signum: int, after: int, argv: list[str], *,
                    send=os.killpg) -> tuple[int, list[str]]:
    """Run the CLI, signal its process group (or as ``send`` does) once its pool finished
    ``after`` tasks; its exit code and stderr lines (the marker apart). A hang fails (the
    group is killed)."""
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(after), *argv], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        marker = proc.stderr.readline().decode().strip()
        if marker == f"tasks done: {after}":
            send(proc.pid, signum)
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert marker == f"tasks done: {after}", (marker, err)
    return proc.returncode, err.decode(errors="replace").strip().splitlines()


@pytest.mark.parametrize(("signum", "after", "over"), [
    (signal.SIGTERM, 1, []), (signal.SIGTERM, 3, OVER), (signal.SIGINT, 2, []),
    (signal.SIGINT, 1, OVER)])
def test_a_sweep_signalled_as_a_group_saves_and_says_so_in_one_line(tmp_path, signum, after,
                                                                   over):
    out = tmp_path / "cut.h5"
    code, lines = group_signalled(signum, after, [*SWEEP, *over, "--out", str(out)])
    assert code == 130 and len(lines) == 1, lines
    assert lines[0].startswith("cdpr-bench sweep: interrupted after ")
    assert out.is_file()


@pytest.mark.parametrize(("after", "over"), [(0, []), (2, []), (0, OVER), (2, OVER)])
def test_a_sweep_whose_workers_are_signalled_too_stops_in_one_line(tmp_path, after, over):
    """Workers dying at the same stop (their pool broken: before the first task, the first
    point computed here to size the chunks; or while tasks run) are part of the stop."""
    out = tmp_path / "cut.h5"
    argv = SWEEP[:-2] if after == 0 else SWEEP  # chunks sized by a first point computed here
    code, lines = group_signalled(signal.SIGTERM, after, [*argv, *over, "--out", str(out)],
                                  send=each_process)
    assert code == 130 and len(lines) == 1, lines
    assert lines[0].startswith("cdpr-bench sweep: interrupted after ")


def test_analyze_signalled_as_a_group_ends_in_one_line(tmp_path):
    for k in range(12):
        shutil.copy(ROOT / "fixtures" / "recordings" / "tmd.h5", tmp_path / f"run{k}.h5")
    code, lines = group_signalled(signal.SIGTERM, 1, ["analyze", str(tmp_path), "--workers",
                                                      "2"])
    assert code == 130 and len(lines) == 1, lines
    assert lines[0].startswith("cdpr-bench analyze: interrupted (SIGTERM) after ")


def test_tune_signalled_as_a_group_ends_in_one_line():
    code, lines = group_signalled(signal.SIGTERM, 2, [
        "tune", "tmd", "--vary", "k_a,m_a", "--band", "0.3", "--duration", "60",
        "--max-evaluations", "200", "--workers", "2"])
    assert (code, lines) == (130, ["cdpr-bench tune: interrupted"])
