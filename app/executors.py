"""Where independent work runs: a local process pool, or a Dask cluster (``dask.distributed``).

Both are ``concurrent.futures`` executors, so the work itself (a sweep, a batch analysis) is
written once. ``--scheduler tcp://host:8786`` uses a running cluster; ``--dask`` starts a local
one for the duration of the command.
"""

from __future__ import annotations

import argparse
import os
import signal
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass

from app.errors import UsageError

MAX_WORKERS = 256


def add_executor_options(parser: argparse.ArgumentParser, workers_flag: str = "--workers"
                         ) -> None:
    """``--workers N`` (or another name), ``--scheduler ADDRESS`` and ``--dask``."""
    parser.add_argument(workers_flag, type=int, default=os.cpu_count() or 1, metavar="N",
                        dest="workers",
                        help=f"local worker processes (default: one per core, at most "
                             f"{MAX_WORKERS}); with --dask, the local cluster's workers")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run on the Dask cluster whose scheduler is at ADDRESS "
                            "(e.g. tcp://10.0.0.5:8786; needs the 'dask' extra)")
    where.add_argument("--dask", action="store_true",
                       help=f"start a local Dask cluster of {workers_flag} processes for this "
                            "command")
    parser.set_defaults(workers_flag=workers_flag)


@dataclass(frozen=True)
class Workers:
    """An executor and how many tasks it runs at once (to size chunks)."""

    executor: Executor
    count: int


def _ignore_interrupts() -> None:
    """Worker initialiser: Ctrl-C is the main process's business (it stops and saves)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def check_executor_options(args: argparse.Namespace) -> None:
    """Raise UsageError for a bad worker count (before any computing)."""
    if not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(f"{args.workers_flag} {args.workers}: must be from 1 to {MAX_WORKERS}")


@contextmanager
def open_executor(args: argparse.Namespace) -> Iterator[Workers]:
    """The executor the options ask for, shut down on leaving."""
    check_executor_options(args)
    if args.scheduler is None and not args.dask:
        with ProcessPoolExecutor(max_workers=args.workers, initializer=_ignore_interrupts) as pool:
            yield Workers(pool, args.workers)
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as err:
        raise UsageError(
            "--scheduler / --dask need dask.distributed: pip install -e '.[dask]'"
        ) from err
    if args.dask:
        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            yield Workers(client.get_executor(), args.workers)
        return
    try:
        client = Client(args.scheduler, timeout=10)
    except (OSError, TimeoutError, ValueError) as err:
        raise UsageError(f"--scheduler {args.scheduler}: cannot connect ({err})") from err
    with client:
        threads = sum(w["nthreads"] for w in client.scheduler_info()["workers"].values())
        yield Workers(client.get_executor(), max(1, threads))
