"""``cdpr-bench validate``: is each file a complete, consistent cdpr-bench recording?"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from app.errors import EXIT_FAILED, EXIT_OK


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "validate",
        help="check recordings: complete, interrupted, aborted, failed or not a recording",
        description=(
            "Check each file's layout, consistency and status. Exit code 0 only when every file "
            "is a complete run; otherwise 1, with one verdict line per file."
        ),
    )
    p.add_argument("files", nargs="+", type=Path, metavar="FILE")
    p.add_argument("--json", action="store_true", help="print a JSON list instead of text")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from app.recording_checks import check_recordings

    checks = check_recordings(args.files)
    if args.json:
        print(json.dumps([{"path": str(c.validation.path), "ok": c.validation.ok,
                           "kind": c.validation.kind.value, "verdict": c.validation.verdict,
                           "samples": c.validation.n_samples, "calibration": c.calibration}
                          for c in checks], indent=2))
    else:
        for c in checks:
            print(f"{c.validation.path}: {'OK ' if c.validation.ok else ''}"
                  f"{c.validation.verdict}")
            if c.calibration:
                print(f"  calibration: {c.calibration}")
    return EXIT_OK if all(c.validation.ok for c in checks) else EXIT_FAILED
