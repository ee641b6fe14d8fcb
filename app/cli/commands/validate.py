"""``cdpr-bench validate``: is each file a complete, consistent cdpr-bench recording?"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from app.errors import EXIT_FAILED, EXIT_OK
from daq.reader import (
    READ_ERRORS,
    RecordingFormatError,
    VerdictKind,
    open_recording,
    validate_recording,
)

# Verdicts of files whose layout reads (the calibration line is shown for them).
READABLE = {VerdictKind.COMPLETE, VerdictKind.INTERRUPTED, VerdictKind.ABORTED,
            VerdictKind.FAILED, VerdictKind.INVALID}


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
    ages = [calibration_line(r.path) if r.kind in READABLE else "" for r in results]
    if args.json:
        print(json.dumps([{"path": str(r.path), "ok": r.ok, "kind": r.kind.value,
                           "verdict": r.verdict, "samples": r.n_samples, "calibration": age}
                          for r, age in zip(results, ages, strict=True)], indent=2))
    else:
        for r, age in zip(results, ages, strict=True):
            print(f"{r.path}: {'OK ' if r.ok else ''}{r.verdict}")
            if age:
                print(f"  calibration: {age}")
    return EXIT_OK if all(r.ok for r in results) else EXIT_FAILED


def calibration_line(path: Path) -> str:
    """The calibration a recording used and its age at the run, in one line ('' if none)."""
    try:
        with open_recording(path) as rec:
            channels = rec.calibration
    except (RecordingFormatError, *READ_ERRORS):
        return ""
    groups: dict[tuple[str, str], list[str]] = {}
    ages: dict[tuple[str, str], float] = {}
    for name, cal in channels.items():
        key = (str(cal.get("method", "")), str(cal.get("date", ""))[:10])
        groups.setdefault(key, []).append(name)
        ages[key] = max(ages.get(key, 0.0), float(cal.get("age_days", float("nan"))))
    parts = []
    for (method, day), names in groups.items():
        who = ", ".join(names)
        if not day:
            parts.append(f"{who} never calibrated (nominal values)")
        else:
            parts.append(f"{who} {method} of {day} ({ages[(method, day)]:.0f} days old at the "
                         "run)")
    return "; ".join(parts)
