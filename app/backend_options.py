"""Command-line options that choose the backend and its pace, shared by ``record`` and ``run``."""

from __future__ import annotations

import argparse
import math

from app.errors import UsageError
from app.limits import MIN_SPEED_FACTOR
from daq.simulated import parse_speed


def add_backend_arguments(p: argparse.ArgumentParser) -> None:
    hw = p.add_mutually_exclusive_group(required=True)
    hw.add_argument("--simulated-hardware", dest="backend", action="store_const",
                    const="simulated", help="use the simulated bench")
    hw.add_argument("--backend", choices=["simulated", "ni"], help="which backend to use")
    p.add_argument("--ni-grpc", metavar="HOST:PORT", default=None,
                   help="NI backend: talk to an NI gRPC Device Server instead of the local driver")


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
