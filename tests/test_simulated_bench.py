"""The simulated bench behaves like the bench: model-fed, noisy, quantised, paced, faulty."""

import numpy as np
import pytest

from analysis import Model, Parameters, cables, simulate
from daq.backend import Backend
from daq.channels import load_channel_map
from daq.errors import (
    BufferOverflowError,
    ConfigurationError,
    DaqTimeoutError,
    DeviceLostError,
)
from daq.simulated import (
    AS_FAST_AS_POSSIBLE,
    BenchMotion,
    Fault,
    FaultKind,
    Operator,
    Sensors,
    SimulatedBench,
    parse_speed,
)

CHANNELS = load_channel_map()
RATE = CHANNELS.rate_hz


class FakeTime:
    def __init__(self):
        self.now = 100.0
        self.sleeps = []

    def clock(self):
        return self.now

    def sleep(self, seconds):
        self.sleeps.append(seconds)
        self.now += seconds


def read_all(bench, seconds, channels=CHANNELS):
    bench.open(channels)
    bench.start()
    blocks = []
    while sum(b.n_samples for b in blocks) < seconds * RATE:
        blocks.append(bench.read(timeout=5.0))
    bench.stop()
    bench.close()
    return blocks


def test_is_a_backend():
    assert isinstance(SimulatedBench(Model.TMD), Backend)


def test_blocks_are_contiguous_and_channel_major():
    blocks = read_all(SimulatedBench(Model.TMD, speed=AS_FAST_AS_POSSIBLE, seed=1), 3.0)
    index = 0
    for block in blocks:
        assert block.first_index == index and block.data.shape == (6, 50)
        index = block.end_index


def test_realtime_pacing_waits_for_the_samples():
    fake = FakeTime()
    bench = SimulatedBench(Model.TMD, speed=1.0, block_size=50, clock=fake.clock,
                           sleep=fake.sleep, seed=1)
    read_all(bench, 1.0)
    assert sum(fake.sleeps) == pytest.approx(1.0, abs=1e-9)  # 10 blocks of 0.1 s
    fake2 = FakeTime()
    fast = SimulatedBench(Model.TMD, speed=20.0, block_size=50, clock=fake2.clock,
                          sleep=fake2.sleep, seed=1)
    read_all(fast, 1.0)
    assert sum(fake2.sleeps) == pytest.approx(1.0 / 20.0)


def test_read_timeout_when_samples_cannot_arrive_in_time():
    fake = FakeTime()
    bench = SimulatedBench(Model.TMD, speed=0.01, clock=fake.clock, sleep=fake.sleep)
    bench.open(CHANNELS)
    bench.start()
    with pytest.raises(DaqTimeoutError) as err:
        bench.read(timeout=1.0)
    assert err.value.code == -200284 and fake.sleeps == [1.0]


def test_readings_are_quantised_noisy_and_offset():
    sensors = Sensors(laser_noise_m=2e-6, laser_zero_offsets_m=(3e-5, -2e-5))
    blocks = read_all(SimulatedBench(Model.TMD, sensors=sensors, speed=AS_FAST_AS_POSSIBLE,
                                     seed=3), 0.9)
    rest = np.concatenate([b.data for b in blocks], axis=1)[:, :450]  # operator at rest (1 s)
    res = CHANNELS["z1"].resolution
    assert np.allclose(rest[0] / res, np.round(rest[0] / res), atol=1e-6)
    assert rest[0].mean() == pytest.approx(3e-5, abs=1e-6)
    assert rest[1].mean() == pytest.approx(-2e-5, abs=1e-6)
    assert 1e-6 < rest[0].std() < 4e-6
    p = Parameters()
    assert rest[2].mean() == pytest.approx(2 * (p.f_pt + p.T_w), abs=0.005)
    assert rest[4].mean() == pytest.approx(2 * p.f_pt, abs=0.005)


def test_same_seed_same_data():
    a = read_all(SimulatedBench(Model.ETMD, speed=AS_FAST_AS_POSSIBLE, seed=7), 5.0)
    b = read_all(SimulatedBench(Model.ETMD, speed=AS_FAST_AS_POSSIBLE, seed=7), 5.0)
    c = read_all(SimulatedBench(Model.ETMD, speed=AS_FAST_AS_POSSIBLE, seed=8), 5.0)
    assert all(np.array_equal(x.data, y.data) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x.data, y.data) for x, y in zip(a, c, strict=True))


def test_operator_holds_then_the_model_decays():
    op = Operator(displacement_m=0.03, rest_s=1.0, ramp_s=1.0, hold_s=2.0, tremor_m=2e-5)
    bench = SimulatedBench(Model.TMD, operator=op, speed=AS_FAST_AS_POSSIBLE, seed=2)
    data = np.concatenate([b.data for b in read_all(bench, 15.0)], axis=1)
    offset = Sensors().laser_zero_offsets_m[0]
    z1 = data[0] - offset
    r = bench.release_index
    assert r == 2000
    hold = z1[1000:r]
    assert np.all(np.abs(hold - 0.03) < 5e-5)
    model = simulate(Model.TMD, z1_0=z1[r], z2_0=z1[r], duration=10.0)
    n = model.z1.size
    assert np.max(np.abs(z1[r:r + n] - model.z1)) < 2e-5  # noise + quantisation + tremor
    p = Parameters()
    tension = cables.corner_tensions(model.z1, model.v1, p.k_c, p.b_c, p.T_w, p.l_o, p.f_pt)
    assert np.max(np.abs(data[2, r:r + n] - tension[0])) < 0.06  # 6 sigma of 0.01 N


def test_manual_release():
    fake = FakeTime()
    op = Operator(release_after_hold=False)
    bench = SimulatedBench(Model.TMD, operator=op, speed=AS_FAST_AS_POSSIBLE, seed=1,
                           clock=fake.clock, sleep=fake.sleep)
    bench.open(CHANNELS)
    bench.start()
    for _ in range(60):
        bench.read(1.0)
    assert bench.release_index is None
    bench.release()
    assert bench.release_index == 3000


@pytest.mark.parametrize("speed", [AS_FAST_AS_POSSIBLE, 20.0])
def test_a_person_holding_is_real_time_then_the_decay_runs_at_speed(speed):
    fake = FakeTime()
    op = Operator(release_after_hold=False)
    bench = SimulatedBench(Model.TMD, operator=op, speed=speed, block_size=50, seed=1,
                           clock=fake.clock, sleep=fake.sleep)
    bench.open(CHANNELS)
    bench.start()
    for _ in range(40):  # 4 s of holding at 500 Hz
        bench.read(5.0)
    assert sum(fake.sleeps) == pytest.approx(4.0, abs=1e-9)
    bench.release()
    fake.sleeps.clear()
    for _ in range(100):  # 10 s of decay
        block = bench.read(5.0)
    assert block.end_index == 7000
    assert sum(fake.sleeps) == pytest.approx(10.0 / speed, abs=1e-9)


def test_free_model_refuses_a_damper_laser():
    with pytest.raises(ConfigurationError, match="remove channel z2"):
        SimulatedBench(Model.FREE).open(CHANNELS)
    SimulatedBench(Model.FREE).open(CHANNELS.without("z2"))


def test_device_lost_fault():
    bench = SimulatedBench(Model.TMD, faults=[Fault(FaultKind.DEVICE_LOST, 1.23)],
                           speed=AS_FAST_AS_POSSIBLE)
    bench.open(CHANNELS)
    bench.start()
    delivered = 0
    with pytest.raises(DeviceLostError) as err:
        while True:
            delivered = bench.read(1.0).end_index
    assert delivered == err.value.sample_index == 615
    assert err.value.code == -201003


def test_stall_fault_overflows_the_buffer():
    bench = SimulatedBench(Model.TMD, faults=[Fault(FaultKind.STALL, 2.0)],
                           speed=AS_FAST_AS_POSSIBLE)
    bench.open(CHANNELS)
    bench.start()
    delivered = 0
    with pytest.raises(BufferOverflowError) as err:
        while True:
            delivered = bench.read(1.0).end_index
    assert delivered == err.value.sample_index == 1000
    assert err.value.code == -200279


def test_realtime_overflow_when_the_reader_is_late():
    fake = FakeTime()
    bench = SimulatedBench(Model.TMD, speed=1.0, buffer_s=2.0, clock=fake.clock,
                           sleep=fake.sleep)
    bench.open(CHANNELS)
    bench.start()
    bench.read(1.0)
    fake.now += 2.5  # the reader was away longer than the buffer holds
    with pytest.raises(BufferOverflowError):
        bench.read(1.0)


def test_laser_out_of_range_fault():
    bench = SimulatedBench(Model.TMD, faults=[Fault(FaultKind.LASER_RANGE, 1.0)],
                           speed=AS_FAST_AS_POSSIBLE)
    data = np.concatenate([b.data for b in read_all(bench, 2.0)], axis=1)
    assert np.all(data[0, :500] < CHANNELS["z1"].maximum)
    assert np.all(data[0, 500:] > CHANNELS["z1"].maximum)


def test_no_release_fault():
    bench = SimulatedBench(Model.TMD, faults=[Fault(FaultKind.NO_RELEASE, 5.0)],
                           speed=AS_FAST_AS_POSSIBLE)
    data = np.concatenate([b.data for b in read_all(bench, 10.0)], axis=1)
    bench.release()
    assert bench.release_index is None
    held = round((Operator().rest_s + Operator().ramp_s) * 500)  # displaced, then held
    assert np.all(np.abs(data[0, held:] - 0.03) < 1e-4)


@pytest.mark.parametrize(
    ("text", "expected"),
    [("device_lost@12.5", Fault(FaultKind.DEVICE_LOST, 12.5)),
     ("no_release@0", Fault(FaultKind.NO_RELEASE, 0.0))],
)
def test_fault_parse(text, expected):
    assert Fault.parse(text) == expected


@pytest.mark.parametrize("text", ["boom@3", "stall", "stall@-1", "stall@x", "stall@inf"])
def test_fault_parse_errors(text):
    with pytest.raises(ValueError, match="fault"):
        Fault.parse(text)


def test_speed_parse():
    assert parse_speed("realtime") == 1.0
    assert parse_speed("max") == float("inf")
    assert parse_speed("12.5") == 12.5
    for bad in ("0", "-2", "fast", "nan"):
        with pytest.raises(ValueError, match="speed"):
            parse_speed(bad)


# -- one bench per run: what a repetition leaves, the next one finds ----------------------------

HANDS_OFF = Operator(calm_s=None)
OFFSET = Sensors().laser_zero_offsets_m[0]


def z1_of(blocks):
    return np.concatenate([b.data for b in blocks], axis=1)[0] - OFFSET


def decay_left(speed=AS_FAST_AS_POSSIBLE, fake=None):
    """A repetition stopped 4 s into its decay (released at 6 s, 10 s read): its motion, the
    release sample and the measured position there."""
    motion = BenchMotion()
    clocks = {} if fake is None else {"clock": fake.clock, "sleep": fake.sleep}
    first = SimulatedBench(Model.TMD, speed=speed, seed=2, motion=motion, **clocks)
    z1 = z1_of(read_all(first, 10.0))
    return motion, first.release_index, z1


@pytest.mark.parametrize("speed", [AS_FAST_AS_POSSIBLE, 20.0])
def test_the_next_repetition_finds_the_decay_going_on(speed):
    """Stopped mid-decay, the end effector swings on: the next repetition (hands off) reads the
    model's decay from the first one's release, continued; at a finite speed the time between
    the two (here 1.5 s of the clock) passes at that speed too, at ``max`` none does."""
    fake = FakeTime()
    motion, r, z1 = decay_left(speed, fake)
    assert r == round((Operator().release_s) * RATE) and z1.size == 5000
    fake.now += 1.5
    between = 0 if speed == AS_FAST_AS_POSSIBLE else round(1.5 * speed * RATE)
    second = SimulatedBench(Model.TMD, operator=HANDS_OFF, speed=speed, seed=3, motion=motion,
                            clock=fake.clock, sleep=fake.sleep)
    later = z1_of(read_all(second, 5.0))
    model = simulate(Model.TMD, z1_0=z1[r], z2_0=z1[r], duration=100.0)
    k = z1.size - r + between + np.arange(later.size)
    assert np.max(np.abs(later - model.z1[k])) < 2e-5  # noise + quantisation + tremor at r
    assert second.release_index is None  # hands off: never displaced while it moves
    fake.now += 1.5
    third = SimulatedBench(Model.TMD, operator=HANDS_OFF, speed=speed, seed=4, motion=motion,
                           clock=fake.clock, sleep=fake.sleep)
    last = z1_of(read_all(third, 2.0))  # and on: where the second one left it
    k = k[-1] + 1 + between + np.arange(last.size)
    assert np.max(np.abs(last - model.z1[k])) < 2e-5


def test_a_held_end_effector_is_let_go_when_the_recording_ends():
    motion = BenchMotion()
    held = SimulatedBench(Model.TMD, faults=[Fault(FaultKind.NO_RELEASE, 5.0)],
                          speed=AS_FAST_AS_POSSIBLE, seed=2, motion=motion)
    z1 = z1_of(read_all(held, 8.0))
    assert abs(z1[-1] - 0.03) < 5e-5  # still held when the recording ended
    second = SimulatedBench(Model.TMD, operator=HANDS_OFF, speed=AS_FAST_AS_POSSIBLE, seed=3,
                            motion=motion)
    later = z1_of(read_all(second, 5.0))
    model = simulate(Model.TMD, z1_0=z1[-1], z2_0=z1[-1], duration=5.0)
    n = min(later.size, model.z1.size)
    assert np.max(np.abs(later[:n] - model.z1[:n])) < 3e-5  # falls freely from the hold


def test_the_operator_calms_a_swinging_bench_then_goes_on_as_usual():
    motion, _, _ = decay_left()
    second = SimulatedBench(Model.TMD, speed=AS_FAST_AS_POSSIBLE, seed=3, motion=motion)
    later = z1_of(read_all(second, 12.0))
    calm = round(Operator().calm_s * RATE)
    assert np.ptp(later[:500]) > 0.01  # still swinging by centimetres at the start
    rest = later[calm:calm + round(Operator().rest_s * RATE)]
    assert np.max(np.abs(rest)) < 5 * 2e-6 + 2e-6  # then at rest: only the lasers' noise
    assert second.release_index == calm + round(Operator().release_s * RATE)
    third = SimulatedBench(Model.TMD, speed=AS_FAST_AS_POSSIBLE, seed=4)  # a new motion: at rest
    assert np.max(np.abs(z1_of(read_all(third, 2.0)))) < 5 * 2e-6 + 2e-6
