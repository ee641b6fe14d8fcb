"""Every exit path of a sweep keeps what was computed: Ctrl-C (once, again and again), a worker
killed (tune too), a full disk, a folder that cannot be written; and two sweeps never share an
output file. Signals and races are real processes; waits are on counted output, not the clock."""

import errno
import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from analysis import Model, Parameters
from analysis.grid import GridAxis
from analysis.sweep import SweepResult, SweepSpec, run_sweep
from app.cli.commands.sweep import RESULT_FORMATS
from app.cli.main import main
from app.outputs import claim_new_file
from app.sweep_file import read_sweep, write_sweep
from tests.helpers import small_tmpfs
from tests.needs import environment_fact

ROOT = Path(__file__).parent.parent
GRID = ["tmd", "--grid", "k_a=4:30:12", "--grid", "m_a=0.02:0.1:8", "--band", "0.3",
        "--duration", "60"]
SPEC = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 12),
                                           GridAxis("m_a", 0.02, 0.1, 8)), band=0.3, duration=60)
"""The grid of GRID: 96 points of about 0.05 s each."""
SIGNALS = 20_000
"""Ctrl-C pressed again and again, until the process ends (at most this many times)."""
TINY = ["tmd", "--grid", "k_a=4:30:3", "--band", "0.3", "--duration", "60"]


@pytest.fixture(scope="module")
def whole():
    """The uninterrupted sweep, computed in this process."""
    return run_sweep(SPEC)


def sweep(*argv: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "app.cli", "sweep", *argv], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, **kw)


def read_until(proc: subprocess.Popen, done, seen: bytes = b"") -> bytes:
    """Read the process's stderr until ``done(what was read)``."""
    while not done(seen):
        chunk = proc.stderr.read1(4096)
        assert chunk, f"ended before: {seen.decode(errors='replace')}"
        seen += chunk
    return seen


def points_at_least(n: int):
    return lambda seen: any(int(k) >= n for k in re.findall(rb" (\d+)/\d+ points", seen))


def finish(proc: subprocess.Popen) -> str:
    try:
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    return err.decode(errors="replace")


def last_lines(err: str) -> list[str]:
    """stderr without the progress bar's redrawn lines."""
    return [line for line in err.replace("\r", "\n").splitlines()
            if line.strip() and not line.startswith("[")]


def workers_of(pid: int) -> set[int]:
    """The pool workers under ``pid``: its descendant processes that have no children (the
    resource tracker aside)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            parents[int(entry.name)] = (int(stat.rsplit(")", 1)[1].split()[1]), cmdline)
    below, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        children = [p for p, (ppid, _) in parents.items() if ppid == parent]
        below.update(children)
        todo += children
    leaves = {p for p in below if not any(parents[q][0] == p for q in below)}
    return {p for p in leaves if b"resource_tracker" not in parents[p][1]}


def kill_a_worker(proc: subprocess.Popen) -> set[int]:
    """SIGKILL one of the process's pool workers; all its workers."""
    workers = workers_of(proc.pid)
    assert workers, f"no pool worker under {proc.pid} (ended already? {proc.poll()})"
    os.kill(min(workers), signal.SIGKILL)
    return workers


def assert_same_points(a: SweepResult, b: SweepResult) -> None:
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.settling_time_s, b.settling_time_s)
    np.testing.assert_array_equal(a.switches, b.switches)
    np.testing.assert_array_equal(a.damper_share, b.damper_share)


# -- Ctrl-C ----------------------------------------------------------------------------------


def test_an_interrupted_csv_sweep_resumes_to_the_uninterrupted_result(whole, tmp_path):
    out = tmp_path / "c1.csv"
    proc = sweep(*GRID, "--workers", "2", "--points-per-task", "1", "--progress",
                 "--out", str(out))
    read_until(proc, points_at_least(5))
    proc.send_signal(signal.SIGINT)
    err = finish(proc)
    assert proc.returncode == 130, err
    assert f"complete it with: cdpr-bench sweep --resume {out}" in last_lines(err)[-1]
    partial, _ = read_sweep(out)
    assert 5 <= SPEC.size - partial.pending.size < SPEC.size
    assert main(["sweep", "--resume", str(out)]) == 0
    finished, _ = read_sweep(out)
    assert finished.complete
    assert_same_points(finished, whole)


def test_ctrl_c_again_and_again_still_writes_what_was_computed(tmp_path):
    """Later signals come while the first is being handled (the pool winding down, the file
    being written): no hang, no 'release unlocked lock', no traceback."""
    out = tmp_path / "twice.h5"
    proc = sweep(*GRID, "--workers", "2", "--points-per-task", "1", "--progress",
                 "--out", str(out))
    read_until(proc, points_at_least(5))
    for _ in range(SIGNALS):  # until it ends
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=0.002)
            break
        except subprocess.TimeoutExpired:
            continue
    err = finish(proc)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and len(last_lines(err)) == 1, err
    assert "interrupted after" in last_lines(err)[0]
    partial, _ = read_sweep(out)
    assert 5 <= SPEC.size - partial.pending.size < SPEC.size


# -- a worker killed -------------------------------------------------------------------------


def test_a_killed_worker_costs_a_fresh_pool_and_no_point(whole, tmp_path):
    out = tmp_path / "killed.h5"
    proc = sweep(*GRID, "--workers", "2", "--points-per-task", "1", "--progress",
                 "--out", str(out))
    read_until(proc, points_at_least(5))
    kill_a_worker(proc)  # as the OOM killer does
    err = finish(proc)
    assert proc.returncode == 0, err
    assert last_lines(err)[0].startswith("warning: a worker process died"), err
    assert err.count("a worker process died") == 1 and "Traceback" not in err
    result, _ = read_sweep(out)
    assert_same_points(result, whole)


def test_a_worker_killed_in_the_fresh_pool_too_keeps_the_points_computed(whole, tmp_path):
    out = tmp_path / "killed-twice.h5"
    proc = sweep(*GRID, "--workers", "2", "--points-per-task", "1", "--progress",
                 "--out", str(out))
    seen = read_until(proc, points_at_least(5))
    first = kill_a_worker(proc)
    seen = read_until(proc, lambda s: b"fresh pool" in s, seen)
    fresh: set[int] = set()
    for _ in range(10_000):  # until the fresh pool's workers exist
        fresh = workers_of(proc.pid) - first
        if fresh:
            break
    os.kill(min(fresh), signal.SIGKILL)
    err = seen.decode(errors="replace") + finish(proc)
    assert proc.returncode == 1, err
    lines = last_lines(err)
    assert "Traceback" not in err and len(lines) == 2, err  # the warning, then the verdict
    assert "died again" in lines[1] and f"--resume {out}" in lines[1]
    partial, _ = read_sweep(out)
    assert 5 <= SPEC.size - partial.pending.size < SPEC.size
    assert main(["sweep", "--resume", str(out)]) == 0
    assert_same_points(read_sweep(out)[0], whole)


TUNE = ["tmd", "--vary", "k_a,m_a", "--band", "0.3", "--duration", "60", "--max-evaluations",
        "200", "--json"]


def test_a_killed_worker_costs_tune_a_fresh_pool_and_nothing_else(capsys):
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "tune", *TUNE, "--workers", "2",
                             "--progress"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    read_until(proc, lambda seen: any(int(k) >= 3 for k in re.findall(rb" (\d+)/\d+ eval",
                                                                        seen)))
    kill_a_worker(proc)
    try:
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, err.decode()
    assert b"warning: a worker process died" in err and b"Traceback" not in err
    assert main(["tune", *TUNE]) == 0
    alone = json.loads(capsys.readouterr().out)
    retried = json.loads(out)
    assert retried["best"] == alone["best"] and retried["evaluations"] == alone["evaluations"]


# -- a full disk, a folder that cannot be written ----------------------------------------------


@pytest.fixture(scope="module")
def compiled(tmp_path_factory):
    """The kernels compiled and cached by a first run without a limit (a cold numba cache is
    written by the limited process itself, and fails there first)."""
    out = tmp_path_factory.mktemp("warm") / "warm.h5"
    subprocess.run([sys.executable, "-m", "app.cli", "sweep", *TINY, "--out", str(out)],
                   cwd=ROOT, capture_output=True, timeout=300, check=True)


def _file_size_limit(limit: int):
    def limited() -> None:  # in the child: writes beyond ``limit`` fail with EFBIG
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return limited


@pytest.mark.parametrize("name", ["new.h5", "new.csv"])
def test_a_file_size_limit_is_one_line_and_leaves_no_file(compiled, tmp_path, name):
    folder = tmp_path / "out"
    folder.mkdir()
    grid = TINY if name.endswith(".h5") else [*TINY[:2], "k_a=4:30:40", *TINY[3:]]
    done = subprocess.run([sys.executable, "-m", "app.cli", "sweep", *grid, "--out",
                           str(folder / name)], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, preexec_fn=_file_size_limit(2000), check=False)
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert f"cannot write {folder / name}: File too large" in lines[0]
    assert "points computed are lost" in lines[0]
    assert list(folder.iterdir()) == []  # neither the claim's placeholder nor a part file


def test_a_resume_that_cannot_write_keeps_the_file_as_it_was(compiled, tmp_path):
    path = tmp_path / "half.h5"
    spec = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 3),), band=0.3,
                     duration=60)
    write_sweep(claim_new_file(path, "--out", RESULT_FORMATS), SweepResult.empty(spec))
    before = path.read_bytes()
    done = subprocess.run([sys.executable, "-m", "app.cli", "sweep", "--resume", str(path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120,
                          preexec_fn=_file_size_limit(len(before) // 2), check=False)
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"{path} keeps what it held before" in lines[0], done.stderr
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["half.h5"]


def test_a_full_disk_at_the_write_is_one_line(tmp_path, monkeypatch, capsys):
    def full(_fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    out = tmp_path / "full.csv"
    assert main(["sweep", *TINY, "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot write {out}: No space left on device" in err
    assert list(tmp_path.iterdir()) == []


@pytest.fixture
def tiny_filesystem(tmp_path):
    with small_tmpfs(tmp_path / "tiny", "8k") as mount:
        yield mount


def test_a_really_full_disk_is_one_line(tiny_filesystem):
    out = tiny_filesystem / "full.h5"
    done = subprocess.run([sys.executable, "-m", "app.cli", "sweep", *TINY, "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 1, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"cannot write {out}: No space left on device" in lines[0]
    assert list(tiny_filesystem.iterdir()) == []


def test_resume_into_a_folder_not_writable_is_refused_before_computing(tmp_path, monkeypatch,
                                                                       capsys):
    folder = tmp_path / "locked"
    folder.mkdir()
    path = folder / "half.csv"
    spec = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 3),))
    write_sweep(claim_new_file(path, "--out", RESULT_FORMATS), SweepResult.empty(spec))
    before = path.read_bytes()
    real_access = os.access

    def access(p, mode, **kw):
        if Path(p) == folder and mode & os.W_OK:
            return False
        return real_access(p, mode, **kw)

    def no_computing(*_a, **_kw):
        raise AssertionError("computed before checking the folder")

    monkeypatch.setattr(os, "access", access)
    monkeypatch.setattr("analysis.sweep.run_sweep", no_computing)
    assert main(["sweep", "--resume", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"folder {folder} is not writable" in err
    assert path.read_bytes() == before


def test_resume_in_a_folder_only_another_user_may_write(tmp_path):
    """Real permissions: the folder is read-only to whoever resumes (as root: 'nobody')."""
    top = Path(tempfile.mkdtemp(prefix="cdpr-bench-ro-"))  # root's tmp_path is private
    try:
        top.chmod(0o755)
        path = top / "half.csv"
        spec = SweepSpec(Model.TMD, Parameters(), (GridAxis("k_a", 4.0, 30.0, 3),))
        write_sweep(claim_new_file(path, "--out", RESULT_FORMATS), SweepResult.empty(spec))
        path.chmod(0o644)
        before = path.read_bytes()
        command = [sys.executable, "-m", "app.cli", "sweep", "--resume", str(path)]
        if os.geteuid() == 0:
            if shutil.which("setpriv") is None:
                environment_fact("root without setpriv: cannot become a user who may not write")
            command = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *command]
        else:
            top.chmod(0o555)
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120,
                              check=False, env={**os.environ, "HOME": str(top)})
        if "Permission denied" in done.stderr and "Traceback" in done.stderr:
            environment_fact("this checkout is not readable by 'nobody'")
        assert done.returncode == 2, done.stderr
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and f"folder {top} is not writable" in lines[0], done.stderr
        assert path.read_bytes() == before
    finally:
        top.chmod(0o755)
        shutil.rmtree(top)


# -- two sweeps, one output path ---------------------------------------------------------------

RACER = """\
import sys
from app.cli.main import main
print("ready", flush=True)
sys.stdin.read(1)
sys.exit(main(sys.argv[1:]))
"""


def race(*argvs: list[str]) -> list[tuple[int, str]]:
    """Run the sweeps ``argvs`` released at once (each waits on its stdin): codes, stderr."""
    procs = [subprocess.Popen([sys.executable, "-c", RACER, "sweep", *argv], cwd=ROOT,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for argv in argvs]
    for p in procs:
        assert p.stdout.readline() == "ready\n", p.stderr.read()
    for p in procs:
        p.stdin.write("x")
        p.stdin.flush()
    outcome = []
    for p in procs:
        _, err = p.communicate(timeout=120)
        outcome.append((p.returncode, err))
    return outcome


def test_two_sweeps_with_the_same_out_one_refused(tmp_path):
    out = tmp_path / "race.h5"
    grids = (["k_a=4:30:3"], ["k_a=5:20:4"])
    outcome = race(*[[*TINY[:1], "--grid", g[0], *TINY[3:], "--out", str(out)] for g in grids])
    codes = [code for code, _ in outcome]
    assert sorted(codes) == [0, 2], outcome
    winner, loser = codes.index(0), codes.index(2)
    refusal = outcome[loser][1].strip().splitlines()
    assert len(refusal) == 1 and f"--out '{out}'" in refusal[0], refusal
    result, _ = read_sweep(out)
    assert result.spec.axes[0].n == (3, 4)[winner]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["race.h5"]


def test_the_placeholder_of_a_killed_sweep_is_named_and_a_real_file_is_not(tmp_path, capsys):
    """`sweep --out F` SIGKILLed (the OOM killer) leaves F empty: while it computes, another
    sweep is told F is being computed; after the kill, that F is the placeholder of a killed
    sweep, to delete (it is not deleted for the user). A file with content is plainly there."""
    out = tmp_path / "f.h5"
    again = ["sweep", *TINY, "--out", str(out)]
    proc = sweep(*GRID, "--workers", "1", "--progress", "--out", str(out))
    try:
        read_until(proc, points_at_least(1))
        assert main(again) == 2
        assert "the empty placeholder of a sweep computing into it now" in capsys.readouterr().err
        proc.kill()
        proc.wait(timeout=10)
    finally:
        proc.kill()
    assert main(again) == 2
    err = capsys.readouterr().err
    assert err == (f"cdpr-bench sweep: error: --out '{out}': already exists and is empty: the "
                   "placeholder of a sweep that was killed before it wrote its result (or an "
                   "empty file of yours); nothing is overwritten: delete it and run again\n")
    assert main(["sweep", "--resume", str(out)]) == 2
    assert capsys.readouterr().err == (f"cdpr-bench sweep: error: --resume {out}: empty: the "
                                       "placeholder of a sweep that was killed before it wrote "
                                       "its result, nothing to resume; delete it and run the "
                                       "sweep again\n")
    assert out.read_bytes() == b""
    out.write_bytes(b"mine")
    assert main(again) == 2
    assert capsys.readouterr().err == (f"cdpr-bench sweep: error: --out '{out}': already exists "
                                       "(nothing is overwritten; choose another name)\n")


def test_two_sweeps_with_the_same_plot_one_refused(tmp_path):
    plot = tmp_path / "race.png"
    outs = [tmp_path / "a.csv", tmp_path / "b.csv"]
    outcome = race(*[[*TINY, "--out", str(o), "--plot", str(plot)] for o in outs])
    codes = [code for code, _ in outcome]
    assert sorted(codes) == [0, 2], outcome
    winner, loser = codes.index(0), codes.index(2)
    refusal = outcome[loser][1].strip().splitlines()
    assert len(refusal) == 1 and f"--plot '{plot}'" in refusal[0], refusal
    assert plot.read_bytes().startswith(b"\x89PNG")
    assert outs[winner].exists() and not outs[loser].exists()  # the loser's claim released


# -- workers never outlive their parent --------------------------------------------------------


def alive(pids: set[int]) -> set[int]:
    """Those of ``pids`` still running (a zombie left to a non-reaping init is not)."""
    out = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            out.add(pid)
    return out


def gone_within(pids: set[int], seconds: float) -> set[int]:
    """Wait until none of ``pids`` runs (``seconds`` at most); those left."""
    deadline = time.monotonic() + seconds
    while alive(pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return alive(pids)


def test_the_workers_of_a_killed_sweep_end_with_it():
    """SIGKILL of `sweep --workers 2` (the OOM killer): its workers, which ignore Ctrl-C, end
    within seconds (a parent-death signal) instead of sleeping under PID 1 forever."""
    proc = sweep(*GRID, "--workers", "2", "--points-per-task", "1", "--progress")
    workers: set[int] = set()
    try:
        read_until(proc, points_at_least(3))
        workers = workers_of(proc.pid)
        assert len(workers) == 2, workers
        proc.kill()
        proc.wait(timeout=10)
        assert gone_within(workers, 10.0) == set()
    finally:
        proc.kill()
        for pid in alive(workers):  # what the failure left
            os.kill(pid, signal.SIGKILL)


def test_sigterm_stops_tune_as_ctrl_c_does_and_its_workers_end():
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "tune", *TUNE, "--workers", "2",
                             "--progress"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        read_until(proc, lambda seen: any(int(k) >= 3 for k in re.findall(rb" (\d+)/\d+ eval",
                                                                            seen)))
        workers = workers_of(proc.pid)
        proc.terminate()
        err = finish(proc)
        assert proc.returncode == 130, err
        assert last_lines(err) == ["cdpr-bench tune: interrupted"], err
        assert gone_within(workers, 10.0) == set()
    finally:
        proc.kill()
        for pid in alive(workers):  # what the failure left
            os.kill(pid, signal.SIGKILL)


def test_a_statistic_sweep_beyond_the_release_bound_is_one_line(tmp_path, capsys):
    out = tmp_path / "big.h5"
    code = main(["sweep", "tmd", "--grid", "k_a=5:30:100", "--grid", "b_a=0.1:2:100", "--over",
                 "z0=0.027:0.033:30", "--over", "mu=0.09:0.11:30", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert (code, err) == (2, ["cdpr-bench sweep: error: 10000 points x 900 samples = 9000000 "
                               "releases: at most 1000000"])
    assert not out.exists()
