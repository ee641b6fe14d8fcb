"""``cdpr-bench import``: a decay recorded by other software (CSV, TDMS) as a normal recording."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from analysis import Model, ParameterError, Parameters
from app.cli.catalog_option import add_catalog_option, catalogue_writer
from app.cli.option_types import output_path
from app.errors import EXIT_OK, UsageError
from app.outputs import RECORDING_FORMATS, check_new_file

UNITS = {"m": 1.0, "mm": 1e-3}
"""``--units``: metres per unit of the source's z values."""
TIME_UNITS = {"s": 1.0, "ms": 1e-3}
"""``--time-units``: seconds per unit of the source's time values."""


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "import",
        help="turn a CSV or TDMS decay record into a cdpr-bench recording",
        description=(
            "Convert a free-decay record made by other software into a recording that "
            "validate, analyze and identify accept, marked as imported. CSV: a header row with "
            "time_s and z1_m, optionally z2_m and tension_1_N..tension_4_N, uniformly sampled "
            "(judged against the digits time_s is printed with; any start, an epoch time too), "
            "SI units (or --units mm, --time-units ms), z already about the rest position. TDMS: "
            "name the channels with --map; they must share one wf_increment. --rate sets the "
            "time base instead. The release is the first sample of the largest |z1| "
            "unless --release-time is given. A record the bench cannot have produced (beyond a "
            "channel's range in the channel map, a release beyond 0.15 m, a rest position "
            "farther from 0 than the release, a constant channel, a rate below the model's "
            "Nyquist rate) is refused with the likely cause."
        ),
        epilog="example: cdpr-bench import bench.csv --model tmd --set k_a=10 --out bench.h5",
    )
    p.add_argument("source", type=Path, metavar="FILE.csv|FILE.tdms")
    p.add_argument("--model", required=True, choices=[m.value for m in Model],
                   help="configuration the record was made with")
    p.add_argument("--set", dest="assignments", action="append", default=[],
                   metavar="NAME=VALUE", help="a parameter of that configuration (SI); repeatable")
    p.add_argument("--map", dest="mapping", action="append", default=[],
                   metavar="CHANNEL=GROUP/NAME",
                   help="TDMS: which TDMS channel is z1, z2, tension_1..4 (values in m and N)")
    p.add_argument("--units", choices=list(UNITS), default="m",
                   help="unit of z1 and z2 in the source (default m)")
    p.add_argument("--time-units", choices=list(TIME_UNITS), default="s",
                   help="unit of the source's time column (default s)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="sample rate of the source, overriding its time column or TDMS "
                        "wf_increment (time_s may then be left out)")
    p.add_argument("--release-time", type=float, default=None, metavar="S",
                   help="time of the release in the source's time base")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map whose ranges the record must fit (default daq/bench.toml)")
    p.add_argument("--out", type=output_path, required=True, metavar="FILE.h5",
                   help="recording to create (an existing file is never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_catalog_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from daq.calibration import load_bench
    from daq.errors import ConfigurationError

    model = Model(args.model)
    try:
        params = Parameters().with_assignments(args.assignments)
        bench = load_bench(args.bench)
    except (ParameterError, ConfigurationError) as err:
        raise UsageError(str(err)) from err
    check_new_file(args.out, "--out", RECORDING_FORMATS)
    if args.release_time is not None and not math.isfinite(args.release_time):
        raise UsageError(f"--release-time {args.release_time}: must be a finite time")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise UsageError(f"--rate {args.rate:g}: must be a positive, finite rate in Hz")
    from app.import_record import import_record

    done = import_record(args.source, args.out, model, params, bench, mapping=args.mapping,
                         length_scale=UNITS[args.units],
                         time_scale=TIME_UNITS[args.time_units],
                          release_time=args.release_time, rate_hz=args.rate,
                          catalogue=catalogue_writer(args))
    if args.json:
        print(json.dumps({"path": str(done.path), "samples": done.samples,
                          "rate_hz": done.rate_hz, "release_index": done.release_index,
                          "channels": done.channels, "model": done.model.value}, indent=2))
    else:
        print(f"imported {done.samples} samples at {done.rate_hz:g} Hz "
              f"({', '.join(done.channels)}) into {done.path}, release at sample "
              f"{done.release_index}")
    return EXIT_OK
