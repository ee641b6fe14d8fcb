"""Command-line options that choose the backend, shared by ``record``, ``run`` and ``gui``."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from app.errors import UsageError
from app.limits import MIN_SPEED_FACTOR

if TYPE_CHECKING:
    from app.run_setup import BenchChoice
    from daq.simulated import Fault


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


def bench_choice(args: argparse.Namespace, *, speed: float = math.inf, seed: int = 1,
                 faults: tuple[Fault, ...] = ()) -> BenchChoice:
    """The backend the options ask for (``--backend``/``--simulated-hardware``, ``--ni-grpc``,
    ``--allow-simulated-devices``, ``--self-test``)."""
    from app.run_setup import BenchChoice

    return BenchChoice(args.backend, args.ni_grpc, speed, seed, faults=faults,
                       allow_simulated_devices=args.allow_simulated_devices,
                       self_test=args.self_test)


def speed_flag(text: str) -> float:
    """``--speed``: realtime (1), max (inf) or a factor of at least MIN_SPEED_FACTOR."""
    from daq.simulated import parse_speed

    try:
        speed = parse_speed(text)
    except ValueError as err:
        raise UsageError(f"--{err}") from None
    if not math.isinf(speed) and speed < MIN_SPEED_FACTOR:
        raise UsageError(f"--speed {text}: at least {MIN_SPEED_FACTOR:g} (slower would take "
                         f"{1 / speed:g} times real time)")
    return speed
