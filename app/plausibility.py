"""Is an imported record physically what the bench can produce? Refusals name the likely cause.

Checked against the bench's channel map (each channel's range), the model's natural frequencies
(the sample rate must resolve them) and the release (a displacement the bench can apply, about
the rest position). SI units in, a UsageError with a hint out.
"""

from __future__ import annotations

import numpy as np

from analysis import Model, Parameters
from analysis.simulation import highest_frequency
from app.errors import UsageError
from app.limits import MAX_RELEASE_M, MAX_SAMPLES, MIN_RELEASE_M, NYQUIST_FACTOR
from daq.channels import ChannelMap
from daq.limits import MAX_DURATION_S

MAX_RATE_HZ = 100_000.0
"""Fastest sample rate accepted for an imported record."""
TAIL_FRACTION = 0.1
"""The last tenth of a decay is where it rests: its median is the rest position."""


def check_record(source: str, time: np.ndarray, channels: dict[str, np.ndarray], release: int,
                 model: Model, parameters: Parameters, bench: ChannelMap) -> None:
    """Refuse a record whose units, rate, offset or channels cannot be the bench's."""
    n = time.size
    if n > MAX_SAMPLES:
        raise UsageError(f"{source}: {n} samples, at most {MAX_SAMPLES:.0e}")
    dt = float(time[1] - time[0])
    rate = 1.0 / dt
    span = float(time[-1] - time[0])
    z1 = channels["z1"]
    rest = float(np.median(z1[-max(1, int(TAIL_FRACTION * n)):]))
    amplitude = abs(float(z1[release]) - rest)
    for name, values in channels.items():
        if np.ptp(values) == 0.0:
            raise UsageError(f"{source}: channel {name} is constant ({values[0]:g}) over the "
                             "whole record: a sensor not connected? leave it out")
    if abs(rest) > amplitude:
        raise UsageError(f"{source}: z1 rests at {rest:g} m, farther from 0 than the release "
                         f"({amplitude:g} m): the record must be about the rest position "
                         "(subtract it)")
    if amplitude > MAX_RELEASE_M:
        raise UsageError(f"{source}: a release of {amplitude:g} m, beyond the largest the bench "
                         f"applies ({MAX_RELEASE_M:g} m): in mm? add --units mm")
    if amplitude < 0.1 * MIN_RELEASE_M:
        raise UsageError(f"{source}: a release of only {amplitude:.3g} m (the bench releases "
                         f"from {MIN_RELEASE_M:g} to {MAX_RELEASE_M:g} m): are z1 and z2 in m?")
    for name, values in channels.items():
        if name not in bench:
            continue
        spec = bench[name]
        low, high = float(values.min()), float(values.max())
        if low < spec.minimum or high > spec.maximum:
            hint = " (in mm? add --units mm)" if name.startswith("z") else ""
            raise UsageError(f"{source}: {name} spans [{low:g}, {high:g}] {spec.units}, beyond "
                             f"the {spec.kind.value}'s range [{spec.minimum:g}, "
                             f"{spec.maximum:g}] {spec.units}{hint}")
    highest = highest_frequency(model, parameters, amplitude)
    if not highest * NYQUIST_FACTOR <= MAX_RATE_HZ:
        raise UsageError(f"{source}: the {model.value} model's parameters give a natural "
                         f"frequency of {highest:.3g} Hz, beyond any sample rate: check the "
                         "--set values")
    nyquist = NYQUIST_FACTOR * highest
    if rate <= nyquist:
        raise UsageError(f"{source}: sampled at {rate:g} Hz, below the Nyquist rate "
                         f"{nyquist:.3g} Hz of the {model.value} model: is time_s in ms? "
                         "add --time-units ms")
    if rate > MAX_RATE_HZ:
        raise UsageError(f"{source}: sampled at {rate:g} Hz, above {MAX_RATE_HZ:g} Hz: is "
                         "time_s in s?")
    if span > MAX_DURATION_S:
        raise UsageError(f"{source}: {span:g} s long, longer than any bench record "
                         f"({MAX_DURATION_S:g} s): is time_s in s?")
