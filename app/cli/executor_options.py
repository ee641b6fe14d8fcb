"""``--workers N`` (or another name), ``--scheduler ADDRESS`` and ``--dask``: where a command's
independent work runs (``app.executors``)."""

from __future__ import annotations

import argparse
import os

from app.errors import UsageError
from app.executors import MAX_WORKERS, ExecutorChoice


def add_executor_options(parser: argparse.ArgumentParser, workers_flag: str = "--workers"
                         ) -> None:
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


def executor_choice(args: argparse.Namespace, *, most: int | None = None) -> ExecutorChoice:
    """The options' choice (at most ``most`` local workers); UsageError for a bad count."""
    if not 1 <= args.workers <= MAX_WORKERS:
        raise UsageError(f"{args.workers_flag} {args.workers}: must be from 1 to {MAX_WORKERS}")
    workers = args.workers if most is None else max(1, min(args.workers, most))
    return ExecutorChoice(workers, args.scheduler, args.dask)
