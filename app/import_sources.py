"""The records other software leaves (CSV, TDMS), read as channels and judged for a time base.

:func:`read_csv` and :func:`read_tdms` give a :class:`SourceRecord` in the file's own units;
:func:`time_base` turns its time column (or its TDMS sample interval, or ``--rate``) into a
uniform time base, judging a printed time column against the resolution it was printed with.
Every refusal is a UsageError naming the file, the place and what to do.
"""

from __future__ import annotations

import logging
import math
import re
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import UsageError

CSV_COLUMNS = {"z1_m": "z1", "z2_m": "z2",
               **{f"tension_{i}_N": f"tension_{i}" for i in range(1, 5)}}
"""CSV column -> channel (besides ``time_s``)."""
CHANNEL_ORDER = ("z1", "z2", "tension_1", "tension_2", "tension_3", "tension_4")
UNIFORM_TOLERANCE = 1e-6
"""Relative error of the sample interval accepted beyond the printed resolution."""
ROUNDING_ALLOWANCE = 0.75
"""A printed time may be this many of its last digit's units off a uniform time base: half a
unit from the rounding, a quarter for the fitted base's own error."""


@dataclass(frozen=True)
class SourceRecord:
    """A source's channels (by channel name, in its units) and what it says of its time base."""

    channels: dict[str, np.ndarray]
    time: np.ndarray | None = None
    """CSV: the time column as read (source units); None without one."""
    interval: float | None = None
    """TDMS: the sample interval (``wf_increment``, source units)."""

    @property
    def samples(self) -> int:
        return int(self.channels["z1"].size)


def read_csv(path: Path, *, need_time: bool = True) -> SourceRecord:
    """The channels of a CSV with the documented header (``time_s``, ``z1_m``, optionally
    ``z2_m`` and ``tension_1_N`` .. ``tension_4_N``), in the file's units; ``time_s`` may be
    left out when the rate is given (``need_time`` False)."""
    import pandas as pd

    names = _header(path)
    named = [i for i, name in enumerate(names) if name.strip()]
    try:
        with warnings.catch_warnings():  # more cells than names: pandas would drop the rest
            warnings.simplefilter("error", pd.errors.ParserWarning)
            # 'nan' in a cell is named as written; a trailing comma does not shift the columns
            table = pd.read_csv(path, keep_default_na=False, index_col=False,
                                usecols=named if len(named) < len(names) else None)
    except pd.errors.ParserWarning:
        raise UsageError(f"{path}: cannot be read as CSV: its rows hold more cells than the "
                         "header names columns") from None
    except (OSError, ValueError, pd.errors.ParserError) as err:
        raise UsageError(f"{path}: cannot be read as CSV: {str(err).splitlines()[0]}") from None
    _refuse_unnamed_values(path, names)
    columns = [str(c) for c in table.columns]
    for column in columns:
        if column != "time_s" and column not in CSV_COLUMNS:
            raise UsageError(f"{path}: {_unknown_column(column, columns)}")
    for required in ("time_s", "z1_m") if need_time else ("z1_m",):
        if required not in columns:
            hint = " (or give the rate with --rate HZ)" if required == "time_s" else ""
            raise UsageError(f"{path}: missing column {required!r}{hint}")
    values = {}
    for column in columns:
        numbers = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=float)
        bad = np.flatnonzero(~np.isfinite(numbers))
        if bad.size:
            cell = _as_written(path, column, table[column], int(bad[0]))
            what = "an empty cell" if not cell.strip() else repr(cell)
            raise UsageError(f"{path}: column {column!r} row {bad[0] + 2}: {what} is not a "
                             "finite number")
        values[column] = numbers
    time = values.pop("time_s", None)
    return SourceRecord({CSV_COLUMNS[c]: v for c, v in values.items()}, time)


def _header(path: Path) -> list[str]:
    """The names in a CSV's first line, refused first when that line is not a header of
    comma-separated names (a comment, Excel's ``sep=`` line, semicolons or tabs)."""
    import csv

    try:
        with open(path, encoding="utf-8-sig", newline="") as file:
            names = next(csv.reader(file), [])
    except (OSError, ValueError, csv.Error) as err:  # ValueError: not UTF-8
        raise UsageError(f"{path}: cannot be read as CSV: {str(err).splitlines()[0]}") from None
    line = ",".join(names)
    if line.lstrip().startswith("#"):
        raise UsageError(f"{path}: line 1 is a comment ({line[:40]!r}): the first line must be "
                         "the header (time_s,z1_m,...); delete the lines above it")
    if re.fullmatch(r"\s*sep=.?\s*", line, flags=re.IGNORECASE):
        raise UsageError(f"{path}: line 1 is Excel's separator line ({line!r}): delete it, the "
                         "header (time_s,z1_m,...) must come first")
    for name in names:
        if ";" in name or "\t" in name:
            raise UsageError(f"{path}: {_unknown_column(name, names)}")
    return names


def _refuse_unnamed_values(path: Path, names: list[str]) -> None:
    """Refuse a column without a name in the header that holds values (one without values, a
    comma at the end of each line, is left out). One pass over the rows."""
    import csv

    unnamed = [i for i, name in enumerate(names) if not name.strip()]
    if not unnamed:
        return
    with open(path, encoding="utf-8-sig", newline="") as file:
        rows = csv.reader(file)
        next(rows, None)
        for row in rows:
            for i in unnamed:
                if i < len(row) and row[i].strip():
                    last = " (a trailing comma?)" if i == len(names) - 1 else ""
                    raise UsageError(f"{path}: column {i + 1} has no name in the header but "
                                     f"holds values{last}: name it "
                                     f"({', '.join(CSV_COLUMNS)}) or remove it")


def _as_written(path: Path, column: str, cells: object, row: int) -> str:
    """Cell ``row`` of ``column`` as the file has it (a column pandas parsed as numbers shows
    '1e999' as inf: it is read again as text)."""
    import pandas as pd

    if pd.api.types.is_string_dtype(cells.dtype) or cells.dtype == object:
        return str(cells.iloc[row])
    return str(_column_as_text(path, column)[row])


def _column_as_text(path: Path, column: str) -> np.ndarray:
    """One column of a CSV as the text of its cells (read again: the digits printed)."""
    import pandas as pd

    table = pd.read_csv(path, usecols=[column], dtype=str, keep_default_na=False)
    return table[column].to_numpy(dtype=str)


def _unknown_column(column: str, columns: list[str]) -> str:
    """Why ``column`` is not one of the documented ones, with the likely cause."""
    base = re.fullmatch(r"(.+)\.\d+", column)
    if base and base.group(1) in columns:
        return f"column {base.group(1)!r} appears twice"
    hint = ""
    if ";" in column or "\t" in column:
        hint = "; the columns must be separated by commas"
    return (f"unknown column {column!r} (allowed: time_s, {', '.join(CSV_COLUMNS)}){hint}")


EXPONENT_LIMIT = 1000
"""An exponent beyond any float's, to which a longer printed one is clipped."""


def _printed_resolution(cells: np.ndarray) -> np.ndarray:
    """One unit of the last digit of each number as printed (``0.0033`` -> 1e-4, ``2e-3`` ->
    1e-3): a value printed in shortest form is never coarser than this. ``cells`` are the
    finite numbers of a column, as text."""
    text = np.strings.rstrip(cells)
    length = np.strings.str_len(text)
    dot = np.strings.find(text, ".")
    mark = np.maximum(np.strings.find(text, "e"), np.strings.find(text, "E"))
    mantissa_end = np.where(mark >= 0, mark, length)
    decimals = np.where(dot >= 0, mantissa_end - dot - 1, 0)
    exponent = np.zeros(text.size, dtype=int)
    scientific = mark >= 0
    if scientific.any():
        exponent[scientific] = np.clip(np.strings.slice(  # '1e-99999999999999999999'
            text[scientific], mark[scientific] + 1, length[scientific]).astype(float),
            -EXPONENT_LIMIT, EXPONENT_LIMIT)
    with np.errstate(over="ignore", under="ignore"):
        return 10.0 ** (exponent - decimals).astype(float)


def read_tdms(path: Path, mapping: Sequence[str], *, need_interval: bool = True
              ) -> SourceRecord:
    """The channels of a TDMS file named by ``mapping`` (``CHANNEL=GROUP/NAME``, as ``--map``
    gives them) and their common sample interval, which ``need_interval`` False (the rate is
    given) does not read; needs npTDMS (the 'tdms' extra)."""
    try:
        from nptdms import TdmsFile
    except ImportError:  # pragma: no cover
        raise UsageError("reading TDMS needs npTDMS: pip install 'cdpr-bench[tdms]'") from None
    if not mapping:
        raise UsageError("TDMS import needs --map z1=GROUP/NAME (and z2, tension_1..4 if any)")
    sources: dict[str, str] = {}
    for text in mapping:
        name, _, source = text.partition("=")
        if name not in CHANNEL_ORDER:
            raise UsageError(f"--map {text}: {name!r} is not one of {', '.join(CHANNEL_ORDER)}")
        if name in sources:
            raise UsageError(f"--map names {name} twice ({sources[name]} and {source})")
        twice = next((other for other, known in sources.items() if known == source), None)
        if twice is not None:
            raise UsageError(f"--map {text}: {source} is mapped to {twice} already; map each "
                             "channel to its own TDMS channel")
        sources[name] = source
    if "z1" not in sources:
        raise UsageError("--map must name z1")
    with _watched() as watched:
        tdms = _read_whole_tdms(path, TdmsFile, watched)
        channels, intervals = {}, {}
        for name, source in sources.items():
            tdms_channel = _channel(path, tdms, source)
            channels[name] = _numbers(path, source, _samples(path, source, tdms_channel,
                                                              watched))
            _one_increment(path, source, watched.increments.get(tdms_channel.path, []))
            if need_interval:
                intervals[name] = _increment(path, source, tdms_channel.properties)
    sizes = {name: v.size for name, v in channels.items()}
    if len(set(sizes.values())) > 1:
        raise UsageError(f"{path}: the mapped TDMS channels differ in length: "
                         + ", ".join(f"{name} has {n} samples" for name, n in sizes.items()))
    if not intervals:
        return SourceRecord(channels)
    z1, z1_precision = intervals["z1"]
    for name, (other, precision) in intervals.items():
        if not math.isclose(other, z1, rel_tol=max(z1_precision, precision)):
            first, second = _distinguished(z1, other)
            raise UsageError(f"{path}: z1 ({sources['z1']}) is sampled every {first} and "
                             f"{name} ({sources[name]}) every {second}: the channels must "
                             "share one sample clock (resample them to one first)")
    interval = min(intervals.values(), key=lambda found: found[1])[0]  # the most precise
    return SourceRecord(channels, interval=interval)


def _distinguished(a: float, b: float) -> tuple[str, str]:
    """``a`` and ``b`` printed with as few digits as show them different (at least 6)."""
    for digits in range(6, 18):
        first, second = f"{a:.{digits}g}", f"{b:.{digits}g}"
        if first != second:
            break
    return first, second


class _Watch(logging.Handler):
    """What npTDMS says while it reads: its warnings (it logs them and reads what it can), and
    each object's ``wf_increment`` in every segment (its properties keep only the last)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []
        self.increments: dict[str, list[object]] = {}

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


@contextmanager
def _watched() -> Iterator[_Watch]:
    """A :class:`_Watch` on npTDMS while the block reads. The per-segment properties have no
    public API: the reader's ``_update_object_properties`` (npTDMS 1.x) is wrapped."""
    from nptdms.reader import TdmsReader

    watch = _Watch()
    loggers = [logging.getLogger(name) for name in list(logging.root.manager.loggerDict)
               if name.split(".")[0] == "nptdms"]  # each of its modules prints to stderr
    handlers = [logger.handlers for logger in loggers]
    update = TdmsReader._update_object_properties

    def recorded(reader: object, segment_properties: dict | None, *args: object) -> object:
        for object_path, properties in (segment_properties or {}).items():
            watch.increments.setdefault(object_path, []).extend(
                value for name, value in properties if name == "wf_increment")
        return update(reader, segment_properties, *args)

    for logger in loggers:
        logger.handlers = [watch]
    TdmsReader._update_object_properties = recorded
    try:
        yield watch
    finally:
        TdmsReader._update_object_properties = update
        for logger, kept in zip(loggers, handlers, strict=True):
            logger.handlers = kept


def _read_whole_tdms(path: Path, reader: type, watch: _Watch) -> object:
    """The TDMS file at ``path``, refused when npTDMS fails, warns (a truncated segment: it
    would read part of the data) or finds no channel at all (empty, or not TDMS)."""
    try:
        tdms = reader.read(path)
    except Exception as err:  # npTDMS raises anything on a damaged file
        raise UsageError(f"{path}: cannot be read as TDMS: {_reason(err)}") from None
    if watch.messages:
        raise UsageError(f"{path}: cannot be read as TDMS: {watch.messages[0]} (a copy "
                         "cut short?)")
    if not any(group.channels() for group in tdms.groups()):
        raise UsageError(f"{path}: cannot be read as TDMS: it holds no channel (empty, or not "
                         "a TDMS file)")
    return tdms


def _reason(err: BaseException) -> str:
    """An exception's first line, or its type when it says nothing."""
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def _channel(path: Path, tdms: object, source: str) -> object:
    """The TDMS channel ``GROUP/NAME``, or a refusal."""
    group, _, channel = source.partition("/")
    try:
        return tdms[group][channel]
    except KeyError:
        raise UsageError(f"{path}: no TDMS channel {source!r}") from None


MAX_SCALES = 100
"""The most scalings a TDMS channel may chain (npTDMS makes room for as many as it says)."""


def _samples(path: Path, source: str, channel: object, watch: _Watch) -> object:
    """A channel's scaled samples, refused when its scaling is incomplete or one npTDMS does not
    apply (it warns and gives the raw, unscaled values)."""
    scales = channel.properties.get("NI_Number_Of_Scales", 0)
    if isinstance(scales, (int, np.integer)) and not 0 <= scales <= MAX_SCALES:
        raise UsageError(f"{path}: TDMS channel {source!r}: NI_Number_Of_Scales {scales} is not "
                         f"a count of scalings (at most {MAX_SCALES}): fix or remove it")
    try:
        data = channel[:]
    except KeyError as err:  # a scaling property it needs is missing
        raise UsageError(f"{path}: TDMS channel {source!r}: its scaling (NI_Scale[...] "
                         f"properties) is incomplete or inconsistent (npTDMS: KeyError {err}): "
                         "fix or remove it") from None
    except Exception as err:  # a truncated or damaged segment
        raise UsageError(f"{path}: TDMS channel {source!r} cannot be read: {_reason(err)}"
                         ) from None
    if watch.messages:
        raise UsageError(f"{path}: TDMS channel {source!r}: {watch.messages[0]}; its values "
                         "would be imported unscaled: scale them in the software that wrote "
                         "the file")
    return data


def _one_increment(path: Path, source: str, increments: list[object]) -> None:
    """Refuse a channel whose segments give different sample intervals (npTDMS would give the
    last one for all its samples)."""
    values = [v for v in increments if isinstance(v, (int, float, np.integer, np.floating))
              and not isinstance(v, (bool, np.bool_))]
    for value in values[1:]:
        if not math.isclose(float(value), float(values[0]), rel_tol=FLOAT32_PRECISION):
            first, second = _distinguished(float(values[0]), float(value))
            raise UsageError(f"{path}: TDMS channel {source!r} changes its sample interval "
                             f"between segments (every {first}, then every {second}): import "
                             "each part on its own")


def _numbers(path: Path, source: str, data: object) -> np.ndarray:
    """A TDMS channel's samples as floats, or a refusal naming the first non-finite one."""
    array = np.asarray(data)
    if array.dtype.kind not in "iuf":
        raise UsageError(f"{path}: TDMS channel {source!r} does not hold numbers "
                         f"({array.dtype} values)")
    values = array.astype(float)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise UsageError(f"{path}: TDMS channel {source!r} sample {bad[0]}: {values[bad[0]]:g} "
                         f"is not a finite number ({bad.size} non-finite sample"
                         f"{'s' if bad.size > 1 else ''} in all)")
    return values


FLOAT32_PRECISION = 1e-6
"""Relative agreement asked of two increments when one was stored as a float32 (its rounding
is 6e-8; npTDMS gives both as Python floats, so a float32 is known by being one exactly)."""
FLOAT64_PRECISION = 1e-9


def _increment(path: Path, source: str, properties: dict) -> tuple[float, float]:
    """A TDMS channel's ``wf_increment`` and its relative precision: a positive, finite number
    (a float32 one as the shortest decimal it holds: 0.002, not 0.0020000000949949026), or a
    refusal."""
    increment = properties.get("wf_increment")
    where = f"{path}: TDMS channel {source!r}"
    if increment is None:
        raise UsageError(f"{where} has no wf_increment (sample interval): give the rate with "
                         "--rate HZ")
    if isinstance(increment, (bool, np.bool_)) or not isinstance(
            increment, (int, float, np.integer, np.floating)):
        raise UsageError(f"{where}: wf_increment {increment!r} is {type(increment).__name__}, "
                         "not a number of seconds: give the rate with --rate HZ")
    value = float(increment)
    if not math.isfinite(value) or value <= 0:
        raise UsageError(f"{where}: wf_increment {value:g} is not a positive, finite sample "
                         "interval: give the rate with --rate HZ")
    if value <= float(np.finfo(np.float32).max) and float(np.float32(value)) == value:
        return float(str(np.float32(value))), FLOAT32_PRECISION
    return value, FLOAT64_PRECISION


def time_base(path: Path, record: SourceRecord, time_scale: float,
              rate_hz: float | None) -> tuple[float, float]:
    """(time of the first sample, sample interval), both in s: from ``rate_hz`` when given (the
    first time from the time column, if any), else the TDMS interval, else a uniform base fitted
    to the time column. The fit may miss each printed time by ``ROUNDING_ALLOWANCE`` of its last
    digit (``%.4f`` of a 300 Hz clock), and the base may start anywhere (an epoch time)."""
    first = float(record.time[0]) * time_scale if record.time is not None else 0.0
    if rate_hz is not None:
        base = first, 1.0 / rate_hz
    elif record.interval is not None:
        base = 0.0, record.interval * time_scale
    else:
        assert record.time is not None
        base = _fitted_base(path, record.time, time_scale)
    start, dt = base
    last = abs(start) + dt * record.samples
    if not math.isfinite(last) or 2 * np.spacing(last) > dt:
        raise UsageError(f"{path}: times about {start:g} s cannot hold a {dt:g} s sample "
                         "interval (a float's precision there is coarser): subtract the "
                         "offset from time_s")
    return base


def _fitted_base(path: Path, time: np.ndarray, time_scale: float) -> tuple[float, float]:
    """A uniform base through a time column: within the floats' precision (no digits to
    count), else within ``ROUNDING_ALLOWANCE`` of each time's printed last digit."""
    relative = time - time[0]  # exact for nearby floats: an epoch offset costs no precision
    index = np.arange(time.size, dtype=float)
    centred = index - index.mean()
    dt = float(centred @ (relative - relative.mean()) / (centred @ centred))
    start = float(relative.mean() - dt * index.mean())
    steps = np.diff(time) * time_scale
    if not dt > 0:
        raise UsageError(f"{path}: time_s does not increase (intervals from {steps.min():g} "
                         f"to {steps.max():g} s)")
    off = np.abs(relative - (start + dt * index))
    slack = UNIFORM_TOLERANCE * dt + 8 * np.finfo(float).eps * float(np.max(np.abs(time)))
    if np.all(off <= slack):
        dt, start = _simplest_interval(relative, index, dt, np.full(time.size, slack))
        return (float(time[0]) + start) * time_scale, dt * time_scale
    resolution = _printed_resolution(_column_as_text(path, "time_s"))
    finest = float(resolution.min())
    if finest > dt / 2:
        raise UsageError(f"{path}: time_s is printed to {finest * time_scale:g} s, too coarse "
                         f"to show its {dt * time_scale:g} s sample interval: give the rate "
                         "with --rate HZ")
    allowed = ROUNDING_ALLOWANCE * resolution + slack
    worst = int(np.argmax(off - allowed))
    if off[worst] > allowed[worst]:
        raise UsageError(
            f"{path}: time_s is not uniformly sampled (intervals from {steps.min():g} to "
            f"{steps.max():g} s): row {worst + 2} is {off[worst] * time_scale:.3g} s off a "
            f"uniform {dt * time_scale:.6g} s time base printed to "
            f"{resolution[worst] * time_scale:g} s; give --rate HZ if the samples are uniform")
    dt, start = _simplest_interval(relative, index, dt, allowed)
    return (float(time[0]) + start) * time_scale, dt * time_scale


def _simplest_interval(relative: np.ndarray, index: np.ndarray, dt: float,
                       allowed: np.ndarray) -> tuple[float, float]:
    """The sample interval of the rate with the fewest significant digits (300 Hz, not
    299.99997 Hz) whose uniform base still meets every printed time within ``allowed``, and
    that base's start; the fitted ``dt`` when none shorter does."""
    for digits in range(1, 13):
        candidate = 1.0 / float(f"{1.0 / dt:.{digits}g}")
        residual = relative - candidate * index
        start = 0.5 * float(residual.max() + residual.min())  # the middle of the spread
        if np.all(np.abs(residual - start) <= allowed):
            return candidate, start
    return dt, float(np.mean(relative - dt * index))
