"""The at-rest gate before the zero: the judgement (daq.at_rest), the engine's wait for it, the
protocols' [at_rest] table."""

import math
from pathlib import Path

import numpy as np
import pytest

from app.protocol import ProtocolError, load_protocol
from daq.acquisition import Acquisition, AcquisitionSettings, Phase
from daq.at_rest import AtRestLimits, RestJudge
from daq.backend import Block, DeviceInfo
from daq.channels import load_channel_map
from daq.errors import NotAtRestError
from daq.reader import open_recording
from daq.recording import RunStatus

ROOT = Path(__file__).parent.parent
CHANNELS = load_channel_map()
RATE = CHANNELS.rate_hz
WINDOW = round(AtRestLimits().window_s * RATE)
ZERO = round(AcquisitionSettings().zero_s * RATE)
LASER_NOISE, LASER_RESOLUTION, CELL_NOISE = 2e-6, 2e-6, 0.01
"""The simulated sensors' (docs/simulated-bench.md), from which the defaults are derived."""
LASER_SD = math.hypot(LASER_NOISE, LASER_RESOLUTION / math.sqrt(12))
"""What a laser at rest reads: its noise and its quantisation (uniform over one step)."""
SLOPE_SD = LASER_SD * math.sqrt(12 / WINDOW) * RATE / WINDOW
"""The SD of the slope fitted to a window of that noise (least squares)."""


def at_rest(n, seed=0, offset=0.01):
    """n samples of a bench at rest: every channel's noise and resolution, z1 at ``offset``."""
    rng = np.random.default_rng(seed)
    data = np.empty((len(CHANNELS.channels), n))
    for row, spec in enumerate(CHANNELS.channels):
        laser = spec.kind.value == "laser"
        level = (offset if spec.name == "z1" else -0.004) if laser else 12.0
        noise = rng.normal(0.0, LASER_NOISE if laser else CELL_NOISE, n)
        data[row] = np.round((level + noise) / spec.resolution) * spec.resolution
    return data


def first_at_rest(data, block):
    judge = RestJudge(CHANNELS, AtRestLimits())
    for first in range(0, data.shape[1], block):
        ends, calm = judge.feed(first, data[:, first:first + block])
        if calm.any():
            return int(ends[np.argmax(calm)]), judge
    return None, judge


def test_a_bench_at_rest_passes_at_its_first_full_window():
    """The sensors' own noise is well inside the defaults (SD 2.1 µm of 5 µm, drift noise
    0.11 µm/s of 1 µm/s, 0.01 N of 0.05 N), for every seed."""
    for seed in range(20):
        found, judge = first_at_rest(at_rest(3 * WINDOW, seed), 250)
        assert found == WINDOW
        sd = float(judge.summary(at=found).split("z1 SD ")[1].split(" ")[0])
        assert sd == pytest.approx(LASER_SD * 1e6, rel=0.1)


@pytest.mark.parametrize(("what", "channel", "measure", "expected", "tolerance"), [
    # a sine of amplitude A has an SD of A / sqrt(2), beside the noise
    ("swing", "z1", "SD", math.hypot(10e-6 / math.sqrt(2), LASER_SD), 0.05 * 7e-6),
    # 3 µm/s is only 1.7 µm of SD over 2 s: the slope sees it
    ("creep", "z2", "drift", 3e-6, 4 * SLOPE_SD),
    # a load cell ten times noisier than at rest
    ("cable", "tension_3", "SD", 0.1, 0.005),
])
def test_what_moves_is_named_with_how_much(what, channel, measure, expected, tolerance):
    data = at_rest(4 * WINDOW)
    t = np.arange(data.shape[1]) / RATE
    row = CHANNELS.index(channel)
    if what == "swing":
        data[row] += 10e-6 * np.sin(2 * np.pi * 2.2 * t)
    elif what == "creep":
        data[row] += 3e-6 * t
    else:
        data[row] += np.random.default_rng(5).normal(0.0, 0.0995, t.size)
    found, judge = first_at_rest(data, 1000)
    assert found is None
    check = judge.check(waited_s=t[-1])
    assert not check.at_rest and check.window_full
    worst = check.unsteady[0]
    assert (worst.channel, worst.measure) == (channel, measure)
    assert worst.value == pytest.approx(expected, abs=tolerance)
    assert channel in check.describe() and "waited 8 s of at most 120 s" in check.describe()


@pytest.mark.parametrize("block", [1, 37, 50, 1000, 4000])
def test_the_moment_of_rest_does_not_depend_on_the_blocks(block):
    """A swing of 1 mm that stops at its peak at sample ``still``: the first window at rest is
    the first that holds none of it, whatever the blocks."""
    data = at_rest(4000)
    still = 1250
    t = np.arange(still) / RATE
    data[0, :still] += 1e-3 * np.cos(2 * np.pi * 2.0 * (t - t[-1]))
    found, _ = first_at_rest(data, block)
    assert found == still + WINDOW


def test_limits_are_bounded():
    with pytest.raises(ValueError, match="window_s"):
        AtRestLimits(window_s=0.5)
    with pytest.raises(ValueError, match="max_sd_m"):
        AtRestLimits(max_sd_m=1e-6)  # below what the lasers read at rest: could never pass
    with pytest.raises(ValueError, match="no window could ever be judged"):
        AtRestLimits(window_s=10.0, max_wait_s=5.0)
    assert AtRestLimits(max_wait_s=None).max_wait_s is None


# -- the engine waits ------------------------------------------------------------------------


class Scripted:
    """Blocks cut from a prepared array (every channel), then the bench at rest."""

    def __init__(self, data, block=500):
        self.data, self.block = data, block

    def open(self, channels):
        self.next = 0
        return DeviceInfo(backend="scripted")

    def start(self):
        pass

    def read(self, timeout):
        first = self.next
        self.next += self.block
        part = self.data[:, first:self.next]
        if part.shape[1] < self.block:
            part = np.concatenate([part, at_rest(self.block - part.shape[1], first)], axis=1)
        return Block(first, part)

    def stop(self):
        pass

    def close(self):
        pass


def record(writer_factory, data, name, *, block=500, progress=None, **settings):
    factory = writer_factory(name, CHANNELS)
    settings.setdefault("max_duration_s", 1.0)
    result = Acquisition(Scripted(data, block), CHANNELS, factory,
                         AcquisitionSettings(**settings), on_progress=progress,
                         progress_interval_s=0.0).run()
    return factory.path, result


def swinging(seconds, amplitude=1e-3):
    """A swing that stops at a peak at the end of ``seconds``."""
    data = at_rest(round(seconds * RATE))
    t = np.arange(data.shape[1]) / RATE
    data[:2] += amplitude * np.cos(2 * np.pi * 2.2 * (t - t[-1]))
    return data


def test_the_zero_waits_for_the_bench_to_come_to_rest(writer_factory):
    """A bench swinging for 5 s: the engine waits (and says why), then zeroes at rest. Without
    the wait the zero would be the swing's mean over its first 0.5 s, millimetres off."""
    moving = swinging(5.0)
    still = moving.shape[1]
    seen = []
    path, result = record(writer_factory, moving, "wait.h5",
                          progress=seen.append, release_timeout_s=2.0)
    with open_recording(path) as rec:
        events = {e.kind: e.sample_index for e in rec.events}
        offsets = rec.zero_offsets
    assert events["at_rest"] == still + WINDOW and events["zeroed"] == still + WINDOW + ZERO
    assert offsets["z1"] == pytest.approx(0.01, abs=3e-6)  # the level at rest, not the swing
    waiting = [p for p in seen if p.phase is Phase.WAITING_FOR_REST and p.rest.window_full]
    assert waiting and all(p.rest.unsteady[0].channel in ("z1", "z2") for p in waiting)
    assert all(p.rest is None for p in seen if p.phase is not Phase.WAITING_FOR_REST)
    # no release follows here: the timeout counts from the zero, not from the start
    assert result.status is RunStatus.FAILED and "of the zero" in str(result.error)
    assert result.samples >= events["zeroed"] + 2.0 * RATE


@pytest.mark.parametrize("block", [50, 1000, 3001])
def test_a_bench_never_at_rest_fails_at_the_bound_with_nothing_zeroed(writer_factory, block):
    at = AtRestLimits(max_wait_s=30.0)
    path, result = record(writer_factory, swinging(60.0), f"never{block}.h5", block=block,
                          at_rest=at)
    assert result.status is RunStatus.FAILED and isinstance(result.error, NotAtRestError)
    assert not result.error.device_error
    assert result.samples == 30 * RATE  # the samples up to the bound, whatever the blocks
    assert "bench not at rest within 30 s: z" in str(result.error)
    with open_recording(path) as rec:
        assert rec.status is RunStatus.FAILED and rec.n_samples == 30 * RATE
        assert [e.kind for e in rec.events] == ["fault:not_at_rest", "stop"]
        assert all(math.isnan(v) for v in rec.zero_offsets.values())  # nothing zeroed


def test_a_bench_that_moves_during_the_zero_is_waited_for_again(writer_factory):
    data = at_rest(4 * WINDOW)
    bump = WINDOW + ZERO // 2  # within the zero that follows the first window at rest
    data[0, bump:bump + 25] += 2e-4
    path, _ = record(writer_factory, data, "bump.h5")
    with open_recording(path) as rec:
        kinds = [(e.kind, e.sample_index) for e in rec.events]
    assert kinds[:2] == [("at_rest", WINDOW), ("not_at_rest", WINDOW + ZERO)]
    assert kinds[2] == ("at_rest", bump + 25 + WINDOW)  # the first window without the bump
    assert kinds[3] == ("zeroed", bump + 25 + WINDOW + ZERO)


def test_without_a_bound_the_wait_goes_on(writer_factory):
    moving = swinging(150.0)
    path, _ = record(writer_factory, moving, "long.h5", release_timeout_s=1.0,
                     at_rest=AtRestLimits(max_wait_s=None))
    with open_recording(path) as rec:
        assert rec.events[0].kind == "at_rest"
        assert rec.events[0].sample_index == moving.shape[1] + WINDOW


# -- the protocols' [at_rest] table ----------------------------------------------------------


def protocol_with(tmp_path, table):
    text = (ROOT / "protocols/free.toml").read_text() + "\n[at_rest]\n" + table
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


def test_a_protocol_sets_its_limits_and_defaults_the_others(tmp_path):
    assert load_protocol(ROOT / "protocols/free.toml").at_rest == AtRestLimits()
    p = load_protocol(protocol_with(tmp_path, "window_s = 4\nmax_wait_s = 300\n"))
    assert p.at_rest == AtRestLimits(window_s=4.0, max_wait_s=300.0)


@pytest.mark.parametrize(("table", "words"), [
    ("window_s = 0.2\n", ["at_rest.window_s", "minimum 1"]),
    ("max_sd_m = 5\n", ["at_rest.max_sd_m", "maximum 0.001"]),  # 5 m: mm meant for m?
    ("max_tension_sd_n = 0.001\n", ["at_rest.max_tension_sd_n", "minimum 0.02"]),
    ("max_drift_m_per_s = 'x'\n", ["at_rest.max_drift_m_per_s", "a number"]),
    ("max_wait_s = 1e9\n", ["at_rest.max_wait_s", "maximum 3600"]),
    ("window_s = 20\nmax_wait_s = 10\n", ["max_wait_s = 10 is shorter than window_s = 20"]),
    ("max_spread = 1\n", ["unknown key 'at_rest.max_spread'"]),
])
def test_bad_limits_are_refused_at_load(tmp_path, table, words):
    with pytest.raises(ProtocolError) as err:
        load_protocol(protocol_with(tmp_path, table))
    for word in words:
        assert word in str(err.value)
