"""argparse types shared by the commands."""

from __future__ import annotations

import argparse
from pathlib import Path


def non_negative_int(text: str) -> int:
    """An integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} is negative")
    return value


def output_path(text: str) -> Path:
    """An output flag's path: it needs a name (``''`` is refused, not taken as '.')."""
    if not text.strip():
        raise argparse.ArgumentTypeError("needs a name, got ''")
    return Path(text)
