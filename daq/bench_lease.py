"""One owner of the bench at a time: a lease file that every process of this PC sees.

The lease of a bench (the local NI-DAQmx driver, or an NI gRPC Device Server by its address,
resolved: ``bench_key``, so that ``localhost:50051`` and ``127.0.0.1:50051`` are one bench)
is a small JSON file in the lease folder (``CDPR_BENCH_LEASE_DIR``, else the user's data folder:
``%LOCALAPPDATA%\\cdpr-bench\\leases`` on Windows, ``$XDG_STATE_HOME/cdpr-bench/leases`` or
``~/.local/state/cdpr-bench/leases`` elsewhere). It names its holder: the command, host, pid,
the process' start time as the OS counts it (``process_start``), the lease's start time, the
time it was last renewed (every ``RENEW_S`` while held) and the DAQmx tasks the
holder created. Reading and changing it happens under an exclusive lock on ``<lease>.lock``
beside it (as the bench file's saves in ``daq.calibration``).

A second process is refused with ``BenchInUseError`` naming the holder. A lease is stale when
(same host: the pid check decides, however long since the renewal) its holder's pid is gone or
is now another process (its start time differs: a reused pid), or (another host) it was not
renewed within ``STALE_AFTER_S``: it is then taken over, and the new holder is told the tasks
the old one left (``Claim.stale``). A live lease is never taken over: a holder of this host that
is alive but does not renew (stopped, in a debugger) is named as such in the refusal. Within
one process the lease is shared: ``claim`` counts, and the last ``release`` ends it, or,
inside ``keeping()`` (a command's whole run), the end of that.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import ipaddress
import json
import logging
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from daq.errors import BenchInUseError
from daq.file_lock import exclusive_lock

LEASE_DIR_ENV = "CDPR_BENCH_LEASE_DIR"
RENEW_S = 5.0
"""How often a holder renews its lease."""
STALE_AFTER_S = 60.0
"""A lease not renewed for this long is stale (its holder hangs or its host is gone)."""
LOCAL_DRIVER = "local driver"
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Holder:
    """Who holds a lease, as its file says."""

    owner: str
    """The command (``record``, ``run``, ``gui``, ``calibrate``, ``devices``) or program."""
    host: str
    pid: int
    started: float
    """POSIX seconds."""
    renewed: float
    token: str
    """Tells this holder from a later one with the same pid."""
    tasks: tuple[str, ...] = ()
    """The DAQmx tasks the holder created and has not cleared."""
    process_start: int | None = None
    """The holder's process start time as its host counts it (``process_start``); None when
    that host cannot tell (then its live pid alone is the holder)."""

    def describe(self) -> str:
        """``record, pid 4242 on HOST, since 10:31`` (local time; the date when not today)."""
        since = dt.datetime.fromtimestamp(self.started)
        when = since.strftime("%H:%M" if since.date() == dt.date.today() else "%Y-%m-%d %H:%M")
        return f"{self.owner}, pid {self.pid} on {self.host}, since {when}"

    def stale_reason(self, now: float) -> str | None:
        """Why this lease is stale, None while it is live: on this host the pid decides (gone,
        or now another process: its start time differs); from another host, the renewal age."""
        if self.host == socket.gethostname():
            if not _process_alive(self.pid):
                return "its process is gone"
            started = process_start(self.pid)
            if None not in (started, self.process_start) and started != self.process_start:
                return f"its pid {self.pid} is now another process"
            return None
        if now - self.renewed > STALE_AFTER_S:
            return f"not renewed for {now - self.renewed:.0f} s"
        return None

    def refusal(self, path: Path, now: float) -> str:
        """The refusal of a second client while this live holder has the bench."""
        quiet = now - self.renewed
        hangs = (f"; it is alive but has not renewed its lease for {quiet:.0f} s (stopped, "
                 "e.g. Ctrl+Z or a debugger: resume it or end it)"
                 if quiet > STALE_AFTER_S else "")
        return (f"the bench is in use by {self.describe()}{hangs} (lease {path}): wait for it "
                "to end, or stop it")


@dataclass
class Claim:
    """This process' hold on one bench's lease (see ``claim``)."""

    bench: str
    """The bench's key (``bench_key``)."""
    path: Path
    holder: Holder
    stale: Holder | None = None
    """The stale lease this claim took over (its tasks are to be cleared), or None."""
    count: int = 1
    _stop: threading.Event = field(default_factory=threading.Event)
    _renewer: threading.Thread | None = None

    def add_tasks(self, names: list[str]) -> None:
        """Note tasks this process created (so that a successor can clear them)."""
        self._update(lambda h: replace(h, tasks=(*h.tasks, *names)))

    def forget_tasks(self, names: list[str]) -> None:
        """Forget tasks this process cleared. A lease that cannot be written (a full or
        read-only folder) is a warning, never an error: it must not stop a recording's close
        (a successor finds the names and skips those the server no longer has)."""
        try:
            self._update(lambda h: replace(h, tasks=tuple(t for t in h.tasks if t not in names)))
        except OSError as err:
            log.warning("cannot note the cleared tasks in the bench lease %s: %s", self.path, err)

    def renew(self) -> bool:
        """Renew the lease; False when it is no longer this process' (taken over as stale)."""
        return self._update(lambda h: replace(h, renewed=time.time()))

    def _update(self, change: Callable[[Holder], Holder]) -> bool:
        with _locked(self.path):
            current = _read(self.path)
            if current is None or current.token != self.holder.token:
                log.error("the bench lease %s is no longer this process' (held by %s)",
                          self.path, current.describe() if current else "nobody")
                return False
            self.holder = change(current)
            _write(self.path, self.holder)
            return True

    def _renew_while_held(self) -> None:
        while not self._stop.wait(RENEW_S):
            try:
                if not self.renew():
                    return
            except OSError as err:  # a full disk, a folder gone: try again, say so
                log.error("cannot renew the bench lease %s: %s", self.path, err)

    def _end(self) -> None:
        """Stop renewing and delete the lease; one that cannot be deleted (a full or read-only
        folder) is a warning: the next command finds its process gone and clears it."""
        self._stop.set()
        try:
            with _locked(self.path):
                current = _read(self.path)
                if current is not None and current.token == self.holder.token:
                    self.path.unlink()
        except OSError as err:
            log.warning("cannot end the bench lease %s: %s (the next command clears it)",
                        self.path, err)


class _ProcessLeases:
    """The leases this process holds, by bench, and what they name it."""

    def __init__(self) -> None:
        self.claims: dict[str, Claim] = {}
        self.lock = threading.Lock()
        self.keeping = 0
        self.owner = "a script"


_mine = _ProcessLeases()


def set_owner(command: str) -> None:
    """The name this process' leases give their holder (the command being run)."""
    _mine.owner = command


def lease_dir() -> Path:
    """The folder of the lease files (see the module docstring)."""
    chosen = os.environ.get(LEASE_DIR_ENV)
    if chosen:
        return Path(chosen)
    if os.name == "nt":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    else:
        base = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    return base / "cdpr-bench" / "leases"


def bench_key(bench: str) -> str:
    """The name of ``bench``'s lease: ``LOCAL_DRIVER``, or a gRPC address ``HOST:PORT`` with its
    host resolved (``socket.getaddrinfo``) to one IP address, every loopback name to
    ``127.0.0.1``. socket.gaierror when the host cannot be resolved."""
    host, colon, port = bench.rpartition(":")
    if bench == LOCAL_DRIVER or not colon or not port.isdigit():
        return bench
    found = socket.getaddrinfo(host.strip("[]") or "localhost", int(port),
                               proto=socket.IPPROTO_TCP)
    addresses = sorted({ipaddress.ip_address(a[4][0].split("%")[0]) for a in found},
                       key=lambda a: (a.version, a))
    if any(a.is_loopback for a in addresses):
        return f"127.0.0.1:{port}"
    first = addresses[0]
    return f"{first}:{port}" if first.version == 4 else f"[{first}]:{port}"


def lease_path(bench: str) -> Path:
    """The lease file of ``bench`` (a gRPC address or ``LOCAL_DRIVER``; see ``bench_key``)."""
    return lease_dir() / f"{re.sub(r'[^A-Za-z0-9.-]+', '_', bench_key(bench))}.lease"


def claim(bench: str) -> Claim:
    """This process' lease of ``bench``: taken (a stale one taken over, with a warning), or
    the one it holds already (counted). BenchInUseError naming a live holder; socket.gaierror
    for a gRPC address whose host cannot be resolved."""
    key = bench_key(bench)
    with _mine.lock:
        held = _mine.claims.get(key)
        if held is not None:
            held.count += 1
            return held
        path = lease_path(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        now = time.time()
        me = Holder(_mine.owner, socket.gethostname(), os.getpid(), now, now,
                    f"{os.getpid()}-{os.urandom(4).hex()}",
                    process_start=process_start(os.getpid()))
        with _locked(path):
            current = _read(path)
            reason = None if current is None else current.stale_reason(now)
            if current is not None and reason is None:
                raise BenchInUseError(current.refusal(path, now))
            _write(path, me)
        if current is not None:
            log.warning("cleared the stale bench lease of %s (%s)", current.describe(), reason)
        taken = Claim(key, path, me, stale=current)
        taken._renewer = threading.Thread(target=taken._renew_while_held, daemon=True,
                                          name=f"bench lease {key}")
        taken._renewer.start()
        _mine.claims[key] = taken
        return taken


def release(taken: Claim) -> None:
    """End one ``claim``; the lease ends with the last one (inside ``keeping()``: at its end)."""
    with _mine.lock:
        taken.count -= 1
        if taken.count > 0 or _mine.keeping or _mine.claims.get(taken.bench) is not taken:
            return
        del _mine.claims[taken.bench]
    taken._end()


@contextlib.contextmanager
def keeping() -> Iterator[None]:
    """While inside, a lease this process takes stays held (a command's whole run: between a
    run's repetitions no other process takes the bench); ended when the outermost exits."""
    with _mine.lock:
        _mine.keeping += 1
    try:
        yield
    finally:
        with _mine.lock:
            _mine.keeping -= 1
            ended = [] if _mine.keeping else [
                c for c in _mine.claims.values() if c.count <= 0]
            for c in ended:
                del _mine.claims[c.bench]
        for c in ended:
            c._end()


def holder_of(bench: str) -> Holder | None:
    """The holder the lease file of ``bench`` names (live or stale), None without one."""
    path = lease_path(bench)
    if not path.exists():
        return None
    with _locked(path):
        return _read(path)


def _read(path: Path) -> Holder | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return Holder(**{**data, "tasks": tuple(data.get("tasks", ()))})
    except FileNotFoundError:
        return None
    except (OSError, ValueError, TypeError) as err:  # a damaged file holds nothing
        log.warning("ignored the damaged bench lease %s: %s", path, err)
        return None


def _write(path: Path, holder: Holder) -> None:
    temporary = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps({**asdict(holder), "tasks": list(holder.tasks)}),
                         encoding="utf-8")
    os.replace(temporary, path)


def _locked(path: Path) -> contextlib.AbstractContextManager[None]:
    """This process alone reads and changes ``path`` while inside."""
    return exclusive_lock(path.with_name(f"{path.name}.lock"))


def _process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this host runs (or cannot be asked: then it counts as
    running)."""
    if os.name == "nt":  # os.kill would end it there
        import ctypes

        kernel = ctypes.windll.kernel32  # type: ignore[attr-defined]
        handle = kernel.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return kernel.GetLastError() == 5  # access denied: it exists
        code = ctypes.c_ulong()
        kernel.GetExitCodeProcess(handle, ctypes.byref(code))
        kernel.CloseHandle(handle)
        return code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def process_start(pid: int) -> int | None:
    """When process ``pid`` of this host started, as the OS counts it (Linux: field 22 of
    ``/proc/PID/stat``, clock ticks since boot; Windows: its creation time, 100 ns units), so
    that a later process given the same pid is told from it; None when it cannot be read (the
    process gone, or no such record on this OS)."""
    if os.name == "nt":
        import ctypes

        kernel = ctypes.windll.kernel32  # type: ignore[attr-defined]
        handle = kernel.OpenProcess(0x1000, False, pid)  # PROCESS_QUERY_LIMITED_INFORMATION
        if not handle:
            return None
        times = [ctypes.c_ulonglong() for _ in range(4)]  # creation, exit, kernel, user
        got = kernel.GetProcessTimes(handle, *(ctypes.byref(t) for t in times))
        kernel.CloseHandle(handle)
        return times[0].value if got else None
    try:
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": field 3 onwards
    return int(fields[22 - 3])
