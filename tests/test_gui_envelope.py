"""The min/max envelope keeps every bin's extremes, in time order, whatever the block layout."""

import numpy as np
import pytest

from app.gui.envelope import MAX_BINS, MinMaxEnvelope


@pytest.mark.parametrize("block", [1, 7, 50, 333, 5000])
def test_every_bins_extremes_in_time_order_for_any_block_size(block):
    rng = np.random.default_rng(block)
    data = rng.normal(size=(2, 4321))
    env = MinMaxEnvelope(2, 10_000, 500.0, bin_size=50)
    for first in range(0, data.shape[1], block):
        env.add(first, data[:, first:first + block])
    x, y = env.curve(1)
    n_bins = -(-4321 // 50)
    assert x.size == y.size == 2 * n_bins
    for b in (0, 17, n_bins - 1):  # hand-computed extremes of three bins, the last one partial
        chunk = data[1, 50 * b:50 * (b + 1)]
        first, second = sorted([chunk.argmin(), chunk.argmax()])
        assert (y[2 * b], y[2 * b + 1]) == (chunk[first], chunk[second])
        assert x[2 * b] == pytest.approx((50 * b + first) / 500.0)
        assert x[2 * b + 1] == pytest.approx((50 * b + second) / 500.0)


def test_a_sine_is_traced_through_its_extremes():
    t = np.arange(5000) / 500.0
    z = np.sin(2 * np.pi * 2.0 * t)  # 2 Hz, 12.5 bins of 0.1 s per period
    env = MinMaxEnvelope(1, 5000, 500.0, bin_size=50)
    env.add(0, z[None, :])
    x, y = env.curve(0)
    assert np.all(np.diff(x) >= 0)  # a path forward in time, never a zigzag back
    assert np.allclose(y, np.sin(2 * np.pi * 2.0 * x), atol=1e-12)  # points of the signal
    assert y.max() == pytest.approx(1.0, abs=1e-3) and y.min() == pytest.approx(-1.0, abs=1e-3)


def test_a_skipped_range_is_a_gap_and_overflow_is_dropped():
    env = MinMaxEnvelope(1, 1000, 100.0, bin_size=10)
    env.add(0, np.ones((1, 20)))
    env.add(50, np.full((1, 2000), 3.0))
    x, y = env.curve(0)
    assert y.size == 200
    assert np.isnan(y[4:10]).all() and np.isnan(x[4:10]).all()
    assert (y[10:] == 3.0).all() and (y[:4] == 1.0).all()


def test_bins_grow_so_that_a_long_run_stays_under_the_bound():
    env = MinMaxEnvelope(6, 7200 * 500, 500.0)
    assert env.bin_size * MAX_BINS >= 7200 * 500 and env.bin_size >= 50
