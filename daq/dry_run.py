"""The dry run before a first recording: configure and commit every task, read a second or two,
and judge each channel's readings (``cdpr-bench devices --check``).

Flags, from the readings alone (the bench at rest, cables under their pretension):

* ``open bridge``: a load cell reads more than ``OPEN_BRIDGE_FACTOR`` times its rated force: a
  broken bridge wire lets the input float to a rail, far beyond anything the cell gives;
* ``saturated``: a reading at or beyond the channel's range (the input clips there: overload,
  a target out of the laser's range, a range set too small);
* ``wrong sign``: a load cell reads a compression beyond ``WRONG_SIGN_FRACTION`` of its rated
  force (and five standard deviations): a cable only pulls, so the bridge's signal leads are
  swapped or the scale's sign is wrong;
* ``dead laser``: a laser whose readings do not change at all over the read (less than its
  resolution from minimum to maximum): no power, no target or an open cable; a live sensor
  always moves by at least its resolution;
* ``flatline``: the same for a load cell (a constant reading, 0 N included: a disconnected
  bridge that the driver reports as a constant, a dead input); a live bridge always shows its
  noise.

The flags give their numbers in the units the operator reads (``DISPLAY_UNITS``: lasers in mm).
"""

from __future__ import annotations

import contextlib
from dataclasses import asdict, dataclass

import numpy as np

from daq.backend import Backend, DeviceInfo
from daq.channels import ChannelKind, ChannelMap, ChannelSpec
from daq.errors import DaqError

MIN_SECONDS, MAX_SECONDS = 0.2, 10.0
"""Bounds of the dry run's reading time (s)."""
OPEN_BRIDGE_FACTOR = 3.0
WRONG_SIGN_FRACTION = 0.05
_READ_TIMEOUT_S = 10.0
DISPLAY_UNITS = {"m": ("mm", 1e3), "N": ("N", 1.0)}
"""SI unit -> (the unit shown to the operator, its factor)."""


def shown(value: float, units: str, digits: int = 4) -> str:
    """``value`` (SI ``units``) as the operator reads it: ``-75 mm``, ``+12.5 N``."""
    unit, factor = DISPLAY_UNITS.get(units, (units, 1.0))
    return f"{value * factor:.{digits}g} {unit}"


@dataclass(frozen=True)
class ChannelCheck:
    """One channel's readings over the dry run (SI units) and what is wrong with them."""

    name: str
    physical_channel: str
    kind: str
    units: str
    mean: float
    sd: float
    minimum: float
    maximum: float
    flags: tuple[str, ...]

    def as_dict(self) -> dict[str, object]:
        return {**asdict(self), "flags": list(self.flags)}


@dataclass(frozen=True)
class DryRun:
    """What the dry run read: samples per channel, the read-back rate, each channel's check."""

    samples: int
    sample_rate_hz: float
    synchronisation: str
    channels: tuple[ChannelCheck, ...]

    @property
    def ok(self) -> bool:
        return not any(c.flags for c in self.channels)


def channel_flags(spec: ChannelSpec, values: np.ndarray) -> tuple[str, ...]:
    """What is wrong with one channel's readings (see the module docstring)."""
    mean, sd = float(np.mean(values)), float(np.std(values))
    low, high = float(np.min(values)), float(np.max(values))
    tolerance = 1e-3 * (spec.maximum - spec.minimum)
    if spec.bridge is not None and abs(mean) > OPEN_BRIDGE_FACTOR * spec.bridge.rated_force_n:
        return (f"open bridge: reads {mean:+.1f} N, more than {OPEN_BRIDGE_FACTOR:g} x the "
                f"{spec.bridge.rated_force_n:g} N the cell is rated for (a broken bridge wire "
                "or a loose connector)",)
    if spec.kind is ChannelKind.LOAD_CELL and spec.bridge is not None:
        limit = WRONG_SIGN_FRACTION * spec.bridge.rated_force_n
        if mean < -limit and mean < -5.0 * sd:
            return (f"wrong sign: reads a compression of {mean:+.2f} N; a cable only pulls "
                    "(bridge signal leads swapped, or the scale's sign)",)
    if high >= spec.maximum - tolerance or low <= spec.minimum + tolerance:
        return (f"saturated: readings at the range's limit ({shown(spec.minimum, spec.units)} "
                f"to {shown(spec.maximum, spec.units)})",)
    if high - low < spec.resolution:
        if spec.kind is ChannelKind.LASER:
            return ("dead laser: the reading does not change at all (no power, no target or an "
                    "open cable)",)
        return (f"flatline: a constant {shown(mean, spec.units)} (it does not change by its "
                f"{shown(spec.resolution, spec.units)} resolution; a live bridge shows its "
                "noise): a disconnected bridge or cable, or a dead input",)
    return ()


def dry_run(backend: Backend, channels: ChannelMap, seconds: float) -> DryRun:
    """Open (configure and commit) every task of ``channels``, read ``seconds``, close; each
    channel's mean, SD, minimum, maximum and flags. A configuration error is raised as it is."""
    try:  # a refused open (the identity check) ends its lease too
        info: DeviceInfo = backend.open(channels)
        backend.start()
        rate = info.sample_rate_hz or channels.rate_hz
        wanted = max(1, round(seconds * rate))
        blocks, have = [], 0
        while have < wanted:
            block = backend.read(_READ_TIMEOUT_S)
            blocks.append(block.data)
            have += block.data.shape[1]
    finally:
        with contextlib.suppress(DaqError):  # the read's own error is the one to report
            backend.stop()
        backend.close()
    data = np.concatenate(blocks, axis=1)[:, :wanted]
    checks = tuple(
        ChannelCheck(spec.name, spec.physical_channel, spec.kind.value, spec.units,
                     float(np.mean(row)), float(np.std(row)), float(np.min(row)),
                     float(np.max(row)), channel_flags(spec, row))
        for spec, row in zip(channels.channels, data, strict=True))
    return DryRun(wanted, rate, info.synchronisation, checks)
