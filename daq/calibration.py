"""Calibration of the bench's sensors: load-cell tare, laser two-point scale, shunt check.

The API, for the CLI (``cdpr-bench calibrate``) and the GUI's calibration panel alike; nothing
here prints, prompts or parses arguments. Measuring functions take an open ``RawSource`` (the NI
backend: ``NiBackend.measure_raw``) and the channel map; results are frozen dataclasses; ``save``
writes them into the bench configuration.

    measure(source, channels, names, seconds=1.0, *, shunt=False) -> dict[str, Reading]
        Mean, spread, extremes and drift of raw readings: bridges in mV/V, lasers in V.
    tare(source, channels, seconds=2.0, *, now=None) -> TareResult
        Cables slack: each load cell's mV/V becomes its new zero, within the bench file's
        ``[tare]`` limits (shift from the last tare's and the certificate's zero, drift).
    laser_point(source, channels, name, position_m, seconds=1.0) -> LaserPoint
        One point of the two-point laser calibration: the target at a known position (m);
        a reading at the rail of the input range is refused.
    laser_two_point(channels, name, first, second, *, now=None) -> LaserCalibration
        Slope and offset through two LaserPoints (pure).
    expected_shunt_mv_per_v(nominal_resistance_ohm, shunt_resistance_ohm) -> float
        Output of a full bridge with one arm shunted (pure; mV/V, positive).
    shunt_check(source, channels, seconds=1.0, *, tolerance=0.02, now=None) -> ShuntResult
        Each bridge with the module's internal shunt on (the resistor the driver reports)
        against the expected output (the certificate's where it states one), signed.
    history_entries(result) -> list[HistoryEntry]
        What ``save`` adds to the history for a result (pure).
    check_writable(bench_path) -> None
        ConfigurationError when a save into ``bench_path`` could not be written: its folder,
        or a calibration section a save cannot edit in place (checked before measuring).
    save(bench_path, result, *, now=None) -> SavedCalibration
        Write a Tare/Laser/Shunt result into the bench file's [calibration] section: the current
        values replaced, the act appended to its history, the previous file kept as a backup.
    load_bench(bench_path) -> ChannelMap
        The channel map, the whole file checked first (calibration line, section, history).
    history(bench_path) -> tuple[HistoryEntry, ...]
        Every calibration recorded in a bench file, oldest first.

How current each channel's calibration is: ``daq.calibration_age``; the text edits a save makes
below the calibration line: ``daq.calibration_text``.

Results: ``TareResult(date, zeros: (ZeroChange(channel, zero_mv_per_v, previous_mv_per_v,
reading, shift_per_mv_per_v; .shift_n),...))``, ``LaserCalibration(date, channel, points,
scale, previous)``, ``ShuntResult(date, checks: (ShuntCheck(channel, expected_mv_per_v,
measured_mv_per_v, tolerance, off, on, resistance_ohm, expected_from; .error, .reversed,
.passed),...); .passed, .failures())``. Misuse
(an unknown channel, points too close) raises ValueError; hardware errors are ``daq.errors``.

The ``[calibration]`` section of the bench file is the part after the ``MARKER`` line, written
only by ``save`` (atomically, the old file kept as ``<file>.<UTC time>.bak``); everything above
the marker is the operator's and is kept byte for byte, and so is everything below it but the
tables a save updates and the entries it adds (comments, a byte-order mark, CRLF line endings).
Bench files are read by ``daq.config_file.read_config_text``, as the channel map is.
"""

from __future__ import annotations

import datetime as dt
import math
import os
import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from daq.calibration_text import HISTORY, layout_problem, with_current, with_rows
from daq.channels import (
    KNOWN_CHANNELS,
    ChannelKind,
    ChannelMap,
    ChannelSpec,
    LinearScale,
    TareLimits,
    kind_of,
    load_channel_map,
    parse_date,
)
from daq.config_file import ConfigFileError, decimal_digits, parse_toml, read_config_text
from daq.errors import ConfigurationError
from daq.file_lock import exclusive_lock

MARKER = ("# ==== calibration: written by `cdpr-bench calibrate` (daq/calibration.py); "
          "edit above this line ====")
MAX_MEASURE_S = 60.0
"""Longest averaging time of one calibration measurement."""
MIN_LASER_SEPARATION_M = 0.005
"""The two laser calibration positions must be at least this far apart."""
DEFAULT_SHUNT_TOLERANCE = 0.02
"""A shunt check passes when measured and expected differ by at most this fraction."""
MAX_BACKUPS_PER_SECOND = 100
"""Saves of one bench file within one second (each keeps its own backup)."""


@dataclass(frozen=True)
class RawChannel:
    """One channel's raw samples and what the driver says about how they were taken."""

    samples: np.ndarray
    input_range: tuple[float, float] = (-math.inf, math.inf)
    """The input range the driver set (V for lasers), its low and high rail."""
    shunt_resistance_ohm: float | None = None
    """With the shunt on: the module's internal resistor as the driver reports it."""
    module_calibrated: str = ""
    """ISO date of the module's last external calibration ('' unknown)."""


@runtime_checkable
class RawSource(Protocol):
    """Raw, unscaled readings (implemented by ``daq.ni.NiBackend``)."""

    def measure_raw(self, channels: ChannelMap, names: Sequence[str], seconds: float, *,
                    shunt: bool = False) -> dict[str, RawChannel]:
        """``seconds`` of samples per channel: load cells in mV/V, lasers in V; with ``shunt``
        the load cells' internal shunt resistors are switched in."""
        ...


@dataclass(frozen=True)
class Reading:
    """The mean of a raw measurement, its spread, extremes and drift."""

    channel: str
    mean: float
    std: float
    samples: int
    units: str
    """``mV/V`` (load cell) or ``V`` (laser)."""
    minimum: float = math.nan
    maximum: float = math.nan
    drift: float = 0.0
    """Change over the window of a straight line fitted to the samples."""
    input_range: tuple[float, float] = (-math.inf, math.inf)
    shunt_resistance_ohm: float | None = None
    module_calibrated: str = ""


@dataclass(frozen=True)
class ZeroChange:
    channel: str
    zero_mv_per_v: float
    previous_mv_per_v: float
    reading: Reading

    @property
    def shift_n(self) -> float:
        """Change of the force reading (N) this new zero makes (set by ``tare``)."""
        return self.shift_per_mv_per_v * (self.zero_mv_per_v - self.previous_mv_per_v)

    shift_per_mv_per_v: float = 0.0
    """Newtons per mV/V of this cell (rated force / rated output)."""


@dataclass(frozen=True)
class TareResult:
    """New zeros of the load cells, measured with the cables slack."""

    date: str
    zeros: tuple[ZeroChange, ...]


@dataclass(frozen=True)
class LaserPoint:
    """The laser's output with its target at a known position."""

    channel: str
    position_m: float
    reading: Reading


@dataclass(frozen=True)
class LaserCalibration:
    """A laser's new scale through two known positions."""

    date: str
    channel: str
    points: tuple[LaserPoint, LaserPoint]
    scale: LinearScale
    previous: LinearScale


@dataclass(frozen=True)
class ShuntCheck:
    """One bridge with its shunt resistor switched in, against the expected output."""

    channel: str
    expected_mv_per_v: float
    """Signed: the certificate's shunt output, or the bridge formula's (positive)."""
    measured_mv_per_v: float
    """Change of the reading when the shunt is switched in (mV/V)."""
    tolerance: float
    off: Reading
    on: Reading
    resistance_ohm: float = 0.0
    """The module's shunt resistor as the driver reported it."""
    expected_from: str = "bridge formula"
    """``certificate`` or ``bridge formula``."""

    @property
    def error(self) -> float:
        """Signed relative deviation of the measured change from the expected one (a reversed
        bridge: about -200 %)."""
        return self.measured_mv_per_v / self.expected_mv_per_v - 1.0

    @property
    def reversed(self) -> bool:
        """The change has the opposite sign of the expected one (signal leads swapped)."""
        return self.measured_mv_per_v * self.expected_mv_per_v < 0

    @property
    def passed(self) -> bool:
        return abs(self.error) <= self.tolerance


@dataclass(frozen=True)
class ShuntResult:
    date: str
    checks: tuple[ShuntCheck, ...]

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def failures(self) -> tuple[ShuntCheck, ...]:
        return tuple(c for c in self.checks if not c.passed)


CalibrationResult = TareResult | LaserCalibration | ShuntResult


@dataclass(frozen=True)
class HistoryEntry:
    """One calibration act as the bench file records it."""

    channel: str
    method: str
    date: str
    values: dict[str, object] = field(default_factory=dict)
    previous: dict[str, object] = field(default_factory=dict)


@dataclass(frozen=True)
class SavedCalibration:
    path: Path
    backup: Path | None
    """The file as it was before (None when it did not exist)."""
    entries: tuple[HistoryEntry, ...]


# -- measuring ---------------------------------------------------------------------------------


def _utc(now: dt.datetime | None) -> str:
    when = now if now is not None else dt.datetime.now(dt.UTC)
    return when.astimezone(dt.UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


def _check_seconds(seconds: float) -> None:
    if not (math.isfinite(seconds) and 0 < seconds <= MAX_MEASURE_S):
        raise ValueError(f"seconds = {seconds!r}: must be in (0, {MAX_MEASURE_S:g}]")


def _names_of(channels: ChannelMap, kind: ChannelKind) -> list[str]:
    return [c.name for c in channels.channels if c.kind is kind]


def measure(source: RawSource, channels: ChannelMap, names: Sequence[str],
            seconds: float = 1.0, *, shunt: bool = False) -> dict[str, Reading]:
    """Mean and standard deviation of ``seconds`` of raw samples per channel."""
    _check_seconds(seconds)
    unknown = [n for n in names if n not in channels]
    if unknown:
        raise ValueError(f"channel {unknown[0]!r} is not in the channel map "
                         f"(channels: {', '.join(channels.names)})")
    raw = source.measure_raw(channels, list(names), seconds, shunt=shunt)
    readings = {}
    for name in names:
        got = raw[name]
        data = np.asarray(got.samples, dtype=float)
        if data.size == 0 or not np.all(np.isfinite(data)):
            raise ConfigurationError(f"{name}: no finite samples to calibrate with")
        units = "V" if channels[name].kind is ChannelKind.LASER else "mV/V"
        readings[name] = Reading(name, float(data.mean()), float(data.std()), int(data.size),
                                 units, float(data.min()), float(data.max()), _drift(data),
                                 got.input_range, got.shunt_resistance_ohm,
                                 got.module_calibrated)
    return readings


def _drift(data: np.ndarray) -> float:
    """Change over the window of the least-squares line through ``data``."""
    if data.size < 2:
        return 0.0
    k = np.arange(data.size, dtype=float)
    k -= k.mean()
    slope = float(np.dot(k, data - data.mean()) / np.dot(k, k))
    return slope * (data.size - 1)


def _tare_problems(spec: ChannelSpec, reading: Reading, limits: TareLimits) -> list[str]:
    """What makes ``reading`` no zero for ``spec``'s cell, each naming its ``[tare]`` limit."""
    bridge = spec.bridge
    assert bridge is not None
    ro = bridge.rated_output_mv_per_v
    per_n = bridge.rated_force_n / ro

    def beyond(value: float, key: str) -> str:
        fraction = getattr(limits, key)
        return (f"{value:+.4f} mV/V ({value * per_n:+.3f} N) beyond {key} = {fraction:g} of "
                f"the rated output ({fraction * ro:.4f} mV/V, {fraction * ro * per_n:.3f} N)")

    problems = []
    if spec.calibration.method == "tare":
        shift = reading.mean - bridge.zero_mv_per_v
        if abs(shift) > limits.max_shift_from_previous * ro:
            problems.append(f"shifted {beyond(shift, 'max_shift_from_previous')} from the "
                            f"last tare's zero ({spec.calibration.date})")
    if reading.std > limits.max_shift_from_previous * ro:
        problems.append(f"spread ±{reading.std:.4f} mV/V, more than max_shift_from_previous "
                        "allows a zero to move")
    certified = spec.certificate.zero_mv_per_v if spec.certificate is not None else 0.0
    offset = reading.mean - certified
    if abs(offset) > limits.max_shift_from_certificate * ro:
        problems.append(f"{beyond(offset, 'max_shift_from_certificate')} from the "
                        f"certificate's zero balance ({certified:+.4f} mV/V)")
    if abs(reading.drift) > limits.max_drift * ro:
        problems.append(f"drifted {beyond(reading.drift, 'max_drift')} over the averaging "
                        "window (a bridge still warming up: wait minutes after power-on)")
    return problems


def tare(source: RawSource, channels: ChannelMap, seconds: float = 2.0, *,
         now: dt.datetime | None = None) -> TareResult:
    """New zeros: each load cell's mean mV/V over ``seconds`` (the cables must be slack)."""
    names = _names_of(channels, ChannelKind.LOAD_CELL)
    if not names:
        raise ValueError("the channel map has no load cells to tare")
    readings = measure(source, channels, names, seconds)
    zeros = []
    for name in names:
        bridge = channels[name].bridge
        assert bridge is not None
        reading = readings[name]
        problems = _tare_problems(channels[name], reading, channels.tare_limits)
        if problems:
            raise ValueError(
                f"{name} reads {reading.mean:+.4f} ± {reading.std:.4f} mV/V: "
                f"{'; '.join(problems)}: the cable is loaded or moving, or the bridge not "
                "settled; slacken every cable, wait, and tare again (limits: [tare] in "
                f"{channels.source or 'the bench file'})")
        zeros.append(ZeroChange(name, readings[name].mean, bridge.zero_mv_per_v, readings[name],
                                bridge.rated_force_n / bridge.rated_output_mv_per_v))
    return TareResult(_utc(now), tuple(zeros))


def laser_point(source: RawSource, channels: ChannelMap, name: str, position_m: float,
                seconds: float = 1.0) -> LaserPoint:
    """The laser ``name``'s mean output (V) with its target held at ``position_m``."""
    if name not in channels or channels[name].kind is not ChannelKind.LASER:
        lasers = ", ".join(_names_of(channels, ChannelKind.LASER))
        raise ValueError(f"{name!r} is not a laser channel of the map (lasers: {lasers})")
    if not math.isfinite(position_m):
        raise ValueError(f"position_m = {position_m!r}: must be finite")
    reading = measure(source, channels, [name], seconds)[name]
    low, high = reading.input_range
    if reading.maximum >= high or reading.minimum <= low:
        raise ValueError(
            f"{name} reads {reading.minimum:+.4f} to {reading.maximum:+.4f} V with the target "
            f"at {position_m * 1e3:+g} mm: at the rail of its input range {low:+g} to "
            f"{high:+g} V, where the input clips and the slope would be wrong; choose a "
            "position nearer the middle of the laser's range")
    return LaserPoint(name, position_m, reading)


def laser_two_point(channels: ChannelMap, name: str, first: LaserPoint, second: LaserPoint,
                    *, now: dt.datetime | None = None) -> LaserCalibration:
    """The linear scale ``m = slope * V + offset`` through two points (slope < 0: inverted)."""
    if first.channel != name or second.channel != name:
        raise ValueError(f"both points must be of {name!r}")
    dz = second.position_m - first.position_m
    dv = second.reading.mean - first.reading.mean
    if abs(dz) < MIN_LASER_SEPARATION_M:
        raise ValueError(f"the two positions are {abs(dz) * 1e3:.1f} mm apart: at least "
                         f"{MIN_LASER_SEPARATION_M * 1e3:g} mm needed")
    noise = 4.0 * max(first.reading.std, second.reading.std)
    if abs(dv) <= noise or dv == 0.0:
        raise ValueError(f"{name}: the output changed by {dv:.6g} V between the positions, "
                         "not more than its noise: is the target in the laser's range?")
    slope = dz / dv
    scale = LinearScale(slope, first.position_m - slope * first.reading.mean)
    previous = channels[name].scale
    assert previous is not None
    return LaserCalibration(_utc(now), name, (first, second), scale, previous)


def expected_shunt_mv_per_v(nominal_resistance_ohm: float, shunt_resistance_ohm: float) -> float:
    """Output (mV/V, positive) of a balanced full bridge of arms R with one arm shunted by R_s:
    ``R / (2 R + 4 R_s)``."""
    r, rs = nominal_resistance_ohm, shunt_resistance_ohm
    if not (r > 0 and rs > 0):
        raise ValueError("resistances must be > 0")
    return 1e3 * r / (2.0 * r + 4.0 * rs)


def shunt_check(source: RawSource, channels: ChannelMap, seconds: float = 1.0, *,
                tolerance: float = DEFAULT_SHUNT_TOLERANCE,
                now: dt.datetime | None = None) -> ShuntResult:
    """Each load cell's reading with and without its internal shunt, against the expected:
    the certificate's shunt output where it states one (converted to the resistor the driver
    reports by the bridge formula's ratio), else the bridge formula for that resistor."""
    if not 0 < tolerance < 1:
        raise ValueError(f"tolerance = {tolerance!r}: must be in (0, 1)")
    names = _names_of(channels, ChannelKind.LOAD_CELL)
    if not names:
        raise ValueError("the channel map has no load cells to check")
    off = measure(source, channels, names, seconds)
    on = measure(source, channels, names, seconds, shunt=True)
    checks = []
    for name in names:
        spec = channels[name]
        bridge = spec.bridge
        assert bridge is not None
        resistor = on[name].shunt_resistance_ohm
        if resistor is None or not resistor > 0:
            raise ConfigurationError(f"{name}: the driver did not report the module's shunt "
                                     f"resistor ({resistor!r})")
        expected = expected_shunt_mv_per_v(bridge.nominal_resistance_ohm, resistor)
        source_of = "bridge formula"
        cert = spec.certificate
        if cert is not None and cert.shunt_mv_per_v is not None:
            assert cert.shunt_resistance_ohm is not None
            expected = cert.shunt_mv_per_v * expected / expected_shunt_mv_per_v(
                bridge.nominal_resistance_ohm, cert.shunt_resistance_ohm)
            source_of = "certificate"
        checks.append(ShuntCheck(name, expected, on[name].mean - off[name].mean, tolerance,
                                 off[name], on[name], resistor, source_of))
    return ShuntResult(_utc(now), tuple(checks))


# -- the bench file's calibration section ------------------------------------------------------


def history_entries(result: CalibrationResult) -> list[HistoryEntry]:
    """The history entries ``save`` writes for ``result``."""
    if isinstance(result, TareResult):
        return [HistoryEntry(z.channel, "tare", result.date,
                             {"zero_mv_per_v": z.zero_mv_per_v,
                              "std_mv_per_v": z.reading.std, "samples": z.reading.samples},
                             {"zero_mv_per_v": z.previous_mv_per_v})
                for z in result.zeros]
    if isinstance(result, LaserCalibration):
        (a, b) = result.points
        return [HistoryEntry(result.channel, "laser two-point", result.date,
                             {"slope_m_per_v": result.scale.slope,
                              "offset_m": result.scale.offset,
                              "position_1_m": a.position_m, "volts_1": a.reading.mean,
                              "position_2_m": b.position_m, "volts_2": b.reading.mean},
                             {"slope_m_per_v": result.previous.slope,
                              "offset_m": result.previous.offset})]
    if isinstance(result, ShuntResult):
        return [HistoryEntry(c.channel, "shunt check", result.date,
                             {"expected_mv_per_v": c.expected_mv_per_v,
                              "measured_mv_per_v": c.measured_mv_per_v,
                              "error": c.error, "tolerance": c.tolerance, "passed": c.passed,
                              "shunt_resistance_ohm": c.resistance_ohm,
                              "expected_from_certificate": c.expected_from == "certificate"})
                for c in result.checks]
    raise TypeError(f"not a calibration result: {type(result).__name__}")


_CURRENT_KEYS = {"tare": ("zero_mv_per_v",), "laser two-point": ("slope_m_per_v", "offset_m")}
METHODS = ("tare", "laser two-point", "shunt check")
"""The methods a history entry can record."""
_METHODS_OF = {ChannelKind.LASER: ("laser two-point",),
               ChannelKind.LOAD_CELL: ("tare", "shunt check")}
"""The methods that apply to each kind of channel."""
_COUNTS = ("samples",)
"""History values that count something: whole numbers, at least 1."""
_ENTRY_KEYS = ("channel", "method", "date", "previous")
_ROW_VALUES = {
    "tare": (("zero_mv_per_v",), ("zero_mv_per_v", "std_mv_per_v", "samples"),
             ("zero_mv_per_v",)),
    "laser two-point": (("slope_m_per_v", "offset_m"),
                        ("slope_m_per_v", "offset_m", "position_1_m", "volts_1", "position_2_m",
                         "volts_2"), ("slope_m_per_v", "offset_m")),
    "shunt check": (("measured_mv_per_v", "passed"),
                    ("expected_mv_per_v", "measured_mv_per_v", "error", "tolerance", "passed",
                     "shunt_resistance_ohm", "expected_from_certificate"), ()),
}
"""Each method's history values, as ``history_entries`` writes them: the required ones, the
allowed ones, and the allowed ``previous`` ones."""


@dataclass(frozen=True)
class _BenchText:
    """A bench file's text as stored, split at the calibration line."""

    text: str
    """The whole file (its byte-order mark and line endings as they are)."""
    head: str
    """The operator's part: everything before the calibration line (the whole file without)."""
    tail: str | None
    """Everything after the calibration line (None: no such line)."""
    calibration: dict[str, object]
    rows: list[dict[str, object]]
    """The history entries, each checked."""

    @property
    def newline(self) -> str:
        """The file's line ending (LF, CRLF as Windows editors write, or CR alone)."""
        if "\r\n" in self.text:
            return "\r\n"
        return "\r" if "\r" in self.text and "\n" not in self.text else "\n"


def _read(path: Path) -> _BenchText:
    """Read and check a bench file's calibration line, section and history (ConfigurationError
    naming the file and what is wrong). The channels are ``load_channel_map``'s to check."""
    try:
        text = read_config_text(path)
        parsed = parse_toml(text, path)
    except ConfigFileError as err:
        raise ConfigurationError(str(err)) from None
    head, sep, tail = text.partition(MARKER)
    calibration = parsed.get("calibration", {})
    if not isinstance(calibration, dict):
        raise ConfigurationError(f"{path}: calibration must be a table")
    if not sep:
        if calibration:
            raise ConfigurationError(
                f"{path}: a [calibration] table without the line {MARKER!r} (was it edited?): "
                "put that line back above it so that calibrate can update it")
        return _BenchText(text, text, None, {}, [])
    line_start = head == "" or head.endswith(("\n", "\r"))
    if not line_start or not (tail == "" or tail.startswith(("\n", "\r"))):
        raise ConfigurationError(f"{path}: the calibration line was edited: it must read "
                                 f"{MARKER!r} alone on its line")
    if MARKER in tail:
        raise ConfigurationError(f"{path}: the calibration line {MARKER!r} appears twice")
    try:
        above = parse_toml(head, path, "above the calibration line")
    except ConfigFileError as err:
        raise ConfigurationError(str(err)) from None
    if "calibration" in above:
        raise ConfigurationError(f"{path}: [calibration] must be below the line {MARKER!r}")
    return _BenchText(text, head, tail, calibration, _history_rows(calibration, path))


def _history_rows(calibration: Mapping[str, object], path: Path) -> list[dict[str, object]]:
    rows = calibration.get("history", [])
    if not isinstance(rows, list) or not all(isinstance(r, dict) for r in rows):
        raise ConfigurationError(
            f"{path}: calibration.history must be an array of tables, each begun by a line "
            "[[calibration.history]] (not [calibration.history] or a value)")
    for number, row in enumerate(rows, start=1):
        where = f"{path}: history entry {number} ([[calibration.history]] number {number})"
        for key in ("channel", "method", "date"):
            if not isinstance(row.get(key), str):
                raise ConfigurationError(f"{where}: {key} must be a string, got "
                                         f"{row.get(key)!r}")
        channel, method = row["channel"], row["method"]
        if channel not in KNOWN_CHANNELS:
            raise ConfigurationError(f"{where}: channel {channel!r} is not one of "
                                     f"{', '.join(KNOWN_CHANNELS)}")
        if method not in METHODS:
            raise ConfigurationError(f"{where}: method {method!r} is not one of "
                                     f"{', '.join(METHODS)}")
        kind = kind_of(channel)
        if method not in _METHODS_OF[kind]:
            raise ConfigurationError(
                f"{where}: method {method!r} does not apply to {channel}, a "
                f"{kind.value.replace('_', ' ')} ({', '.join(_METHODS_OF[kind])} only)")
        try:
            parse_date(row["date"])
        except ValueError:
            raise ConfigurationError(f"{where}: date {row['date']!r} is not an ISO 8601 "
                                     "date") from None
        previous = row.get("previous", {})
        if not isinstance(previous, dict):
            raise ConfigurationError(f"{where}: previous must be a table of the values "
                                     f"replaced, got {previous!r}")
        values = {k: v for k, v in row.items() if k not in _ENTRY_KEYS}
        _check_row_keys(where, method, values, previous)
        for key, value in [*values.items(), *((f"previous.{k}", v) for k, v in previous.items())]:
            number_like = isinstance(value, int | float)
            if isinstance(value, int) and abs(value) > sys.float_info.max:
                raise ConfigurationError(f"{where}: {key}: {decimal_digits(value)}-digit "
                                         "integer, too large")
            if not number_like or (isinstance(value, float) and not math.isfinite(value)):
                raise ConfigurationError(f"{where}: {key} = {value!r}: expected a finite "
                                         "number or true/false")
            if key in _COUNTS and (isinstance(value, bool | float) or value < 1):
                raise ConfigurationError(f"{where}: {key} = {value!r}: expected a count, a "
                                         "whole number of at least 1")
    return rows


def _check_row_keys(where: str, method: str, values: Mapping[str, object],
                    previous: Mapping[str, object]) -> None:
    """A history entry's values are those its method records (ConfigurationError)."""
    required, allowed, allowed_previous = _ROW_VALUES[method]
    missing = [key for key in required if key not in values]
    if missing:
        raise ConfigurationError(f"{where}: a {method} entry needs {', '.join(missing)}")
    for key, known, prefix in ((sorted(set(values) - set(allowed)), allowed, ""),
                               (sorted(set(previous) - set(allowed_previous)),
                                allowed_previous, "previous.")):
        if key:
            raise ConfigurationError(f"{where}: {prefix}{key[0]} is not a value of a {method} "
                                     f"entry (known: {', '.join(known) or 'none'})")


def check_writable(bench_path: Path) -> None:
    """ConfigurationError when a save could not write ``bench_path``: its folder must take the
    new file, the backup and the lock beside it, and its calibration section must be laid out
    so that a save can edit it in place (checked before measuring, so that nothing measured is
    lost to a file that refuses it)."""
    path = Path(bench_path)
    _check_editable(path, _read(path))
    folder = path.parent
    probe = folder / f".{path.name}.{os.getpid()}.probe"
    try:
        with probe.open("x"):
            pass
        probe.unlink()
        with path.with_name(f".{path.name}.lock").open("a+b"):
            pass
    except OSError as err:
        raise ConfigurationError(f"{path}: the folder {folder} is not writable ({err.strerror}):"
                                 " a calibration could not be saved into it; nothing measured"
                                 ) from None


_PLACEHOLDER_DATE = "2000-01-01T00:00:00Z"


def _check_editable(path: Path, bench: _BenchText) -> None:
    """ConfigurationError, before measuring, when a save could not edit the calibration
    section in place (a table defined by dotted keys or inline under ``[calibration]``, a
    history written inline): each table a save may update is set, a history entry added, in
    memory, and the result must read back as meant."""
    if bench.tail is None:
        return
    nl = bench.newline
    for channel in KNOWN_CHANNELS:
        values = {"method": _METHODS_OF[kind_of(channel)][0], "date": _PLACEHOLDER_DATE}
        if not _reads_back(with_current(bench.tail, channel, values, nl), bench, path,
                           {channel: values}, []):
            raise ConfigurationError(f"{path}: {layout_problem(bench.tail, channel)}")
    row = {"channel": "z1", "method": "laser two-point", "date": _PLACEHOLDER_DATE}
    if not _reads_back(with_rows(bench.tail, [row], nl), bench, path, {}, [row]):
        raise ConfigurationError(f"{path}: {layout_problem(bench.tail, HISTORY[1])}")


def _reads_back(tail: str, before: _BenchText, path: Path,
                current: Mapping[str, Mapping[str, object]],
                rows: Sequence[Mapping[str, object]]) -> bool:
    """Whether ``tail``, the text below the calibration line after an edit, holds the old
    section with ``current`` set and ``rows`` appended."""
    try:
        calibration = parse_toml(tail, path).get("calibration", {})
    except ConfigFileError:
        return False
    expected = {k: v for k, v in before.calibration.items() if k != HISTORY[1]}
    expected.update(current)
    got = {k: v for k, v in calibration.items() if k != HISTORY[1]}
    return got == expected and calibration.get(HISTORY[1], []) == [*before.rows, *rows]


def load_bench(bench_path: Path | None = None) -> ChannelMap:
    """The channel map of a bench file (the repository's ``daq/bench.toml`` by default), the
    whole file checked first (its calibration line, section and history too): what every
    command that reads a bench file reads, before it measures or connects to anything."""
    if bench_path is None:
        with resources.as_file(resources.files("daq") / "bench.toml") as default:
            return load_bench(default)
    path = Path(bench_path)
    _read(path)
    return load_channel_map(path)


def history(bench_path: Path) -> tuple[HistoryEntry, ...]:
    """Every calibration recorded in ``bench_path``, oldest first."""
    found = []
    for row in _read(Path(bench_path)).rows:
        values = {k: v for k, v in row.items() if k not in _ENTRY_KEYS}
        found.append(HistoryEntry(row["channel"], row["method"], row["date"], values,
                                  dict(row.get("previous", {}))))
    return tuple(found)


def _new_text(bench: _BenchText, current: Mapping[str, Mapping[str, object]],
              rows: Sequence[Mapping[str, object]]) -> str:
    """The bench file with ``current`` tables set and ``rows`` added to the history: every other
    byte as it was (the operator's part, comments below the line, the line endings)."""
    nl = bench.newline
    if bench.tail is None:
        head = bench.head.rstrip("\r\n") + nl
        tail = ""
        start = head + nl + MARKER + nl
    else:
        tail = bench.tail
        start = bench.head + MARKER
    for channel, values in current.items():
        tail = with_current(tail, channel, values, nl)
    return start + with_rows(tail, rows, nl)


def save(bench_path: Path, result: CalibrationResult, *,
         now: dt.datetime | None = None) -> SavedCalibration:
    """Write ``result`` into the bench file (see the module docstring); returns what was done.

    Saves from several processes at once are taken one after the other: each holds the bench
    file's lock (:func:`_bench_file_locked`) while it reads the file, adds its entries and
    replaces it, so every save's history is kept. Only the tables it updates and the history
    entries it adds change: every other byte is kept, the byte-order mark and the line endings
    too. The new file is checked by reading it back (the section must hold what was meant) and
    by loading it as a channel map before it replaces the old one."""
    path = Path(bench_path)
    with _bench_file_locked(path):
        bench = _read(path)
        current: dict[str, dict[str, object]] = {}
        rows = []
        entries = history_entries(result)
        for entry in entries:
            keys = _CURRENT_KEYS.get(entry.method)
            if keys is not None:
                current[entry.channel] = {"method": entry.method, "date": entry.date,
                                          **{k: entry.values[k] for k in keys}}
            row = {"channel": entry.channel, "method": entry.method, "date": entry.date,
                   **entry.values}
            if entry.previous:
                row["previous"] = entry.previous
            rows.append(row)
        new_text = _new_text(bench, current, rows)
        temporary = path.with_name(f".{path.name}.{os.getpid()}.new")
        with temporary.open("x", encoding="utf-8", newline="") as handle:
            handle.write(new_text)
            handle.flush()
            os.fsync(handle.fileno())
        try:
            try:
                _check_written(temporary, bench, current, rows)
                load_channel_map(temporary)
            except (ConfigurationError, ConfigFileError) as err:  # named after the bench file
                raise ConfigurationError(str(err).replace(str(temporary), str(path))) from None
            backup = _write_backup(path, bench.text, now)
            os.replace(temporary, path)
        finally:
            temporary.unlink(missing_ok=True)
    return SavedCalibration(path, backup, tuple(entries))


def _check_written(path: Path, before: _BenchText, current: Mapping[str, Mapping[str, object]],
                   rows: Sequence[Mapping[str, object]]) -> None:
    """The file written holds the old section, ``current`` set and ``rows`` appended."""
    after = _read(path)
    expected = {k: v for k, v in before.calibration.items() if k != "history"}
    expected.update(current)
    got = {k: v for k, v in after.calibration.items() if k != "history"}
    if got != expected or after.rows != [*before.rows, *rows]:
        raise ConfigurationError(f"{path}: the updated calibration section does not read back "
                                 "as written; the bench file is left as it was")


def _write_backup(path: Path, text: str, now: dt.datetime | None) -> Path:
    """``text`` (the file before a save) as a new ``<file>.<UTC time>.bak`` beside ``path``
    (``-2``, ``-3``, ... for several saves in one second)."""
    stamp = _utc(now).replace(":", "").replace("-", "")
    for attempt in range(1, MAX_BACKUPS_PER_SECOND + 1):
        backup = path.with_name(f"{path.name}.{stamp}" + ("" if attempt == 1 else f"-{attempt}")
                                + ".bak")
        try:
            with backup.open("x", encoding="utf-8", newline="") as handle:
                handle.write(text)
            return backup
        except FileExistsError:
            continue
    raise ConfigurationError(f"{path}: {MAX_BACKUPS_PER_SECOND} backups {path.name}.{stamp}* "
                             "exist already")


@contextmanager
def _bench_file_locked(path: Path) -> Iterator[None]:
    """While inside, this process alone updates ``path``: an exclusive lock on the file
    ``.<name>.lock`` beside it, waited for, released when the process ends however it ends."""
    with exclusive_lock(path.with_name(f".{path.name}.lock")):
        yield
