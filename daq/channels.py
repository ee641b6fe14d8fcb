"""The channel map: which physical channel carries which signal, in which unit and range.

The real bench's map is ``daq/bench.toml`` (validated on load). Channel names are fixed by the
program: ``z1`` and ``z2`` (laser displacement sensors, m) and ``tension_1`` .. ``tension_4``
(corner load cells, N; 1 and 2 upper corners, 3 and 4 lower).
"""

from __future__ import annotations

import enum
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


@dataclass(frozen=True)
class LinearScale:
    """Volts to SI: ``value = slope * volts + offset`` (laser calibration)."""

    slope: float
    offset: float


@dataclass(frozen=True)
class BridgeCalibration:
    """Two-point linear calibration of a full-bridge load cell: rated output at rated force."""

    rated_output_mv_per_v: float
    rated_force_n: float
    excitation_v: float
    nominal_resistance_ohm: float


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
        return ChannelMap(kept, self.rate_hz, self.name, self.source)


def _channel(table: Table) -> ChannelSpec:
    name = table.string("name", choices=KNOWN_CHANNELS)
    kind = ChannelKind.LASER if name in LASER_CHANNELS else ChannelKind.LOAD_CELL
    declared = table.string("kind", choices=[k.value for k in ChannelKind])
    if declared != kind.value:
        table.fail(f"{table.where}: channel {name!r} must be of kind {kind.value!r}")
    units = table.string("units", choices=["m"] if kind is ChannelKind.LASER else ["N"])
    minimum = table.number("min")
    maximum = table.number("max")
    if maximum <= minimum:
        table.fail(f"{table.where}: max ({maximum:g}) must be greater than min ({minimum:g})")
    physical = table.string("physical_channel")
    if "/" not in physical:
        table.fail(f"{table.where}: physical_channel {physical!r} is not like 'PXI1Slot2/ai0'")
    scale = bridge = None
    if kind is ChannelKind.LASER:
        scale_table = table.table("scale")
        scale = LinearScale(
            slope=scale_table.number("slope_m_per_v", exclusive_minimum=0.0),
            offset=scale_table.number("offset_m", 0.0),
        )
        scale_table.finish()
    else:
        bridge_table = table.table("bridge")
        bridge = BridgeCalibration(
            rated_output_mv_per_v=bridge_table.number("rated_output_mv_per_v", exclusive_minimum=0),
            rated_force_n=bridge_table.number("rated_force_n", exclusive_minimum=0.0),
            excitation_v=bridge_table.number("excitation_v", exclusive_minimum=0.0, maximum=10.0),
            nominal_resistance_ohm=bridge_table.number("nominal_resistance_ohm",
                                                       exclusive_minimum=0.0),
        )
        bridge_table.finish()
    spec = ChannelSpec(
        name=name,
        kind=kind,
        physical_channel=physical,
        units=units,
        minimum=minimum,
        maximum=maximum,
        resolution=table.number("resolution", exclusive_minimum=0.0),
        zero=table.boolean("zero", kind is ChannelKind.LASER),
        description=table.string("description", ""),
        scale=scale,
        bridge=bridge,
    )
    table.finish()
    return spec


def load_channel_map(path: Path | None = None) -> ChannelMap:
    """Read and validate a bench file; the repository's ``daq/bench.toml`` by default."""
    if path is None:
        with resources.as_file(resources.files("daq") / "bench.toml") as default:
            return load_channel_map(default)
    try:
        root = Table(path, "", load_toml(path))
        bench = root.table("bench")
        name = bench.string("name")
        rate = bench.number("rate_hz", exclusive_minimum=0.0)
        bench.finish()
        channels = tuple(_channel(t) for t in root.tables("channels"))
        root.finish()
        return ChannelMap(channels, rate, name, str(path))
    except ConfigFileError as err:
        raise ConfigurationError(str(err)) from None
