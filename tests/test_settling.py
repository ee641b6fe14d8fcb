"""Settling time on hand-built records."""

import math

import numpy as np
import pytest

from analysis import settling_time
from app.decay import Decay, measured_settling


def test_exponential_decay_has_the_analytic_settling_time():
    tau, band = 10.0, 0.05
    t = np.linspace(0.0, 100.0, 100_001)
    z = np.exp(-t / tau)
    s = settling_time(t, z, band=band)
    assert s.settled
    assert s.time_s == pytest.approx(tau * math.log(1 / band), abs=1e-6)
    assert s.threshold_m == pytest.approx(band)


def test_last_exceedance_counts_not_the_first():
    t = np.arange(10.0)
    z = np.array([1.0, 0.01, 0.01, 0.2, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
    s = settling_time(t, z, band=0.1)
    # crosses 0.1 between t=3 (0.2) and t=4 (0.01)
    assert s.time_s == pytest.approx(3 + (0.2 - 0.1) / (0.2 - 0.01))


def test_about_an_equilibrium_offset():
    t = np.arange(5.0)
    z = np.array([2.0, 1.5, 1.04, 0.98, 1.0])
    s = settling_time(t, z, band=0.1, z_eq=1.0)
    assert s.z_eq_m == 1.0 and s.threshold_m == pytest.approx(0.1)
    assert s.time_s == pytest.approx(1 + (0.5 - 0.1) / (0.5 - 0.04))


def test_never_settled_record():
    t = np.arange(4.0)
    s = settling_time(t, np.array([1.0, -0.9, 0.8, -0.7]), band=0.05)
    assert not s.settled and math.isnan(s.time_s)


@pytest.mark.parametrize("band", [0.0, 1.0, -0.1])
def test_bad_band(band):
    with pytest.raises(ValueError, match="band"):
        settling_time(np.arange(3.0), np.ones(3), band=band)


def test_zero_reference_is_an_error():
    with pytest.raises(ValueError, match="reference"):
        settling_time(np.arange(3.0), np.zeros(3))


def test_a_recording_cut_short_is_not_settled():
    t = np.arange(0, 60, 0.01)
    z = 0.03 * np.exp(-t / 10) * np.cos(2 * np.pi * t)
    whole = measured_settling(Decay(t, z, None, 0.0), 0.05)
    assert whole.settled and whole.time_s == pytest.approx(10 * math.log(20), abs=0.6)
    cut = t < whole.time_s + 5  # only 5 s inside the band: not enough to call it settled
    assert not measured_settling(Decay(t[cut], z[cut], None, 0.0), 0.05).settled
