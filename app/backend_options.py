"""Command-line options that choose the backend, shared by ``record`` and ``run``."""

from __future__ import annotations

import argparse


def add_backend_arguments(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    hw = p.add_mutually_exclusive_group(required=required)
    hw.add_argument("--simulated-hardware", dest="backend", action="store_const",
                    const="simulated", help="use the simulated bench")
    hw.add_argument("--backend", choices=["simulated", "ni"], help="which backend to use")
    p.add_argument("--ni-grpc", metavar="HOST:PORT", default=None,
                   help="NI backend: talk to an NI gRPC Device Server instead of the local driver")
