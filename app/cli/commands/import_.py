"""``cdpr-bench import``: a decay recorded by other software (CSV, TDMS) as a normal recording."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

try:  # optional: pip install 'cdpr-bench[tdms]'
    from nptdms import TdmsFile
except ImportError:  # pragma: no cover
    TdmsFile = None

from analysis import Model, ParameterError, Parameters
from app import __version__
from app.cli.option_types import output_path
from app.errors import EXIT_OK, UsageError
from app.outputs import RECORDING_FORMATS, check_new_file
from app.plausibility import check_record
from daq.backend import Block, DeviceInfo
from daq.channels import ChannelKind, ChannelMap, ChannelSpec, load_channel_map
from daq.errors import ConfigurationError, RecordingError
from daq.recording import Event, RecordingWriter, RunMetadata, RunStatus

CSV_COLUMNS = {"z1_m": "z1", "z2_m": "z2",
               **{f"tension_{i}_N": f"tension_{i}" for i in range(1, 5)}}
UNIFORM_TOLERANCE = 1e-6  # relative spread of the sample interval accepted as uniform
MIN_SAMPLES = 10
UNITS = {"m": 1.0, "mm": 1e-3}
TIME_UNITS = {"s": 1.0, "ms": 1e-3}


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "import",
        help="turn a CSV or TDMS decay record into a cdpr-bench recording",
        description=(
            "Convert a free-decay record made by other software into a recording that "
            "validate, analyze and identify accept, marked as imported. CSV: a header row with "
            "time_s and z1_m, optionally z2_m and tension_1_N..tension_4_N, uniformly sampled, "
            "SI units (or --units mm, --time-units ms), z already about the rest position. TDMS: "
            "name the channels with --map. The release is the first sample of the largest |z1| "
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
    p.add_argument("--release-time", type=float, default=None, metavar="S",
                   help="time of the release in the source's time base")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map whose ranges the record must fit (default daq/bench.toml)")
    p.add_argument("--out", type=output_path, required=True, metavar="FILE.h5",
                   help="recording to create (an existing file is never overwritten)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def read_csv(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time s, channel name -> values) from a CSV with the documented header."""
    try:
        table = pd.read_csv(path, keep_default_na=False)  # 'nan' in a cell is named as written
    except (OSError, ValueError, pd.errors.ParserError) as err:
        raise UsageError(f"{path}: cannot be read as CSV: {str(err).splitlines()[0]}") from None
    unknown = [c for c in table.columns if c != "time_s" and c not in CSV_COLUMNS]
    if unknown:
        raise UsageError(f"{path}: unknown column {unknown[0]!r} (allowed: time_s, "
                         f"{', '.join(CSV_COLUMNS)})")
    for required in ("time_s", "z1_m"):
        if required not in table.columns:
            raise UsageError(f"{path}: missing column {required!r}")
    values = {}
    for column in table.columns:
        numbers = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(numbers))
        if bad.size:
            cell = table[column].iloc[bad[0]]
            what = "an empty cell" if not str(cell).strip() else repr(str(cell))
            raise UsageError(f"{path}: column {column!r} row {bad[0] + 2}: {what} is not a "
                             "finite number")
        values[column] = numbers
    time = values.pop("time_s")
    return time, {CSV_COLUMNS[c]: v for c, v in values.items()}


def read_tdms(path: Path, mapping: list[str]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(time s, channel -> values) from a TDMS file, channels named by ``--map``."""
    if TdmsFile is None:
        raise UsageError("reading TDMS needs npTDMS: pip install 'cdpr-bench[tdms]'")
    if not mapping:
        raise UsageError("TDMS import needs --map z1=GROUP/NAME (and z2, tension_1..4 if any)")
    try:
        tdms = TdmsFile.read(path)
    except Exception as err:
        raise UsageError(f"{path}: cannot be read as TDMS: {err}") from None
    channels, interval = {}, None
    for text in mapping:
        name, _, source = text.partition("=")
        if name not in CSV_COLUMNS.values():
            known = ", ".join(CSV_COLUMNS.values())
            raise UsageError(f"--map {text}: {name!r} is not one of {known}")
        group, _, channel = source.partition("/")
        try:
            tdms_channel = tdms[group][channel]
        except KeyError:
            raise UsageError(f"{path}: no TDMS channel {source!r}") from None
        try:
            channels[name] = np.asarray(tdms_channel[:], dtype=float)
        except (TypeError, ValueError):
            raise UsageError(f"{path}: TDMS channel {source!r} does not hold numbers") from None
        increment = tdms_channel.properties.get("wf_increment")
        if increment is None:
            raise UsageError(f"{path}: channel {source!r} has no wf_increment (sample interval)")
        interval = float(increment)
    if "z1" not in channels:
        raise UsageError("--map must name z1")
    sizes = {name: v.size for name, v in channels.items()}
    if len(set(sizes.values())) > 1:
        raise UsageError(f"{path}: the mapped TDMS channels differ in length: "
                         + ", ".join(f"{name} has {n} samples" for name, n in sizes.items()))
    n = channels["z1"].size
    return np.arange(n) * interval, channels


def run(args: argparse.Namespace) -> int:
    model = Model(args.model)
    try:
        params = Parameters().with_assignments(args.assignments)
        bench = load_channel_map(args.bench)
    except (ParameterError, ConfigurationError) as err:
        raise UsageError(str(err)) from err
    check_new_file(args.out, "--out", RECORDING_FORMATS)
    if args.release_time is not None and not math.isfinite(args.release_time):
        raise UsageError(f"--release-time {args.release_time}: must be a finite time")
    if not args.source.is_file():
        raise UsageError(f"{args.source}: no such file")
    if args.source.suffix.lower() == ".tdms":
        time, channels = read_tdms(args.source, args.mapping)
    else:
        time, channels = read_csv(args.source)
    if time.size < MIN_SAMPLES:
        raise UsageError(f"{args.source}: {time.size} sample{'' if time.size == 1 else 's'}, "
                         f"at least {MIN_SAMPLES} needed")
    time = time * TIME_UNITS[args.time_units]
    channels = {name: v * (UNITS[args.units] if name.startswith("z") else 1.0)
                for name, v in channels.items()}
    steps = np.diff(time)
    dt = float(np.mean(steps))
    if dt <= 0 or np.max(np.abs(steps - dt)) > UNIFORM_TOLERANCE * dt + 1e-12:
        raise UsageError(f"{args.source}: time_s is not uniformly sampled "
                         f"(intervals from {steps.min():g} to {steps.max():g} s)")
    if "z2" in channels and not model.has_damper:
        raise UsageError("a z2 column needs a damper: --model tmd or etmd")
    z1 = channels["z1"]
    if args.release_time is None:
        release = int(np.argmax(np.abs(z1)))  # first sample of the largest |z1|
    else:
        release = round((args.release_time * TIME_UNITS[args.time_units] - time[0]) / dt)
        if not 0 <= release < time.size - 1:
            raise UsageError(f"--release-time {args.release_time:g}: outside the record "
                             f"({time[0]:g} to {time[-1]:g} s)")
    check_record(str(args.source), time, channels, release, model, params, bench)
    names = [n for n in ("z1", "z2", "tension_1", "tension_2", "tension_3", "tension_4")
             if n in channels]
    specs = []
    for name in names:
        values = channels[name]
        laser = name.startswith("z")
        span = float(np.max(np.abs(values))) or 1.0
        specs.append(ChannelSpec(
            name=name, kind=ChannelKind.LASER if laser else ChannelKind.LOAD_CELL,
            physical_channel=f"imported/{name}", units="m" if laser else "N",
            minimum=-2 * span, maximum=2 * span, resolution=1e-9, zero=False,
            description=f"imported from {args.source.name}",
        ))
    channel_map = ChannelMap(tuple(specs), 1.0 / dt, "imported", str(args.source))
    meta = RunMetadata(
        software_version=__version__,
        device=DeviceInfo(backend="imported", synchronisation="as recorded by the source"),
        model=model, parameters=params, title=f"imported {model.value} decay",
        imported_from=str(args.source.resolve()),
        settings={"source": str(args.source), "source_time_of_first_sample_s": float(time[0])},
    )
    try:
        with RecordingWriter.create(args.out, channel_map, meta) as writer:
            writer.append(Block(0, np.vstack([channels[n] for n in names])))
            writer.set_zero_offsets(dict.fromkeys(names, 0.0))
            writer.add_event(Event(0, "imported", f"from {args.source.name}"))
            writer.set_release(release)
            writer.close(RunStatus.COMPLETE, "imported")
    except RecordingError as err:
        raise UsageError(str(err)) from err
    summary = {"path": str(args.out), "samples": int(time.size), "rate_hz": 1.0 / dt,
               "release_index": release, "channels": names, "model": model.value}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"imported {time.size} samples at {1 / dt:g} Hz ({', '.join(names)}) into "
              f"{args.out}, release at sample {release}")
    return EXIT_OK
