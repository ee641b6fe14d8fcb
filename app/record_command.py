"""``cdpr-bench record``: one release test into one HDF5 file."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from analysis import Model, ParameterError, Parameters
from app import __version__
from app.backend_options import (
    ShuntCheckError,
    add_backend_arguments,
    before_ni_run,
    ni_backend,
)
from app.decay import MIN_TAIL_S, measured_settling, recorded_decay
from app.errors import EXIT_ABORTED, EXIT_FAILED, EXIT_OK, UsageError, non_negative_int
from app.terminal import ProgressLine, run_with_signals
from daq.acquisition import MAX_DURATION_S, Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.errors import ConfigurationError, DaqError
from daq.ni import SyncMode
from daq.reader import open_recording
from daq.recording import RecordingWriter, RunMetadata, RunStatus
from daq.run_log import RunLog
from daq.simulated import Fault, FaultKind, Operator, SimulatedBench, parse_speed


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
                   help="decay recorded after the release, s (default 1200)")
    p.add_argument("--stop-when-settled", type=float, default=None, metavar="MARGIN_S",
                   help="stop once z1 has stayed in the band for MARGIN_S seconds")
    p.add_argument("--band", type=float, default=0.05, metavar="FRAC",
                   help="settling band as a fraction of the release displacement (default 0.05)")
    p.add_argument("--speed", default="realtime", metavar="realtime|max|FACTOR",
                   help="pace of the simulated bench (default realtime)")
    p.add_argument("--hold", type=float, default=2.0, metavar="S",
                   help="how long the simulated operator holds before releasing (default 2)")
    p.add_argument("--release-timeout", type=float, default=120.0, metavar="S",
                   help="fail when no release happened this long after the start (default 120)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@SECONDS",
                   help="inject a fault on the simulated bench; repeatable")
    p.add_argument("--seed", type=non_negative_int, default=None,
                   help="seed of the simulated noise (an integer >= 0)")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map (default: the repository's daq/bench.toml)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE.h5",
                   help="recording to create (an existing file is never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object at the end")
    p.set_defaults(run=run)


def _settings(args: argparse.Namespace, faults: list[Fault]) -> AcquisitionSettings:
    timeout = args.release_timeout
    for fault in faults:
        if fault.kind is FaultKind.NO_RELEASE:
            timeout = fault.at_s
    try:
        return AcquisitionSettings(
            max_duration_s=args.duration,
            release_timeout_s=timeout,
            stop_when_settled=args.stop_when_settled is not None,
            settle_margin_s=30.0 if args.stop_when_settled is None else args.stop_when_settled,
            settle_band=args.band,
        )
    except ValueError as err:
        raise UsageError(str(err)) from err


def run(args: argparse.Namespace) -> int:
    model = Model(args.model)
    try:
        params = Parameters().with_assignments(args.assignments)
        faults = [Fault.parse(text) for text in args.fault]
        speed = parse_speed(args.speed)
        channels = load_channel_map(args.bench)
    except (ParameterError, ValueError, ConfigurationError) as err:
        raise UsageError(str(err)) from err
    if not model.has_damper:
        channels = channels.without("z2")
    if args.out.exists():
        raise UsageError(f"{args.out} already exists: choose another --out (nothing overwritten)")
    if not args.out.parent.is_dir():
        raise UsageError(f"--out {args.out}: folder {args.out.parent} does not exist")
    if not (math.isfinite(args.hold) and args.hold >= 0):
        raise UsageError(f"--hold {args.hold}: must be >= 0 s")
    if not 0 < args.duration <= MAX_DURATION_S:
        raise UsageError(f"--duration {args.duration:g}: must be in (0, {MAX_DURATION_S:g}] s")
    if args.stop_when_settled is not None and args.stop_when_settled < MIN_TAIL_S:
        raise UsageError(f"--stop-when-settled {args.stop_when_settled:g}: the margin must be at "
                         f"least {MIN_TAIL_S:g} s (what the analysis needs to call a run settled)")
    settings = _settings(args, faults)

    run_log = RunLog(args.out.parent)
    try:
        run_log.open()
    except OSError as err:
        raise UsageError(f"cannot write the run log {run_log.path}: {err}") from err
    try:
        return _record(args, model, params, faults, speed, channels, settings, run_log)
    finally:
        run_log.close()


def _record(args, model, params, faults, speed, channels, settings, run_log: RunLog) -> int:
    shunt = None
    if args.backend == "ni":
        if faults:
            raise UsageError("--fault is for the simulated bench only")
        try:
            shunt = before_ni_run(args, channels)
        except ShuntCheckError as err:
            print(f"cdpr-bench record: {err}; nothing recorded (log: {run_log.path})",
                  file=sys.stderr)
            return EXIT_FAILED
        backend = ni_backend(args, sync=SyncMode(args.sync),
                             null_bridge_offsets=args.null_bridges)
    else:
        backend = SimulatedBench(model, params, operator=Operator(hold_s=args.hold),
                                 faults=faults, speed=speed, seed=args.seed,
                                 block_size=1000 if math.isinf(speed) else 50,
                                 decay_s=args.duration + 60.0)

    def writer(device):
        meta = RunMetadata(
            software_version=__version__, device=device, model=model, parameters=params,
            title=f"{model.value} release test", settings=settings.as_dict(),
            run_id=run_log.run_id, shunt_check=shunt,
        )
        return RecordingWriter.create(args.out, channels, meta)

    progress = ProgressLine()
    acquisition = Acquisition(backend, channels, writer, settings, on_progress=progress)
    try:
        result, signals = run_with_signals(acquisition.run, acquisition.request_stop)
        progress.finish()
    except DaqError as err:  # the recording could not even be created
        raise UsageError(str(err)) from err

    if not result.path:  # the backend could not even be opened: no recording was made
        print(f"cdpr-bench record: {result.error}; no recording was made (log: "
              f"{run_log.path})", file=sys.stderr)
        return EXIT_FAILED
    summary: dict[str, object] = {
        "path": str(args.out),
        "status": result.status.value,
        "stop_reason": result.stop_reason.value,
        "samples": result.samples,
        "release_index": result.release_index,
        "decay_samples": result.decay_samples,
        "signals": signals,
        "settling_time_s": None,
        "band": args.band,
        "error": None,
        "run_id": run_log.run_id,
        "log": str(run_log.path),
    }
    if result.error is not None:
        e = result.error
        summary["error"] = {"kind": e.kind, "code": e.code, "message": e.message,
                            "sample_index": e.sample_index}
    with open_recording(result.path) as rec:
        decay = recorded_decay(rec)
        if decay is not None:
            settling = measured_settling(decay, args.band)
            summary["settling_time_s"] = settling.time_s if settling.settled else None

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
