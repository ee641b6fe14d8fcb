"""``cdpr-bench devices``: which NI devices are there, and what the bench's channel map needs."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from daq.channels import ChannelKind, load_channel_map
from daq.errors import ConfigurationError, DaqError
from daq.ni import NiBackend

EXPECTED_PRODUCT = {ChannelKind.LOAD_CELL: "PXIe-4330", ChannelKind.LASER: "PXIe-6363"}


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "devices",
        help="list NI devices and check them against the bench's channel map",
        description=(
            "List the NI-DAQmx devices with their product types, and for each device the "
            "channel map needs, whether it is present and of the expected kind. Exit code 0 "
            "when everything the map needs is there."
        ),
    )
    p.add_argument("--ni-grpc", metavar="HOST:PORT", default=None,
                   help="ask an NI gRPC Device Server instead of the local driver")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map (default: the repository's daq/bench.toml)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        channels = load_channel_map(args.bench)
    except ConfigurationError as err:
        raise UsageError(str(err)) from err
    try:
        present = NiBackend(grpc_address=args.ni_grpc).device_products()
        problem = None
    except DaqError as err:
        present, problem = {}, str(err)
    needs: dict[str, dict[str, object]] = {}
    for spec in channels.channels:
        need = needs.setdefault(spec.device, {"expected": EXPECTED_PRODUCT[spec.kind],
                                              "channels": []})
        need["channels"].append(f"{spec.name} {spec.physical_channel}")
    ok = problem is None
    for device, need in needs.items():
        product = present.get(device)
        need["present"] = product
        need["ok"] = product is not None and str(product).startswith(str(need["expected"]))
        ok &= bool(need["ok"])
    if args.json:
        print(json.dumps({"ok": ok, "error": problem, "devices": present, "needed": needs},
                         indent=2))
        return EXIT_OK if ok else EXIT_FAILED
    if problem is not None:
        print(f"cdpr-bench devices: {problem}")
    elif not present:
        print("no NI devices found")
    for name, product in sorted(present.items()):
        print(f"{name:12s} {product}")
    if present or problem is None:
        print(f"\nthe channel map {channels.source} needs:")
        for device, need in sorted(needs.items()):
            state = "ok" if need["ok"] else (
                f"MISSING (expected {need['expected']})" if need["present"] is None
                else f"WRONG PRODUCT {need['present']} (expected {need['expected']})")
            print(f"  {device:12s} {need['expected']:10s} {state}: {', '.join(need['channels'])}")
    return EXIT_OK if ok else EXIT_FAILED
