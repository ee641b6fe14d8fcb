"""``cdpr-bench devices --check``: the dry run (``daq.dry_run``) rendered for the operator."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

from app.errors import EXIT_FAILED, EXIT_OK, UsageError

if TYPE_CHECKING:
    from daq.channels import ChannelMap

def add_check_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--check", action="store_true",
                   help="dry run: configure and commit both tasks, read --seconds, print each "
                        "channel's mean, SD, min, max and flag an open bridge, a saturated "
                        "input, a wrong sign, a dead laser, a flatline (exit 1 on a flag)")
    p.add_argument("--seconds", type=float, default=1.0, metavar="S",
                   help="reading time of --check (default 1 s, 0.2 to 10)")


def run_check(args: argparse.Namespace, channels: ChannelMap) -> int:
    """Run the dry run on the NI backend and print it (text or ``--json``)."""
    from daq.dry_run import DISPLAY_UNITS, MAX_SECONDS, MIN_SECONDS, dry_run
    from daq.errors import DaqError
    from daq.ni import NiBackend

    if not MIN_SECONDS <= args.seconds <= MAX_SECONDS:
        raise UsageError(f"--seconds {args.seconds:g}: must be {MIN_SECONDS:g} to "
                         f"{MAX_SECONDS:g} s")
    backend = NiBackend(grpc_address=args.ni_grpc,
                        allow_simulated_devices=args.allow_simulated_devices,
                        self_test=args.self_test)
    try:
        result = dry_run(backend, channels, args.seconds)
    except DaqError as err:
        print(f"cdpr-bench devices --check: {err}", file=sys.stderr)
        if args.json:
            print(json.dumps({"ok": False, "error": str(err), "channels": []}, indent=2))
        return EXIT_FAILED
    if args.json:
        print(json.dumps({"ok": result.ok, "error": None, "samples": result.samples,
                          "sample_rate_hz": result.sample_rate_hz,
                          "synchronisation": result.synchronisation,
                          "channels": [c.as_dict() for c in result.channels]}, indent=2))
        return EXIT_OK if result.ok else EXIT_FAILED
    print(f"dry run on {channels.source}: tasks configured and committed, "
          f"{result.samples} samples per channel at {result.sample_rate_hz:g} S/s "
          f"({result.synchronisation})")
    for c in result.channels:
        unit, factor = DISPLAY_UNITS.get(c.units, (c.units, 1.0))
        numbers = (f"mean {c.mean * factor:+10.4f}  SD {c.sd * factor:9.4f}  "
                   f"min {c.minimum * factor:+10.4f}  max {c.maximum * factor:+10.4f}")
        verdict = "ok" if not c.flags else "PROBLEM: " + "; ".join(c.flags)
        print(f"  {c.name:10s} {c.physical_channel:14s} {unit:3s} {numbers}  {verdict}")
    flagged = [c.name for c in result.channels if c.flags]
    print("all channels plausible" if not flagged else
          f"{len(flagged)} channel(s) flagged: {', '.join(flagged)}")
    return EXIT_OK if result.ok else EXIT_FAILED
