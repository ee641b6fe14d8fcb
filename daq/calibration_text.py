"""The text edits a calibration save makes below the bench file's calibration line.

    with_current(tail, channel, values, nl) -> str
        ``tail`` with the table ``[calibration.<channel>]`` holding ``values``.
    with_rows(tail, rows, nl) -> str
        ``tail`` with ``rows`` appended as ``[[calibration.history]]`` entries.
    layout_problem(tail, channel) -> str
        Why a save could not edit ``channel``'s table (or, for ``history``, the history) in
        place, and how to write it so that it can: the refusal's words.

A table header is recognised in every TOML spelling (spaces inside the brackets, quoted keys, a
comment after it, indentation), and its line is kept as the operator wrote it. A table defined
by dotted keys or as an inline table under ``[calibration]``, or a history written as an inline
array, cannot be edited in place: ``daq.calibration`` refuses those before measuring.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence

HISTORY = ("calibration", "history")
"""The key path of the history, an array of tables."""


def toml_value(value: object) -> str:
    """``value`` as a TOML value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot store the non-finite value {value!r}")
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, dt.date | dt.datetime):
        return json.dumps(value.isoformat())
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot store {type(value).__name__} in the bench file")


def _key_lines(values: Mapping[str, object]) -> list[str]:
    return [f"{k} = {toml_value(v)}" for k, v in values.items()]


def header(line: str) -> tuple[tuple[str, ...], bool] | None:
    """The key path a table header line declares and whether it is an array of tables
    (``[[...]]``), read as TOML reads it; None for a line that is not a header."""
    if not line.lstrip().startswith("["):
        return None
    try:
        declared: object = tomllib.loads(line)
    except tomllib.TOMLDecodeError:
        return None
    keys = []
    while isinstance(declared, dict) and len(declared) == 1:
        key, declared = next(iter(declared.items()))
        keys.append(key)
    if declared == {}:
        return tuple(keys), False
    return (tuple(keys), True) if declared == [{}] else None


def with_current(tail: str, channel: str, values: Mapping[str, object], nl: str) -> str:
    """``tail`` (the text below the calibration line) with ``[calibration.<channel>]`` holding
    ``values``: its key lines replaced where it is (its header line, comments and blank lines
    kept), or a new table before the history."""
    lines = tail.split(nl)
    headers = {k: header(line) for k, line in enumerate(lines)}
    found = [k for k, h in headers.items() if h == (("calibration", channel), False)]
    if found:
        start = found[0]
        end = next((k for k in range(start + 1, len(lines)) if headers[k] is not None),
                   len(lines))
        kept = [line for line in lines[start + 1:end]
                if not line.strip() or line.lstrip().startswith("#")]
        return nl.join([*lines[:start + 1], *_key_lines(values), *kept, *lines[end:]])
    new = [f"[calibration.{channel}]", *_key_lines(values)]
    first_row = next((k for k, h in headers.items() if h == (HISTORY, True)), None)
    if first_row is None:
        return _appended(tail, new, nl)
    return nl.join([*lines[:first_row], *new, "", *lines[first_row:]])


def with_rows(tail: str, rows: Sequence[Mapping[str, object]], nl: str) -> str:
    """``tail`` and then each of ``rows`` as a ``[[calibration.history]]`` entry."""
    for row in rows:
        tail = _appended(tail, ["[[calibration.history]]", *_key_lines(row)], nl)
    return tail


def _appended(text: str, lines: Sequence[str], nl: str) -> str:
    """``text`` and then ``lines``, a blank line between."""
    body = text if text.endswith(nl) or not text else text + nl
    return body + nl + nl.join(lines) + nl


def layout_problem(tail: str, channel: str) -> str:
    """Why ``channel``'s table (``history``: the history) cannot be edited in place, and how
    to write it: from the first line below the calibration line that defines it as a value."""
    quoted = re.escape(channel)
    defined = re.compile(rf"""^\s*(?:{quoted}|"{quoted}"|'{quoted}')\s*([.=])""")
    how = next((m.group(1) for line in tail.splitlines() if (m := defined.match(line))), "")
    if channel == HISTORY[1]:
        return ("[calibration] holds history as an inline array (history = [...]); write each "
                "entry as its own [[calibration.history]] table (and delete the line when the "
                "array is empty) so that a calibration can add to it")
    table = f"[calibration.{channel}]"
    if how == "=":
        return (f"[calibration] defines {channel} as an inline table; write it as a {table} "
                "table so that a calibration can update it")
    if how == ".":
        return (f"[calibration] defines {channel} with dotted keys ({channel}.method = ...); "
                f"write them as a {table} table so that a calibration can update it")
    return (f"the table {table} is written in a way a calibration cannot update; write it "
            f"as a {table} header line with its keys below it, one a line")
