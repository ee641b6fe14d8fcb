"""``cdpr-bench validate``: is each file a complete, consistent cdpr-bench recording?"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from app.errors import EXIT_FAILED, EXIT_OK
from daq.reader import validate_recording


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
    results = [validate_recording(path) for path in args.files]
    if args.json:
        print(json.dumps([{"path": str(r.path), "ok": r.ok, "kind": r.kind.value,
                           "verdict": r.verdict, "samples": r.n_samples} for r in results],
                         indent=2))
    else:
        for r in results:
            print(f"{r.path}: {'OK ' if r.ok else ''}{r.verdict}")
    return EXIT_OK if all(r.ok for r in results) else EXIT_FAILED
