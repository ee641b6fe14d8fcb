"""The free decay of a recording as arrays, and its measured settling time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from analysis import Settling, estimate_equilibrium, settling_time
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


def measured_settling(decay: Decay, band: float) -> Settling:
    """Settling time of a recorded decay about the equilibrium estimated from its tail."""
    return settling_time(decay.t, decay.z1, band=band, z_eq=decay.z_eq)
