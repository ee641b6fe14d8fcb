"""``--parameters FILE.json``: start a simulation or a design study from an identified bench.

The file is what ``cdpr-bench identify --json`` prints. Its values replace Table 1's; ``--set``,
``--grid`` and ``--vary`` replace them in turn, and a parameter replaced so is no longer uncertain.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from app.errors import UsageError

MAX_FILE_BYTES = 10_000_000
DEFAULT_SAMPLES = 100


def add_parameters_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--parameters", type=Path, default=None, metavar="FILE.json",
        help="identified parameters (the output of 'cdpr-bench identify --json'): their values "
             "replace Table 1's, and the settling time gets a 95 %% interval from their covariance")
    parser.add_argument(
        "--samples", type=int, default=DEFAULT_SAMPLES, metavar="N",
        help=f"draws for that interval (default {DEFAULT_SAMPLES}, from 10 to 5000)")


def load_identified(args: argparse.Namespace):
    """The identified values of ``--parameters`` (None without it)."""
    from analysis.uncertainty import MAX_SAMPLES, identified_from_summary

    if not 10 <= args.samples <= MAX_SAMPLES:
        raise UsageError(f"--samples {args.samples}: must be from 10 to {MAX_SAMPLES}")
    path: Path | None = args.parameters
    if path is None:
        return None
    if not path.is_file():
        raise UsageError(f"--parameters {path}: no such file")
    if path.stat().st_size > MAX_FILE_BYTES:
        raise UsageError(f"--parameters {path}: larger than {MAX_FILE_BYTES} bytes")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
        identified = identified_from_summary(summary)
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as err:
        raise UsageError(f"--parameters {path}: {err}".splitlines()[0]) from err
    return identified


def assigned_names(assignments: list[str]) -> list[str]:
    """Names of ``NAME=VALUE`` assignments (as given to ``--set``)."""
    return [text.partition("=")[0].strip() for text in assignments]
