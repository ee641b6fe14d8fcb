"""Nothing lost in the acquisition: callbacks, a fault in the release's block, start time,
durability at the close, the run log."""

import datetime as dt
import logging
from pathlib import Path

import h5py
import numpy as np
import pytest

from analysis import Model
from daq import recording as recording_module
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.errors import SensorRangeError
from daq.reader import open_recording, validate_recording
from daq.recording import RunStatus
from daq.run_log import LOG_NAME, RunLog
from daq.simulated import AS_FAST_AS_POSSIBLE, Fault, FaultKind, SimulatedBench

CHANNELS = load_channel_map()


def bench(**kwargs):
    return SimulatedBench(Model.TMD, seed=5, speed=AS_FAST_AS_POSSIBLE, **kwargs)


def test_a_failing_progress_callback_never_stops_the_recording(writer_factory, caplog):
    calls = []

    def broken(progress):
        calls.append(progress)
        raise BrokenPipeError("the display went away")

    factory = writer_factory("cb.h5", CHANNELS)
    acquisition = Acquisition(bench(), CHANNELS, factory,
                              AcquisitionSettings(max_duration_s=5.0), on_progress=broken,
                              progress_interval_s=0.0)
    with caplog.at_level(logging.INFO, logger="daq"):
        result = acquisition.run()
    assert result.status is RunStatus.COMPLETE and result.decay_samples == 5 * 500
    assert acquisition.callback_errors == len(calls) > 10
    tracebacks = [r for r in caplog.records if r.exc_info is not None]
    assert len(tracebacks) == 1 and "progress callback failed" in tracebacks[0].getMessage()
    assert validate_recording(factory.path).ok


def test_a_range_fault_in_the_release_block_keeps_the_release(writer_factory):
    """Blocks of 4 s: the release and the laser losing its target 0.3 s later share one."""
    probe = bench(block_size=2000)
    probe.open(CHANNELS)
    probe.start()
    while probe.release_index is None:
        probe.read(5.0)
    release = probe.release_index
    probe.close()
    lost_at = release / 500 + 0.3
    b = bench(block_size=2000, faults=[Fault(FaultKind.LASER_RANGE, lost_at)])
    factory = writer_factory("range.h5", CHANNELS)
    result = Acquisition(b, CHANNELS, factory, AcquisitionSettings(max_duration_s=20.0)).run()
    assert isinstance(result.error, SensorRangeError)
    assert release // 2000 == int(lost_at * 500) // 2000  # one block
    assert result.release_index is not None and abs(result.release_index - release) <= 1
    with open_recording(factory.path) as rec:
        kinds = [e.kind for e in rec.events]
        assert kinds[-3:] == ["release", "fault:sensor_range", "stop"]
        assert rec.release_index == result.release_index


class _Clock:
    """A wall clock that moves only when asked (POSIX seconds)."""

    def __init__(self, start):
        self.now = start

    def __call__(self):
        return self.now


def test_start_time_is_the_time_of_sample_0(writer_factory):
    clock = _Clock(1_800_000_000.0)
    b = bench()
    start = b.start

    def slow_start():  # the hardware takes 2 s to start
        clock.now += 2.0
        start()

    b.start = slow_start
    factory = writer_factory("t0.h5", CHANNELS)
    Acquisition(b, CHANNELS, factory, AcquisitionSettings(max_duration_s=1.0),
                wall_clock=clock).run()
    expected = dt.datetime.fromtimestamp(1_800_000_001.0, dt.UTC)
    with open_recording(factory.path) as rec:
        assert dt.datetime.fromisoformat(rec.start_time) == expected
    with h5py.File(factory.path, "r") as f:
        assert f["entry/acquisition/start_time_uncertainty_s"][()] == 1.0


def test_the_close_fsyncs_the_samples_before_the_final_status(writer_factory, monkeypatch):
    seen = []
    real = recording_module.os.fsync

    def fsync(fd):
        seen.append(fd)
        real(fd)

    monkeypatch.setattr(recording_module.os, "fsync", fsync)
    factory = writer_factory("sync.h5", CHANNELS)
    statuses = []
    original = recording_module.RecordingWriter._fsync

    def spy(self):
        statuses.append(bytes(self._status[()]).decode())
        original(self)

    monkeypatch.setattr(recording_module.RecordingWriter, "_fsync", spy)
    result = Acquisition(bench(), CHANNELS, factory,
                         AcquisitionSettings(max_duration_s=1.0)).run()
    assert result.status is RunStatus.COMPLETE
    # the samples first (status still running), then the status; both reach the disk
    assert statuses == ["running", "complete"] and len(seen) >= 2


def test_the_run_log_keeps_tracebacks_with_the_run_id(tmp_path, writer_factory):
    class Broken(SimulatedBench):
        def read(self, timeout):
            block = super().read(timeout)
            if block.first_index > 1000:
                raise ZeroDivisionError("a bug")
            return block

    b = Broken(Model.TMD, seed=1, speed=AS_FAST_AS_POSSIBLE)
    factory = writer_factory("bug.h5", CHANNELS)
    with RunLog(tmp_path, "run-42") as log:
        result = Acquisition(b, CHANNELS, factory, AcquisitionSettings()).run()
    assert result.status is RunStatus.FAILED and "internal error" in str(result.error)
    text = (tmp_path / LOG_NAME).read_text()
    assert log.path == tmp_path / LOG_NAME
    assert "run=run-42" in text and "ZeroDivisionError: a bug" in text
    assert "Traceback" in text
    # the log's handler is removed again: later messages do not reach it
    logging.getLogger("daq.acquisition").error("after the run")
    assert "after the run" not in (tmp_path / LOG_NAME).read_text()
    assert np.isfinite(result.samples)


def test_the_run_log_rotates(tmp_path, monkeypatch):
    monkeypatch.setattr("daq.run_log.MAX_BYTES", 2000)
    with RunLog(tmp_path, "r"):
        for i in range(200):
            logging.getLogger("daq.test").warning("line %d of the rotating log", i)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert LOG_NAME in names and f"{LOG_NAME}.1" in names
    assert len(names) <= 1 + 5  # the current file and at most BACKUPS old ones
    assert all(p.stat().st_size <= 2100 for p in tmp_path.iterdir())


@pytest.mark.parametrize("mounting", [1.0, -1.0])
def test_an_inverted_laser_scale_is_accepted(tmp_path, mounting):
    text = Path(CHANNELS.source).read_text()
    bench_file = tmp_path / "bench.toml"
    bench_file.write_text(text.replace("slope_m_per_v = 0.03, offset_m = 0.0 }",
                                       f"slope_m_per_v = {0.03 * mounting}, offset_m = 0.0 }}",
                                       1))
    assert load_channel_map(bench_file)["z1"].scale.slope == pytest.approx(0.03 * mounting)
