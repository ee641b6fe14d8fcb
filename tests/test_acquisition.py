"""The acquisition engine on the simulated bench and on small fake backends."""

import re

import numpy as np
import pytest

from analysis import Model, Parameters, settling_time, simulate
from app.decay import measured_settling, recorded_decay
from daq.acquisition import Acquisition, AcquisitionSettings, Phase, StopReason
from daq.backend import Block, DeviceInfo
from daq.channels import load_channel_map
from daq.errors import BufferOverflowError, DeviceLostError, SampleGapError, SensorRangeError
from daq.reader import open_recording, validate_recording
from daq.recording import RunStatus
from daq.simulated import (
    AS_FAST_AS_POSSIBLE,
    Fault,
    FaultKind,
    Operator,
    Sensors,
    SimulatedBench,
)

CHANNELS = load_channel_map()


def bench(model=Model.TMD, **kwargs):
    kwargs.setdefault("speed", AS_FAST_AS_POSSIBLE)
    kwargs.setdefault("seed", 11)
    return SimulatedBench(model, **kwargs)


def run(backend, factory, channels=CHANNELS, **settings):
    acquisition = Acquisition(backend, channels, factory, AcquisitionSettings(**settings))
    return acquisition, acquisition.run()


def test_a_short_run_end_to_end(writer_factory):
    b = bench()
    factory = writer_factory("run.h5", CHANNELS)
    progress = []
    acq = Acquisition(b, CHANNELS, factory, AcquisitionSettings(max_duration_s=30.0),
                      on_progress=progress.append, progress_interval_s=0.0)
    result = acq.run()
    assert result.status is RunStatus.COMPLETE and result.stop_reason is StopReason.DURATION
    assert abs(result.release_index - b.release_index) <= 1
    assert result.decay_samples == 30 * 500
    assert validate_recording(factory.path).ok
    with open_recording(factory.path) as rec:
        assert rec.n_samples == result.samples
        kinds = [e.kind for e in rec.events]
        assert kinds == ["at_rest", "zeroed", "armed", "release", "stop"]
        # at rest from the start: judged over the first 2 s window, then zeroed over 0.5 s
        assert [e.sample_index for e in rec.events[:2]] == [1000, 1250]
        offsets = rec.zero_offsets
        assert offsets["z1"] == pytest.approx(Sensors().laser_zero_offsets_m[0], abs=1e-6)
        assert offsets["tension_1"] == 0.0  # load cells keep absolute tension
        assert rec.signal("z1")[result.release_index] == pytest.approx(0.03, abs=1e-4)
        # the live buffer holds the newest samples exactly as recorded
        first, live = acq.live.latest(1000)
        assert np.array_equal(live[0], rec.signal("z1", zeroed=False)[first:first + 1000])
    samples = [p.samples for p in progress]
    assert samples == sorted(samples) and progress[-1].phase is Phase.DONE


def test_whole_tmd_run_keeps_every_sample_and_the_model_settling_time(writer_factory):
    """The issue's must-show: 1200 s at max speed, 600,000 samples after the release, no gap,
    and the recorded settling time equal to the model's within what the noise allows."""
    b = bench(seed=5)
    factory = writer_factory("tmd.h5", CHANNELS)
    _, result = run(b, factory, max_duration_s=1200.0)
    assert result.status is RunStatus.COMPLETE
    assert result.decay_samples == 600_000
    with open_recording(factory.path) as rec:
        t = rec.time
        assert np.allclose(np.diff(t), 1 / 500, atol=1e-9)  # contiguous, no gap
        assert rec.n_samples == rec.samples_written == result.samples
        decay = recorded_decay(rec)
        measured = measured_settling(decay, 0.05)
    z0 = b._trajectory.z1[0]
    model = simulate(Model.TMD, z1_0=z0, duration=1200.0)
    expected = settling_time(model.t, model.z1, band=0.05)
    # Noise (2 um rms) and quantisation (2 um) can move the last band exceedance by the time the
    # envelope needs to fall by a few noise widths, plus one half period.
    peaks = np.abs(model.z1[(model.t > expected.time_s - 20) & (model.t < expected.time_s + 20)])
    slope = (peaks[:5000].max() - peaks[-5000:].max()) / 30.0  # m/s, envelope fall rate
    tolerance = (5 * 2e-6 + 2e-6) / slope + 0.5
    assert abs(measured.time_s - expected.time_s) < tolerance
    assert tolerance < 5.0  # the check stays meaningful (settling times are ~356 s)


def test_stop_when_settled(writer_factory):
    _, result = run(bench(), writer_factory("s.h5", CHANNELS), max_duration_s=1200.0,
                    stop_when_settled=True, settle_margin_s=20.0)
    assert result.stop_reason is StopReason.SETTLED and result.status is RunStatus.COMPLETE
    assert 300 < result.decay_samples / 500 < 420


def test_stop_request_aborts_and_keeps_the_samples(writer_factory):
    factory = writer_factory("a.h5", CHANNELS)
    acquisition = None

    def stop_after_some(progress):
        if progress.samples > 5000:
            acquisition.request_stop()

    acquisition = Acquisition(bench(), CHANNELS, factory, AcquisitionSettings(),
                              on_progress=stop_after_some, progress_interval_s=0.0)
    result = acquisition.run()
    assert result.status is RunStatus.ABORTED
    with open_recording(factory.path) as rec:
        assert rec.status is RunStatus.ABORTED and rec.n_samples == result.samples > 5000
    assert "aborted" in validate_recording(factory.path).verdict


@pytest.mark.parametrize(
    ("fault", "error", "index"),
    [("device_lost@3.1", DeviceLostError, 1550), ("stall@5", BufferOverflowError, 2500),
     ("laser_range@6.01", SensorRangeError, 3005)],
)
def test_faults_fail_the_run_with_the_samples_before_saved(writer_factory, fault, error, index):
    factory = writer_factory("f.h5", CHANNELS)
    _, result = run(bench(faults=[Fault.parse(fault)]), factory)
    assert result.status is RunStatus.FAILED and isinstance(result.error, error)
    assert result.samples == index
    with open_recording(factory.path) as rec:
        assert rec.status is RunStatus.FAILED and rec.n_samples == index
        faults = [e for e in rec.events if e.kind.startswith("fault:")]
        assert len(faults) == 1 and faults[0].sample_index == index
        assert faults[0].kind == f"fault:{result.error.kind}"
    verdict = validate_recording(factory.path)
    assert not verdict.ok and verdict.verdict.startswith(f"failed at sample {index}")


def test_no_release_times_out(writer_factory):
    factory = writer_factory("n.h5", CHANNELS)
    _, result = run(bench(faults=[Fault(FaultKind.NO_RELEASE, 8.0)]), factory,
                    release_timeout_s=8.0)
    assert result.status is RunStatus.FAILED and result.error.kind == "timeout"
    assert re.match(r"no release within 8 s of the zero: the end effector was displaced and "
                    r"held but not let go; zeroed at [0-9.]+ s, recorded up to [0-9.]+ s",
                    str(result.error))
    assert str(result.error).endswith("allow more time with release_timeout_s in the protocol")
    assert validate_recording(factory.path).verdict.startswith("failed")


def test_no_displacement_times_out_saying_so(writer_factory):
    factory = writer_factory("still.h5", CHANNELS)
    _, result = run(ScriptedBackend(np.zeros(10_000)), factory, release_timeout_s=2.0)
    assert result.error.kind == "timeout"
    # blocks of 50 samples at 500 Hz: noticed in the block after 2.0 s, which ends at 2.1 s
    assert re.match(r"no release within 2 s of the zero: the end effector was never displaced "
                    r"to 15 mm \(half the release\); zeroed at [0-9.]+ s, recorded up to "
                    r"[0-9.]+ s\.", str(result.error))


class GappyBackend:
    """Delivers blocks of a constant, skipping samples 300..309."""

    def open(self, channels):
        self.n = len(channels.names)
        self.next = 0
        return DeviceInfo(backend="gappy")

    def start(self):
        pass

    def read(self, timeout):
        first = self.next + (10 if self.next == 300 else 0)
        self.next = first + 50
        return Block(first, np.zeros((self.n, 50)))

    def stop(self):
        pass

    def close(self):
        pass


def test_a_gap_is_never_silent(writer_factory):
    factory = writer_factory("g.h5", CHANNELS)
    _, result = run(GappyBackend(), factory)
    assert isinstance(result.error, SampleGapError) and result.samples == 300
    with open_recording(factory.path) as rec:
        assert [e.kind for e in rec.events][-2:] == ["fault:gap", "stop"]
        assert rec.events[-2].sample_index == 300 and rec.n_samples == 300


def test_free_model_run_without_damper_laser(writer_factory):
    channels = CHANNELS.without("z2")
    factory = writer_factory("free.h5", channels, model=Model.FREE)
    _, result = run(bench(Model.FREE), factory, channels=channels, max_duration_s=20.0)
    assert result.status is RunStatus.COMPLETE
    with open_recording(factory.path) as rec:
        assert rec.channel_names == channels.names and rec.model is Model.FREE
        assert rec.parameters == Parameters()


def test_settings_are_validated():
    with pytest.raises(ValueError, match="max_duration_s"):
        AcquisitionSettings(max_duration_s=0.0)
    with pytest.raises(ValueError, match="settle_band"):
        AcquisitionSettings(settle_band=1.5)


@pytest.mark.parametrize("block", [1, 50, 1000])
@pytest.mark.parametrize("hold", [0.0, 0.3, 1.5])
def test_release_found_in_any_block_layout(writer_factory, block, hold):
    """Zeroing, arming and the release may all fall inside one large block."""
    b = bench(operator=Operator(hold_s=hold), block_size=block)
    _, result = run(b, writer_factory(f"b{block}-{hold}.h5", CHANNELS), max_duration_s=2.0)
    assert abs(result.release_index - b.release_index) <= 1


class ScriptedBackend:
    """z1 from an array (other channels at rest values), in blocks of 50."""

    def __init__(self, z1):
        self.z1 = z1

    def open(self, channels):
        self.n, self.next = len(channels.names), 0
        return DeviceInfo(backend="scripted")

    def start(self):
        pass

    def read(self, timeout):
        first = self.next
        self.next += 50
        data = np.zeros((self.n, 50))
        data[0] = self.z1[first:first + 50]
        data[2:] = 20.0
        return Block(first, data)

    def stop(self):
        pass

    def close(self):
        pass


@pytest.mark.parametrize("disturbance", ["glitch", "dip", "drift"])
def test_short_disturbances_during_the_hold_are_not_releases(writer_factory, disturbance):
    rate = 500.0
    rest = 1250  # at rest while the engine judges (2 s) and zeroes (0.5 s)
    t = np.arange(20_000) / rate
    release = rest + 2000
    decay = simulate(Model.TMD, z1_0=0.03, duration=(t.size - release + 1) / rate)
    z1 = np.where(t < rest / rate + 0.5, 0.0, 0.03)
    z1[release:] = decay.z1[: z1.size - release]
    if disturbance == "glitch":
        z1[rest + 1500] -= 0.003
    elif disturbance == "dip":
        z1[rest + 1500:rest + 1530] -= 0.0025
    else:  # the hand drifts down at 25 mm/s for 0.2 s
        z1[rest + 1300:rest + 1400] -= 0.025 * np.arange(100) / rate
        z1[rest + 1400:release] -= 0.025 * 100 / rate
    _, result = run(ScriptedBackend(z1), writer_factory(f"{disturbance}.h5", CHANNELS),
                    max_duration_s=10.0)
    assert abs(result.release_index - release) <= 1


def test_an_unexpected_error_still_closes_the_file_as_failed(writer_factory):
    factory = writer_factory("boom.h5", CHANNELS)
    b = bench()
    read = b.read

    def buggy_read(timeout):  # a bug in a backend (a display error no longer stops a run)
        block = read(timeout)
        if block.first_index > 3000:
            raise ZeroDivisionError("backend bug")
        return block

    b.read = buggy_read
    acquisition = Acquisition(b, CHANNELS, factory, AcquisitionSettings())
    result = acquisition.run()
    assert result.status is RunStatus.FAILED and "backend bug" in str(result.error)
    verdict = validate_recording(factory.path)
    assert verdict.verdict.startswith("failed at sample") and verdict.n_samples > 3000


@pytest.mark.parametrize("duration_s", [1e-3, 1.5e-3])
def test_a_duration_below_one_sample_still_keeps_the_release_sample(writer_factory, duration_s):
    """A decay shorter than one sample interval (2 ms at 500 Hz) still records the release
    sample itself: the file must hold its own release index, or validate calls it corrupt."""
    factory = writer_factory(f"short-{duration_s}.h5", CHANNELS)
    _, result = run(bench(), factory, max_duration_s=duration_s)
    assert result.status is RunStatus.COMPLETE and result.decay_samples >= 1
    assert validate_recording(factory.path).ok
