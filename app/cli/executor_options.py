"""``--workers N`` (or another name), ``--scheduler ADDRESS`` and ``--dask``: where a command's
independent work runs (``app.executors``)."""

from __future__ import annotations

import argparse

from app.errors import UsageError
from app.executors import (
    DEFAULT_SCHEDULER_TIMEOUT_S,
    MAX_SCHEDULER_TIMEOUT_S,
    MAX_WORKERS,
    ExecutorChoice,
    local_worker_limit,
    usable_cores,
)


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=None, metavar="N", dest="workers",
                        help="local worker processes (default: one per core; at most 4 a "
                             "core and as many as the available memory holds, about 90 MB "
                             "each); with --dask, the local cluster's workers")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="ADDRESS", default=None,
                       help="run on the Dask cluster whose scheduler is at ADDRESS "
                            "(e.g. tcp://10.0.0.5:8786; needs the 'dask' extra)")
    where.add_argument("--dask", action="store_true",
                       help="start a local Dask cluster of --workers processes for this "
                            "command")
    parser.add_argument("--scheduler-timeout", type=float, default=DEFAULT_SCHEDULER_TIMEOUT_S,
                        metavar="S",
                        help="with --scheduler or --dask: how long the scheduler may take to "
                             "answer, and its cluster be without any worker, before the "
                             f"command gives up (default {DEFAULT_SCHEDULER_TIMEOUT_S:g} s)")


def executor_choice(args: argparse.Namespace, *, most: int | None = None) -> ExecutorChoice:
    """The options' choice (at most ``most`` local workers); UsageError for a bad count, or
    more local workers than this machine's cores and memory can run."""
    if not 0.0 < args.scheduler_timeout <= MAX_SCHEDULER_TIMEOUT_S:
        raise UsageError(f"--scheduler-timeout {args.scheduler_timeout:g}: must be in (0, "
                         f"{MAX_SCHEDULER_TIMEOUT_S:g}] s")
    limit = local_worker_limit()
    if args.workers is None:
        workers = min(usable_cores(), limit.count)
    elif not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(f"--workers {args.workers}: must be from 1 to {MAX_WORKERS}")
    elif args.scheduler is None and args.workers > limit.count:
        raise UsageError(f"--workers {args.workers}: this machine runs at most "
                         f"{limit.count} local workers ({limit.reason})")
    else:
        workers = args.workers
    workers = workers if most is None else max(1, min(workers, most))
    return ExecutorChoice(workers, args.scheduler, args.dask, args.scheduler_timeout)
