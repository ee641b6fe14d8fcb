"""``cdpr-bench record``: one release test into one HDF5 file."""

from __future__ import annotations

import argparse
import json
import math
import secrets
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from analysis import Model, ParameterError, Parameters
from app.cli.backend_options import add_backend_arguments, bench_choice, speed_flag
from app.cli.catalog_option import add_catalog_option, catalogue_writer
from app.cli.option_types import output_path, seed_number
from app.cli.terminal import ProgressLine, run_with_signals, warn
from app.errors import EXIT_ABORTED, EXIT_FAILED, EXIT_OK, UsageError
from app.limits import MAX_RELEASE_TIMEOUT_S
from app.outputs import RECORDING_FORMATS, check_new_file
from daq.backend import SyncMode
from daq.limits import MAX_DURATION_S
from daq.variability import MAX_REPETITION

if TYPE_CHECKING:
    from app.release_record import ReleaseRecording
    from daq.acquisition import AcquisitionSettings
    from daq.run_log import RunLog
    from daq.simulated import Fault
    from daq.variability import BenchTruth


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "record",
        help="record one release test into an HDF5 file",
        description=(
            "Record one release test: zero the sensors, wait for the operator to displace and "
            "release the end effector, record the free decay. On the simulated bench the "
            "operator holds briefly and releases by itself. Ctrl-C or SIGTERM saves the run "
            "as aborted."
        ),
        epilog=(
            "faults (simulated bench): device_lost@S, stall@S (reader stalls until the buffer "
            "overflows), laser_range@S (z1 laser loses its target), no_release@S (the operator "
            "never lets go; S is the release timeout).  example: cdpr-bench record "
            "--simulated-hardware --model tmd --speed max --out run1.h5"
        ),
    )
    add_backend_arguments(p)
    p.add_argument("--sync", choices=[m.value for m in SyncMode], default="sample_clock",
                   help="NI backend: share the 4330's sample clock or only its start trigger")
    p.add_argument("--null-bridges", action="store_true",
                   help="NI backend: null the load cells' bridge offsets before the run (only "
                        "with the cables unloaded: it zeroes whatever tension is present)")
    p.add_argument("--model", choices=[m.value for m in Model], default="tmd",
                   help="configuration of the bench (the simulated one runs it; default tmd)")
    p.add_argument("--set", dest="assignments", action="append", default=[],
                   metavar="NAME=VALUE", help="change one model parameter (SI); repeatable")
    p.add_argument("--duration", type=float, default=1200.0, metavar="S",
                   help=f"decay recorded after the release, s, at most {MAX_DURATION_S:g} "
                        "(default 1200)")
    p.add_argument("--stop-when-settled", type=float, default=None, metavar="MARGIN_S",
                   help="stop once z1 has stayed in the band for MARGIN_S seconds")
    p.add_argument("--band", type=float, default=0.05, metavar="FRAC",
                   help="settling band as a fraction of the release displacement (default 0.05)")
    p.add_argument("--speed", default="realtime", metavar="realtime|max|FACTOR",
                   help="pace of the simulated bench, FACTOR >= 0.01 (default realtime)")
    p.add_argument("--hold", type=float, default=2.0, metavar="S",
                   help="how long the simulated operator holds before releasing (default 2)")
    p.add_argument("--release-timeout", type=float, default=120.0, metavar="S",
                   help="fail when no release happened this long after the start, s, at most "
                        f"{MAX_RELEASE_TIMEOUT_S:g} (default 120)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@SECONDS",
                   help="inject a fault on the simulated bench; repeatable")
    p.add_argument("--seed", type=seed_number, default=None,
                   help="seed of the simulated noise and of the bench variability (an integer "
                        ">= 0; without it the variability's seed is drawn and recorded)")
    p.add_argument("--repetition", type=int, default=1, metavar="K",
                   help="with --bench-variability: which repetition of a series to draw "
                        f"(1..{MAX_REPETITION}, default 1)")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map (default: the repository's daq/bench.toml)")
    p.add_argument("--out", type=output_path, required=True, metavar="FILE.h5",
                   help="recording to create, .h5 (an existing file is never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    add_catalog_option(p)
    p.set_defaults(run=run)


def _check_times(args: argparse.Namespace, faults: list[Fault]) -> float:
    """Every duration flag checked and named; returns the release timeout (s)."""
    from app.decay import MIN_TAIL_S
    from daq.simulated import FaultKind, Operator

    timeout = args.release_timeout
    if not (math.isfinite(timeout) and 0 < timeout <= MAX_RELEASE_TIMEOUT_S):
        raise UsageError(f"--release-timeout {timeout:g}: must be in (0, "
                         f"{MAX_RELEASE_TIMEOUT_S:g}] s")
    for fault in faults:
        if fault.kind is FaultKind.NO_RELEASE:
            if not 0 < fault.at_s <= MAX_RELEASE_TIMEOUT_S:
                raise UsageError(f"--fault no_release@{fault.at_s:g}: the time is the release "
                                 f"timeout, must be in (0, {MAX_RELEASE_TIMEOUT_S:g}] s")
            timeout = fault.at_s
    end = timeout + args.duration if math.isfinite(args.duration) else math.inf
    for fault in faults:
        if fault.kind is not FaultKind.NO_RELEASE and fault.at_s > end:
            raise UsageError(f"--fault {fault.kind.value}@{fault.at_s:g}: after the end of the "
                             f"run ({end:g} s at most: release timeout + --duration)")
    if not 0.0 < args.band < 1.0:
        raise UsageError(f"--band {args.band:g}: must be a fraction in (0, 1)")
    if not (math.isfinite(args.hold) and args.hold >= 0):
        raise UsageError(f"--hold {args.hold:g}: must be >= 0 s")
    lets_go = Operator(hold_s=args.hold).release_s
    if args.backend != "ni" and timeout == args.release_timeout and lets_go >= timeout:
        raise UsageError(f"--hold {args.hold:g}: the simulated operator lets go {lets_go:g} s "
                         f"after the start, not before --release-timeout {timeout:g} s: the run "
                         "could never pass")
    if not (math.isfinite(args.duration) and 0 < args.duration <= MAX_DURATION_S):
        raise UsageError(f"--duration {args.duration:g}: must be in (0, {MAX_DURATION_S:g}] s")
    margin = args.stop_when_settled
    if margin is not None and not (math.isfinite(margin) and MIN_TAIL_S <= margin
                                   < args.duration):
        raise UsageError(f"--stop-when-settled {margin:g}: the margin must be at least "
                         f"{MIN_TAIL_S:g} s (what the analysis needs to call a run settled) and "
                         f"shorter than --duration {args.duration:g}")
    return timeout


def _settings(args: argparse.Namespace, timeout: float) -> AcquisitionSettings:
    from daq.acquisition import AcquisitionSettings

    return AcquisitionSettings(
        max_duration_s=args.duration,
        release_timeout_s=timeout,
        stop_when_settled=args.stop_when_settled is not None,
        settle_margin_s=30.0 if args.stop_when_settled is None else args.stop_when_settled,
        settle_band=args.band,
    )


def _truth(args: argparse.Namespace, params: Parameters) -> BenchTruth | None:
    """This run's draw of --bench-variability (None for none), seeded by --seed or a fresh,
    recorded seed."""
    from daq.simulated import Operator
    from daq.variability import parse_variability

    if not 1 <= args.repetition <= MAX_REPETITION:
        raise UsageError(f"--repetition {args.repetition}: must be in [1, {MAX_REPETITION}]")
    if args.bench_variability is None:
        return None
    scatter = parse_variability(args.bench_variability)
    if scatter.is_none:
        return None
    seed = args.seed if args.seed is not None else secrets.randbelow(2**31)
    return scatter.draw(params, Operator().displacement_m, args.hold, seed=seed,
                        repetition=args.repetition)


def run(args: argparse.Namespace) -> int:
    from app.release_record import RecordRequest, ReleaseRecording
    from daq.calibration import load_bench
    from daq.errors import ConfigurationError
    from daq.run_log import RunLog
    from daq.simulated import Fault

    model = Model(args.model)
    try:
        params = Parameters().with_assignments(args.assignments)
        channels = load_bench(args.bench)
    except (ParameterError, ConfigurationError) as err:
        raise UsageError(str(err)) from err
    try:
        faults = [Fault.parse(text) for text in args.fault]
    except ValueError as err:
        raise UsageError(f"--{err}") from None
    if not model.has_damper:
        channels = channels.without("z2")
    check_new_file(args.out, "--out", RECORDING_FORMATS)
    settings = _settings(args, _check_times(args, faults))
    speed = speed_flag(args.speed)
    try:
        truth = _truth(args, params)
    except ValueError as err:
        raise UsageError(str(err)) from err
    if args.backend == "ni" and (faults or truth is not None):
        raise UsageError("--fault and --bench-variability are for the simulated bench only")

    run_log = RunLog(args.out.parent)
    try:
        run_log.open()
    except OSError as err:
        raise UsageError(f"cannot write the run log {run_log.path}: {err}") from err
    request = RecordRequest(
        out=args.out, model=model, parameters=params, channels=channels, settings=settings,
        choice=bench_choice(args, speed=speed, faults=tuple(faults)), hold_s=args.hold,
        seed=args.seed, truth=truth, sync=SyncMode(args.sync), null_bridges=args.null_bridges,
        shunt_check=args.shunt_check, run_id=run_log.run_id, catalogue=catalogue_writer(args))
    progress = ProgressLine()
    try:
        return _record(args, ReleaseRecording(request, on_progress=progress), progress,
                       run_log)
    finally:
        run_log.close()


def _record(args: argparse.Namespace, recording: ReleaseRecording, progress: ProgressLine,
            run_log: RunLog) -> int:
    from app.run_setup import ShuntCheckError
    from daq.errors import DaqError
    from daq.recording import RunStatus

    if recording.calibration_warning:  # said, and kept in the run's log
        warn(recording.calibration_warning)
    try:
        outcome, signals = run_with_signals(recording.run, recording.request_stop)
    except ShuntCheckError as err:
        print(f"cdpr-bench record: {err}; nothing recorded (log: {run_log.path})",
              file=sys.stderr)
        return EXIT_FAILED
    except DaqError as err:  # the recording could not even be created
        raise UsageError(str(err)) from err
    finally:
        progress.finish()
    result = outcome.result
    if not result.path:  # the backend could not even be opened: no recording was made
        print(f"cdpr-bench record: {result.error}; no recording was made (log: "
              f"{run_log.path})", file=sys.stderr)
        return EXIT_FAILED
    settling = outcome.settling
    summary: dict[str, object] = {
        "path": str(args.out),
        "status": result.status.value,
        "stop_reason": result.stop_reason.value,
        "samples": result.samples,
        "release_index": result.release_index,
        "decay_samples": result.decay_samples,
        "signals": signals,
        "settling_time_s": settling.time_s if settling is not None and settling.settled
        else None,
        "band": args.band,
        "error": None,
        "run_id": run_log.run_id,
        "log": str(run_log.path),
        "bench_truth": outcome.bench_truth.as_json() if outcome.bench_truth else None,
    }
    if result.error is not None:
        e = result.error
        summary["error"] = {"kind": e.kind, "code": e.code, "message": e.message,
                            "sample_index": e.sample_index}

    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        when = summary["settling_time_s"]
        print(f"recording      {args.out} ({result.status.value}: {result.stop_reason.value})")
        print(f"samples        {result.samples} ({result.decay_samples} after the release)")
        if when is not None:
            print(f"settling time  {when:.2f} s (band ±{args.band:.0%}, measured)")
    if result.status is RunStatus.COMPLETE:
        return EXIT_OK
    if result.status is RunStatus.ABORTED:
        print(f"cdpr-bench record: aborted ({', '.join(signals) or 'stop requested'}) after "
              f"{result.samples} samples; saved in {args.out} as aborted", file=sys.stderr)
        return EXIT_ABORTED
    err = result.error
    where = f" at sample {err.sample_index}" if err and err.sample_index is not None else ""
    print(f"cdpr-bench record: failed{where}: {err}; the samples before it are saved in "
          f"{args.out} (log: {run_log.path})", file=sys.stderr)
    return EXIT_FAILED
