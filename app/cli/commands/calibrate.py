"""``cdpr-bench calibrate``: load-cell tare, laser two-point scale, shunt check, status.

A thin shell over ``daq.calibration`` (the GUI's calibration panel calls the same functions):
it takes the bench's lease and checks the hardware's identity (``NiBackend.check_identity``),
then prompts the operator (a bench in use is refused before any prompt), measures through the
NI backend, prints the numbers and writes them into the bench file (``--bench``) with their
date, the previous values kept in its history and the previous file kept as a backup.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from daq import calibration
from daq.calibration_age import calibration_status
from daq.channels import ChannelKind, ChannelMap
from daq.errors import ConfigurationError, DaqError

if TYPE_CHECKING:
    from daq.ni import NiBackend

MAX_POSITION_MM = 1000.0


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "calibrate",
        help="tare the load cells, calibrate a laser, check the bridges with the shunt",
        description=(
            "Calibrate the bench's sensors through the NI backend and write the new values, "
            "with their date, into the bench file (--bench): the previous values stay in its "
            "[calibration] history and the previous file is kept as FILE.<time>.bak. Exit code "
            "0 on success, 1 when a measurement or a shunt check fails, 2 for bad input."
        ),
    )
    what = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    tare = what.add_parser(
        "tare", help="new zeros of the load cells, measured with the cables slack",
        description="Measure each load cell's bridge output (mV/V) with the cables slack and "
                    "make it the cell's zero, within the bench file's [tare] limits (shift from "
                    "the last tare's and the certificate's zero, drift over the window).")
    laser = what.add_parser(
        "laser", help="two-point calibration of a laser (target at two known positions)",
        description="Measure the laser's output with its target at two known positions and "
                    "compute the scale (slope, offset; a negative slope is an inverted "
                    "mounting). The command waits for Enter at each position.")
    laser.add_argument("channel", help="laser channel (z1 or z2)")
    laser.add_argument("--positions-mm", type=float, nargs=2, required=True,
                       metavar=("MM1", "MM2"),
                       help="the two known target positions, mm (e.g. -50 50)")
    shunt = what.add_parser(
        "shunt", help="check each bridge with the PXIe-4330's internal shunt resistor",
        description="Switch in each bridge's internal shunt resistor and compare the change "
                    "of its output, signed, with the certificate's shunt value or else the one "
                    "a balanced bridge of the nominal resistance gives with the module's "
                    "resistor as the driver reports it; pass/fail per bridge (a reversed "
                    "bridge is named). The result is added to the history.")
    shunt.add_argument("--tolerance", type=float, default=None, metavar="FRAC",
                       help="largest relative deviation that passes (default 0.02)")
    status = what.add_parser(
        "status", help="age of each channel's calibration and the recorded history",
        description="Print each channel's calibration, its age (the certificate's date "
                    "counted; a date in the future is not current), and the history; no "
                    "hardware.")
    for sub in (tare, laser, shunt, status):
        sub.add_argument("--bench", type=Path, required=True, metavar="FILE.toml",
                         help="the bench file to read and update (e.g. daq/bench.toml)")
        sub.add_argument("--json", action="store_true", help="print one JSON object")
    for sub in (tare, laser, shunt):
        sub.add_argument("--ni-grpc", metavar="HOST:PORT", default=None,
                         help="talk to an NI gRPC Device Server instead of the local driver")
        sub.add_argument("--seconds", type=float, default=None, metavar="S",
                         help="averaging time per measurement (default 2 for tare, 1 else)")
        sub.add_argument("--allow-simulated-devices", action="store_true",
                         help="accept devices simulated in NI MAX")
    for sub in (tare, shunt):
        sub.add_argument("--yes", action="store_true",
                         help="do not wait for Enter before measuring (cables already slack)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace, prompt: Callable[[str], str] | None = None) -> int:
    """The command; ``prompt`` asks the operator (default: ``input``)."""
    prompt = prompt if prompt is not None else input
    try:
        channels = calibration.load_bench(args.bench)
    except ConfigurationError as err:
        raise UsageError(str(err)) from err
    if args.what == "status":
        return _status(args, channels)
    seconds = args.seconds if args.seconds is not None else (2.0 if args.what == "tare" else 1.0)
    if not (math.isfinite(seconds) and 0 < seconds <= calibration.MAX_MEASURE_S):
        raise UsageError(f"--seconds {seconds:g}: must be in (0, {calibration.MAX_MEASURE_S:g}]")
    try:
        calibration.check_writable(args.bench)
    except ConfigurationError as err:
        raise UsageError(str(err)) from err
    positions = _laser_positions(args, channels) if args.what == "laser" else []
    tolerance = (args.tolerance if args.what == "shunt" and args.tolerance is not None
                 else calibration.DEFAULT_SHUNT_TOLERANCE)
    if not 0 < tolerance < 1:
        raise UsageError(f"--tolerance {tolerance:g}: must be in (0, 1)")
    backend = _backend(args)
    try:
        backend.check_identity(channels)  # the bench's lease and its hardware, before a prompt
        if args.what == "tare":
            _wait(args, prompt, "Slacken every cable (no load on the load cells), then press "
                                "Enter")
            result = calibration.tare(backend, channels, seconds)
        elif args.what == "laser":
            result = _laser(args.channel, positions, channels, backend, seconds, prompt)
        else:
            _wait(args, prompt, "Leave the cables as they are during the shunt check; press "
                                "Enter to start")
            result = calibration.shunt_check(backend, channels, seconds, tolerance=tolerance)
    except ValueError as err:
        raise UsageError(str(err)) from err
    except EOFError:
        skip = " (or pass --yes)" if args.what != "laser" else ""
        raise UsageError("no operator to press Enter: standard input is closed; run it at a "
                         f"terminal{skip}; nothing written") from None
    except DaqError as err:
        print(f"cdpr-bench calibrate {args.what}: {err}; nothing written", file=sys.stderr)
        return EXIT_FAILED
    finally:
        backend.close()
    try:
        saved = calibration.save(args.bench, result)
    except (ConfigurationError, OSError) as err:
        _print(args, result, None)
        print(f"cdpr-bench calibrate {args.what}: cannot update {args.bench}: {err}; the "
              "measured values are printed above: enter them by hand or measure again",
              file=sys.stderr)
        return EXIT_FAILED
    _print(args, result, saved)
    warning = _module_warning(args.bench, result)
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
    failed = isinstance(result, calibration.ShuntResult) and not result.passed
    return EXIT_FAILED if failed else EXIT_OK


def _module_warning(bench: Path, result: calibration.CalibrationResult) -> str:
    """The calibration warning of the channels measured, their modules' external calibration
    dates (as the driver reported them) counted ('' when all are current)."""
    if isinstance(result, calibration.TareResult):
        readings = [z.reading for z in result.zeros]
    elif isinstance(result, calibration.LaserCalibration):
        readings = [p.reading for p in result.points]
    else:
        readings = [c.on for c in result.checks]
    channels = calibration.load_bench(bench)
    dates = {channels[r.channel].device: r.module_calibrated for r in readings
             if r.module_calibrated}
    state = calibration_status(channels, module_dates=dates)
    return state.only({r.channel for r in readings}).warning()


def _backend(args: argparse.Namespace) -> NiBackend:
    from daq.ni import NiBackend

    return NiBackend(grpc_address=args.ni_grpc,
                     allow_simulated_devices=args.allow_simulated_devices)


def _wait(args: argparse.Namespace, prompt: Callable[[str], str], text: str) -> None:
    if not args.yes:
        prompt(f"{text} ")


def _laser_positions(args: argparse.Namespace, channels: ChannelMap) -> list[float]:
    """The two target positions (mm) of ``calibrate laser``, checked with its channel."""
    lasers = [c.name for c in channels.channels if c.kind is ChannelKind.LASER]
    if args.channel not in lasers:
        raise UsageError(f"{args.channel!r} is not a laser channel of {args.bench} "
                         f"(lasers: {', '.join(lasers)})")
    for mm in args.positions_mm:
        if not (math.isfinite(mm) and abs(mm) <= MAX_POSITION_MM):
            raise UsageError(f"--positions-mm {mm:g}: must be within ±{MAX_POSITION_MM:g} mm")
    return list(args.positions_mm)


def _laser(name: str, positions: list[float], channels: ChannelMap, backend: NiBackend,
           seconds: float, prompt: Callable[[str], str]) -> calibration.LaserCalibration:
    points = []
    for i, mm in enumerate(positions, start=1):
        prompt(f"Put the {name} target at {mm:+g} mm (position {i} of 2), then press Enter ")
        points.append(calibration.laser_point(backend, channels, name, mm * 1e-3, seconds))
    return calibration.laser_two_point(channels, name, points[0], points[1])


def _print(args: argparse.Namespace, result: calibration.CalibrationResult,
           saved: calibration.SavedCalibration | None) -> None:
    """The result, and where it was written (``saved`` None: not written)."""
    entries = [{"channel": e.channel, "method": e.method, "date": e.date, **e.values,
                "previous": e.previous} for e in calibration.history_entries(result)]
    if args.json:
        print(json.dumps({"bench": str(args.bench), "saved": saved is not None,
                          "backup": str(saved.backup) if saved is not None else None,
                          "entries": entries}, indent=2))
        return
    if isinstance(result, calibration.TareResult):
        print(f"tare {result.date}: zero (mV/V) per load cell, cables slack")
        for z in result.zeros:
            print(f"  {z.channel:10s} {z.zero_mv_per_v:+.6f} mV/V ± {z.reading.std:.6f} "
                  f"(was {z.previous_mv_per_v:+.6f}; force readings move by {z.shift_n:+.3f} N)")
    elif isinstance(result, calibration.LaserCalibration):
        a, b = result.points
        print(f"laser {result.channel} {result.date}: two points")
        for p in (a, b):
            print(f"  {p.position_m * 1e3:+9.3f} mm  {p.reading.mean:+.6f} V "
                  f"± {p.reading.std:.6f}")
        print(f"  slope {result.scale.slope * 1e3:+.6f} mm/V, offset "
              f"{result.scale.offset * 1e3:+.4f} mm (was {result.previous.slope * 1e3:+.6f} "
              f"mm/V, {result.previous.offset * 1e3:+.4f} mm)")
    else:
        print(f"shunt check {result.date}: expected vs measured change of the bridge output")
        for c in result.checks:
            verdict = "pass" if c.passed else (
                "FAIL: reversed bridge (signal leads swapped?)" if c.reversed else "FAIL")
            print(f"  {c.channel:10s} expected {c.expected_mv_per_v:.5f} mV/V, measured "
                  f"{c.measured_mv_per_v:+.5f} mV/V, {c.error:+.2%} (±{c.tolerance:.0%}) "
                  f"{verdict}")
        shown = sorted({(c.resistance_ohm, c.expected_from) for c in result.checks})
        print("  shunt resistor (as the driver reports it) and expected value from: "
              + ", ".join(f"{r:g} ohm, {source}" for r, source in shown))
    if saved is None:
        print(f"NOT written to {args.bench}")
        return
    print(f"written to {saved.path} (previous file: {saved.backup})")


def _status(args: argparse.Namespace, channels: ChannelMap) -> int:
    state = calibration_status(channels)
    rows = calibration.history(args.bench)
    if args.json:
        print(json.dumps({
            "bench": str(args.bench), "max_age_days": state.max_age_days,
            "channels": [vars(c) for c in state.channels],
            "stale": [c.channel for c in state.stale],
            "history": [vars(r) for r in rows]}, indent=2, default=str))
        return EXIT_OK
    print(f"calibration of {args.bench} (limit {state.max_age_days:g} days)")
    for c in state.channels:
        print(f"  {c.channel:10s} {c.describe()}")
    print(f"history: {len(rows)} entries" + (f", the last {rows[-1].method} of "
                                             f"{rows[-1].channel} on {rows[-1].date}"
                                             if rows else ""))
    warning = state.warning()
    if warning:
        print(f"warning: {warning}")
    return EXIT_OK
