"""The HDF5 recording: layout, flushing, crash safety, a live follower, bad files, full disk."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from analysis import Model, Parameters
from app.cli.main import main
from app.recording_checks import calibration_line, check_recordings
from daq import recording
from daq.adjustment import Adjustment
from daq.backend import Block, DeviceInfo
from daq.channels import load_channel_map
from daq.errors import RecordingError
from daq.reader import RecordingFormatError, VerdictKind, open_recording, validate_recording
from daq.recording import FORMAT_VERSION, Event, RecordingWriter, RunMetadata, RunStatus
from tests.helpers import small_tmpfs

CHANNELS = load_channel_map()
CLI = [sys.executable, "-m", "app.cli"]
FIXTURE_TMD = Path(__file__).resolve().parent.parent / "fixtures" / "recordings" / "tmd.h5"


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def metadata(**kw):
    kw.setdefault("software_version", "9.9")
    kw.setdefault("device", DeviceInfo(backend="test", devices={"PXI1Slot2": "PXIe-4330"},
                                       synchronisation="4330 sample clock exported to 6363"))
    kw.setdefault("model", Model.ETMD)
    kw.setdefault("parameters", Parameters(R_l=7.5))
    return RunMetadata(**kw)


def block(first, n, value=0.0):
    """Samples first..first+n-1, one micrometre (micronewton) a sample: within every channel's
    range for the 30,000 samples a test writes at most."""
    return Block(first, np.full((len(CHANNELS.names), n), value)
                 + 1e-6 * np.arange(first, first + n))


def test_layout_is_self_describing_and_nexus(tmp_path):
    path = tmp_path / "r.h5"
    meta = metadata(protocol_name="tmd", protocol_text='name = "tmd"\n', settings={"a": 1})
    with RecordingWriter.create(path, CHANNELS, meta) as w:
        w.append(block(0, 100))
        w.set_zero_offsets({"z1": 1e-5})
        w.set_release(40)
    with h5py.File(path, "r") as f:  # a cleanly closed file opens with plain h5py
        assert f.attrs["default"] == "entry"
        entry = f["entry"]
        assert entry.attrs["NX_class"] == "NXentry" and entry.attrs["default"] == "data"
        data = entry["data"]
        assert data.attrs["NX_class"] == "NXdata" and data.attrs["signal"] == "z1"
        assert data.attrs["axes"] == "time" and data["time"].attrs["units"] == "s"
        assert data["z1"].attrs["units"] == "m" and data["tension_2"].attrs["units"] == "N"
        assert entry["instrument/tension_2"].attrs["physical_channel"] == "PXI1Slot2/ai1"
        assert entry["instrument/z1"].attrs["slope"] == pytest.approx(0.03)
        assert entry["sample/parameters/R_l"][()] == 7.5
        assert entry["sample/parameters/R_l"].attrs["units"] == "ohm"
        assert f.attrs["cdpr_bench_format_version"] == FORMAT_VERSION
    with open_recording(path) as rec:
        assert rec.status is RunStatus.COMPLETE and rec.n_samples == 100
        assert rec.model is Model.ETMD and rec.parameters == Parameters(R_l=7.5)
        assert rec.software_version == "9.9" and rec.rate_hz == 500.0
        assert rec.synchronisation == "4330 sample clock exported to 6363"
        assert rec.devices == {"PXI1Slot2": "PXIe-4330"} and rec.settings == {"a": 1}
        assert rec.protocol_text == 'name = "tmd"\n' and rec.release_index == 40
        assert rec.signal("z1")[0] == pytest.approx(-1e-5)
        assert rec.signal("z1", zeroed=False)[0] == 0.0
        assert [e.kind for e in rec.events] == ["release", "stop"]
        assert rec.start_time <= rec.end_time
        with pytest.raises(KeyError, match="no channel 'z3'"):
            rec.signal("z3")


def test_existing_file_is_never_overwritten(tmp_path):
    path = tmp_path / "r.h5"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="already exists"):
        RecordingWriter.create(path, CHANNELS, metadata())
    assert path.read_bytes() == b"precious"


def test_flush_at_least_every_interval(tmp_path):
    clock = FakeClock()
    path = tmp_path / "r.h5"
    w = RecordingWriter.create(path, CHANNELS, metadata(), flush_interval_s=0.5, clock=clock)
    w.append(block(0, 50))
    clock.now = 0.3
    w.append(block(50, 50))
    assert w._file["entry/data/z1"].shape == (0,)  # still pending
    clock.now = 0.6
    w.append(block(100, 50))
    assert w._file["entry/data/z1"].shape == (150,)
    assert w._file["entry/acquisition/samples_written"][()] == 150
    with pytest.raises(RecordingError, match="contiguous"):
        w.append(block(200, 50))
    w.close(RunStatus.ABORTED, "stopped by the operator")
    assert "aborted at sample 150 (0.3 s): stopped by the operator" in (
        validate_recording(path).verdict
    )


def test_exception_inside_the_block_marks_the_run_failed(tmp_path):
    path = tmp_path / "r.h5"
    with pytest.raises(ZeroDivisionError), RecordingWriter.create(path, CHANNELS, metadata()) as w:
        w.append(block(0, 10))
        w.add_event(Event(10, "note", "about to fail"))
        1 / 0  # noqa: B018
    with open_recording(path) as rec:
        assert rec.status is RunStatus.FAILED and "ZeroDivisionError" in rec.status_message
        assert rec.n_samples == 10


def start_realtime_recording(path, *extra):
    return subprocess.Popen(
        [*CLI, "record", "--simulated-hardware", "--speed", "realtime", "--seed", "1",
         "--out", str(path), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def wait_for_samples(path, n, timeout=20.0) -> int:
    """Wait until a reader sees at least ``n`` samples in ``path``; returns what it saw."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            try:
                with open_recording(path) as rec:
                    if rec.n_samples >= n:
                        return rec.n_samples
            except (RecordingFormatError, OSError, KeyError):
                pass
        time.sleep(0.1)
    raise AssertionError(f"{path} never reached {n} samples")


def test_the_file_lags_the_acquisition_by_less_than_a_second(tmp_path):
    """Blocks of known duration (1 to 250 samples at 500 Hz) on a clock that advances by each
    block's duration: after every block the file holds every sample but less than one second's
    worth, with the default flush interval (what a crash can lose)."""
    clock, rate = FakeClock(), 500
    rng = np.random.default_rng(0)
    w = RecordingWriter.create(tmp_path / "r.h5", CHANNELS, metadata(), clock=clock)
    lags = []
    while w.samples_written < 60 * rate:
        n = int(rng.integers(1, rate // 2 + 1))
        clock.now += n / rate  # the block's last sample is acquired now
        w.append(block(w.samples_written, n))
        assert w._file["entry/data/z1"].shape == (w.samples_saved,)
        lags.append(w.samples_written - w.samples_saved)
    assert max(lags) < rate and lags.count(0) >= 60  # flushed at least once a second
    w.close(RunStatus.COMPLETE)


def test_kill_minus_9_leaves_a_readable_interrupted_file(tmp_path):
    path = tmp_path / "killed.h5"
    proc = start_realtime_recording(path)
    try:
        seen = wait_for_samples(path, 1000)  # what a follower read just before the kill
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    # plain h5py opens it (swmr=True is how HDF5 reads a file whose SWMR writer died)
    with h5py.File(path, "r", swmr=True) as f:
        n = f["entry/data/z1"].shape[0]
        assert f["entry/data/time"].shape[0] == n
        assert f["entry/status"][()] == b"running"
    assert n >= seen, f"{n} samples after the kill, {seen} visible before it"
    verdict = validate_recording(path)
    assert not verdict.ok and verdict.verdict.startswith(f"interrupted at sample {n}")
    assert "corrupt" not in verdict.verdict


def test_a_second_process_follows_a_running_recording(tmp_path):
    path = tmp_path / "live.h5"
    proc = start_realtime_recording(path, "--duration", "3", "--hold", "0.5")
    try:
        wait_for_samples(path, 100)
        counts = []
        with open_recording(path) as rec:
            deadline = time.monotonic() + 60  # a hang guard, not a timing goal
            while rec.status is RunStatus.RUNNING and time.monotonic() < deadline:
                counts.append(rec.n_samples)
                time.sleep(0.1)
                rec.refresh()
            status, final = rec.status, rec.n_samples
    finally:
        proc.wait(30)
    assert proc.returncode == 0, proc.stderr.read()
    # the follower saw the file grow while it was written (flushes every 0.5 s of 3.5 s)
    assert counts == sorted(counts) and len(set(counts)) >= 3, counts
    assert status is RunStatus.COMPLETE and final >= counts[-1]
    with open_recording(path) as rec:
        assert final == rec.n_samples  # the follower ends with what a new reader sees
    assert validate_recording(path).ok


def test_validator_on_bad_files(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    foreign = tmp_path / "other.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = [1, 2, 3]
    good = tmp_path / "good.h5"
    with RecordingWriter.create(good, CHANNELS, metadata()) as w:
        w.append(block(0, 20000))
    truncated = tmp_path / "truncated.h5"
    raw = good.read_bytes()
    truncated.write_bytes(raw[: len(raw) // 2])
    verdicts = {p.name: validate_recording(p) for p in (text, foreign, good, truncated)}
    assert verdicts["good.h5"].ok
    assert verdicts["notes.txt"].verdict == "not an HDF5 file"
    assert verdicts["other.h5"].verdict == "not a cdpr-bench recording"
    assert not verdicts["truncated.h5"].ok
    assert verdicts["truncated.h5"].verdict.startswith(f"truncated: {len(raw) // 2} bytes")
    assert validate_recording(tmp_path / "missing.h5").verdict == "no such file"


def test_validate_command_exit_codes(tmp_path):
    good = tmp_path / "good.h5"
    with RecordingWriter.create(good, CHANNELS, metadata()) as w:
        w.append(block(0, 10))
    bad = tmp_path / "bad.h5"
    bad.write_text("x")
    ok = subprocess.run([*CLI, "validate", str(good)], capture_output=True, text=True, check=False)
    assert ok.returncode == 0 and "complete: 10 samples" in ok.stdout
    mixed = subprocess.run([*CLI, "validate", str(good), str(bad), "--json"],
                           capture_output=True, text=True, check=False)
    assert mixed.returncode == 1
    assert [r["ok"] for r in json.loads(mixed.stdout)] == [True, False]


def test_a_script_gets_each_verdict_and_the_calibration_grouped_by_method_and_day(tmp_path):
    """Channels calibrated the same way on the same day share a line part, aged by the
    oldest of them; a channel never calibrated says so; a file that does not read has none."""
    good = tmp_path / "good.h5"
    with RecordingWriter.create(good, CHANNELS, metadata()) as w:
        w.append(block(0, 10))
    when = {"tension_1": ("2026-03-01T08:00:00Z", 10.2), "tension_2": ("2026-03-01T09:00:00Z",
                                                                        12.4),
            "tension_3": ("2026-02-01T08:00:00Z", 40.0), "tension_4": ("2026-02-01T08:00:00Z",
                                                                        39.0)}
    with h5py.File(good, "r+") as f:
        for name, (date, age) in when.items():
            f["entry/calibration"][name].attrs.update(method="tare", date=date, age_days=age)
    bad = tmp_path / "bad.h5"
    bad.write_text("x")
    checks = check_recordings([good, bad])
    assert [c.validation.path for c in checks] == [good, bad]
    assert [c.validation.ok for c in checks] == [True, False]
    assert checks[0].calibration == calibration_line(good) == (
        "tension_1, tension_2 tare of 2026-03-01 (12 days old at the run); "
        "tension_3, tension_4 tare of 2026-02-01 (40 days old at the run); "
        "z1, z2 never calibrated (nominal values)")
    assert checks[1].calibration == "" and calibration_line(bad) == ""


@pytest.fixture
def tiny_filesystem(tmp_path):
    with small_tmpfs(tmp_path / "tiny", "2m") as mount:
        yield mount


def test_full_disk_gives_a_clear_error_and_a_readable_file(tiny_filesystem):
    path = tiny_filesystem / "full.h5"
    run = subprocess.run(
        [*CLI, "record", "--simulated-hardware", "--speed", "max", "--out", str(path)],
        capture_output=True, text=True, timeout=120, check=False,
    )
    assert run.returncode == 1
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "disk full" in lines[0], run.stderr
    assert "Traceback" not in run.stderr
    with open_recording(path) as rec:
        n = rec.n_samples
        assert n > 5000 and np.all(np.isfinite(rec.signal("z1")))
    assert not validate_recording(path).ok


def test_reader_refuses_a_newer_format(tmp_path):
    path = tmp_path / "future.h5"
    with RecordingWriter.create(path, CHANNELS, metadata()) as w:
        w.append(block(0, 10))
    with h5py.File(path, "r+") as f:
        f.attrs["cdpr_bench_format_version"] = FORMAT_VERSION + 1
    with pytest.raises(RecordingFormatError, match="newer than this program"):
        open_recording(path)


def test_writer_refuses_a_missing_folder(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        RecordingWriter.create(Path(tmp_path / "no" / "r.h5"), CHANNELS, metadata())


def test_a_writer_dying_mid_flush_leaves_an_interrupted_file(tmp_path):
    """Datasets of uneven length (the writer died between two of them) read up to the
    shortest, and the validator calls the file interrupted, not corrupt."""
    path = tmp_path / "mid.h5"
    w = RecordingWriter.create(path, CHANNELS, metadata())
    w.append(block(0, 1000))
    w.flush()
    w._time.resize((1500,))  # as if killed after growing the time axis only
    w._signals[0].resize((1500,))
    w._file.flush()
    w._file.close()
    with open_recording(path) as rec:
        assert rec.n_samples == 1000
    verdict = validate_recording(path)
    assert verdict.verdict.startswith("interrupted at sample 1000")


def test_complete_runs_must_be_consistent(tmp_path):
    path = tmp_path / "r.h5"
    with RecordingWriter.create(path, CHANNELS, metadata()) as w:
        w.append(block(0, 100))
        w.set_release(40)
    assert validate_recording(path).ok
    with h5py.File(path, "r+") as f:
        f["entry/acquisition/release_index"][()] = 5
    assert "release index and release event disagree" in validate_recording(path).verdict
    with h5py.File(path, "r+") as f:
        f["entry/acquisition/release_index"][()] = 40
        f["entry/acquisition/samples_written"][()] = 90
    assert "counter says 90" in validate_recording(path).verdict


def test_samples_far_outside_their_sensor_range_are_refused_by_validate_and_identify(
        tmp_path, capsys):
    """A copy of a good run with z1 scaled by 1e6 (h5py): one line naming the channel, its
    range, the worst sample and its index; ``identify`` refuses it (exit 2), nothing written."""
    path = tmp_path / "scaled.h5"
    shutil.copy(FIXTURE_TMD, path)
    with h5py.File(path, "r+") as f:
        z1 = f["entry/data/z1"]
        z1[...] = z1[...] * 1e6
        worst = int(np.argmax(np.abs(z1[...])))
        value = float(z1[worst])
    verdict = validate_recording(path)
    assert verdict.kind is VerdictKind.CORRUPT
    assert (f"channel z1 reads {value:g} m at sample {worst}, outside its range [-0.15, 0.15] m"
            in verdict.verdict)
    plot = tmp_path / "fit.png"
    assert main(["identify", str(path), "--fit", "mu", "--plot", str(plot)]) == 2
    err = capsys.readouterr().err
    assert f"reads {value:g} m at sample {worst}" in err and err.count("\n") == 1
    assert not plot.exists()


def test_the_range_check_allows_one_percent_of_the_range_and_needs_a_stated_range(tmp_path):
    """z1's range is [-0.15, 0.15] m: a sample 2.9 mm beyond it (under 1 % of 0.3 m, noise) is
    kept, 3.1 mm beyond is refused; a stated range that is none is said; a channel whose group
    states no range is not judged."""
    path = tmp_path / "r.h5"
    with RecordingWriter.create(path, CHANNELS, metadata()) as w:
        w.append(block(0, 100))
    for beyond, ok in ((0.0029, True), (0.0031, False)):
        with h5py.File(path, "r+") as f:
            f["entry/data/z1"][7] = -0.15 - beyond
        verdict = validate_recording(path)
        assert verdict.ok is ok, verdict.verdict
    assert "channel z1 reads -0.1531 m at sample 7" in verdict.verdict
    with h5py.File(path, "r+") as f:
        f["entry/instrument/z2"].attrs["maximum"] = np.nan
    assert ("channel z2 states the range [-0.15, nan] m, not a range"
            in validate_recording(path).verdict)
    with h5py.File(path, "r+") as f:
        del f["entry/instrument/z2"].attrs["maximum"]
        f["entry/data/z1"][7] = 1e6
        del f["entry/instrument/z1"].attrs["minimum"]
    assert validate_recording(path).ok


def test_the_adjustments_are_written_beside_the_parameters(tmp_path):
    path = tmp_path / "r.h5"
    change = Adjustment("R_l", 20.0, 7.5, "ohm")
    meta = metadata(adjustments=(change,), title="ETMD (R_l = 7.5 ohm (protocol: 20 ohm))")
    with RecordingWriter.create(path, CHANNELS, meta) as w:
        w.append(block(0, 10))
    with h5py.File(path, "r") as f:
        rows = f["entry/sample/adjustments"][()]
        assert rows.dtype.names == ("name", "protocol_value", "value", "unit")
        assert rows.tolist() == [(b"R_l", 20.0, 7.5, b"ohm")]
    with open_recording(path) as rec:
        assert rec.adjustments == (change,) and rec.parameters.R_l == 7.5
        assert rec.title == "ETMD (R_l = 7.5 ohm (protocol: 20 ohm))"
    assert validate_recording(path).ok


def test_a_recording_without_adjustments_reads_as_none(tmp_path):
    path = tmp_path / "r.h5"
    with RecordingWriter.create(path, CHANNELS, metadata()) as w:
        w.append(block(0, 10))
    with open_recording(path) as rec:
        assert rec.adjustments == ()
    with h5py.File(path, "r+") as f:  # as a file written before the list existed
        del f["entry/sample/adjustments"]
    with open_recording(path) as rec:
        assert rec.adjustments == ()
    assert validate_recording(path).ok


@pytest.mark.parametrize(("rows", "words"), [
    ([(b"R_x", 20.0, 7.5, b"ohm")], "adjustment of 'R_x': not a parameter"),
    ([(b"R_l", 20.0, 7.5, b"m")], "adjustment of 'R_l': unit 'm', expected 'ohm'"),
    ([(b"R_l", 20.0, -1.0, b"ohm")], "adjustment of 'R_l': parameter 'R_l' = -1.0 is out of"),
    ([(b"R_l", 20.0, np.nan, b"ohm")], "must be finite"),
    ([(b"R_l", 7.5, 7.5, b"ohm")], "the value used 7.5 is the protocol's: not a change"),
    ([(b"R_l", 20.0, 7.5, b"ohm")] * 2, "a parameter is adjusted twice (R_l, R_l)"),
    ([(b"R_l", 20.0, 9.0, b"ohm")], "adjustment of 'R_l' says 9 was used, the parameters 7.5"),
    (np.array([1.0, 2.0]), "/entry/sample/adjustments is not a list of (name, protocol_value"),
])
def test_malformed_adjustments_are_invalid_metadata(tmp_path, rows, words):
    path = tmp_path / "r.h5"
    with RecordingWriter.create(path, CHANNELS, metadata()) as w:
        w.append(block(0, 10))
    with h5py.File(path, "r+") as f:
        del f["entry/sample/adjustments"]
        f["entry/sample/adjustments"] = (rows if isinstance(rows, np.ndarray)
                                         else np.array(rows, dtype=recording.ADJUSTMENT_DTYPE))
    verdict = validate_recording(path)
    assert verdict.kind is VerdictKind.INVALID and words in verdict.verdict, verdict.verdict
    assert verdict.verdict.startswith("invalid metadata: ")


def test_creation_never_leaves_a_half_made_file_under_the_name(tmp_path, monkeypatch):

    def failing_layout(*args):
        raise RuntimeError("crash while writing the layout")

    monkeypatch.setattr(recording, "_write_layout", failing_layout)
    with pytest.raises(RecordingError, match="cannot initialise"):
        RecordingWriter.create(tmp_path / "r.h5", CHANNELS, metadata())
    assert list(tmp_path.iterdir()) == []


def test_the_checklist_at_start_is_written_and_read_back(tmp_path):
    from daq.checklist import Checklist, ChecklistItem, ItemState

    path = tmp_path / "r.h5"
    checklist = Checklist((
        ChecklistItem("pretension", ItemState.NOT_OK, "corner 3 21.20 N, +6.0% of 20.00 N"),
        ChecklistItem("lasers zeroed", ItemState.OK, "offsets z1 +0.030 mm"),
        ChecklistItem("calibration", ItemState.NOT_CHECKED, "no idle monitor"),
        ChecklistItem("at rest", ItemState.OK, "at rest"),
    ), started_anyway=True)
    with RecordingWriter.create(path, CHANNELS, metadata(checklist=checklist)) as w:
        w.append(block(0, 10))
    with h5py.File(path, "r") as f:  # plain HDF5: a table of three strings and one flag
        rows = f["entry/checklist"][()]
        assert rows.dtype.names == ("name", "state", "value")
        assert rows.tolist()[0] == (b"pretension", b"not ok",
                                    b"corner 3 21.20 N, +6.0% of 20.00 N")
        assert f["entry/checklist"].attrs["started_anyway"] == 1
    with open_recording(path) as rec:
        assert rec.checklist == checklist
    assert validate_recording(path).ok


def test_a_recording_without_a_checklist_reads_as_none(tmp_path):
    path = tmp_path / "r.h5"
    with RecordingWriter.create(path, CHANNELS, metadata()) as w:  # as record writes, or older
        w.append(block(0, 10))
    with h5py.File(path, "r") as f:
        assert "entry/checklist" not in f
    with open_recording(path) as rec:
        assert rec.checklist is None
    assert validate_recording(path).ok


def test_a_checklist_with_an_unknown_state_is_refused(tmp_path):
    path = tmp_path / "r.h5"
    with RecordingWriter.create(path, CHANNELS, metadata()) as w:
        w.append(block(0, 10))
    with h5py.File(path, "r+") as f:
        f["entry/checklist"] = np.array([(b"pretension", b"amber", b"")],
                                        dtype=recording.CHECKLIST_DTYPE)
    with open_recording(path) as rec, pytest.raises(RecordingFormatError,
                                                    match="state 'amber' is none of ok"):
        _ = rec.checklist


def test_a_named_pipe_is_not_a_recording_and_is_not_waited_for(tmp_path):
    pipe = tmp_path / "run.h5"
    os.mkfifo(pipe)  # opened, it would wait for a writer forever
    with pytest.raises(RecordingFormatError) as err:
        open_recording(pipe)
    assert err.value.kind is VerdictKind.NOT_A_RECORDING
    assert str(err.value) == (f"{pipe}: not a regular file (a named pipe or a device), not a "
                              "recording")
