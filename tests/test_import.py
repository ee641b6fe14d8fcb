"""`cdpr-bench import`: CSV and TDMS records become recordings that validate and analyse."""

import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from nptdms import ChannelObject, TdmsWriter

from analysis import Model, Parameters, simulate, simulated_settling_time
from app.decay import measured_settling, recorded_decay
from app.errors import UsageError
from app.import_record import import_record
from daq.channels import load_channel_map
from daq.reader import open_recording, validate_recording

CLI = [sys.executable, "-m", "app.cli", "import"]


def cli(*argv):
    return subprocess.run([*CLI, *argv], capture_output=True, text=True, check=False)


@pytest.fixture(scope="module")
def decay():
    run = simulate(Model.TMD, Parameters(k_a=10.0), duration=420.0)
    rng = np.random.default_rng(0)
    noisy = run.z1 + rng.normal(0, 2e-6, run.z1.size)
    return run, noisy


def test_csv_round_trip(tmp_path, decay):
    run, noisy = decay
    csv = tmp_path / "bench.csv"
    pd.DataFrame({"time_s": run.t + 12.0, "z1_m": noisy, "z2_m": run.z2,
                  "tension_1_N": run.tensions[0]}).to_csv(csv, index=False)
    out = tmp_path / "bench.h5"
    done = cli(str(csv), "--model", "tmd", "--set", "k_a=10", "--out", str(out), "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["release_index"] == 0
    assert validate_recording(out).ok
    with open_recording(out) as rec:
        assert rec.rate_hz == pytest.approx(500.0) and rec.parameters.k_a == 10.0
        assert rec.backend == "imported" and "bench.csv" in rec._entry["imported_from"][()].decode()
        assert np.array_equal(rec.signal("z1"), noisy)
        measured = measured_settling(recorded_decay(rec), 0.05)
    expected = simulated_settling_time(Model.TMD, Parameters(k_a=10.0))
    assert abs(measured.time_s - expected.time_s) < 3.0


def test_tdms_with_a_channel_map(tmp_path, decay):
    run, noisy = decay
    path = tmp_path / "bench.tdms"
    props = {"wf_increment": 0.002}
    with TdmsWriter(path) as writer:
        writer.write_segment([ChannelObject("lasers", "end effector", noisy, properties=props),
                              ChannelObject("lasers", "damper", run.z2, properties=props)])
    out = tmp_path / "t.h5"
    done = cli(str(path), "--model", "tmd", "--map", "z1=lasers/end effector",
               "--map", "z2=lasers/damper", "--out", str(out))
    assert done.returncode == 0, done.stderr
    with open_recording(out) as rec:
        assert rec.channel_names == ("z1", "z2") and rec.n_samples == noisy.size
    missing = cli(str(path), "--model", "tmd", "--map", "z1=lasers/nothing",
                  "--out", str(tmp_path / "u.h5"))
    assert missing.returncode == 2 and "no TDMS channel 'lasers/nothing'" in missing.stderr


@pytest.mark.parametrize(
    ("frame", "message"),
    [({"time_s": [0, 1, 2], "z9": [1, 2, 3]}, "unknown column 'z9'"),
     ({"time_s": np.arange(20) * 0.002, "z2_m": np.zeros(20)}, "missing column 'z1_m'"),
     ({"time_s": np.r_[np.arange(19) * 0.002, 1.0], "z1_m": np.ones(20)}, "not uniformly"),
     ({"time_s": np.arange(20) * 0.002, "z1_m": ["x"] + [0.0] * 19}, "row 2: 'x' is not"),
     ({"time_s": np.arange(20) * 0.002, "z1_m": [0.0, "nan"] + [0.0] * 18}, "row 3: 'nan' is not"),
     ({"time_s": np.arange(20) * 0.002, "z1_m": [0.0, None] + [0.0] * 18},
      "row 3: an empty cell is not")],
)
def test_bad_csv(tmp_path, frame, message):
    csv = tmp_path / "bad.csv"
    pd.DataFrame(frame).to_csv(csv, index=False)
    done = cli(str(csv), "--model", "tmd", "--out", str(tmp_path / "x.h5"))
    assert done.returncode == 2 and message in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "x.h5").exists()


def test_existing_output_and_free_model_with_z2(tmp_path, decay):
    run, noisy = decay
    csv = tmp_path / "b.csv"
    pd.DataFrame({"time_s": run.t[:100], "z1_m": noisy[:100], "z2_m": run.z2[:100]}).to_csv(
        csv, index=False)
    taken = tmp_path / "taken.h5"
    taken.write_bytes(b"x")
    assert cli(str(csv), "--model", "tmd", "--out", str(taken)).returncode == 2
    assert taken.read_bytes() == b"x"
    free = cli(str(csv), "--model", "free", "--out", str(tmp_path / "f.h5"))
    assert free.returncode == 2 and "needs a damper" in free.stderr


def test_a_script_imports_a_record_in_mm_and_ms(tmp_path, decay):
    """Source time in ms from 5 s on, z in mm, the release named at 5.004 s: sample 2."""
    run, noisy = decay
    csv = tmp_path / "mm.csv"
    pd.DataFrame({"time_s": 5000.0 + run.t * 1e3, "z1_m": noisy * 1e3,
                  "z2_m": run.z2 * 1e3}).to_csv(csv, index=False)
    out = tmp_path / "mm.h5"
    done = import_record(csv, out, Model.TMD, Parameters(k_a=10.0), load_channel_map(),
                         length_scale=1e-3, time_scale=1e-3, release_time=5004.0)
    assert (done.path, done.samples, done.release_index) == (out, run.t.size, 2)
    assert done.rate_hz == pytest.approx(500.0) and done.channels == ["z1", "z2"]
    assert validate_recording(out).ok
    with open_recording(out) as rec:
        assert rec.release_index == 2 and rec.model is Model.TMD and rec.parameters.k_a == 10.0
        assert np.allclose(rec.signal("z1"), noisy, rtol=1e-12, atol=0)
        assert np.allclose(rec.signal("z2"), run.z2, rtol=1e-12, atol=1e-18)
        assert rec.settings["source_time_of_first_sample_s"] == pytest.approx(5.0)
    with pytest.raises(UsageError, match="in mm"):  # the same file taken as metres
        import_record(csv, tmp_path / "m.h5", Model.TMD, Parameters(k_a=10.0),
                      load_channel_map(), time_scale=1e-3, release_time=5004.0)
    assert not (tmp_path / "m.h5").exists()


@pytest.mark.parametrize(("kind", "words"), [
    ("folder", "a folder, not a CSV or TDMS file"),
    ("pipe", "not a regular file (a named pipe or a device): name a CSV or TDMS file"),
    ("missing", "no such file")])
def test_a_source_that_is_no_file_says_what_it_is(tmp_path, kind, words):
    source = tmp_path / "run.csv"
    if kind == "folder":
        source.mkdir()
    elif kind == "pipe":
        os.mkfifo(source)  # opened, it would wait for a writer forever
    with pytest.raises(UsageError) as err:
        import_record(source, tmp_path / "x.h5", Model.FREE, Parameters(), load_channel_map())
    assert str(err.value) == f"{source}: {words}"
    assert not (tmp_path / "x.h5").exists()
