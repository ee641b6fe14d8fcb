"""Command-line options that choose the backend, shared by ``record`` and ``run``."""

from __future__ import annotations

import argparse


def add_backend_arguments(p: argparse.ArgumentParser) -> None:
    hw = p.add_mutually_exclusive_group(required=True)
    hw.add_argument("--simulated-hardware", dest="backend", action="store_const",
                    const="simulated", help="use the simulated bench")
    hw.add_argument("--backend", choices=["simulated", "ni"], help="which backend to use")
    p.add_argument("--ni-grpc", metavar="HOST:PORT", default=None,
                   help="NI backend: talk to an NI gRPC Device Server instead of the local driver")
    p.add_argument("--bench-variability", default=None, metavar="default|none|FILE.toml",
                   help="simulated bench: scatter the operator's release and hold, mu, f_pt and "
                        "the sensors' zero drifts per repetition (seeded, recorded in the file "
                        "as bench_truth); default: the protocol's [variability] table, else none")
