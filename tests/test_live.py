"""The live buffer keeps the newest samples in order; ``since`` hands over every new one."""

import numpy as np

from daq.live import LiveBuffer


def feed(buffer, total, block):
    for first in range(0, total, block):
        n = min(block, total - first)
        buffer.append(first, np.vstack([np.arange(first, first + n), -np.arange(first, first + n)]))


def test_latest_and_since_across_the_wrap():
    buffer = LiveBuffer(("a", "b"), capacity=7, rate_hz=10.0)
    feed(buffer, 23, 3)
    first, data = buffer.latest(5)
    assert first == 18 and data[0].tolist() == [18, 19, 20, 21, 22]
    assert (data[1] == -data[0]).all()
    first, data = buffer.since(20)
    assert first == 20 and data[0].tolist() == [20, 21, 22]
    first, data = buffer.since(3)  # older than kept: from the oldest kept, the gap visible
    assert first == 16 and data[0].tolist() == list(range(16, 23))
    first, data = buffer.since(23)
    assert first == 23 and data.shape == (2, 0)


def test_polling_with_since_sees_every_sample_once():
    buffer = LiveBuffer(("a", "b"), capacity=50, rate_hz=10.0)
    seen = []
    cursor = 0
    for first in range(0, 1000, 13):
        n = min(13, 1000 - first)
        buffer.append(first, np.vstack([np.arange(first, first + n)] * 2))
        start, data = buffer.since(cursor)
        assert start == cursor
        seen += data[0].tolist()
        cursor = start + data.shape[1]
    assert seen == list(range(1000))
