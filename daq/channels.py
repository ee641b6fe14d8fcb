"""The channel map: which physical channel carries which signal, in which unit and range.

The real bench's map is ``daq/bench.toml`` (validated on load). Channel names are fixed by the
program: ``z1`` and ``z2`` (laser displacement sensors, m) and ``tension_1`` .. ``tension_4``
(corner load cells, N; 1 and 2 upper corners, 3 and 4 lower).

The same file ends with a ``[calibration]`` section written by ``cdpr-bench calibrate`` (see
``daq/calibration.py``): each channel's current zero or scale with its date, and the history of
every calibration done. A channel's calibration there replaces the nominal values above it.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import enum
import re
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from daq.config_file import ConfigFileError, Table, load_toml
from daq.errors import ConfigurationError

LASER_CHANNELS = ("z1", "z2")
LOAD_CELL_CHANNELS = ("tension_1", "tension_2", "tension_3", "tension_4")
KNOWN_CHANNELS = LASER_CHANNELS + LOAD_CELL_CHANNELS


class ChannelKind(enum.Enum):
    LASER = "laser"
    LOAD_CELL = "load_cell"


def kind_of(name: str) -> ChannelKind:
    """The kind of sensor a channel name (one of ``KNOWN_CHANNELS``) is."""
    return ChannelKind.LASER if name in LASER_CHANNELS else ChannelKind.LOAD_CELL


CURRENT_METHODS = {ChannelKind.LASER: "laser two-point", ChannelKind.LOAD_CELL: "tare"}
"""The calibration that sets a channel's current values (``[calibration.<name>]``), by kind."""


EXPECTED_PRODUCTS = {ChannelKind.LOAD_CELL: "PXIe-4330", ChannelKind.LASER: "PXIe-6363"}
"""The module each kind of channel is wired to."""


@dataclass(frozen=True)
class DeviceExpectation:
    """What the bench file says about a device (``[devices.PXI1Slot2]``); 0 / '': unchecked."""

    chassis: int = 0
    slot: int = 0
    serial: str = ""
    """Hexadecimal serial number as NI MAX shows it (``0x1F0A2B3``)."""


DEFAULT_MAX_CALIBRATION_AGE_DAYS = 365.0
MAX_CALIBRATION_AGE_DAYS = (1.0, 3650.0)
"""The ages a bench file may allow: a day to ten years."""
RATE_HZ = (100.0, 25_600.0)
"""The sample rates a bench file may name. The bench records at 500 Hz; the decays are 2-3 Hz,
so 100 Hz is still 33 samples a period at the highest (and the simulated bench's blocks of 50
samples overrun its buffer at 50 Hz). 25.6 kHz is the PXIe-4330's highest rate (25.6 kS/s per
channel); a rate the modules cannot make exactly is refused when configured, by the read-back
(docs/real-bench.md, One clock)."""
LASER_RANGE_M = 1.0
"""A laser channel's min and max lie within +-1 m (the Omron sensors measure 300 mm)."""
LOAD_CELL_RANGE_N = 1000.0
"""A load cell channel's min and max lie within +-1 kN (the bench's cells are 30 N)."""
RESOLUTION_OF_RANGE = (1e-9, 1e-3)
"""A channel's resolution as a fraction of its range (max - min): a 24-bit converter resolves
6e-8 of its range, and the 30 mm release on the lasers' 300 mm range needs steps of 0.3 mm at
most (a coarser resolution rounds the decay away: no release is ever seen)."""
SLOPE_M_PER_V = (1e-6, 1.0)
"""A laser scale's |slope|: from 1 um/V to 1 m/V (+-10 V onto +-10 um .. +-10 m)."""
OFFSET_M = 1.0
"""A laser scale's |offset| at most 1 m."""
RATED_OUTPUT_MV_PER_V = (0.1, 100.0)
"""A bridge's rated output (mV/V): load cells rate 0.5 to 4 mV/V."""
RATED_FORCE_N = (0.1, 10_000.0)
"""A load cell's rated force (N): the bench's are 30 N."""
BRIDGE_RESISTANCE_OHM = (50.0, 100_000.0)
"""A bridge's nominal resistance: 120, 350 and 1000 ohm are the usual ones."""
SHUNT_RESISTANCE_OHM = (1e3, 1e8)
"""A certificate's shunt resistor (the PXIe-4330's own is 100 kohm)."""
MAX_CHASSIS, MAX_SLOT = 255, 18
"""PXI chassis numbers NI MAX gives, and the slots of the largest PXI chassis."""
PHYSICAL_CHANNEL = re.compile(r"[A-Za-z0-9_]{1,64}/ai[0-9]{1,3}", re.IGNORECASE | re.ASCII)
"""One analog input, as NI names it: the device (ASCII letters, digits, _), then ``/ai`` and
its number (no range such as ``ai0:3``, no list ``ai0,ai1``; NI modules have at most a few
hundred inputs)."""
MAX_BENCH_NAME_CHARS = 200
"""The bench's name is written into every recording and report heading."""
HEX_SERIAL = re.compile(r"(0x)?[0-9A-Fa-f]+")


@dataclass(frozen=True)
class TareLimits:
    """What ``calibrate tare`` accepts (the bench file's ``[tare]``), as fractions of each
    cell's rated output (RO), the way load-cell datasheets state a zero balance."""

    max_shift_from_previous: float = 0.01
    """The new zero against the last tare's: 1 % RO (0.3 N on a 30 N cell). A slack cable
    weighs grams; a zero that moved more is a cable still loaded, or a damaged cell."""
    max_shift_from_certificate: float = 0.03
    """The new zero against the certificate's zero balance (0 when it states none): 3 % RO,
    a datasheet zero-balance tolerance of about 2 % RO plus 1 % RO for the mounting."""
    max_drift: float = 0.001
    """Change of the reading over the averaging window (a linear fit's slope times the window):
    0.1 % RO (0.03 N on a 30 N cell). More is a bridge still warming up or a creeping cable."""


@dataclass(frozen=True)
class LinearScale:
    """Volts to SI: ``value = slope * volts + offset`` (laser calibration).

    A negative slope is an inverted mounting (the sensor looks at the target from above)."""

    slope: float
    offset: float


@dataclass(frozen=True)
class BridgeCalibration:
    """Two-point linear calibration of a full-bridge load cell: ``zero_mv_per_v`` at 0 N (the
    cell's zero balance, from the tare), ``zero + rated_output`` at the rated force."""

    rated_output_mv_per_v: float
    rated_force_n: float
    excitation_v: float
    nominal_resistance_ohm: float
    zero_mv_per_v: float = 0.0
    remote_sense: bool = False
    """Excitation sensed at the bridge (six-wire cable) rather than at the module."""

    def newtons(self, mv_per_v: float) -> float:
        """The force (N) this calibration gives for a bridge reading (mV/V)."""
        return (mv_per_v - self.zero_mv_per_v) * self.rated_force_n / self.rated_output_mv_per_v


@dataclass(frozen=True)
class Certificate:
    """A load cell's calibration certificate (the rated output is ``BridgeCalibration``'s)."""

    serial: str
    date: str
    """Date of the certificate's calibration, ISO 8601."""
    zero_mv_per_v: float = 0.0
    """The zero balance the certificate states (0: none stated)."""
    shunt_mv_per_v: float | None = None
    """The output change the certificate measured with a shunt of ``shunt_resistance_ohm``
    across one arm, signed as the certificate gives it (None: not stated)."""
    shunt_resistance_ohm: float | None = None


@dataclass(frozen=True)
class ChannelCalibration:
    """The calibration in effect for a channel: when and how it was done (``calibrate``)."""

    date: str
    """ISO 8601 UTC time of the calibration ('' when the channel was never calibrated here)."""
    method: str
    """``tare``, ``laser two-point``, or ``nominal`` (values of the channel table)."""


@dataclass(frozen=True)
class ChannelSpec:
    """One acquired signal, in SI units (m for lasers, N for load cells)."""

    name: str
    kind: ChannelKind
    physical_channel: str
    units: str
    minimum: float
    maximum: float
    resolution: float
    zero: bool
    """Whether the run's zeroing step subtracts this channel's reading at rest."""
    description: str = ""
    scale: LinearScale | None = None
    bridge: BridgeCalibration | None = None
    certificate: Certificate | None = None
    calibration: ChannelCalibration = ChannelCalibration("", "nominal")

    @property
    def device(self) -> str:
        """Device part of the physical channel (``PXI1Slot2`` of ``PXI1Slot2/ai0``)."""
        return self.physical_channel.split("/", 1)[0]


@dataclass(frozen=True)
class ChannelMap:
    """The bench's channels in acquisition order, and the shared sample rate."""

    channels: tuple[ChannelSpec, ...]
    rate_hz: float
    name: str = "bench"
    source: str = ""
    max_calibration_age_days: float = DEFAULT_MAX_CALIBRATION_AGE_DAYS
    """A run with an older calibration (or none) warns."""
    devices: dict[str, DeviceExpectation] = dataclasses.field(default_factory=dict)
    tare_limits: TareLimits = TareLimits()

    def __post_init__(self) -> None:
        names = [c.name for c in self.channels]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"channel map {self.source or self.name}: duplicate channel")
        if "z1" not in names:
            raise ConfigurationError(
                f"channel map {self.source or self.name}: the z1 laser channel is required"
            )

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def __getitem__(self, name: str) -> ChannelSpec:
        return self.channels[self.index(name)]

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def zero_offsets(self, at_rest: np.ndarray) -> dict[str, float]:
        """The zero of each channel marked ``zero`` (its mean over ``at_rest``, shape (n_channels,
        n)), 0 for the others; subtracted from the readings that follow."""
        return {spec.name: float(row.mean()) if spec.zero else 0.0
                for spec, row in zip(self.channels, at_rest, strict=True)}

    def without(self, *names: str) -> ChannelMap:
        """The same map without some channels (e.g. z2 when no damper is mounted)."""
        kept = tuple(c for c in self.channels if c.name not in names)
        return dataclasses.replace(self, channels=kept)


def _channel(table: Table) -> ChannelSpec:
    name = table.string("name", choices=KNOWN_CHANNELS)
    kind = kind_of(name)
    declared = table.string("kind", choices=[k.value for k in ChannelKind])
    if declared != kind.value:
        table.fail(f"{table.where}: channel {name!r} must be of kind {kind.value!r}")
    units = table.string("units", choices=["m"] if kind is ChannelKind.LASER else ["N"])
    reach = LASER_RANGE_M if kind is ChannelKind.LASER else LOAD_CELL_RANGE_N
    minimum = table.number("min", minimum=-reach, maximum=reach)
    maximum = table.number("max", minimum=-reach, maximum=reach)
    if maximum <= minimum:
        table.fail(f"{table.where}: max ({maximum:g}) must be greater than min ({minimum:g})")
    physical = table.string("physical_channel")
    if not PHYSICAL_CHANNEL.fullmatch(physical):
        table.fail(f"{table.where}: physical_channel {physical!r} is not like 'PXI1Slot2/ai0': "
                   "one analog input, the device then /ai and its number (no range, no list)")
    scale = bridge = certificate = None
    if kind is ChannelKind.LASER:
        scale_table = table.table("scale")
        scale = _scale(scale_table, scale_table.number("slope_m_per_v"),
                       scale_table.number("offset_m", 0.0, minimum=-OFFSET_M, maximum=OFFSET_M))
        scale_table.finish()
    else:
        bridge_table = table.table("bridge")
        bridge = BridgeCalibration(
            rated_output_mv_per_v=_within(bridge_table, "rated_output_mv_per_v",
                                          RATED_OUTPUT_MV_PER_V),
            rated_force_n=_within(bridge_table, "rated_force_n", RATED_FORCE_N),
            excitation_v=bridge_table.number("excitation_v", exclusive_minimum=0.0, maximum=10.0),
            nominal_resistance_ohm=_within(bridge_table, "nominal_resistance_ohm",
                                           BRIDGE_RESISTANCE_OHM),
            remote_sense=bridge_table.boolean("remote_sense", False),
        )
        if bridge_table.has("shunt_resistance_ohm"):
            bridge_table.fail(
                f"key {bridge_table.where}.shunt_resistance_ohm: no longer used: the shunt "
                "check reads the module's resistor from the driver; a certificate's shunt "
                "value goes into certificate (shunt_mv_per_v, shunt_resistance_ohm)")
        bridge_table.finish()
        cert = table.table("certificate", None)
        if cert is not None:
            certificate = _certificate(cert, bridge.rated_output_mv_per_v)
    fine, coarse = (fraction * (maximum - minimum) for fraction in RESOLUTION_OF_RANGE)
    spec = ChannelSpec(
        name=name,
        kind=kind,
        physical_channel=physical,
        units=units,
        minimum=minimum,
        maximum=maximum,
        resolution=table.number("resolution", minimum=fine, maximum=coarse),
        zero=table.boolean("zero", kind is ChannelKind.LASER),
        description=table.string("description", ""),
        scale=scale,
        bridge=bridge,
        certificate=certificate,
    )
    table.finish()
    return spec


def _within(table: Table, key: str, bounds: tuple[float, float], default: object = ...) -> float:
    """The number ``key`` of ``table``, refused outside ``bounds`` (low, high)."""
    return table.number(key, default, minimum=bounds[0], maximum=bounds[1])


def _scale(table: Table, slope: float, offset: float) -> LinearScale:
    """A laser scale, its slope refused when 0 or outside SLOPE_M_PER_V."""
    low, high = SLOPE_M_PER_V
    if slope == 0.0:
        table.fail(f"key '{table.where}.slope_m_per_v': must not be 0 "
                   "(negative: an inverted mounting)")
    if not low <= abs(slope) <= high:
        table.fail(f"key '{table.where}.slope_m_per_v': {slope:g} must be {low:g} to {high:g} "
                   "m/V, or -1 m/V to -1e-06 m/V (negative: an inverted mounting)")
    return LinearScale(slope, offset)


def _zero(table: Table, rated_output_mv_per_v: float, default: object = ...) -> float:
    """A bridge's zero balance (mV/V), within its rated output either side."""
    return table.number("zero_mv_per_v", default, minimum=-rated_output_mv_per_v,
                        maximum=rated_output_mv_per_v)


def _certificate(cert: Table, rated_output_mv_per_v: float) -> Certificate:
    shunt = cert.number("shunt_mv_per_v", None, minimum=-rated_output_mv_per_v * 100,
                        maximum=rated_output_mv_per_v * 100)
    resistor = _within(cert, "shunt_resistance_ohm", SHUNT_RESISTANCE_OHM, None)
    if (shunt is None) != (resistor is None):
        cert.fail(f"{cert.where}: shunt_mv_per_v and shunt_resistance_ohm go together (the "
                  "certificate's shunt output and the resistor it was measured with)")
    if shunt == 0.0:
        cert.fail(f"key {cert.where}.shunt_mv_per_v: must not be 0")
    found = Certificate(cert.string("serial"), _date(cert, "date"),
                        _zero(cert, rated_output_mv_per_v, 0.0), shunt, resistor)
    cert.finish()
    return found


def _tare_limits(table: Table | None) -> TareLimits:
    if table is None:
        return TareLimits()
    default = TareLimits()
    limits = TareLimits(*(table.number(key, getattr(default, key), exclusive_minimum=0.0,
                                       maximum=0.5)
                          for key in ("max_shift_from_previous", "max_shift_from_certificate",
                                      "max_drift")))
    table.finish()
    return limits


def _devices(table: Table | None, used: set[str]) -> dict[str, DeviceExpectation]:
    if table is None:
        return {}
    found = {}
    for name in list(table.data):
        if name not in used:
            table.fail(f"[devices.{name}]: no channel of this file is on {name!r}")
        device = table.table(name)
        serial = device.string("serial", "")
        if serial and not HEX_SERIAL.fullmatch(serial):
            device.fail(f"key devices.{name}.serial: {serial!r} is not hexadecimal (digits "
                        "0-9 and A-F, optionally after 0x, as NI MAX shows it)")
        found[name] = DeviceExpectation(
            device.integer("chassis", 0, minimum=1, maximum=MAX_CHASSIS),
            device.integer("slot", 0, minimum=1, maximum=MAX_SLOT), serial)
        device.finish()
    table.finish()
    return found


def _date(table: Table, key: str, default: object = ...) -> str:
    """An ISO 8601 date or date-time (a TOML date or a string), as a string."""
    value = table.raw(key, default, expected="a date such as 2026-01-31")
    if value is default and default is not ...:
        return str(value)
    text = value.isoformat() if isinstance(value, dt.date | dt.datetime) else value
    if not isinstance(text, str):
        table.fail(f"key {table.where}.{key}: expected a date such as 2026-01-31")
    try:
        parse_date(text)
    except ValueError:
        table.fail(f"key {table.where}.{key}: {text!r} is not an ISO 8601 date")
    return text


def parse_date(text: str) -> dt.datetime:
    """An ISO 8601 date or date-time as an aware UTC datetime (a plain date: its midnight UTC)."""
    when = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    return when if when.tzinfo is not None else when.replace(tzinfo=dt.UTC)


def _apply_calibration(spec: ChannelSpec, table: Table) -> ChannelSpec:
    """The channel with its current calibration from ``[calibration.<name>]``."""
    method = table.string("method")
    if method != CURRENT_METHODS[spec.kind]:
        table.fail(f"key '{table.where}.method': {method!r} does not apply to {spec.name}, a "
                   f"{spec.kind.value.replace('_', ' ')} ({CURRENT_METHODS[spec.kind]} only)")
    done = ChannelCalibration(_date(table, "date"), method)
    if spec.kind is ChannelKind.LASER:
        scale = _scale(table, table.number("slope_m_per_v"),
                       table.number("offset_m", minimum=-OFFSET_M, maximum=OFFSET_M))
        spec = dataclasses.replace(spec, scale=scale, calibration=done)
    else:
        assert spec.bridge is not None
        bridge = dataclasses.replace(
            spec.bridge, zero_mv_per_v=_zero(table, spec.bridge.rated_output_mv_per_v))
        spec = dataclasses.replace(spec, bridge=bridge, calibration=done)
    table.finish()
    return spec


def _distinct(root: Table, channels: tuple[ChannelSpec, ...]) -> tuple[ChannelSpec, ...]:
    """``channels``, refused when two share a name or a physical channel (NI names are
    case-insensitive: ``pxi1slot2/AI0`` is ``PXI1Slot2/ai0``)."""
    names: dict[str, int] = {}
    wires: dict[str, int] = {}
    for number, spec in enumerate(channels, start=1):
        first = names.setdefault(spec.name, number)
        if first != number:
            root.fail(f"channel {spec.name!r} is named twice ([[channels]] number {first} and "
                      f"{number}): each channel once")
        wire = spec.physical_channel.strip().lower()
        first = wires.setdefault(wire, number)
        if first != number:
            other = channels[first - 1].name
            root.fail(f"channels {other!r} and {spec.name!r} are both on physical channel "
                      f"{spec.physical_channel!r}: each sensor needs its own input")
    return channels


def load_channel_map(path: Path | None = None) -> ChannelMap:
    """Read and validate a bench file; the repository's ``daq/bench.toml`` by default."""
    if path is None:
        with resources.as_file(resources.files("daq") / "bench.toml") as default:
            return load_channel_map(default)
    try:
        root = Table(path, "", load_toml(path))
        bench = root.table("bench")
        name = bench.string("name")
        if not 0 < len(name.strip()) <= MAX_BENCH_NAME_CHARS:
            bench.fail(f"key 'bench.name': {len(name)} characters: name the bench in 1 to "
                       f"{MAX_BENCH_NAME_CHARS}")
        rate = bench.number("rate_hz")
        if not RATE_HZ[0] <= rate <= RATE_HZ[1]:
            bench.fail(f"key 'bench.rate_hz': {rate:g} Hz is outside 100 Hz to 25.6 kHz (the "
                       "bench records at 500 Hz; the decays are 2-3 Hz; the PXIe-4330 samples "
                       "at 25.6 kS/s at most)")
        max_age = _within(bench, "max_calibration_age_days", MAX_CALIBRATION_AGE_DAYS,
                          DEFAULT_MAX_CALIBRATION_AGE_DAYS)
        bench.finish()
        channels = _distinct(root, tuple(_channel(t) for t in root.tables("channels")))
        devices = _devices(root.table("devices", None), {c.device for c in channels})
        tare_limits = _tare_limits(root.table("tare", None))
        calibration = root.table("calibration", None)
        if calibration is not None:
            known = {c.name for c in channels}
            calibration.raw("history", [])  # read by daq.calibration; kept as it is
            for key in list(calibration.data):
                if key == "history":
                    continue
                if key not in known:
                    calibration.fail(f"[calibration.{key}]: no channel {key!r} in this file")
                done = calibration.table(key)
                channels = tuple(_apply_calibration(c, done) if c.name == key else c
                                 for c in channels)
            calibration.finish()
        root.finish()
        return ChannelMap(channels, rate, name, str(path), max_age, devices, tare_limits)
    except ConfigFileError as err:
        raise ConfigurationError(str(err)) from None
