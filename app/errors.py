"""Exit codes and the error type of user mistakes, shared by every command."""

from __future__ import annotations

import argparse

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_ABORTED = 130  # stopped by Ctrl-C or SIGTERM, everything saved


class UsageError(Exception):
    """A bad argument, parameter or input file; reported as one line with exit code 2."""


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative")
    return value
