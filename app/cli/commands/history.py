"""``cdpr-bench history``: find recordings in the run catalogue; rebuild or sync it."""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from analysis import Model
from app.cli.catalog_option import add_catalog_option
from app.cli.executor_options import add_executor_options, executor_choice
from app.errors import EXIT_ABORTED, EXIT_FAILED, EXIT_OK, UsageError

if TYPE_CHECKING:
    from app.catalogue.rebuild import ScanResult
    from app.catalogue.rows import Query, RecordingRow, RunQuery, RunRow

MAX_LIMIT = 1_000_000
VERDICTS = ("pass", "fail", "aborted", "error", "complete", "interrupted", "failed",
            "invalid metadata")
"""A run's verdicts, then validate's kinds of the files the catalogue holds."""
TABLE = (("start (UTC)", 19), ("protocol", 12), ("model", 5), ("verdict", 8),
         ("settling", 9), ("operator", 10))
FIELDS = ("path", "start_time", "protocol", "model", "kind", "verdict", "settling_time_s",
          "release_m", "duration_s", "operator", "note", "backend", "software_version",
          "title", "protocol_sha256", "run_folder", "size", "mtime", "file_id", "validation")
"""The columns of --csv (then one per parameter) and the keys of --json's rows."""
RUN_TABLE = (("start (UTC)", 19), ("protocols", 14), ("status", 8), ("verdict", 7),
             ("recordings", 10), ("operator", 10))
RUN_FIELDS = ("folder", "started", "finished", "protocols", "status", "all_passed",
              "recordings", "operator", "note", "report", "summary", "software_version")
"""The keys of ``--runs --json``'s rows."""
NOT_FOR_RUNS = (("model", "--model"), ("verdict", "--verdict"), ("where", "--where"),
                ("csv", "--csv"))
"""Options of the recordings that a run does not have."""


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "history",
        help="find recordings by protocol, parameters, operator, date and verdict",
        description=(
            "List the recordings of the run catalogue (an index of the HDF5 files, which stay "
            "the truth), newest first, filtered. --rebuild indexes every recording in the "
            "folders named (a damaged catalogue is moved aside first), --sync drops the rows "
            "whose file is gone or changed and adds the new files of the folders it knows."),
        epilog="example: cdpr-bench identify $(cdpr-bench history --protocol tmd --paths)",
    )
    add_catalog_option(p)
    p.add_argument("--protocol", default=None, metavar="NAME", help="only this protocol")
    p.add_argument("--model", default=None, choices=[m.value for m in Model],
                   help="only this model")
    p.add_argument("--operator", default=None, metavar="NAME", help="only this operator")
    p.add_argument("--since", type=_date, default=None, metavar="DATE",
                   help="started on or after DATE (YYYY-MM-DD or an ISO time, UTC)")
    p.add_argument("--until", type=_until, default=None, metavar="DATE",
                   help="started on or before DATE (a day counts whole)")
    p.add_argument("--verdict", default=None, metavar="VERDICT", choices=VERDICTS,
                   help="a run's verdict (pass, fail, aborted, error) or validate's kind "
                        "(complete, interrupted, aborted, failed)")
    p.add_argument("--where", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter's value (SI, relative tolerance 1e-6); repeatable")
    p.add_argument("--limit", type=int, default=None, metavar="N",
                   help=f"at most N recordings (1..{MAX_LIMIT})")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="a JSON list of the rows")
    out.add_argument("--paths", action="store_true",
                     help="one path a line, only files still on disk (the gone ones counted "
                          "on stderr)")
    out.add_argument("--csv", action="store_true", help="CSV, one column per parameter")
    act = p.add_mutually_exclusive_group()
    act.add_argument("--runs", action="store_true",
                     help="list the run folders instead (with --protocol, --operator, "
                          "--since, --until, --limit; --paths: one folder a line)")
    act.add_argument("--rebuild", nargs="+", type=Path, default=None, metavar="PATH",
                     help="index every recording in these folders and files (in parallel)")
    act.add_argument("--sync", action="store_true",
                     help="drop rows of files gone or changed, add the folders' new files")
    p.add_argument("--null", action="store_true",
                   help="with --paths: end each path with NUL, not a newline (for xargs -0)")
    p.add_argument("--progress", action="store_true",
                   help="show the progress of --rebuild / --sync even when not on a terminal")
    add_executor_options(p)
    p.set_defaults(run=run)


def _date(text: str) -> dt.datetime:
    try:
        moment = dt.datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a date (YYYY-MM-DD)") from None
    return moment if moment.tzinfo else moment.replace(tzinfo=dt.UTC)


def _until(text: str) -> dt.datetime:
    """``--until``: a date counts whole (until its end), a time as given."""
    moment = _date(text)
    return moment + dt.timedelta(days=1) if len(text.strip()) <= 10 else moment


def _query(args: argparse.Namespace) -> Query:
    from analysis import Parameters
    from app.catalogue.rows import Query

    where = []
    for text in args.where:
        name, sign, value = text.partition("=")
        if not sign or name.strip() not in Parameters.names():
            raise UsageError(f"--where {text}: NAME=VALUE with NAME a parameter "
                             f"({', '.join(Parameters.names())})")
        try:
            where.append((name.strip(), float(value)))
        except ValueError:
            raise UsageError(f"--where {text}: {value!r} is not a number") from None
    if args.limit is not None and not 1 <= args.limit <= MAX_LIMIT:
        raise UsageError(f"--limit {args.limit}: must be from 1 to {MAX_LIMIT}")
    return Query(protocol=args.protocol, model=args.model, operator=args.operator,
                 since=args.since, until=args.until, verdict=args.verdict, where=tuple(where),
                 limit=args.limit)


def _run_query(args: argparse.Namespace) -> RunQuery:
    from app.catalogue.rows import RunQuery

    for name, flag in NOT_FOR_RUNS:
        if getattr(args, name):
            raise UsageError(f"{flag} does not apply to --runs (filters of a run: --protocol, "
                             "--operator, --since, --until, --limit; output: a table, --json "
                             "or --paths)")
    if args.limit is not None and not 1 <= args.limit <= MAX_LIMIT:
        raise UsageError(f"--limit {args.limit}: must be from 1 to {MAX_LIMIT}")
    return RunQuery(protocol=args.protocol, operator=args.operator, since=args.since,
                    until=args.until, limit=args.limit)


def run(args: argparse.Namespace) -> int:
    from app.catalogue.hook import catalogue_path
    from app.catalogue.store import Catalogue, CatalogueError

    if args.null and not args.paths:
        raise UsageError("--null goes with --paths (it ends each path with NUL)")
    path = catalogue_path(args.catalog)
    try:
        if args.rebuild is not None or args.sync:
            return _scan(args, path)
        if args.runs:
            run_query = _run_query(args)
            with Catalogue.open(path, create=False) as catalogue:
                runs = catalogue.runs(run_query)
            _print_runs(args, runs)
            return EXIT_OK
        query = _query(args)
        with Catalogue.open(path, create=False) as catalogue:
            rows = catalogue.recordings(query)
    except CatalogueError as err:
        print(f"cdpr-bench history: {err}", file=sys.stderr)
        return EXIT_FAILED
    _print(args, rows)
    return EXIT_OK


def _scan(args: argparse.Namespace, path: Path) -> int:
    from app.catalogue.rebuild import CHUNK_FILES, rebuild, sync
    from app.cli.terminal import CountProgress

    bar = CountProgress("files", force=args.progress)
    where = executor_choice(args)
    try:
        if args.sync:
            result = sync(path, where, progress=bar)
        else:
            result = rebuild(path, args.rebuild, where, progress=bar)
    except KeyboardInterrupt:  # Ctrl-C or a termination signal (app.cli.main's handler)
        bar.finish()
        again = "--sync" if args.sync else "--rebuild"
        print(f"cdpr-bench history: interrupted: {path} keeps every row stored before the "
              f"stop (each chunk of {CHUNK_FILES} files is stored whole, never half); {again} "
              "again indexes the rest", file=sys.stderr)
        return EXIT_ABORTED
    bar.finish()
    _report(path, result, args.sync)
    return EXIT_FAILED if result.unindexed else EXIT_OK


def _report(path: Path, result: ScanResult, synced: bool) -> None:
    if result.damaged_moved_to is not None:
        print(f"the damaged catalogue was moved to {result.damaged_moved_to}; a new one was "
              "made", file=sys.stderr)
    for bad in result.unindexed:
        print(f"not indexed: {bad.path}: {bad.verdict}", file=sys.stderr)
    rate = result.indexed / result.seconds if result.seconds > 0 else 0.0
    dropped = f"{result.dropped} dropped (gone or changed), " if synced else ""
    print(f"{path}: {dropped}{result.indexed} recordings indexed ({rate:.0f} files/s), "
          f"{result.runs} runs, {len(result.unindexed)} files not indexed")


def _row_dict(row: RecordingRow) -> dict[str, object]:
    out = {name: getattr(row, name) for name in FIELDS}
    for name in ("adjustments", "hardware"):  # JSON text; as stored if it does not parse
        try:
            out[name] = json.loads(getattr(row, name))
        except ValueError:
            out[name] = getattr(row, name)
    out["parameters"] = row.parameters
    return out


def _print(args: argparse.Namespace, rows: list[RecordingRow]) -> None:
    if args.json:
        print(json.dumps([_row_dict(r) for r in rows], indent=2, ensure_ascii=False))
    elif args.paths:
        _print_paths(args, [row.path for row in rows], "recording")
    elif args.csv:
        names = sorted({n for r in rows for n in r.parameters})
        writer = csv.writer(sys.stdout, lineterminator="\n")
        writer.writerow([*FIELDS, *names])
        for r in rows:
            writer.writerow([*(getattr(r, f) for f in FIELDS),
                             *(r.parameters.get(n, "") for n in names)])
    else:
        print("  ".join(f"{title:<{width}}" for title, width in TABLE) + "  path")
        for r in rows:
            settling = f"{r.settling_time_s:.2f} s" if r.settling_time_s is not None else "-"
            cells = (r.start_time[:19].replace("T", " "), r.protocol or "-", r.model or "-",
                     r.verdict or r.kind, settling, r.operator or "-")
            print("  ".join(f"{c:<{w}}" for c, (_, w) in zip(cells, TABLE, strict=True))
                  + f"  {r.path}")
        print(f"{len(rows)} recording{'s' if len(rows) != 1 else ''}")


def _print_paths(args: argparse.Namespace, paths: list[str], kind: str) -> None:
    """The paths that still exist, for another command to read; the gone ones counted."""
    present = [p for p in paths if os.path.exists(p)]
    end = "\0" if args.null else "\n"
    sys.stdout.write("".join(p + end for p in present))
    gone = len(paths) - len(present)
    if gone:
        print(f"cdpr-bench history: {gone} {kind}{'s' if gone != 1 else ''} of the catalogue "
              "no longer on disk, not printed (history --sync drops their rows)",
              file=sys.stderr)


def _print_runs(args: argparse.Namespace, runs: list[RunRow]) -> None:
    if args.json:
        print(json.dumps([{name: getattr(r, name) for name in RUN_FIELDS} for r in runs],
                         indent=2, ensure_ascii=False))
    elif args.paths:
        _print_paths(args, [r.folder for r in runs], "run folder")
    else:
        print("  ".join(f"{title:<{width}}" for title, width in RUN_TABLE) + "  folder")
        for r in runs:
            cells = (r.started[:19].replace("T", " "), r.protocols or "-", r.status,
                     "pass" if r.all_passed else "fail", str(r.recordings), r.operator or "-")
            print("  ".join(f"{c:<{w}}" for c, (_, w) in zip(cells, RUN_TABLE, strict=True))
                  + f"  {r.folder}")
        print(f"{len(runs)} run{'s' if len(runs) != 1 else ''}")
