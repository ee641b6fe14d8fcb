"""Reading TOML configuration files with errors that name the file, the key and what was expected.

Configuration is data: nothing in a file is executed. Used for the bench's channel map and for
protocols.
"""

from __future__ import annotations

import math
import re
import stat
import sys
import tomllib
import unicodedata
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


class ConfigFileError(ValueError):
    """A configuration file that cannot be used; the message names file and key."""


BOM = "\ufeff"
"""The byte-order mark Windows editors (Notepad) write at the start of a UTF-8 file."""
MAX_NESTING = 32
"""The deepest arrays and tables within each other a configuration file may hold (a bench file
or protocol needs 4): deeper is no hand-written configuration, and would exhaust the stack."""
MAX_BYTES = 1_000_000
"""The largest configuration file read (1 MB; a bench file with its calibration history is a
few kB, and grows by about 1 kB a calibration): a larger file is no configuration written by
hand or by ``calibrate``, and reading it whole could exhaust the memory (``/dev/zero``)."""
MAX_INT_DIGITS = sys.get_int_max_str_digits() or 4300
"""Python's own limit on the digits of an integer read from text (4300)."""


def read_config_text(path: Path) -> str:
    """The text of ``path`` exactly as stored: UTF-8, its line endings as they are and its
    byte-order mark, if any, kept (so that a file rewritten from it keeps them too; parse it with
    :func:`parse_toml`). The one way configuration files are read; an unreadable file is a
    ConfigFileError naming it."""
    path = Path(path)
    try:
        found = path.stat()  # of the file a symbolic link points to: its target is read
        if stat.S_ISDIR(found.st_mode):
            raise IsADirectoryError
        if not stat.S_ISREG(found.st_mode):
            raise ConfigFileError(f"{path}: not a regular file ({_file_kind(found.st_mode)}): "
                                  "name a TOML file")
        if found.st_size > MAX_BYTES:
            raise ConfigFileError(f"{path}: {found.st_size} bytes, more than the "
                                  f"{MAX_BYTES // 1_000_000} MB a configuration file may hold")
        with path.open(encoding="utf-8", newline="") as handle:
            return handle.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise ConfigFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ConfigFileError(f"{path}: is a folder, not a TOML file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigFileError(f"{path}: cannot be read: {err}") from None


def _file_kind(mode: int) -> str:
    """What a file that is not a regular one is, in words."""
    kinds = ((stat.S_ISFIFO, "a named pipe"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((words for test, words in kinds if test(mode)), "not a file")


def parse_toml(text: str, path: Path | str, where: str = "") -> dict[str, Any]:
    """The TOML ``text`` of ``path``, read as Python reads text (a leading byte-order mark
    ignored, CRLF and CR line endings as LF); a syntax error is a ConfigFileError naming the file
    (and ``where`` in it, when given)."""
    lines = text.removeprefix(BOM).replace("\r\n", "\n").replace("\r", "\n")
    place = f"{where}: " if where else ""
    too_deep = ConfigFileError(f"{path}: {place}arrays or tables nested more than "
                               f"{MAX_NESTING} deep: not a configuration file as written by hand")
    try:
        parsed = tomllib.loads(lines)
    except tomllib.TOMLDecodeError as err:
        raise ConfigFileError(f"{path}: {place}TOML syntax error: {err}") from None
    except ValueError:  # an integer longer than Python converts from text
        raise ConfigFileError(f"{path}: {place}line {_long_integer_line(lines)}: an integer of "
                              f"more than {MAX_INT_DIGITS} digits, too large") from None
    except RecursionError:
        raise too_deep from None
    if _nesting(parsed) > MAX_NESTING:
        raise too_deep
    return parsed


def decimal_digits(number: int) -> int:
    """How many decimal digits ``number`` has, counted without converting it to text (which
    Python refuses past 4300 digits: a hexadecimal TOML integer may be longer)."""
    magnitude = abs(number)
    digits = max(1, int(magnitude.bit_length() * math.log10(2)))
    return digits + 1 if magnitude >= 10 ** digits else digits


def _long_integer_line(text: str) -> int:
    """The number of the first line of ``text`` that is no comment and holds a run of more
    than MAX_INT_DIGITS digits (0 when none does)."""
    digits = re.compile(rf"[0-9_]{{{MAX_INT_DIGITS + 1},}}")
    return next((number for number, line in enumerate(text.split("\n"), start=1)
                 if not line.lstrip().startswith("#") and digits.search(line)), 0)


def _nesting(value: Any) -> int:
    """How deep arrays and tables lie within each other in ``value`` (counted without
    recursion, so that no depth exhausts the stack)."""
    deepest, pending = 0, [(value, 0)]
    while pending:
        item, depth = pending.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(
            item, list) else None
        if children is not None:
            deepest = max(deepest, depth + 1)
            pending.extend((child, depth + 1) for child in children)
    return deepest


def load_toml(path: Path) -> dict[str, Any]:
    """Parse ``path`` (UTF-8, with or without a byte-order mark); syntax errors and unreadable
    files become ConfigFileError."""
    return parse_toml(read_config_text(path), path)


class Table:
    """One TOML table being read: typed getters, and a check that no unknown key is left."""

    def __init__(self, source: Path | str, where: str, data: Any):
        self.source = str(source)
        self.where = where
        if not isinstance(data, Mapping):
            self.fail(f"{where}: expected a table, got {_kind(data)}")
        self.data: Mapping[str, Any] = data
        self._used: set[str] = set()

    def fail(self, message: str) -> None:
        raise ConfigFileError(f"{self.source}: {message}")

    def _key(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = ..., *, expected: str = "a value") -> Any:
        self._used.add(key)
        if key not in self.data:
            if default is ...:
                self.fail(f"missing key {self._key(key)!r} ({expected})")
            return default
        return self.data[key]

    def string(self, key: str, default: Any = ..., *, choices: Iterable[str] | None = None) -> Any:
        """A one-line string (a control character, NUL or a line break, is refused)."""
        value = self.raw(key, default, expected="a string")
        if value is default and default is not ...:
            return value
        if not isinstance(value, str):
            self.fail(f"key {self._key(key)!r}: expected a string, got {_kind(value)}")
        control = next((c for c in value if unicodedata.category(c) == "Cc"), None)
        if control is not None:
            self.fail(f"key {self._key(key)!r}: holds the control character U+{ord(control):04X}"
                      ": one line of printable text")
        if choices is not None:
            allowed = list(choices)
            if value not in allowed:
                self.fail(f"key {self._key(key)!r}: {value!r} is not one of {', '.join(allowed)}")
        return value

    def number(
        self, key: str, default: Any = ..., *, minimum: float | None = None,
        exclusive_minimum: float | None = None, maximum: float | None = None,
    ) -> Any:
        value = self.raw(key, default, expected="a number")
        if value is default and default is not ...:
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(f"key {self._key(key)!r}: expected a number, got {_kind(value)}")
        self._not_huge(key, value)
        value = float(value)
        name = repr(self._key(key))
        if not math.isfinite(value):
            self.fail(f"key {name}: {value} is not finite")
        if minimum is not None and value < minimum:
            self.fail(f"key {name}: {value:g} is below the minimum {minimum:g}")
        if exclusive_minimum is not None and value <= exclusive_minimum:
            self.fail(f"key {name}: {value:g} must be > {exclusive_minimum:g}")
        if maximum is not None and value > maximum:
            self.fail(f"key {name}: {value:g} is above the maximum {maximum:g}")
        return value

    def integer(self, key: str, default: Any = ..., *, minimum: int | None = None,
                maximum: int | None = None) -> Any:
        value = self.raw(key, default, expected="an integer")
        if value is default and default is not ...:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(f"key {self._key(key)!r}: expected an integer, got {_kind(value)}")
        self._not_huge(key, value)
        if minimum is not None and value < minimum:
            self.fail(f"key {self._key(key)!r}: {value:.6g} is below the minimum {minimum}")
        if maximum is not None and value > maximum:
            self.fail(f"key {self._key(key)!r}: {value:.6g} is above the maximum {maximum}")
        return value

    def _not_huge(self, key: str, value: int | float) -> None:
        """Refuse an integer beyond the range of a float (a 401-digit one)."""
        if isinstance(value, int) and abs(value) > sys.float_info.max:
            self.fail(f"key {self._key(key)!r}: {decimal_digits(value)}-digit integer, too large")

    def boolean(self, key: str, default: Any = ...) -> Any:
        value = self.raw(key, default, expected="true or false")
        if value is default and default is not ...:
            return value
        if not isinstance(value, bool):
            self.fail(f"key {self._key(key)!r}: expected true or false, got {_kind(value)}")
        return value

    def table(self, key: str, default: Any = ...) -> Table | Any:
        value = self.raw(key, default, expected="a table")
        if value is default and default is not ...:
            return value
        return Table(self.source, self._key(key), value)

    def tables(self, key: str) -> list[Table]:
        """An array of tables (``[[key]]``)."""
        value = self.raw(key, expected="an array of tables")
        if not isinstance(value, list) or not value:
            self.fail(f"key {self._key(key)!r}: expected a non-empty array of tables ([[{key}]])")
        return [Table(self.source, f"{self._key(key)}[{i}]", item) for i, item in enumerate(value)]

    def finish(self) -> None:
        """Refuse keys that were never read (typos, unsupported options)."""
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            known = ", ".join(sorted(self._used))
            self.fail(f"unknown key {self._key(unknown[0])!r} (known here: {known})")


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int | float):
        huge = isinstance(value, int) and abs(value) > sys.float_info.max
        return f"a {decimal_digits(value)}-digit integer" if huge else f"the number {value:.6g}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, Mapping):
        return "a table"
    return type(value).__name__
