"""The free decay of a recording as arrays, and its measured settling time."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from analysis import (
    Model,
    Parameters,
    Settling,
    estimate_equilibrium,
    settling_time,
    simulate,
    simulated_settling_time,
)
from daq.reader import Recording


@dataclass(frozen=True)
class Decay:
    """z1 (and z2) from the release on, zeroed; ``t`` in s from the release."""

    t: np.ndarray
    z1: np.ndarray
    z2: np.ndarray | None
    z_eq: float


def recorded_decay(rec: Recording, tail_fraction: float = 0.1) -> Decay | None:
    """The decay part of a recording, or None when it holds no release."""
    release = rec.release_index
    if release is None or release >= rec.n_samples - 1:
        return None
    z1 = rec.signal("z1")[release:]
    z2 = rec.signal("z2")[release:] if "z2" in rec.channel_names else None
    t = np.arange(z1.size) / rec.rate_hz
    return Decay(t, z1, z2, estimate_equilibrium(z1, tail_fraction))


MIN_TAIL_S = 10.0


def measured_settling(decay: Decay, band: float, min_tail_s: float = MIN_TAIL_S) -> Settling:
    """Settling time of a recorded decay about the equilibrium estimated from its tail.

    A record counts as settled only when it stayed inside the band for at least ``min_tail_s``
    after the settling time (a record cut short is not settled just because its last sample
    happens to be inside).
    """
    result = settling_time(decay.t, decay.z1, band=band, z_eq=decay.z_eq)
    if result.settled and decay.t[-1] - result.time_s < min_tail_s:
        return replace(result, time_s=math.nan, settled=False)
    return result


@dataclass(frozen=True)
class ModelComparison:
    """A recorded decay against the model of its own parameters, from the measured release."""

    simulated: Settling
    rms_residual_m: float
    release_displacement_m: float
    simulated_z1: np.ndarray


def compare_with_model(decay: Decay, model: Model, parameters: Parameters, band: float,
                       max_duration_s: float = 2400.0) -> ModelComparison:
    """Simulate ``model`` from the measured release (z1, z2 about equilibrium, at rest) for the
    length of the record; settling time (longer if needed to settle) and RMS residual."""
    z1_0 = float(decay.z1[0] - decay.z_eq)
    z2_0 = float(decay.z2[0] - decay.z_eq) if decay.z2 is not None else None
    rate = 1.0 / (decay.t[1] - decay.t[0])
    run = simulate(model, parameters, z1_0=z1_0, z2_0=z2_0, duration=decay.t[-1], rate=rate)
    n = min(run.z1.size, decay.z1.size)
    residual = float(np.sqrt(np.mean((decay.z1[:n] - decay.z_eq - run.z1[:n]) ** 2)))
    simulated = run.settling(band)
    if not simulated.settled:  # the record stopped before the simulation settled
        simulated = simulated_settling_time(model, parameters, z1_0=z1_0, z2_0=z2_0, band=band,
                                            duration=max_duration_s, rate=rate)
    return ModelComparison(simulated, residual, z1_0, run.z1)
