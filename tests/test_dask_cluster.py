"""Dask clusters (``app.dask_cluster``). ``--scheduler ADDRESS`` on anything but a healthy Dask
scheduler: a closed port, a listener that accepts and says nothing, an HTTP server are one line
and exit 2 within the timeout (and nothing written); a scheduler without workers is one line
after the timeout and exit 1, keeping what was computed. Ctrl-C of a ``--dask`` sweep is one line.
Real listeners, a real Dask scheduler, real signals; short timeouts by the option."""

import contextlib
import faulthandler
import http.server
import json
import os
import signal
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from app.cli.main import main
from app.sweep_file import read_sweep
from tests.needs import need
from tests.test_sweep_exits import last_lines, points_at_least, read_until

RECORDINGS = Path(__file__).resolve().parent.parent / "fixtures" / "recordings"
TIMEOUT = ["--scheduler-timeout", "0.3"]
SWEEP = ["sweep", "tmd", "--grid", "k_a=4:30:3", "--band", "0.3", "--duration", "60"]
TUNE = ["tune", "tmd", "--vary", "k_a", "--band", "0.3", "--duration", "60", "--grid-points",
        "3", "--max-evaluations", "3"]
HANG_S = 120
"""A command still running after this long hangs: the test process ends with the stacks."""


@pytest.fixture(autouse=True)
def no_hang():
    need("distributed")
    faulthandler.dump_traceback_later(HANG_S, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture
def silent(listener):
    return listener[0]


@pytest.fixture
def listener():
    """A TCP listener that accepts connections and never says anything: its address and the
    connections it accepted."""
    server = socket.create_server(("127.0.0.1", 0))
    accepted: list[socket.socket] = []

    def accept() -> None:
        while True:
            try:
                accepted.append(server.accept()[0])
            except OSError:  # closed
                return

    threading.Thread(target=accept, daemon=True).start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}", accepted
    server.close()
    for conn in accepted:
        conn.close()


class QuietHandler(http.server.BaseHTTPRequestHandler):
    def do_HEAD(self):
        self.send_response(200)
        self.end_headers()

    def log_message(self, *_args):
        pass


@pytest.fixture
def http_server():
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), QuietHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"tcp://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


@pytest.fixture
def closed_port():
    with socket.create_server(("127.0.0.1", 0)) as probe:
        port = probe.getsockname()[1]
    return f"tcp://127.0.0.1:{port}"


@pytest.fixture(scope="module")
def no_workers():
    """A real Dask scheduler whose cluster has no worker."""
    distributed = need("distributed")
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp",
                                  dashboard_address=":0") as cluster:
        yield cluster.scheduler_address


def refusal(capsys, argv: list[str]) -> str:
    code = main(argv)
    out, err = capsys.readouterr()
    assert code == 2, err
    assert out == "" and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("where, found", [
    ("closed_port", "connection refused: nothing listens on port"),
    ("silent", "something accepts connections there but gives no Dask handshake within 0.3 s"),
    ("http_server", "an HTTP server answers there, not a Dask scheduler"),
])
def test_a_sweep_pointed_at_no_scheduler_is_one_line_and_writes_nothing(
        request, tmp_path, capsys, where, found):
    address = request.getfixturevalue(where)
    err = refusal(capsys, [*SWEEP, "--scheduler", address, *TIMEOUT,
                           "--out", str(tmp_path / "s.h5"), "--plot", str(tmp_path / "s.png")])
    assert f"--scheduler {address}: {found}" in err
    assert list(tmp_path.iterdir()) == []


def test_analyze_and_tune_pointed_at_a_silent_listener_are_one_line(silent, capsys):
    files = [str(RECORDINGS / "tmd.h5"), str(RECORDINGS / "free.h5")]
    for argv in (["analyze", *files, "--workers", "2"], TUNE):
        err = refusal(capsys, [*argv, "--scheduler", silent, *TIMEOUT])
        assert f"--scheduler {silent}: something accepts connections" in err


def waits_on(port: int, monkeypatch) -> list[float]:
    """The timeouts set on sockets connected to ``port`` (the longest each wait can be)."""
    waits: list[float] = []
    real = socket.socket.settimeout

    def settimeout(sock, value):
        with contextlib.suppress(OSError):
            if value is not None and sock.getpeername()[1] == port:
                waits.append(value)
        real(sock, value)

    monkeypatch.setattr(socket.socket, "settimeout", settimeout)
    return waits


COMMANDS = [SWEEP, ["analyze", str(RECORDINGS / "tmd.h5"), str(RECORDINGS / "free.h5"),
                    "--workers", "2"], TUNE]


@pytest.mark.parametrize("argv", COMMANDS, ids=["sweep", "analyze", "tune"])
def test_a_silent_listener_is_refused_on_one_connection_within_the_timeout(
        listener, argv, capsys, monkeypatch):
    """One probe a command, on one connection (analyze used to wait about twice the
    timeout), whose waits add up to the timeout at most; Dask's handshake never tried."""
    address, accepted = listener
    waits = waits_on(int(address.rsplit(":", 1)[1]), monkeypatch)
    monkeypatch.setattr("app.dask_cluster._identity", handshake_tried)
    err = refusal(capsys, [*argv, "--scheduler", address, "--scheduler-timeout", "0.4"])
    assert "gives no Dask handshake within 0.4 s" in err
    assert len(accepted) == 1 and len(waits) == 2 and sum(waits) <= 0.4, waits


def handshake_tried(*_args):
    raise AssertionError("Dask's handshake was tried")


@pytest.mark.parametrize("argv", COMMANDS, ids=["sweep", "analyze", "tune"])
def test_an_http_server_is_refused_at_its_first_bytes(http_server, argv, capsys, monkeypatch):
    """An HTTP server answers at once: the refusal comes then, not after the timeout (a
    timeout of an hour would be waited otherwise)."""
    waits = waits_on(int(http_server.rsplit(":", 1)[1]), monkeypatch)
    monkeypatch.setattr("app.dask_cluster._identity", handshake_tried)
    err = refusal(capsys, [*argv, "--scheduler", http_server, "--scheduler-timeout", "3600"])
    assert "an HTTP server answers there" in err
    assert waits[0] <= 0.5 and len(waits) == 2, waits  # its silence, then its answer


def test_a_scheduler_without_workers_keeps_what_was_computed(no_workers, tmp_path, capsys):
    out = tmp_path / "s.h5"
    assert main([*SWEEP, "--scheduler", no_workers, *TIMEOUT, "--out", str(out)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert f"the Dask cluster at {no_workers} has had no worker for 0.3 s" in lines[0]
    assert f"1 of 3 points computed, written to {out}" in lines[0]  # the sizing point
    partial, _ = read_sweep(out)
    assert partial.pending.size == 2
    assert main(["sweep", "--resume", str(out), "--workers", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["counts"]["pending"] == 0


def test_analyze_and_tune_on_a_scheduler_without_workers_end_with_one_line(no_workers,
                                                                          capsys):
    files = [str(RECORDINGS / "tmd.h5"), str(RECORDINGS / "free.h5")]
    assert main(["analyze", *files, "--workers", "2", "--scheduler", no_workers, *TIMEOUT]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "has had no worker for 0.3 s" in lines[0], lines
    assert "after 0 of 2 recordings" in lines[0]
    assert main([*TUNE, "--scheduler", no_workers, *TIMEOUT]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "has had no worker for 0.3 s" in lines[0], lines


def test_the_timeout_is_checked(capsys):
    for value in ("0", "-1", "nan", "1e9"):
        err = refusal(capsys, [*SWEEP, "--scheduler-timeout", value])
        assert "--scheduler-timeout " in err and "must be in (0, 3600] s" in err, err


def test_a_healthy_scheduler_gives_the_local_result(tmp_path, capsys):
    distributed = need("distributed")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  protocol="tcp", dashboard_address=":0") as cluster:
        assert main([*SWEEP, "--scheduler", cluster.scheduler_address, *TIMEOUT,
                     "--points-per-task", "1", "--out", str(tmp_path / "d.h5")]) == 0
    assert main([*SWEEP, "--workers", "1", "--out", str(tmp_path / "l.h5")]) == 0
    capsys.readouterr()
    remote, local = read_sweep(tmp_path / "d.h5")[0], read_sweep(tmp_path / "l.h5")[0]
    assert remote.complete and remote.settling_time_s.tolist() == local.settling_time_s.tolist()


def test_ctrl_c_of_a_local_dask_sweep_is_one_line(tmp_path):
    """Ctrl-C at a terminal reaches the whole process group, the cluster's workers too: they
    print nothing (issue 18: 8 lines of distributed warnings, and tracebacks)."""
    out = tmp_path / "d.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "sweep", "tmd", "--grid", "k_a=4:30:40", "--grid",
         "m_a=0.02:0.1:8", "--band", "0.3", "--duration", "60", "--dask", "--workers", "1",
         "--points-per-task", "1", "--progress", "--out", str(out)],
        cwd=Path(__file__).resolve().parent.parent, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, start_new_session=True)
    try:
        seen = read_until(proc, points_at_least(3))
        os.killpg(proc.pid, signal.SIGINT)
        _, rest = proc.communicate(timeout=HANG_S)
    finally:
        proc.kill()
    err = (seen + rest).decode(errors="replace")
    assert proc.returncode == 130, err
    assert len(last_lines(err)) == 1 and "interrupted after" in last_lines(err)[0], err
    assert 3 <= 320 - read_sweep(out)[0].pending.size < 320
