"""One owner of the bench at a time: a lease file that every process of this PC sees.

The lease of a bench (the local NI-DAQmx driver, or an NI gRPC Device Server by its address,
resolved: ``bench_key``, so that ``localhost:50051`` and ``127.0.0.1:50051`` are one bench)
is a small JSON file in the lease folder (``CDPR_BENCH_LEASE_DIR``, else the user's data folder:
``%LOCALAPPDATA%\\cdpr-bench\\leases`` on Windows, ``$XDG_STATE_HOME/cdpr-bench/leases`` or
``~/.local/state/cdpr-bench/leases`` elsewhere). It names its holder: the command, host, pid,
the process' start time as the OS counts it (``process_start``), the lease's start time, the
time it was last renewed (every ``RENEW_S`` while held) and the DAQmx tasks the
holder created. Reading and changing it happens under an exclusive lock on ``<lease>.lock``
beside it (as the bench file's saves in ``daq.calibration``), waited for ``LOCK_WAIT_S`` at most
(then a refusal naming the lock's holder).

A holder also keeps ``<lease>.held`` locked while it holds the bench (the OS ends that lock
with the process): a lease file deleted or damaged while that lock is held is not free, and
the holder rewrites its lease at its next renewal.

A second process is refused with ``BenchInUseError`` naming the holder. A lease is stale when
(same host: the pid check decides, however long since the renewal) its holder's pid is gone, a
zombie, or now another process (its start time differs: a reused pid), or (another host) this
PC has seen its content unchanged for longer than ``STALE_AFTER_S`` by its own clock (the other
PC's clock is never compared with this one's: ``<lease>.seen`` notes what this PC saw and
when): it is then taken over, and the new holder is told the tasks the old one left
(``Claim.stale``); those tasks stay in the new lease until they are cleared. A live lease is
never taken over: a holder of this host that is alive but does not renew (stopped, in a
debugger) is named as such in the refusal. Within one process the lease is shared: ``claim``
counts, and the last ``release`` ends it, or, inside ``keeping()`` (a command's whole run), the
end of that.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import ipaddress
import json
import logging
import math
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import IO, Any

from daq.errors import BenchInUseError
from daq.file_lock import LockTimeoutError, exclusive_lock, hold_if_free

LEASE_DIR_ENV = "CDPR_BENCH_LEASE_DIR"
RENEW_S = 5.0
"""How often a holder renews its lease."""
STALE_AFTER_S = 60.0
"""A lease not renewed for this long is stale (its holder hangs or its host is gone)."""
LOCK_WAIT_S = 5.0
"""How long a command waits for ``<lease>.lock`` before it names its holder and gives up."""
_LATEST_TIME = 1e11
"""No lease time is later than this (POSIX seconds, the year 5138): beyond, it is damaged."""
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

    @property
    def local(self) -> bool:
        """Whether the holder runs on this host (then its pid is checked)."""
        return self.host == socket.gethostname()

    def stale_reason(self, unchanged_s: float | None) -> str | None:
        """Why this lease is stale, None while it is live: on this host the pid decides (gone,
        a zombie, or now another process: its start time differs); from another host, how long
        this PC has seen the lease unchanged by its own clock (``unchanged_s``, None at a first
        look)."""
        if self.local:
            if not _process_alive(self.pid):
                return "its process is gone"
            started = process_start(self.pid)
            if None not in (started, self.process_start) and started != self.process_start:
                return f"its pid {self.pid} is now another process"
            return None
        if unchanged_s is not None and unchanged_s > STALE_AFTER_S:
            return f"not renewed for {unchanged_s:.0f} s by this PC's clock"
        return None

    def refusal(self, path: Path, now: float, unchanged_s: float | None) -> str:
        """The refusal of a second client while this live holder has the bench."""
        if not self.local:
            wait = STALE_AFTER_S - (unchanged_s or 0.0)
            judged = ("cannot judge whether it is alive yet" if unchanged_s is None else
                      f"its lease has not changed for {unchanged_s:.0f} s by this PC's clock")
            return (f"the bench is in use by {self.describe()}; {judged}: if that PC's program "
                    f"has ended, try again in {max(wait, 1.0):.0f} s (lease {path})")
        quiet = now - self.renewed
        hangs = (f"; it is alive but has not renewed its lease for {quiet:.0f} s (stopped, "
                 "e.g. Ctrl+Z or a debugger: resume it or end it)"
                 if quiet > STALE_AFTER_S else "")
        return (f"the bench is in use by {self.describe()}{hangs} (lease {path}): wait for it "
                "to end, or stop it")


class DamagedLeaseError(ValueError):
    """A lease file that is not a lease (not JSON, a field missing, of a wrong type or out of
    range); its message names the file and the field."""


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
    _held: IO[bytes] | None = None
    """``<lease>.held``, locked while this claim lasts."""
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
        except (OSError, BenchInUseError) as err:
            log.warning("cannot note the cleared tasks in the bench lease %s: %s", self.path, err)

    def renew(self) -> bool:
        """Renew the lease; False when it is no longer this process' (taken over as stale)."""
        return self._update(lambda h: replace(h, renewed=time.time()))

    def _update(self, change: Callable[[Holder], Holder]) -> bool:
        """Change this process' lease; one found missing or damaged is rewritten (this claim's
        ``<lease>.held`` lock shows that nobody else took it), with a warning."""
        with _locked(self.path):
            try:
                current = _read(self.path)
            except DamagedLeaseError as err:
                log.warning("%s; rewrote it (this process holds the bench)", err)
                current = self.holder
            if current is None:
                log.warning("the bench lease %s was deleted; rewrote it (this process holds "
                            "the bench)", self.path)
                current = self.holder
            if current.token != self.holder.token:
                log.error("the bench lease %s is no longer this process' (held by %s)",
                          self.path, current.describe())
                return False
            self.holder = change(current)
            _write(self.path, self.holder)
            return True

    def _renew_while_held(self) -> None:
        failing = ""
        while not self._stop.wait(RENEW_S):
            try:
                if not self.renew():
                    return
            except (OSError, BenchInUseError) as err:  # a full disk, a folder gone, the lock
                # held by a hung process: try again, say so once (and when it changes)
                if str(err) != failing:
                    log.error("cannot renew the bench lease %s: %s (trying again every "
                              "%g s)", self.path, err, RENEW_S)
                failing = str(err)
            else:
                if failing:
                    log.warning("the bench lease %s is renewed again", self.path)
                failing = ""

    def _end(self) -> None:
        """Stop renewing and delete the lease, unless it still names tasks to clear (a stale
        holder's the server did not answer for, or this process' own: the next command clears
        them). One that cannot be deleted (a full or read-only folder) is a warning: the next
        command finds its process gone and clears it."""
        self._stop.set()
        try:
            with _locked(self.path):
                try:
                    current = _read(self.path)
                except DamagedLeaseError:
                    current = replace(self.holder, tasks=())  # this claim's, as its lock shows
                if current is not None and current.token == self.holder.token:
                    if current.tasks:
                        _mine.ended.add(self.holder.token)
                        log.warning("left the bench lease %s: it still names tasks (%s); the "
                                    "next command clears those the server still has", self.path,
                                    ", ".join(current.tasks))
                    else:
                        self.path.unlink()
        except (OSError, BenchInUseError) as err:
            log.warning("cannot end the bench lease %s: %s (the next command clears it)",
                        self.path, err)
        finally:
            if self._held is not None:
                self._held.close()  # unlocks
                self._held = None


class _ProcessLeases:
    """The leases this process holds, by bench, and what they name it."""

    def __init__(self) -> None:
        self.claims: dict[str, Claim] = {}
        self.lock = threading.Lock()
        self.keeping = 0
        self.ended: set[str] = set()
        """The tokens of leases this process ended but left (they name tasks to clear)."""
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
    host resolved (``socket.getaddrinfo``) to one IP address (an IPv4-mapped IPv6 address as its
    IPv4 one), every loopback name and the any-address (``0.0.0.0``, ``::``: this PC) to
    ``127.0.0.1``. socket.gaierror when the host cannot be resolved."""
    host, colon, port = bench.rpartition(":")
    if bench == LOCAL_DRIVER or not colon or not port.isdigit():
        return bench
    found = socket.getaddrinfo(host.strip("[]") or "localhost", int(port),
                               proto=socket.IPPROTO_TCP)
    addresses = sorted({_plain(ipaddress.ip_address(a[4][0].split("%")[0])) for a in found},
                       key=lambda a: (a.version, a))
    if any(a.is_loopback or a.is_unspecified for a in addresses):
        return f"127.0.0.1:{port}"
    first = addresses[0]
    return f"{first}:{port}" if first.version == 4 else f"[{first}]:{port}"


def _plain(address: ipaddress.IPv4Address | ipaddress.IPv6Address
           ) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """An IPv4-mapped IPv6 address (``::ffff:127.0.0.1``) as its IPv4 address."""
    mapped = getattr(address, "ipv4_mapped", None)
    return mapped if mapped is not None else address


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
            current, damaged = _read_or_damaged(path)
            unchanged = None if current is None or current.local else _unchanged_for(
                path, current, now)
            reason = (None if current is None else "this process ended its hold"
                      if current.token in _mine.ended else current.stale_reason(unchanged))
            if current is not None and reason is None:
                raise BenchInUseError(current.refusal(path, now, unchanged))
            held = hold_if_free(_held_path(path))
            if held is None:  # the lock of a live holder: its lease is not free
                whose = damaged or (f"the bench lease {path} is missing" if current is None
                                    else f"the bench lease of {current.describe()} ({reason})")
                raise BenchInUseError(f"{whose}, but its holder still runs (it keeps "
                                      f"{_held_path(path)} locked): wait for it to end, or "
                                      "stop it")
            if current is not None:  # its tasks stay named until they are cleared
                me = replace(me, tasks=current.tasks)
            try:
                _write(path, me)
            except BaseException:
                held.close()
                raise
            _seen_path(path).unlink(missing_ok=True)
        if damaged is not None:
            log.warning("cleared %s", damaged)
        if current is not None:
            log.warning("cleared the stale bench lease of %s (%s)", current.describe(), reason)
        taken = Claim(key, path, me, stale=current, _held=held)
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
    """The holder the lease file of ``bench`` names (live or stale), None without one (or a
    damaged one: a warning)."""
    path = lease_path(bench)
    if not path.exists():
        return None
    with _locked(path):
        current, damaged = _read_or_damaged(path)
    if damaged is not None:
        log.warning("%s", damaged)
    return current


_TEXT_FIELDS = ("owner", "host", "token")
_TIME_FIELDS = ("started", "renewed")


def _read(path: Path) -> Holder | None:
    """The lease in ``path``, None without one; DamagedLeaseError naming the file and the
    field when it is not a lease (each field's type and range checked)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as err:
        raise DamagedLeaseError(f"the bench lease {path} is damaged: {err}") from None
    try:
        data = json.loads(text)
    except ValueError as err:
        raise DamagedLeaseError(f"the bench lease {path} is damaged: not JSON ({err})") from None

    def bad(name: str, value: Any, wanted: str) -> DamagedLeaseError:
        return DamagedLeaseError(f"the bench lease {path} is damaged: field {name!r} is "
                                 f"{json.dumps(value)[:40]}, not {wanted}")

    if not isinstance(data, dict):
        raise DamagedLeaseError(f"the bench lease {path} is damaged: not a JSON object")
    for name in _TEXT_FIELDS:
        if not isinstance(data.get(name), str) or not data[name]:
            raise bad(name, data.get(name), "a text")
    pid = data.get("pid")
    if type(pid) is not int or not 0 < pid < 2**32:
        raise bad("pid", pid, "a process id (a whole number from 1)")
    for name in _TIME_FIELDS:
        value = data.get(name)
        if type(value) not in (int, float) or not (
                math.isfinite(value) and 0 <= value <= _LATEST_TIME):
            raise bad(name, value, "a time (POSIX seconds)")
    tasks = data.get("tasks", [])
    if not isinstance(tasks, list) or not all(isinstance(t, str) and t for t in tasks):
        raise bad("tasks", tasks, "a list of task names")
    start = data.get("process_start")
    if start is not None and (type(start) is not int or not 0 <= start < 2**63):
        raise bad("process_start", start, "a whole number or null")
    return Holder(data["owner"], data["host"], pid, float(data["started"]),
                  float(data["renewed"]), data["token"], tuple(tasks), start)


def _read_or_damaged(path: Path) -> tuple[Holder | None, str | None]:
    """``_read``: (the lease, None), or (None, what is damaged)."""
    try:
        return _read(path), None
    except DamagedLeaseError as err:
        return None, str(err)


def _unchanged_for(path: Path, holder: Holder, now: float) -> float | None:
    """How long this PC has seen ``holder``'s lease (its token and renewal) unchanged, by this
    PC's clock; None at a first look (then noted in ``<lease>.seen``)."""
    seen_file = _seen_path(path)
    seen = {"token": holder.token, "renewed": holder.renewed}
    try:
        noted = json.loads(seen_file.read_text(encoding="utf-8"))
        if isinstance(noted, dict) and {k: noted.get(k) for k in seen} == seen and type(
                noted.get("first_seen")) in (int, float) and noted["first_seen"] <= now:
            return now - noted["first_seen"]
    except (OSError, ValueError):
        pass  # none yet, or damaged: a first look
    seen_file.write_text(json.dumps({**seen, "first_seen": now}), encoding="utf-8")
    return None


def _write(path: Path, holder: Holder) -> None:
    temporary = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    temporary.write_text(json.dumps({**asdict(holder), "tasks": list(holder.tasks)}),
                         encoding="utf-8")
    os.replace(temporary, path)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """This process alone reads and changes ``path`` while inside; BenchInUseError naming the
    lock's holder when it is not free within ``LOCK_WAIT_S``."""
    lock = path.with_name(f"{path.name}.lock")
    try:
        with exclusive_lock(lock, wait_s=LOCK_WAIT_S):
            yield
    except LockTimeoutError as err:
        raise BenchInUseError(f"the bench lease's lock {lock} is held by {err} for over "
                              f"{LOCK_WAIT_S:g} s: end that program, or wait") from None


def _seen_path(path: Path) -> Path:
    """``<lease>.seen``: another host's lease as this PC last saw it, and since when."""
    return path.with_name(f"{path.name}.seen")


def _held_path(path: Path) -> Path:
    """``<lease>.held``: locked by the holder while it holds the bench."""
    return path.with_name(f"{path.name}.held")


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
        pass
    return _process_state(pid) not in ("Z", "X")  # a zombie or a dead one has ended


def _process_state(pid: int) -> str | None:
    """The state of process ``pid`` (field 3 of ``/proc/PID/stat``: R, S, Z, ...); None when
    it cannot be read (no /proc on this OS, or the process gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii", errors="replace")
    except OSError:
        return None
    return stat[stat.rindex(")") + 2:].split()[0]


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
