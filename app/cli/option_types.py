"""argparse types shared by the commands."""

from __future__ import annotations

import argparse
from pathlib import Path

SEED_LIMIT = 2**32


def seed_number(text: str) -> int:
    """A ``--seed``: an integer from 0 to 2**32 - 1 (what numpy's and scipy's seeds accept)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value < SEED_LIMIT:
        raise argparse.ArgumentTypeError(f"{value} is not from 0 to {SEED_LIMIT - 1}")
    return value


def output_path(text: str) -> Path:
    """An output flag's path: it needs a name (``''`` is refused, not taken as '.')."""
    if not text.strip():
        raise argparse.ArgumentTypeError("needs a name, got ''")
    return Path(text)
