"""``cdpr-bench run``: release tests per protocol, one recording each, a verdict and a report."""

from __future__ import annotations

import argparse
import contextlib
import datetime as dt
import json
import sys
from pathlib import Path

from app.backend_options import (
    ShuntCheckError,
    add_backend_arguments,
    before_ni_run,
)
from app.errors import EXIT_ABORTED, EXIT_FAILED, EXIT_OK, UsageError, non_negative_int
from app.protocol import Protocol, ProtocolError, load_protocol
from app.release_tests import BenchChoice, backend_factory, run_and_report
from app.report import summary_dict
from app.runner import (
    MAX_NOTE_CHARS,
    ProtocolRunner,
    RunnerProgress,
    RunnerStage,
    Verdict,
    check_operator,
)
from app.terminal import ProgressLine, run_with_signals
from daq.channels import load_channel_map
from daq.errors import ConfigurationError
from daq.run_log import RunLog
from daq.simulated import parse_speed


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "run",
        help="run release tests per protocol and write a report",
        description=(
            "Run each protocol's repetitions: zero, wait for the release, record until settled "
            "plus a margin (or the maximum duration), analyse against the simulation of the "
            "protocol's parameters, judge by its acceptance criterion. One HDF5 recording per "
            "repetition, summary.json and report.md (with plots) in --out. Exit code 0 when "
            "every repetition passes, 1 when one does not, 2 for bad input, 130 when stopped."
        ),
        epilog="example: cdpr-bench run protocols/tmd.toml --simulated-hardware --speed max",
    )
    p.add_argument("protocols", nargs="+", type=Path, metavar="PROTOCOL.toml")
    add_backend_arguments(p)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="folder for recordings and report (new or empty; default out/run-TIME)")
    p.add_argument("--speed", default="max", metavar="realtime|max|FACTOR",
                   help="pace of the simulated bench (default max)")
    p.add_argument("--seed", type=non_negative_int, default=1,
                   help="seed of the simulated noise; repetition k uses seed + k (default 1)")
    p.add_argument("--set", dest="assignments", action="append", default=[],
                   metavar="NAME=VALUE", help="change an adjustable parameter of the protocols")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map (default: the repository's daq/bench.toml)")
    p.add_argument("--operator", default="", metavar="NAME",
                   help="who runs the tests (saved in every recording and in the report)")
    p.add_argument("--note", default="", metavar="TEXT",
                   help=f"a note on the run, at most {MAX_NOTE_CHARS} characters (saved likewise)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=run)


def _out_dir(args: argparse.Namespace) -> Path:
    if args.out is None:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        return Path("out") / f"run-{stamp}"
    return args.out


def run(args: argparse.Namespace) -> int:
    try:
        protocols: list[Protocol] = [
            load_protocol(path).with_adjustments(args.assignments) for path in args.protocols
        ]
        speed = parse_speed(args.speed)
        channels = load_channel_map(args.bench)
        check_operator(args.operator, args.note)
    except (ProtocolError, ValueError, ConfigurationError) as err:
        raise UsageError(str(err)) from err
    names = [p.name for p in protocols]
    if len(set(names)) != len(names):
        raise UsageError("the same protocol name appears twice; its recordings would collide")
    out = _out_dir(args)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UsageError(f"--out {out}: exists and is not an empty folder (nothing overwritten)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out {out}: cannot create it: {err}") from err
    with RunLog(out) as run_log:
        return _run(args, protocols, speed, channels, out, run_log)


def _run(args: argparse.Namespace, protocols: list[Protocol], speed: float, channels,
         out: Path, run_log: RunLog) -> int:
    shunt = None
    if args.backend == "ni":
        try:
            shunt = before_ni_run(args, channels)
        except ShuntCheckError as err:
            print(f"cdpr-bench run: {err}; nothing recorded (log: {run_log.path})",
                  file=sys.stderr)
            return EXIT_FAILED

    backend = backend_factory(BenchChoice(
        args.backend, args.ni_grpc, speed, args.seed,
        allow_simulated_devices=args.allow_simulated_devices, self_test=args.self_test))

    line = ProgressLine()

    def show(p: RunnerProgress) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):  # the pipe went away: keep recording
            _show(p)

    def _show(p: RunnerProgress) -> None:
        line.prefix = f"[{p.protocol} {p.repetition}/{p.repetitions}] "
        if p.stage is RunnerStage.ACQUIRING and p.acquisition is not None:
            line(p.acquisition)
        elif p.stage is RunnerStage.REPETITION_DONE and p.result is not None and not args.json:
            line.finish()
            r = p.result
            when = f"settling {r.settling_time_s:.2f} s" if r.settling_time_s else "no settling"
            sim = (f" (simulated {r.simulated_settling_time_s:.2f} s)"
                   if r.simulated_settling_time_s else "")
            print(f"{p.protocol} {p.repetition}/{p.repetitions}: {r.verdict.value}, {when}{sim}"
                  f" -> {r.path}", flush=True)

    runner = ProtocolRunner(protocols, backend, channels, out, on_progress=show,
                            run_id=run_log.run_id, shunt_check=shunt,
                            operator=args.operator, note=args.note)
    (summary, report), signals = run_with_signals(lambda: run_and_report(runner),
                                                  runner.request_stop)
    line.finish()
    if args.json:
        print(json.dumps(summary_dict(summary, report), indent=2))
    else:
        print(f"report: {report}")
    if summary.aborted:
        print(f"cdpr-bench run: stopped ({', '.join(signals) or 'stop requested'}); the current "
              f"recording is saved as aborted, the report says so: {report} (log: "
              f"{run_log.path})", file=sys.stderr)
        return EXIT_ABORTED
    if any(r.verdict is Verdict.ERROR for p in summary.protocols for r in p.repetitions):
        print(f"cdpr-bench run: a recording failed, see {report} (log: {run_log.path})",
              file=sys.stderr)
    return EXIT_OK if summary.all_passed else EXIT_FAILED
