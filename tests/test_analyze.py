"""`cdpr-bench analyze` over a folder with good and bad files; envelope and backbone."""

import json
import math
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from analysis import Model, Parameters, backbone, envelope, simulate, simulated_settling_time
from app.batch_analysis import COLUMNS, analyse_recordings, settling_table
from app.errors import UsageError
from app.executors import ExecutorChoice
from app.recording_files import collect_recordings, unique_labels
from daq.acquisition import Acquisition, AcquisitionSettings
from daq.channels import load_channel_map
from daq.recording import RecordingWriter, RunMetadata
from daq.simulated import AS_FAST_AS_POSSIBLE, SimulatedBench

CLI = [sys.executable, "-m", "app.cli", "analyze"]
ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "fixtures"


def test_envelope_and_backbone_of_a_known_oscillation():
    t = np.arange(0, 20, 0.002)
    z = 0.01 * np.exp(-t / 5) * np.sin(2 * np.pi * 2.0 * t)
    env = envelope(t, z)
    assert np.allclose(env.amplitude, 0.01 * np.exp(-env.t / 5), rtol=2e-3)
    bone = backbone(t, z)
    assert np.allclose(bone.frequency, 2.0, rtol=2e-3)
    assert bone.amplitude.size == 38  # upward crossings at 0.5, 1.0, ... 19.5 s


def test_backbone_shows_the_hardening_of_the_cables():
    lossless = Parameters(b_c=0.0, b_f=0.0)
    small_run = simulate(Model.FREE, lossless, z1_0=0.002, duration=5)
    large_run = simulate(Model.FREE, lossless, z1_0=0.03, duration=5)
    small = backbone(small_run.t, small_run.z1)
    large = backbone(large_run.t, large_run.z1)
    linear = math.sqrt(lossless.linear_stiffness / lossless.m_e) / (2 * math.pi)
    assert small.frequency.mean() == pytest.approx(linear, rel=2e-3)
    assert large.frequency.mean() > 1.2 * linear


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("runs")
    channels = load_channel_map()
    for model, seed in ((Model.TMD, 1), (Model.FREE, 2)):
        chans = channels if model.has_damper else channels.without("z2")
        path = folder / f"{model.value}.h5"

        def writer(device, path=path, model=model, chans=chans):
            return RecordingWriter.create(path, chans, RunMetadata(
                software_version="t", device=device, model=model, parameters=Parameters()))

        bench = SimulatedBench(model, speed=AS_FAST_AS_POSSIBLE, seed=seed, block_size=1000)
        Acquisition(bench, chans, writer, AcquisitionSettings(max_duration_s=450.0)).run()
    (folder / "notes.h5").write_text("not a recording")
    raw = (folder / "tmd.h5").read_bytes()
    (folder / "truncated.h5").write_bytes(raw[: len(raw) // 3])
    corrupt = bytearray(raw)
    corrupt[len(raw) // 2: len(raw) // 2 + 200_000] = b"\xff" * 200_000
    (folder / "corrupt.h5").write_bytes(bytes(corrupt))
    return folder


def test_bad_files_get_their_own_rows_and_the_rest_is_analysed(folder, tmp_path):
    csv = tmp_path / "t.csv"
    done = subprocess.run([*CLI, str(folder), "--json", "--csv", str(csv), "--plots",
                           str(tmp_path / "plots")], capture_output=True, text=True, check=False)
    assert done.returncode == 1, done.stderr
    rows = {r["file"].rsplit("/", 1)[1]: r for r in json.loads(done.stdout)}
    assert set(rows) == {"tmd.h5", "free.h5", "notes.h5", "truncated.h5", "corrupt.h5"}
    for good in ("tmd.h5", "free.h5"):
        row = rows[good]
        assert row["ok"] and abs(row["difference_s"]) < 3.0 and row["rms_residual_mm"] < 0.02
        assert row["f_start_hz"] > row["f_end_hz"] > 1.9  # hardening: faster at large amplitude
    assert rows["notes.h5"]["reason"] == "not an HDF5 file"
    assert rows["truncated.h5"]["reason"].startswith("truncated: ")
    assert not rows["corrupt.h5"]["ok"] and rows["corrupt.h5"]["reason"]
    assert csv.read_text().count("\n") == 6
    assert (tmp_path / "plots" / "tmd.png").read_bytes()[:4] == b"\x89PNG"


def test_all_good_exits_0_with_a_table(folder):
    done = subprocess.run([*CLI, str(folder / "tmd.h5"), str(folder / "free.h5")],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert "| file | ok | model |" in done.stdout and "2 of 2 recordings analysed" in done.stdout
    assert "like the paper's Table 2" in done.stdout and "| Simulated |" in done.stdout


def test_bad_arguments(tmp_path):
    done = subprocess.run([*CLI, str(tmp_path / "missing")], capture_output=True, text=True,
                          check=False)
    assert done.returncode == 2 and "no such file or folder" in done.stderr


def test_files_of_the_same_name_in_two_folders_keep_both_results(tmp_path):
    """a/run.h5 and b/run.h5: two rows, two plots, two identified runs (nothing lost)."""
    good = Path(__file__).resolve().parent.parent / "fixtures" / "recordings" / "tmd.h5"
    for folder in ("a", "b"):
        (tmp_path / folder).mkdir()
        shutil.copyfile(good, tmp_path / folder / "run.h5")
    files = [str(tmp_path / "a" / "run.h5"), str(tmp_path / "b" / "run.h5")]
    plots = tmp_path / "plots"
    done = subprocess.run([*CLI, *files, "--json", "--plots", str(plots)], capture_output=True,
                          text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert sorted(r["file"] for r in json.loads(done.stdout)) == sorted(files)
    assert sorted(p.name for p in plots.iterdir()) == ["a__run.png", "b__run.png"]
    fit = subprocess.run([sys.executable, "-m", "app.cli", "identify", *files, "--fit", "k_c",
                          "--json"], capture_output=True, text=True, check=False, timeout=300)
    summary = json.loads(fit.stdout)
    assert sorted(summary["rms_residual_m"]) == ["a__run", "b__run"]
    assert sorted(r["name"] for r in summary["runs"]) == ["a__run", "b__run"]


# -- the same, from a script ------------------------------------------------------------------


def test_a_script_analyses_files_in_their_order_with_progress(folder, tmp_path):
    files = [folder / "notes.h5", folder / "tmd.h5", folder / "free.h5"]
    seen = []
    plots = tmp_path / "figures"
    plots.mkdir()
    rows = analyse_recordings(files, 0.05, plots, ExecutorChoice(workers=1),
                              lambda done, total: seen.append((done, total)))
    assert list(rows.columns) == COLUMNS and list(rows["file"]) == [str(f) for f in files]
    assert seen == [(1, 3), (2, 3), (3, 3)]
    assert list(rows["ok"]) == [False, True, True]
    assert rows.loc[0, "reason"] == "not an HDF5 file"
    for i, model in ((1, Model.TMD), (2, Model.FREE)):  # the bench is Table 1, released at 30 mm
        nominal = simulated_settling_time(model, Parameters())
        assert abs(rows.loc[i, "settling_time_s"] - nominal.time_s) < 0.05 * nominal.time_s
        assert rows.loc[i, "release_mm"] == pytest.approx(30.0, abs=1.0)
        assert rows.loc[i, "samples"] > 0
    assert sorted(p.name for p in plots.iterdir()) == ["free.png", "tmd.png"]


def test_the_settling_table_has_a_simulated_row_and_one_row_per_test():
    rows = pd.DataFrame([
        {"ok": True, "model": "tmd", "settling_time_s": 40.0, "simulated_settling_time_s": 38.0},
        {"ok": True, "model": "free", "settling_time_s": 300.0,
         "simulated_settling_time_s": 310.0},
        {"ok": True, "model": "tmd", "settling_time_s": 44.0, "simulated_settling_time_s": 42.0},
        {"ok": False, "model": "etmd", "settling_time_s": 1.0, "simulated_settling_time_s": 1.0},
    ])
    table = settling_table(rows)
    assert list(table.columns) == ["", "tmd", "free"]
    assert list(table[""]) == ["Simulated", "Test 1", "Test 2"]
    assert list(table["tmd"]) == [40.0, 40.0, 44.0]  # simulated: the mean of 38 and 42
    assert table["free"].iloc[:2].tolist() == [310.0, 300.0] and math.isnan(table["free"][2])
    assert settling_table(rows[rows["model"] == "tmd"]) is None  # one model: no table


def test_recordings_are_collected_once_in_the_order_given(tmp_path):
    (tmp_path / "runs" / "deep").mkdir(parents=True)
    for name in ("runs/b.h5", "runs/a.nxs", "runs/deep/c.hdf5", "runs/notes.txt", "x.h5"):
        (tmp_path / name).write_bytes(b"")
    found = collect_recordings([tmp_path / "x.h5", tmp_path / "runs", tmp_path / "runs" / "b.h5"])
    assert [f.relative_to(tmp_path).as_posix() for f in found] == [
        "x.h5", "runs/a.nxs", "runs/b.h5", "runs/deep/c.hdf5"]
    with pytest.raises(UsageError, match=r"nothing\.h5: no such file or folder"):
        collect_recordings([tmp_path / "nothing.h5"])


def test_labels_are_stems_unless_stems_repeat(tmp_path):
    files = [tmp_path / "a" / "run.h5", tmp_path / "b" / "c" / "run.h5", tmp_path / "a" / "x.h5"]
    for f in files:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"")
    assert unique_labels(files) == {files[0]: "a__run", files[1]: "b__c__run", files[2]: "x"}


# -- a stop ----------------------------------------------------------------------------------

BATCH = 40
"""Copies of one recording: far more than two workers analyse while a signal is handled."""


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    folder = tmp_path_factory.mktemp("batch")
    for k in range(BATCH):
        shutil.copy(FIXTURES / "recordings" / "tmd.h5", folder / f"run{k:02d}.h5")
    return folder


def files_done(seen: bytes) -> int:
    """The last count of the progress line (``analysing [###  ] k/n``)."""
    counts = re.findall(rb" (\d+)/\d+", seen)
    return int(counts[-1]) if counts else 0


@pytest.mark.parametrize("jobs", ["1", "2"])
@pytest.mark.parametrize("sign", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_cancels_the_queued_files_and_reports_those_done(batch, tmp_path, jobs, sign):
    """Ctrl-C (or SIGTERM) after the first file is reported: the files not started are
    cancelled, the table and --csv hold the files analysed, one line says so, exit 130. (It
    used to wait for every queued file, then print nothing but 'interrupted'.)"""
    table = tmp_path / "rows.csv"
    proc = subprocess.Popen([*CLI, str(batch), "--workers", jobs, "--progress", "--csv",
                             str(table)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        seen = b""
        while files_done(seen) < 1:
            chunk = proc.stderr.read1(4096)
            assert chunk, f"ended before the first file: {seen.decode(errors='replace')}"
            seen += chunk
        proc.send_signal(sign)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    err = (seen + err).decode(errors="replace")
    done = files_done(err.encode())
    lines = [line for line in err.replace("\r", "\n").splitlines()
             if line.strip() and not line.startswith("analysing [")]
    assert proc.returncode == 130, err
    assert 1 <= done < BATCH, err
    assert lines == [f"cdpr-bench analyze: interrupted ({sign.name}) after {done} of {BATCH} "
                     "recordings; the table and --csv hold those"], err
    rows = pd.read_csv(table)
    assert list(rows["file"]) == [str(batch / f"run{k:02d}.h5") for k in range(done)]
    assert f"{done} of {BATCH} recordings analysed" in out.decode()


def test_a_script_stopped_at_once_gets_the_files_already_started(batch):
    """In this process nothing has started: an empty table. A pool has handed its workers a
    few files already: those, first in their order, and no others."""
    files = sorted(batch.iterdir())
    rows = analyse_recordings(files, 0.05, None, ExecutorChoice(workers=1), stops=lambda: 1)
    assert list(rows.columns) == COLUMNS and rows.empty
    rows = analyse_recordings(files, 0.05, None, ExecutorChoice(workers=2), stops=lambda: 1)
    assert list(rows["file"]) == [str(f) for f in files[:len(rows)]] and len(rows) < len(files)
