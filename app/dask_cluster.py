"""A Dask cluster as an executor, bounded in time: the scheduler's handshake, and its workers.

``Client(address)`` waits for ever on anything that accepts a connection and does not answer
as a Dask scheduler (a silent listener, an HTTP server), and a cluster without workers keeps its
tasks for ever. Here the address is probed first (``probe_scheduler``: a plain connection and
its first bytes, then Dask's own handshake, within ``timeout_s``), and the executor
(``ClusterExecutor``) fails its
unfinished tasks with ``NoWorkersError`` once the cluster has had no worker for ``timeout_s``.
dask.distributed is imported inside the functions (it is an optional extra).
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Executor, Future
from contextlib import contextmanager
from typing import Any

from app.errors import UsageError

DEFAULT_PORT = 8786
"""Dask's scheduler port, where an address names none."""
SPEAKS_FIRST_S = 0.5
"""How long a Dask server may take to send its handshake on a new connection (it does at once,
before the client says anything); at most half the timeout. A server silent that long is asked
an HTTP request instead, whose first bytes name it."""


class NoWorkersError(Exception):
    """The Dask cluster had no worker (or its scheduler did not answer) for the time allowed;
    the unfinished tasks failed with this, the finished ones are kept."""


def probe_scheduler(address: str, timeout_s: float) -> None:
    """Return when a Dask scheduler answers at ``address`` within ``timeout_s``; otherwise
    UsageError within that time, one line naming the address and what was found there (an
    HTTP server at its first bytes)."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        host, port = (parse_host_port(location, DEFAULT_PORT) if scheme == "tcp"
                      else (None, None))
    except (ValueError, TypeError) as err:
        raise UsageError(f"--scheduler {address}: not a Dask address ({err})") from None
    deadline = time.monotonic() + timeout_s
    if host is not None:
        _first_bytes(address, host, port, timeout_s, deadline)
    try:
        identity = asyncio.run(asyncio.wait_for(
            _identity(address, timeout_s), max(0.01, deadline - time.monotonic())))
    except (TimeoutError, OSError, EOFError, ValueError) as err:
        found = (f"a server there does not speak Dask's protocol (not a Dask scheduler; its "
                 f"port is usually {DEFAULT_PORT})" if host is not None
                 else f"no Dask handshake within {timeout_s:g} s ({type(err).__name__})")
        raise UsageError(f"--scheduler {address}: {found}") from None
    kind = identity.get("type") if isinstance(identity, dict) else None
    if kind != "Scheduler":
        raise UsageError(f"--scheduler {address}: a Dask {kind or 'server'} answers there, not "
                         "a scheduler")


def _first_bytes(address: str, host: str, port: int, timeout_s: float,
                 deadline: float) -> None:
    """Return when the server at ``host:port`` sends something first (a Dask server's
    handshake), or answers an HTTP request with something other than HTTP; otherwise
    UsageError by ``deadline``: nothing listens, nothing answers, an HTTP server."""
    usual = f"not a Dask scheduler; its port is usually {DEFAULT_PORT}"
    refused = f"--scheduler {address}:"
    try:
        conn = socket.create_connection((host, port), timeout=timeout_s)
    except socket.gaierror as err:
        raise UsageError(f"{refused} unknown host {host} ({err.strerror})") from None
    except ConnectionRefusedError:
        raise UsageError(f"{refused} connection refused: nothing listens on port {port}"
                         ) from None
    except TimeoutError:
        raise UsageError(f"{refused} no answer to a connection within {timeout_s:g} s (host "
                         "down, or a firewall?)") from None
    except OSError as err:
        raise UsageError(f"{refused} cannot connect ({err.strerror or err})") from None
    with conn:
        try:
            conn.settimeout(max(0.01, min(SPEAKS_FIRST_S, timeout_s / 2,
                                          deadline - time.monotonic())))
            try:
                first = conn.recv(64)
            except TimeoutError:  # silent: not Dask; an HTTP server waits for a request
                conn.sendall(f"HEAD / HTTP/1.0\r\nHost: {host}\r\n\r\n".encode("ascii"))
                conn.settimeout(max(0.01, deadline - time.monotonic()))
                first = conn.recv(64)
        except TimeoutError:
            raise UsageError(f"{refused} something accepts connections there but gives no "
                             f"Dask handshake within {timeout_s:g} s ({usual})") from None
        except OSError as err:
            raise UsageError(f"{refused} no Dask handshake, then the connection failed "
                             f"({err.strerror or err})") from None
    if first.startswith(b"HTTP/"):
        raise UsageError(f"{refused} an HTTP server answers there, not a Dask scheduler (a "
                         f"dashboard? the scheduler's port is usually {DEFAULT_PORT})")
    if not first:
        raise UsageError(f"{refused} a server there closes connections without a Dask "
                         f"handshake ({usual})")


async def _identity(address: str, timeout_s: float) -> Any:
    from distributed.core import rpc

    async with rpc(address, timeout=timeout_s) as scheduler:
        return await scheduler.identity()


class ClusterExecutor(Executor):
    """The tasks of a Dask ``client`` as ``concurrent.futures`` futures. Unfinished tasks fail
    with NoWorkersError when the cluster has had no worker (or no answer from its scheduler)
    for ``timeout_s``, and later submissions at once. A future cancelled here is cancelled on
    the cluster at ``shutdown`` (with every task still unfinished): no task result ever meets
    a cancelled future (distributed's own ClientExecutor logs an InvalidStateError traceback
    for each such race on Ctrl-C)."""

    def __init__(self, client: Any, address: str, timeout_s: float):
        self._client = client
        self._address = address
        self._timeout_s = timeout_s
        self._lock = threading.Lock()
        self._tasks: dict[Future, Any] = {}
        """The futures not finished here, and their Dask tasks."""
        self._failure: NoWorkersError | None = None
        self._closed = threading.Event()
        threading.Thread(target=self._watch_workers, daemon=True,
                         name="dask-workers-watch").start()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        outer: Future = Future()
        if self._failure is None:
            task = self._client.submit(fn, *args, pure=False, **kwargs)
            with self._lock:
                if self._failure is None:  # not failed meanwhile
                    self._tasks[outer] = task
                    task.add_done_callback(lambda done: self._pass_on(done, outer))
                    return outer
            self._client.cancel([task])
        outer.set_exception(self._failure)
        return outer

    def _pass_on(self, task: Any, outer: Future) -> None:
        """In distributed's callback thread: the task's outcome to its future."""
        value = error = None
        cancelled = task.status == "cancelled"
        if not cancelled:
            try:
                value = task.result()
            except Exception as err:  # the task's own error, or its cancellation meanwhile
                error = err
        with self._lock:
            self._tasks.pop(outer, None)
            if outer.done():  # cancelled here, or failed by the watch
                return
            if cancelled:
                outer.cancel()
                outer.set_running_or_notify_cancel()
            elif error is not None:
                outer.set_exception(error)
            else:
                outer.set_result(value)

    def workers(self) -> int:
        """The cluster's worker threads now (0 when its scheduler does not answer)."""
        try:
            return sum(self._client.nthreads(callback_timeout=self._timeout_s).values())
        except (OSError, TimeoutError):
            return 0

    def _watch_workers(self) -> None:
        interval = min(1.0, self._timeout_s / 5)
        since: float | None = None
        while not self._closed.wait(interval):
            if self.workers() > 0:
                since = None
                continue
            since = time.monotonic() if since is None else since
            if time.monotonic() - since >= self._timeout_s:
                self._fail(NoWorkersError(
                    f"the Dask cluster at {self._address} has had no worker for "
                    f"{self._timeout_s:g} s (--scheduler-timeout)"))
                return

    def _fail(self, failure: NoWorkersError) -> None:
        with self._lock:
            self._failure = failure
            for future in self._tasks:
                if not future.done():
                    future.set_exception(failure)
        self._cancel_unfinished()

    def _cancel_unfinished(self) -> None:
        with self._lock:
            tasks = list(self._tasks.values())
        if tasks:
            self._client.cancel(tasks)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Cancel every task unfinished (the work using this executor is over)."""
        self._closed.set()
        self._cancel_unfinished()


@contextmanager
def connected(address: str, timeout_s: float) -> Iterator[tuple[ClusterExecutor, int]]:
    """The executor of the Dask cluster at ``address`` and its worker threads (at
    least 1), closed on leaving; UsageError when no scheduler answers there within
    ``timeout_s``."""
    from dask.distributed import Client

    probe_scheduler(address, timeout_s)
    try:
        client = Client(address, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError) as err:
        raise UsageError(f"--scheduler {address}: cannot connect ({err})") from err
    with client, ClusterExecutor(client, address, timeout_s) as executor:
        yield executor, max(1, executor.workers())
