"""``cdpr-bench devices``: which NI devices are there, and are they what the bench file needs?"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.cli.commands.devices_check import add_check_arguments, run_check
from app.errors import EXIT_FAILED, EXIT_OK, UsageError


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "devices",
        help="list NI devices and check them against the bench's channel map",
        description=(
            "List the NI-DAQmx devices with their product types, and for each device the "
            "channel map needs: product type, serial number, PXI chassis and slot, whether it "
            "is simulated in NI MAX, optionally its self-test, and what does not match the "
            "bench file. Exit code 0 when everything the map needs is there and matches."
        ),
    )
    p.add_argument("--ni-grpc", metavar="HOST:PORT", default=None,
                   help="ask an NI gRPC Device Server instead of the local driver")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map (default: the repository's daq/bench.toml)")
    p.add_argument("--self-test", action="store_true", help="self-test each needed device")
    p.add_argument("--allow-simulated-devices", action="store_true",
                   help="do not count a device simulated in NI MAX as a problem")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    add_check_arguments(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from daq.calibration import load_bench
    from daq.errors import ConfigurationError
    from daq.ni import check_devices

    try:
        channels = load_bench(args.bench)
    except ConfigurationError as err:
        raise UsageError(str(err)) from err
    if args.check:
        return run_check(args, channels)
    found = check_devices(channels, grpc_address=args.ni_grpc,
                          allow_simulated_devices=args.allow_simulated_devices,
                          self_test=args.self_test)
    uses: dict[str, list[str]] = {}
    for spec in channels.channels:
        uses.setdefault(spec.device, []).append(f"{spec.name} {spec.physical_channel}")
    if found.error is not None:
        print(f"cdpr-bench devices: {found.error}", file=sys.stderr)
    if args.json:
        needed = {name: {**r.as_dict(), "ok": not r.problems, "channels": uses[name]}
                  for name, r in found.needed.items()}
        print(json.dumps({"ok": found.ok, "error": found.error, "devices": found.present,
                          "needed": needed}, indent=2))
        return EXIT_OK if found.ok else EXIT_FAILED
    if found.error is not None:
        return EXIT_FAILED
    if not found.present:
        print("no NI devices found")
    for name, product in sorted(found.present.items()):
        print(f"{name:12s} {product}")
    print(f"\nthe channel map {channels.source} needs:")
    for name, r in sorted(found.needed.items()):
        state = "ok" if not r.problems else "PROBLEM: " + "; ".join(r.problems)
        if r.product:
            test = "FAILED" if r.self_test.startswith("failed") else r.self_test
            print(f"  {name:12s} {r.product:10s} serial {r.serial}, chassis {r.chassis} slot "
                  f"{r.slot}, {'simulated in NI MAX' if r.simulated else 'real'}, self-test "
                  f"{test}: {state}")
        else:
            print(f"  {name:12s} {r.expected_product:10s} {state}")
        print(f"  {'':12s} {', '.join(uses[name])}")
    return EXIT_OK if found.ok else EXIT_FAILED
