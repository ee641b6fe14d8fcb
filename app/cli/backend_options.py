"""Command-line options that choose the backend, shared by ``record`` and ``run``, and the
checks of the real bench before a run (calibration age, optional shunt check)."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys

from app.errors import UsageError
from app.limits import MIN_SPEED_FACTOR
from daq import calibration
from daq.channels import ChannelMap
from daq.errors import DaqError
from daq.ni import NiBackend, SyncMode
from daq.simulated import parse_speed

log = logging.getLogger(__name__)


class ShuntCheckError(Exception):
    """The shunt check before a run did not pass (or could not be made); nothing recorded."""


def add_backend_arguments(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    hw = p.add_mutually_exclusive_group(required=required)
    hw.add_argument("--simulated-hardware", dest="backend", action="store_const",
                    const="simulated", help="use the simulated bench")
    hw.add_argument("--backend", choices=["simulated", "ni"], help="which backend to use")
    p.add_argument("--ni-grpc", metavar="HOST:PORT", default=None,
                   help="NI backend: talk to an NI gRPC Device Server instead of the local driver")
    p.add_argument("--allow-simulated-devices", action="store_true",
                   help="NI backend: accept devices simulated in NI MAX (refused otherwise)")
    p.add_argument("--self-test", action="store_true",
                   help="NI backend: self-test each device before the run")
    p.add_argument("--shunt-check", action="store_true",
                   help="NI backend: check each bridge with its internal shunt before the run; "
                        "a failed check records nothing")
    p.add_argument("--bench-variability", default=None, metavar="default|none|FILE.toml",
                   help="simulated bench: scatter the operator's release and hold, mu, f_pt and "
                        "the sensors' zero drifts per repetition (seeded, recorded in the file "
                        "as bench_truth); default: the protocol's [variability] table, else none")


def ni_backend(args: argparse.Namespace, *, sync: SyncMode = SyncMode.SAMPLE_CLOCK,
               null_bridge_offsets: bool = False) -> NiBackend:
    """The NI backend the options ask for."""
    return NiBackend(grpc_address=args.ni_grpc, sync=sync,
                     null_bridge_offsets=null_bridge_offsets,
                     allow_simulated_devices=args.allow_simulated_devices,
                     self_test=args.self_test)


def before_ni_run(args: argparse.Namespace, channels: ChannelMap) -> dict[str, object] | None:
    """Warn (stderr, log) about an old calibration; with ``--shunt-check`` check the bridges.

    Returns the shunt check's record for the recordings (None without it); raises
    ShuntCheckError when it fails."""
    warning = calibration.calibration_status(channels).warning()
    if warning:
        print(f"warning: {warning}", file=sys.stderr)
        log.warning(warning)
    if not args.shunt_check:
        return None
    backend = ni_backend(args)
    try:
        result = calibration.shunt_check(backend, channels)
    except DaqError as err:
        raise ShuntCheckError(f"the shunt check could not be made: {err}") from err
    finally:
        backend.close()
    record = dataclasses.asdict(result)
    record["passed"] = result.passed
    for check, row in zip(result.checks, record["checks"], strict=True):
        row.update(error=check.error, passed=check.passed)
    if not result.passed:
        bad = ", ".join(f"{c.channel} {c.error:+.2%} (expected {c.expected_mv_per_v:.5f} mV/V, "
                        f"measured {c.measured_mv_per_v:+.5f})" for c in result.failures())
        tolerance = result.checks[0].tolerance
        raise ShuntCheckError(f"shunt check failed: {bad}; beyond ±{tolerance:.0%}")
    log.info("shunt check passed: %s", ", ".join(f"{c.channel} {c.error:+.2%}"
                                                 for c in result.checks))
    return record


def speed_flag(text: str) -> float:
    """``--speed``: realtime (1), max (inf) or a factor of at least MIN_SPEED_FACTOR."""
    try:
        speed = parse_speed(text)
    except ValueError as err:
        raise UsageError(f"--{err}") from None
    if not math.isinf(speed) and speed < MIN_SPEED_FACTOR:
        raise UsageError(f"--speed {text}: at least {MIN_SPEED_FACTOR:g} (slower would take "
                         f"{1 / speed:g} times real time)")
    return speed
