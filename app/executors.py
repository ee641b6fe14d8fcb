"""Where independent work runs: a local process pool, or a Dask cluster (``dask.distributed``).

Both are ``concurrent.futures`` executors, so the work itself (a sweep, a batch analysis) is
written once. ``ExecutorChoice(scheduler="tcp://host:8786")`` uses a running cluster,
``ExecutorChoice(workers=4, local_dask=True)`` starts a local one for as long as it is open.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import BrokenExecutor, Executor, ProcessPoolExecutor
from contextlib import contextmanager, nullcontext, suppress
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from app.errors import TERMINATION_SIGNALS, UsageError

MAX_WORKERS = 256
WORKERS_PER_CORE = 4
"""Local workers beyond this many a core only share the cores and cost memory."""
WORKER_MEMORY_BYTES = 90_000_000
"""What one local worker holds (issue 18 measured 24 workers of a sweep using 2.1 GB)."""
DEFAULT_SCHEDULER_TIMEOUT_S = 10.0
MAX_SCHEDULER_TIMEOUT_S = 3600.0
MEMINFO = Path("/proc/meminfo")
T = TypeVar("T")


def usable_cores() -> int:
    """The cores this process may run on (its affinity where the system tells it)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def available_memory_bytes() -> int | None:
    """The memory available without swapping (``MemAvailable``), None where not known."""
    try:
        for line in MEMINFO.read_text().splitlines():
            name, _, value = line.partition(":")
            if name == "MemAvailable":
                return int(value.split()[0]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


@dataclass(frozen=True)
class LocalWorkerLimit:
    """How many local worker processes this machine can run, and why no more."""

    count: int
    reason: str


def local_worker_limit() -> LocalWorkerLimit:
    """At most WORKERS_PER_CORE a usable core, and as many as the available memory holds at
    WORKER_MEMORY_BYTES each (at least one)."""
    cores = usable_cores()
    limit = LocalWorkerLimit(min(MAX_WORKERS, WORKERS_PER_CORE * cores),
                             f"{WORKERS_PER_CORE} a core, {cores} "
                             f"core{'s' if cores != 1 else ''}")
    memory = available_memory_bytes()
    if memory is not None and memory // WORKER_MEMORY_BYTES < limit.count:
        limit = LocalWorkerLimit(max(1, memory // WORKER_MEMORY_BYTES),
                                 f"{memory / 1e9:.1f} GB of memory available, about "
                                 f"{WORKER_MEMORY_BYTES / 1e6:.0f} MB a worker")
    return limit


@dataclass(frozen=True)
class ExecutorChoice:
    """Where to run: ``workers`` local processes, a local Dask cluster of as many, or the Dask
    cluster whose scheduler is at ``scheduler``."""

    workers: int = 1
    scheduler: str | None = None
    local_dask: bool = False
    scheduler_timeout_s: float = DEFAULT_SCHEDULER_TIMEOUT_S
    """How long the scheduler may take to answer, and its cluster be without a worker."""

    def __post_init__(self) -> None:
        if not 1 <= self.workers <= MAX_WORKERS:
            raise ValueError(f"{self.workers} workers: must be from 1 to {MAX_WORKERS}")

    @property
    def in_process(self) -> bool:
        """One local worker and no cluster: the work runs in this process, no pool."""
        return self.workers == 1 and self.scheduler is None and not self.local_dask


@dataclass(frozen=True)
class Workers:
    """An executor and how many tasks it runs at once (to size chunks)."""

    executor: Executor | None
    """None: the work runs in this process, one task at a time."""
    count: int

    def map(self, fn: Callable[..., T], *iterables: Iterable) -> Iterator[T]:
        """``fn`` over the items, results in their order (all submitted at once to a pool)."""
        if self.executor is None:
            yield from map(fn, *iterables)
            return
        futures = [self.executor.submit(fn, *args) for args in zip(*iterables, strict=True)]
        for future in futures:
            yield future.result()


PR_SET_PDEATHSIG = 1
"""prctl(2): the signal a process gets when its parent dies (Linux)."""


def _end_with_parent(parent: int) -> None:
    """On Linux, SIGTERM when the parent process dies, however it dies (SIGKILL, the OOM
    killer): a worker must not outlive it, holding its memory and its stdout. A parent already
    gone before this ends the worker at once."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the pool's own shutdown only
        return
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)


def _own_process_group(pid: int) -> None:
    """Put the process ``pid`` in a process group of its own (both the worker and the parent
    ask, as a shell does: whichever comes first)."""
    with suppress(OSError):  # gone already, or its own group already
        os.setpgid(pid, pid)


def _worker_init(parent: int) -> None:
    """Worker initialiser: Ctrl-C is the main process's business (it stops and saves); SIGTERM
    (the pool's terminate, the parent's death) and SIGHUP end a worker, whatever handler the
    main process had when it forked. A worker has a process group of its own: a signal sent to
    the command's group (``timeout``, a hang-up, ``kill -TERM -- -PGID``) reaches the main
    process only, which stops cooperatively and collects what the workers are computing."""
    _own_process_group(0)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for s in TERMINATION_SIGNALS:
        signal.signal(s, signal.SIG_DFL)
    _end_with_parent(parent)


def _second_interrupt_ignored():
    """While a pool winds down after Ctrl-C: a second Ctrl-C, raised in the middle of its
    locks, would leave one held (a hang, or 'release unlocked lock'); it is ignored instead.
    Only where Ctrl-C raises KeyboardInterrupt (a cooperative handler is left alone)."""
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        return nullcontext()
    return _interrupts_ignored()


@contextmanager
def _signals_held() -> Iterator[None]:
    """While a local pool starts (its workers forked, its thread started): SIGINT and
    TERMINATION_SIGNALS are held, then handed to the handler of the moment once the pool has
    started. Raised in the middle of the start, a KeyboardInterrupt leaves forked workers that
    no shutdown reaches (the process hangs at its exit). A worker forked meanwhile ignores a
    Ctrl-C and ends at a termination signal, as its initialiser makes it do after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    owner, held = os.getpid(), []

    def hold(signum: int, _frame) -> None:
        if os.getpid() == owner:
            held.append(signum)
        elif signum in TERMINATION_SIGNALS:  # a worker not yet initialised
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)

    previous = {s: signal.signal(s, hold) for s in (signal.SIGINT, *TERMINATION_SIGNALS)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        for s in dict.fromkeys(held):  # each once, in the order they came
            signal.raise_signal(s)


def _started_ignoring_interrupts():
    """While a local Dask cluster starts: its worker processes inherit SIGINT ignored. Ctrl-C
    at a terminal reaches the whole process group, and a Dask worker interrupted prints
    tracebacks; the parent stops them itself. A Ctrl-C during the start is lost."""
    if threading.current_thread() is not threading.main_thread():
        return nullcontext()
    return _interrupts_ignored()


@contextmanager
def _interrupts_ignored() -> Iterator[None]:
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def run_with_workers(choice: ExecutorChoice, work: Callable[[Workers], T], *,
                     lost: Callable[[BrokenExecutor], None] | None = None) -> T:
    """``work(workers)`` on the executor of ``choice``, shut down after. When a worker process
    dies (killed, out of memory: the pool breaks), ``lost(error)`` is told and ``work`` runs
    once more, on a fresh executor: it must then do only what is left (a sweep keeps its
    computed points). A second death raises its BrokenExecutor."""
    try:
        with open_executor(choice) as workers:
            return work(workers)
    except BrokenExecutor as error:
        if lost is not None:
            lost(error)
    with open_executor(choice) as workers:
        return work(workers)


@contextmanager
def open_executor(choice: ExecutorChoice) -> Iterator[Workers]:
    """The executor of ``choice`` (none for ``choice.in_process``), shut down on leaving.
    UsageError when Dask is missing or no Dask scheduler answers at ``choice.scheduler``
    within ``choice.scheduler_timeout_s``; tasks on a cluster that has had no worker that long
    fail with ``app.dask_cluster.NoWorkersError``."""
    if choice.in_process:
        yield Workers(None, 1)
        return
    if choice.scheduler is None and not choice.local_dask:
        pool = None
        try:
            with _signals_held():
                pool = ProcessPoolExecutor(max_workers=choice.workers,
                                           initializer=_worker_init, initargs=(os.getpid(),))
                pool.submit(int)  # its workers and thread start now, not at the first task
                for pid in pool._processes:  # no public list of its workers
                    _own_process_group(pid)
            yield Workers(pool, choice.workers)
        except BaseException:
            if pool is not None:
                with _second_interrupt_ignored():
                    pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as err:
        raise UsageError(
            "--scheduler / --dask need dask.distributed: pip install -e '.[dask]'"
        ) from err
    from app.dask_cluster import ClusterExecutor, connected

    if not choice.local_dask:
        with connected(choice.scheduler, choice.scheduler_timeout_s) as (executor, threads):
            yield Workers(executor, threads)
        return
    # the scheduler's HTTP server on a free port (None means 8787: a second cluster warns)
    with _started_ignoring_interrupts():
        cluster = LocalCluster(n_workers=choice.workers, threads_per_worker=1, processes=True,
                               dashboard_address=":0", silence_logs=logging.ERROR)
    with (cluster, Client(cluster) as client,
          ClusterExecutor(client, cluster.scheduler_address,
                          choice.scheduler_timeout_s) as executor):
        yield Workers(executor, choice.workers)
