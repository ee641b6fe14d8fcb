"""Settling time of a decay record.

Definition used throughout cdpr-bench (the paper gives none): the last time at which
``|z - z_eq|`` exceeds ``band * |z(0) - z_eq|``, located by linear interpolation between the
last sample outside the band and the next one. A record whose last sample is outside the band has
not settled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEFAULT_BAND = 0.05


@dataclass(frozen=True)
class Settling:
    """Settling of one record: ``time_s`` is NaN when the record never settled."""

    time_s: float
    band: float
    threshold_m: float
    """Half-width of the band, ``band * reference``, in m."""
    z_eq_m: float
    settled: bool
    note: str = ""
    """For simulations, how settling was proved or why it could not be; empty for records."""


def settling_time(
    t: np.ndarray,
    z: np.ndarray,
    *,
    band: float = DEFAULT_BAND,
    z_eq: float = 0.0,
    reference: float | None = None,
) -> Settling:
    """Settling time (s) of samples ``z`` (m) at times ``t`` (s) about ``z_eq``.

    ``reference`` is the displacement the band is relative to; by default ``|z[0] - z_eq|``.
    """
    t = np.asarray(t, dtype=float)
    z = np.asarray(z, dtype=float)
    if t.shape != z.shape or t.ndim != 1 or t.size < 2:
        raise ValueError(f"t and z must be 1-D of equal length >= 2, got {t.shape} and {z.shape}")
    if not 0.0 < band < 1.0:
        raise ValueError(f"band = {band!r}: must be a fraction in (0, 1)")
    ref = abs(z[0] - z_eq) if reference is None else abs(float(reference))
    if not math.isfinite(ref) or ref == 0.0:
        raise ValueError("the reference displacement is zero: no band can be defined")
    threshold = float(band * ref)
    excess = np.abs(z - z_eq) - threshold
    outside = np.flatnonzero(excess > 0.0)
    if outside.size == 0:
        return Settling(float(t[0]), band, threshold, z_eq, True)
    k = int(outside[-1])
    if k == z.size - 1:
        return Settling(math.nan, band, threshold, z_eq, False)
    # excess[k] > 0 >= excess[k + 1]: linear interpolation of the crossing
    frac = excess[k] / (excess[k] - excess[k + 1])
    return Settling(float(t[k] + frac * (t[k + 1] - t[k])), band, threshold, z_eq, True)


def estimate_equilibrium(z: np.ndarray, tail_fraction: float = 0.1) -> float:
    """Rest position (m) of a decay record, from its last ``tail_fraction``.

    The tail may still oscillate: the estimate is the mean over the whole cycles it contains
    (between its first and last upward crossing of its median), which a partial cycle cannot
    bias; the median when it holds fewer than one cycle.
    """
    z = np.asarray(z, dtype=float)
    if z.size == 0 or not 0.0 < tail_fraction <= 1.0:
        raise ValueError("need samples and a tail fraction in (0, 1]")
    tail = z[-max(1, round(z.size * tail_fraction)):]
    centre = float(np.median(tail))
    above = tail >= centre
    up = np.flatnonzero(~above[:-1] & above[1:]) + 1
    if up.size < 2:
        return centre
    return float(np.mean(tail[up[0]:up[-1]]))
