"""How numbers and paths read in the window (no Qt): lengths in mm, an em dash for none, never
"-0.00", paths short inside the working folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np

MM = 1e3
"""mm per m: lengths are SI inside, mm on screen."""


def fmt(value: float | None, digits: int = 2) -> str:
    """A number for a table cell; an em dash for none."""
    return "—" if value is None else f"{value:.{digits}f}"


def signed(value: float, digits: int) -> str:
    """A signed number rounded to ``digits``, never "-0.00"."""
    return f"{float(np.round(value, digits)) + 0.0:+.{digits}f}"


def shown_path(path: str | Path) -> str:
    """A path as the operator reads it: relative to the working folder when inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)
