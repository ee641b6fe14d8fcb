"""The bench lease: one holder, named in the refusal; a stale lease taken over, a live one never;
shared within a process; renewed while held."""

import json
import logging
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from daq import bench_lease
from daq.errors import BenchInUseError
from daq.file_lock import exclusive_lock

BENCH = "127.0.0.1:50999"


def other_holder(path, *, owner="record", pid=None, host=None, started=None, renewed=None,
                 tasks=(), process_start=None):
    """Write a lease of another process into ``path``."""
    now = time.time()
    started = now if started is None else started
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({
        "owner": owner, "host": host or socket.gethostname(),
        "pid": os.getpid() if pid is None else pid, "started": started,
        "renewed": started if renewed is None else renewed, "token": "other",
        "tasks": list(tasks), "process_start": process_start}))


def dead_pid():
    process = subprocess.Popen([sys.executable, "-c", "pass"])
    process.wait()
    return process.pid


def test_a_live_lease_refuses_a_second_client_naming_its_holder():
    path = bench_lease.lease_path(BENCH)
    started = time.time() - 30
    other_holder(path, pid=os.getpid(), started=started)
    with pytest.raises(BenchInUseError) as refused:
        bench_lease.claim(BENCH)
    since = time.strftime("%H:%M", time.localtime(started))
    assert (f"the bench is in use by record, pid {os.getpid()} on {socket.gethostname()}, "
            f"since {since}") in str(refused.value)
    assert json.loads(path.read_text())["token"] == "other"  # a live one is never cleared


def test_a_lease_whose_process_is_gone_is_taken_over_with_a_message(caplog):
    path = bench_lease.lease_path(BENCH)
    pid = dead_pid()
    other_holder(path, pid=pid, tasks=["cdpr-bench-bridge-1-aa"])
    with caplog.at_level(logging.WARNING, logger="daq.bench_lease"):
        held = bench_lease.claim(BENCH)
    try:
        assert held.stale is not None and held.stale.tasks == ("cdpr-bench-bridge-1-aa",)
        assert f"cleared the stale bench lease of record, pid {pid}" in caplog.text
        assert "(its process is gone)" in caplog.text
        assert json.loads(path.read_text())["pid"] == os.getpid()
        # its tasks stay named in the new lease until they are cleared
        assert json.loads(path.read_text())["tasks"] == ["cdpr-bench-bridge-1-aa"]
        held.forget_tasks(["cdpr-bench-bridge-1-aa"])
    finally:
        bench_lease.release(held)
    assert not path.exists()


def this_pc_clock(monkeypatch, start):
    """Patch the lease's clock (this PC's): returns a list whose [0] is the time now."""
    clock = [start]
    monkeypatch.setattr(bench_lease, "time", SimpleNamespace(time=lambda: clock[0]))
    return clock


@pytest.mark.parametrize("skew_s", [-120.0, 0.0, 3600.0])
def test_another_host_is_judged_by_this_pcs_clock_only(monkeypatch, skew_s):
    """Its renewal value is only compared with itself: 120 s behind, or an hour ahead, of
    this PC's clock, the lease is stale only after this PC has seen it unchanged for 60 s."""
    path = bench_lease.lease_path(BENCH)
    clock = this_pc_clock(monkeypatch, 1_000_000.0)
    other_holder(path, host="bench-pc-2", pid=4242, started=clock[0] + skew_s - 4)
    with pytest.raises(BenchInUseError) as first:
        bench_lease.claim(BENCH)
    assert ("the bench is in use by record, pid 4242 on bench-pc-2, since "
            in str(first.value))
    assert ("cannot judge whether it is alive yet: if that PC's program has ended, try again "
            "in 60 s") in str(first.value)
    clock[0] += 30
    with pytest.raises(BenchInUseError, match="not changed for 30 s by this PC's clock: if "
                                               "that PC's program has ended, try again in 30 s"):
        bench_lease.claim(BENCH)
    clock[0] += 25  # renewed meanwhile (as seen 55 s after the first look): judged anew
    other_holder(path, host="bench-pc-2", pid=4242, started=clock[0] + skew_s - 60,
                 renewed=clock[0] + skew_s)
    with pytest.raises(BenchInUseError, match="cannot judge whether it is alive yet"):
        bench_lease.claim(BENCH)
    clock[0] += bench_lease.STALE_AFTER_S + 1
    held = bench_lease.claim(BENCH)
    try:
        assert held.stale is not None and held.stale.host == "bench-pc-2"
        assert json.loads(path.read_text())["token"] == held.holder.token
    finally:
        bench_lease.release(held)


def test_one_process_shares_its_lease_and_the_last_release_ends_it():
    path = bench_lease.lease_path(BENCH)
    first = bench_lease.claim(BENCH)
    second = bench_lease.claim(BENCH)
    assert second is first and first.count == 2
    bench_lease.release(second)
    assert path.exists()
    bench_lease.release(first)
    assert not path.exists()


def test_inside_keeping_a_lease_lasts_until_the_end_of_the_command():
    path = bench_lease.lease_path(BENCH)
    with bench_lease.keeping():
        bench_lease.release(bench_lease.claim(BENCH))  # a probe, closed
        assert path.exists()
        held = bench_lease.claim(BENCH)  # the run's backend: the same lease
        bench_lease.release(held)
        assert path.exists()
    assert not path.exists()


def test_the_holder_renews_its_lease_and_notes_its_tasks(monkeypatch):
    monkeypatch.setattr(bench_lease, "RENEW_S", 0.01)
    held = bench_lease.claim(BENCH)
    try:
        started = bench_lease.holder_of(BENCH).renewed
        for _ in range(500):
            if bench_lease.holder_of(BENCH).renewed > started:
                break
            time.sleep(0.01)
        assert bench_lease.holder_of(BENCH).renewed > started
        held.add_tasks(["a", "b"])
        held.forget_tasks(["a"])
        assert bench_lease.holder_of(BENCH).tasks == ("b",)
    finally:
        bench_lease.release(held)


def test_a_lease_taken_over_is_no_longer_renewed_by_its_old_holder():
    path = bench_lease.lease_path(BENCH)
    held = bench_lease.claim(BENCH)
    try:
        other_holder(path, pid=dead_pid())  # as if a successor had taken it over
        assert not held.renew()
        assert json.loads(path.read_text())["token"] == "other"
    finally:
        bench_lease.release(held)
    assert path.exists()  # the successor's lease stays


def test_a_live_holder_of_this_host_is_never_cleared_however_long_since_it_renewed():
    """Stopped (SIGSTOP, a debugger): alive, not renewing; the pid and start time decide."""
    path = bench_lease.lease_path(BENCH)
    now = time.time()
    other_holder(path, pid=os.getpid(), process_start=bench_lease.process_start(os.getpid()),
                 started=now - 600, renewed=now - 500)
    with pytest.raises(BenchInUseError) as refused:
        bench_lease.claim(BENCH)
    assert f"pid {os.getpid()} on {socket.gethostname()}" in str(refused.value)
    assert "it is alive but has not renewed its lease for 500 s (stopped" in str(refused.value)
    assert json.loads(path.read_text())["token"] == "other"


def test_a_lease_whose_pid_is_now_another_process_is_cleared_as_stale(caplog):
    path = bench_lease.lease_path(BENCH)
    reused = bench_lease.process_start(os.getpid()) - 1  # the pid's earlier owner
    other_holder(path, pid=os.getpid(), process_start=reused)
    with caplog.at_level(logging.WARNING, logger="daq.bench_lease"):
        held = bench_lease.claim(BENCH)
    try:
        assert held.stale is not None and held.stale.process_start == reused
        assert f"(its pid {os.getpid()} is now another process)" in caplog.text
        assert held.holder.process_start == bench_lease.process_start(os.getpid())
    finally:
        bench_lease.release(held)


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="Linux /proc")
def test_the_process_start_time_is_when_the_process_started():
    """Clock ticks since boot (/proc/stat btime): a child started now started now."""
    boot = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                if line.startswith("btime"))
    ticks = os.sysconf("SC_CLK_TCK")
    before = time.time()
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        started = bench_lease.process_start(child.pid)
        assert before - 1.5 <= boot + started / ticks <= time.time() + 1.5
        assert started >= bench_lease.process_start(os.getpid())
    finally:
        child.kill()
        child.wait()
    assert bench_lease.process_start(child.pid) is None  # gone


def test_every_spelling_of_a_loopback_address_is_one_lease():
    keys = {bench_lease.bench_key(f"{host}:50999")
            for host in ("127.0.0.1", "localhost", "[::1]", "127.0.1.1", "0.0.0.0", "[::]",
                         "[::ffff:127.0.0.1]")}
    assert keys == {"127.0.0.1:50999"}
    assert bench_lease.lease_path("localhost:50999") == bench_lease.lease_path(BENCH)
    assert bench_lease.bench_key(bench_lease.LOCAL_DRIVER) == bench_lease.LOCAL_DRIVER
    assert bench_lease.bench_key("10.0.0.7:50051") == "10.0.0.7:50051"
    assert bench_lease.bench_key("[::ffff:10.0.0.7]:50051") == "10.0.0.7:50051"
    with pytest.raises(socket.gaierror):
        bench_lease.bench_key("no-such-host.invalid:50051")


def claim_elsewhere():
    """A claim of BENCH by another process of this host: its refusal, or "taken"."""
    script = ("from daq import bench_lease\nfrom daq.errors import BenchInUseError\n"
              f"try:\n    bench_lease.claim({BENCH!r})\n    print('taken')\n"
              "except BenchInUseError as err:\n    print(err)")
    return subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).parents[1],
                          capture_output=True, text=True, check=True).stdout


def test_a_lease_deleted_or_damaged_while_held_is_not_free_and_its_holder_rewrites_it(caplog):
    path = bench_lease.lease_path(BENCH)
    held = bench_lease.claim(BENCH)
    try:
        path.unlink()
        refused = claim_elsewhere()
        assert f"the bench lease {path} is missing, but its holder still runs" in refused
        path.write_text("{")
        refused = claim_elsewhere()
        assert f"the bench lease {path} is damaged: not JSON" in refused
        assert "but its holder still runs" in refused
        with caplog.at_level(logging.WARNING, logger="daq.bench_lease"):
            assert held.renew()
        assert "rewrote it (this process holds the bench)" in caplog.text
        assert json.loads(path.read_text())["token"] == held.holder.token
        path.unlink()
        assert held.renew()
        assert json.loads(path.read_text())["token"] == held.holder.token
    finally:
        bench_lease.release(held)
    assert not path.exists()


@pytest.mark.parametrize(("field", "value"), [
    ("pid", "4242"), ("pid", 99999999999999), ("started", 1e20), ("renewed", "x"),
    ("tasks", "a"), ("process_start", 1.5), ("host", None)])
def test_a_lease_with_a_wrong_field_is_reported_in_one_line_and_cleared(caplog, field, value):
    path = bench_lease.lease_path(BENCH)
    other_holder(path, pid=dead_pid())
    path.write_text(json.dumps({**json.loads(path.read_text()), field: value}))
    with caplog.at_level(logging.WARNING, logger="daq.bench_lease"):
        assert bench_lease.holder_of(BENCH) is None
        held = bench_lease.claim(BENCH)
    bench_lease.release(held)
    messages = [r.getMessage() for r in caplog.records]
    assert messages[0].startswith(
        f"the bench lease {path} is damaged: field {field!r} is {json.dumps(value)}, not ")
    assert messages == [messages[0], f"cleared {messages[0]}"]  # one line each, no traceback


@pytest.mark.skipif(not os.path.exists("/proc/self/stat"), reason="Linux /proc")
def test_a_zombie_holder_is_gone(caplog):
    child = subprocess.Popen(["sleep", "0"])
    try:
        while bench_lease._process_state(child.pid) != "Z":  # ended, not waited for
            time.sleep(0.01)
        path = bench_lease.lease_path(BENCH)
        other_holder(path, pid=child.pid, process_start=bench_lease.process_start(child.pid))
        with caplog.at_level(logging.WARNING, logger="daq.bench_lease"):
            held = bench_lease.claim(BENCH)
        bench_lease.release(held)
        assert f"pid {child.pid}" in caplog.text and "(its process is gone)" in caplog.text
    finally:
        child.wait()


def test_a_held_lease_lock_is_waited_for_a_few_seconds_naming_its_holder(monkeypatch):
    monkeypatch.setattr(bench_lease, "LOCK_WAIT_S", 0.2)
    path = bench_lease.lease_path(BENCH)
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.with_name(f"{path.name}.lock")
    with exclusive_lock(lock), pytest.raises(BenchInUseError) as refused:
        bench_lease.claim(BENCH)
    assert str(refused.value) == (
        f"the bench lease's lock {lock} is held by pid {os.getpid()} on "
        f"{socket.gethostname()} for over 0.2 s: end that program, or wait")


def test_a_renewal_that_keeps_failing_is_said_once_and_its_recovery_too(monkeypatch, caplog):
    """A full lease folder said 'cannot renew' every 5 s for as long as it stayed full."""
    monkeypatch.setattr(bench_lease, "RENEW_S", 3600.0)  # claim's own renewer stays asleep
    taken = bench_lease.claim(BENCH)
    try:
        outcomes = iter([OSError(28, "No space left on device")] * 5 + [True, False])
        calls = []

        def renew():
            outcome = next(outcomes)
            calls.append(outcome)
            if isinstance(outcome, Exception):
                raise outcome
            return outcome  # False at last: ends the loop

        monkeypatch.setattr(taken, "renew", renew)
        monkeypatch.setattr(bench_lease, "RENEW_S", 0.001)
        with caplog.at_level(logging.WARNING, logger="daq.bench_lease"):
            taken._renew_while_held()
        said = [r.getMessage() for r in caplog.records]
        assert len(calls) == 7 and sum("cannot renew" in m for m in said) == 1
        assert sum("renewed again" in m for m in said) == 1
    finally:
        bench_lease.release(taken)
