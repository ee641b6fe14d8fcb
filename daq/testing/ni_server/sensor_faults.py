"""Sensor faults the simulated chassis can have, by channel name, for rehearsing the dry run
(``cdpr-bench devices --check``): what each does to the bench's values (SI) before the
channel's configuration scales them.

* ``open_bridge``: a load cell with a broken signal wire; its input floats to a rail (here a
  constant 25 mV/V at the bridge, far beyond anything the cell gives);
* ``saturated``: the input sits 2 % of the span beyond its range's maximum (overload, a
  laser's target beyond its measuring range);
* ``reversed``: the bridge's signal leads (or a laser's output) swapped: the sign flips;
* ``dead``: a laser without power or target (a constant 0 V), or a load cell whose bridge is
  disconnected and that the driver reports as a constant 0 N; no noise.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence

import numpy as np

from daq.testing.ni_server.tasks import ChannelState

OPEN_BRIDGE_MV_PER_V = 25.0


class SensorFault(enum.Enum):
    OPEN_BRIDGE = "open_bridge"
    SATURATED = "saturated"
    REVERSED = "reversed"
    DEAD = "dead"


def with_sensor_faults(chans: Sequence[ChannelState], values: np.ndarray,
                       faults: Mapping[str, SensorFault]) -> np.ndarray:
    """The bench's ``values`` (one row per channel of ``chans``) as the faulty sensors give
    them (a copy where a fault applies)."""
    hit = [(i, faults[c.spec.name]) for i, c in enumerate(chans) if c.spec.name in faults]
    if not hit:
        return values
    values = np.array(values, dtype=float, copy=True)
    for i, fault in hit:
        spec = chans[i].spec
        if fault is SensorFault.OPEN_BRIDGE and spec.bridge is not None:
            values[i] = OPEN_BRIDGE_MV_PER_V * (spec.bridge.rated_force_n
                                                / spec.bridge.rated_output_mv_per_v)
        elif fault is SensorFault.SATURATED:
            values[i] = spec.maximum + 0.02 * (spec.maximum - spec.minimum)
        elif fault is SensorFault.REVERSED:
            values[i] = -values[i]
        elif fault is SensorFault.DEAD:
            values[i] = spec.scale.offset if spec.scale is not None else 0.0
    return values
